//! The sensor's trace file: the rows of [`sensor_node::record`] (defined once, written alike by the
//! testbed) through a [`ncs_trace::TraceWriter`] around a buffered file.
//!
//! Rows reach the disk every [`FLUSH_EVERY_NS`] of run time (by the rows' `sampled_at_ns`, not
//! a clock read): a sensor killed with SIGKILL cannot flush on its way out, and its trace then
//! ends at most that long before the kill.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use ncs_trace::TraceWriter;

pub use ncs_trace::FLUSH_EVERY_NS;
pub use sensor_node::record::{HEADER, SampleRow as Row};

/// The trace file.
#[derive(Debug)]
pub(crate) struct Trace(TraceWriter<BufWriter<File>>);

impl Trace {
    pub(crate) fn create(path: &Path, outputs: usize) -> std::io::Result<Trace> {
        let out = BufWriter::with_capacity(1 << 16, File::create(path)?);
        Ok(Trace(TraceWriter::new(
            out,
            &sensor_node::record::header(outputs),
        )?))
    }

    pub(crate) fn write(&mut self, row: &Row<'_>) -> std::io::Result<()> {
        self.0.write(row)
    }

    pub(crate) fn finish(self) -> std::io::Result<()> {
        self.0.finish().map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_reach_the_disk_every_flush_interval_without_dropping_the_writer() {
        let dir = tempfile::Builder::new()
            .prefix("sensor-flush-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("t.csv");
        let mut trace = Trace::create(&path, 1).unwrap();
        let on_disk = || std::fs::read_to_string(&path).unwrap().lines().count();
        let row = |k: u64| Row {
            k,
            k_fast: 10 * k,
            sampled_at_ns: k as i64 * 10_000_000,
            plant_time_ns: None,
            lateness_ns: 0,
            daq_read_ns: 0,
            sent_at_ns: None,
            read_to_send_ns: None,
            outputs: &[0.5],
        };
        trace.write(&row(0)).unwrap();
        assert_eq!(on_disk(), 2, "the header and the first row at once");
        let interval_k = (FLUSH_EVERY_NS / 10_000_000) as u64;
        for k in 1..interval_k {
            trace.write(&row(k)).unwrap();
        }
        assert_eq!(on_disk(), 2, "rows within the interval stay buffered");
        trace.write(&row(interval_k)).unwrap();
        let rows = 2 + interval_k as usize;
        assert_eq!(on_disk(), rows, "one interval on: every row so far");
        assert!(std::fs::read_to_string(&path).unwrap().ends_with('\n'));
        // The writer is still alive: a SIGKILL here would leave these rows.
        trace.write(&row(interval_k + 1)).unwrap();
        assert_eq!(on_disk(), rows);
    }
}
