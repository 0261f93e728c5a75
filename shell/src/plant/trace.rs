//! The ground-truth trace: one CSV row per physics step (every 1 ms in the daemon).
//!
//! Why every step and not every control period h: the step is where the truth is defined
//! (the grid of [`super::GridPlant`]), the thesis's sensor samples at the same 1 kHz, and
//! evaluation can always decimate to h but never recover what happened between two h
//! instants (a stroke contact, a disturbance pulse edge, the inputs the plant really saw
//! after a late write). At two outputs and two inputs a row is about 100 bytes: 100 kB per
//! second of run.
//!
//! Columns: `k` (the step's index; the row describes the step that ends at `k * step`),
//! `t_ns` (that end, reference time in ns), `y_true{i}` and `y_meas{i}` (true and measured
//! outputs at `t_ns`), `u_cmd{j}` and `u_applied{j}` (the inputs held over the step as written
//! to the DAQ, and as the plant saw them after disturbances and saturation), `faults` (the
//! step's faults, `;`-separated, e.g. `stroke-limit:0:upper`; empty when none). Signal names
//! and units are in the stats file. Floats are Rust's shortest round-trip form, so a value
//! read back is bit-for-bit the value the plant computed.
//!
//! Rows go through the shared [`CsvTrace`] sink, flushed every [`FLUSH_EVERY_NS`] of run time
//! by the rows' own `t_ns`; its 256 kB buffer means the serving thread rarely pays for a
//! `write(2)`.

use std::fmt::Write as _;
use std::path::Path;

use crate::trace_file::CsvTrace;
pub use crate::trace_file::FLUSH_EVERY_NS;

use ncs_protocol::time::RefTime;

use plant_sim::fault::{Fault, StrokeEnd};
use plant_sim::simulated::GroundTruth;

/// The CSV header for a plant with `outputs` outputs and `inputs` inputs.
pub fn header(outputs: usize, inputs: usize) -> String {
    let mut header = String::from("k,t_ns");
    for (prefix, n) in [
        ("y_true", outputs),
        ("y_meas", outputs),
        ("u_cmd", inputs),
        ("u_applied", inputs),
    ] {
        for i in 0..n {
            let _ = write!(header, ",{prefix}{i}");
        }
    }
    header.push_str(",faults");
    header
}

/// A fault as written in the `faults` column.
pub fn fault_label(fault: &Fault) -> String {
    match fault {
        Fault::StrokeLimit { axis, end, .. } => {
            let end = match end {
                StrokeEnd::Lower => "lower",
                StrokeEnd::Upper => "upper",
            };
            format!("stroke-limit:{axis}:{end}")
        }
        Fault::NonFiniteInput { input, .. } => format!("non-finite-input:{input}"),
    }
}

/// The open trace file.
#[derive(Debug)]
pub(crate) struct Trace {
    csv: CsvTrace,
}

impl Trace {
    pub(crate) fn create(path: &Path, outputs: usize, inputs: usize) -> std::io::Result<Trace> {
        // Large buffer: the serving thread should rarely pay for a write(2).
        Ok(Trace {
            csv: CsvTrace::create(path, &header(outputs, inputs), 1 << 18)?,
        })
    }

    /// Writes the row of one step; `step_ns` is the physics step and `epoch` the run's.
    pub(crate) fn write(
        &mut self,
        record: &GroundTruth,
        epoch: RefTime,
        step_ns: i64,
    ) -> std::io::Result<()> {
        let line = self.csv.start_row();
        let end_ns = record.end.as_nanos();
        let t_ns = (epoch + record.end).as_nanos();
        // Writing to a String cannot fail.
        let _ = write!(line, "{},{}", end_ns / step_ns, t_ns);
        for values in [
            &record.true_outputs,
            &record.measured_outputs,
            &record.commanded,
            &record.applied,
        ] {
            for v in values {
                let _ = write!(line, ",{v}");
            }
        }
        line.push(',');
        for (i, fault) in record.faults.iter().enumerate() {
            if i > 0 {
                line.push(';');
            }
            line.push_str(&fault_label(fault));
        }
        self.csv.end_row(t_ns)
    }

    pub(crate) fn finish(self) -> std::io::Result<u64> {
        self.csv.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ncs_protocol::time::TimeDelta;

    #[test]
    fn rows_carry_truth_measurement_inputs_and_faults() {
        let dir = tempfile::Builder::new()
            .prefix("plant-trace-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("t.csv");
        let mut trace = Trace::create(&path, 2, 1).unwrap();
        let record = GroundTruth {
            start: TimeDelta::from_millis(6),
            end: TimeDelta::from_millis(7),
            commanded: vec![41.0],
            applied: vec![42.0],
            true_outputs: vec![25.0, -1.0e-7],
            measured_outputs: vec![25.0, 0.0],
            faults: vec![
                Fault::StrokeLimit {
                    axis: 0,
                    end: StrokeEnd::Upper,
                    at: TimeDelta::from_millis(6),
                },
                Fault::NonFiniteInput {
                    input: 0,
                    at: TimeDelta::from_millis(6),
                },
            ],
        };
        trace
            .write(&record, RefTime::from_nanos(1_000_000_000), 1_000_000)
            .unwrap();
        let quiet = GroundTruth {
            faults: Vec::new(),
            ..record
        };
        trace
            .write(&quiet, RefTime::from_nanos(1_000_000_000), 1_000_000)
            .unwrap();
        assert_eq!(trace.finish().unwrap(), 2);
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "k,t_ns,y_true0,y_true1,y_meas0,y_meas1,u_cmd0,u_applied0,faults"
        );
        assert_eq!(
            lines[1],
            "7,1007000000,25,-0.0000001,25,0,41,42,stroke-limit:0:upper;non-finite-input:0"
        );
        assert_eq!(lines[2], "7,1007000000,25,-0.0000001,25,0,41,42,");
        let back: f64 = lines[1].split(',').nth(3).unwrap().parse().unwrap();
        assert_eq!(back, -1.0e-7);
    }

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
