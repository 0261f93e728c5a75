//! The ground-truth trace file: the rows of [`plant_sim::record`] (defined once, written alike by
//! the testbed) through a [`ncs_trace::TraceWriter`] around a buffered file.
//!
//! Rows are buffered and written out every [`FLUSH_EVERY_NS`] of run time (by the rows' own
//! `t_ns`, not a clock read): a plant killed with SIGKILL cannot flush on its way out, and its
//! ground truth would otherwise end up to 256 kB (2.5 s) early or be empty.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use ncs_protocol::time::RefTime;
use ncs_trace::TraceWriter;

pub use ncs_trace::FLUSH_EVERY_NS;
pub use plant_sim::record::{GroundTruthRow, fault_label, header};
use plant_sim::simulated::GroundTruth;

/// The open trace file.
#[derive(Debug)]
pub(crate) struct Trace(TraceWriter<BufWriter<File>>);

impl Trace {
    pub(crate) fn create(path: &Path, outputs: usize, inputs: usize) -> std::io::Result<Trace> {
        // Large buffer: the serving thread should rarely pay for a write(2).
        let out = BufWriter::with_capacity(1 << 18, File::create(path)?);
        Ok(Trace(TraceWriter::new(out, &header(outputs, inputs))?))
    }

    /// Writes the row of one step; `step_ns` is the physics step and `epoch` the run's.
    pub(crate) fn write(
        &mut self,
        record: &GroundTruth,
        epoch: RefTime,
        step_ns: i64,
    ) -> std::io::Result<()> {
        self.0.write(&GroundTruthRow {
            record,
            epoch,
            step_ns,
        })
    }

    /// Flushes; the rows written.
    pub(crate) fn finish(self) -> std::io::Result<u64> {
        let rows = self.0.rows();
        self.0.finish()?;
        Ok(rows)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ncs_protocol::time::TimeDelta;

    #[test]
    fn rows_reach_the_disk_every_flush_interval_without_dropping_the_writer() {
        let dir = tempfile::Builder::new()
            .prefix("plant-flush-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("t.csv");
        let mut trace = Trace::create(&path, 1, 1).unwrap();
        let on_disk = || std::fs::read_to_string(&path).unwrap().lines().count();
        let step = |ms: i64| GroundTruth {
            start: TimeDelta::from_millis(ms - 1),
            end: TimeDelta::from_millis(ms),
            commanded: vec![0.0],
            applied: vec![0.0],
            true_outputs: vec![1.0],
            measured_outputs: vec![1.0],
            faults: Vec::new(),
        };
        let epoch = RefTime::from_nanos(2_000_000_000);
        trace.write(&step(1), epoch, 1_000_000).unwrap();
        assert_eq!(on_disk(), 2, "the header and the first row at once");
        let interval_ms = FLUSH_EVERY_NS / 1_000_000;
        for ms in 2..=interval_ms {
            trace.write(&step(ms), epoch, 1_000_000).unwrap();
        }
        assert_eq!(on_disk(), 2, "rows within the interval stay buffered");
        trace
            .write(&step(interval_ms + 1), epoch, 1_000_000)
            .unwrap();
        let rows = 1 + (interval_ms + 1) as usize;
        assert_eq!(on_disk(), rows, "one interval on: every row so far");
        assert!(std::fs::read_to_string(&path).unwrap().ends_with('\n'));
        // The writer is still alive: a SIGKILL here would leave these rows.
        trace
            .write(&step(interval_ms + 2), epoch, 1_000_000)
            .unwrap();
        assert_eq!(on_disk(), rows);
    }
}
