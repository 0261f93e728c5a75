//! The actuator's trace files: the rows of [`actuator_node::record`] (defined once, written alike by
//! the testbed), each file through its own [`ncs_trace::TraceWriter`] around a buffered file.
//!
//! Rows reach the disk every [`FLUSH_EVERY_NS`] of run time (by the rows' own time stamps: a
//! tick's deadline, a command's arrival; no clock read): an actuator killed with SIGKILL cannot
//! flush on its way out, and its traces then end at most that long before the kill.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use ncs_trace::{TraceRow, TraceWriter, header_with};

pub use actuator_node::record::{
    ARRIVAL_HEADER, ArrivalRow, EVENT_HEADER, EventRow, TICK_HEADER, TickRow, source_name,
    state_name,
};
pub use ncs_trace::FLUSH_EVERY_NS;

/// A trace file with its header written on creation.
#[derive(Debug)]
pub(crate) struct CsvFile(TraceWriter<BufWriter<File>>);

impl CsvFile {
    /// Creates `path` with `header` followed by `inputs` input columns.
    pub(crate) fn create(path: &Path, header: &str, inputs: usize) -> std::io::Result<CsvFile> {
        let out = BufWriter::with_capacity(1 << 16, File::create(path)?);
        Ok(CsvFile(TraceWriter::new(
            out,
            &header_with(header, "u", inputs),
        )?))
    }

    fn row(&mut self, row: &impl TraceRow) -> std::io::Result<()> {
        self.0.write(row)
    }

    pub(crate) fn tick(&mut self, row: &TickRow<'_>) -> std::io::Result<()> {
        self.row(row)
    }

    pub(crate) fn event(&mut self, row: &EventRow<'_>) -> std::io::Result<()> {
        self.row(row)
    }

    pub(crate) fn arrival(&mut self, row: &ArrivalRow<'_>) -> std::io::Result<()> {
        self.row(row)
    }

    pub(crate) fn finish(self) -> std::io::Result<()> {
        self.0.finish().map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use actuator_node::actuator::InputSource;
    use actuator_node::command::ActuatorState;

    #[test]
    fn rows_reach_the_disk_every_flush_interval_without_dropping_the_writer() {
        let dir = tempfile::Builder::new()
            .prefix("actuator-flush-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("t.csv");
        let mut csv = CsvFile::create(&path, TICK_HEADER, 1).unwrap();
        let on_disk = || std::fs::read_to_string(&path).unwrap().lines().count();
        let tick = |k: u64| TickRow {
            k,
            deadline_ns: k as i64 * 10_000_000,
            lateness_ns: 0,
            source: InputSource::Hold,
            state: ActuatorState::Running,
            plan_computed_at: None,
            tau_ca_ns: None,
            buffer_depth: 0,
            steps_covered: 0,
            daq_write_ns: None,
            tick_to_write_ns: None,
            rx_to_write_ns: None,
            applied: &[0.0],
        };
        csv.tick(&tick(0)).unwrap();
        assert_eq!(on_disk(), 2, "the header and the first row at once");
        let interval_k = (FLUSH_EVERY_NS / 10_000_000) as u64;
        for k in 1..interval_k {
            csv.tick(&tick(k)).unwrap();
        }
        assert_eq!(on_disk(), 2, "rows within the interval stay buffered");
        csv.tick(&tick(interval_k)).unwrap();
        let rows = 2 + interval_k as usize;
        assert_eq!(on_disk(), rows, "one interval on: every row so far");
        assert!(std::fs::read_to_string(&path).unwrap().ends_with('\n'));
        // The writer is still alive: a SIGKILL here would leave these rows.
        csv.tick(&tick(interval_k + 1)).unwrap();
        assert_eq!(on_disk(), rows);
    }
}
