//! A trace file: the rows of a node's row types (defined once in the node's core crate, see
//! [`ncs_trace`]) through one [`TraceWriter`] around the file. Every daemon's traces and the
//! testbed's are written by this one type, each with the time column `t_s` first (seconds
//! from the run's epoch, once the node knows it).
//!
//! Rows reach the disk every [`FLUSH_EVERY_NS`] of run time, by the rows' own time stamps (no
//! clock is read), in one `write(2)` per flush: a node killed with SIGKILL runs no destructor,
//! and its trace then ends at most that long before the kill, at a whole line.
//!
//! A trace that cannot be written (a full disk, `ENOSPC`) does not stop the run: its first
//! failure is logged, once, the trace is closed there (the file keeps what reached it, a
//! prefix a reader can use), and every later row is counted. [`TraceFile::finish`] then
//! returns an [`IncompleteTrace`], which the node's stats file lists under
//! `traces-incomplete` and the report names in its `missing-data`. A control loop must not
//! stop, or stall, because its record of the run cannot be kept.

use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};

use ncs_trace::{NotWritten, TraceRow, TraceWriter};
use serde::{Deserialize, Serialize};

pub use ncs_trace::FLUSH_EVERY_NS;

/// A trace that could not be written to the end, as the node's stats file lists it
/// (`traces-incomplete`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct IncompleteTrace {
    /// The file's name in the node's output directory.
    pub file: String,
    /// Rows on disk: those handed to the file before the failure.
    pub rows_written: u64,
    /// Rows the node produced after those: not written (the failed write may have left part
    /// of them, the last line cut).
    pub rows_lost: u64,
    /// The failure that closed the trace.
    pub error: String,
}

/// The plant's signals as column labels (`x-position[mm]`), for the numbered columns of the
/// traces: `y_true0:x-position[mm]`. Both engines label every trace with the same, from the
/// experiment's plant ([`TraceSignals::of_experiment`]); readers find the columns by the name
/// before the `:` ([`ncs_trace::column_name`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TraceSignals {
    /// Per output, its label.
    pub outputs: Vec<String>,
    /// Per input, its label.
    pub inputs: Vec<String>,
}

/// The column groups that follow the plant's outputs: true and measured outputs, the
/// sensor's and controller's measured values (the sensor's velocities after them are not
/// labelled), the estimate and the reference.
const OUTPUT_GROUPS: [&str; 5] = ["y_true", "y_meas", "y", "yhat", "r"];
/// The column groups that follow the plant's inputs.
const INPUT_GROUPS: [&str; 3] = ["u_cmd", "u_applied", "u"];

impl TraceSignals {
    /// The labels of the plant of `exp` (`[plant]`, seeded by `[run] seed`); none (plain
    /// column names) when the plant model cannot be built, which validation reports anyway.
    pub fn of_experiment(exp: &ncs_experiment::Experiment) -> TraceSignals {
        let Ok(plant) = plant_sim::SimulatedPlant::new(&exp.plant, exp.run.seed) else {
            return TraceSignals::default();
        };
        let labels = |signals: &[plant_sim::Signal]| {
            signals
                .iter()
                .map(|s| ncs_trace::signal_label(&s.name, &s.unit))
                .collect()
        };
        TraceSignals {
            outputs: labels(plant.model().output_signals()),
            inputs: labels(plant.model().input_signals()),
        }
    }

    /// `header` with its numbered columns labelled.
    pub fn label(&self, header: &str) -> String {
        let mut groups: Vec<(&str, &[String])> = Vec::new();
        groups.extend(OUTPUT_GROUPS.iter().map(|g| (*g, self.outputs.as_slice())));
        groups.extend(INPUT_GROUPS.iter().map(|g| (*g, self.inputs.as_slice())));
        ncs_trace::label_columns(header, &groups)
    }
}

/// An open trace file with its header written.
#[derive(Debug)]
pub struct TraceFile {
    path: PathBuf,
    writer: TraceWriter<File>,
}

impl TraceFile {
    /// Creates `path` and writes `header` as its first line (on disk with the first flush),
    /// after the time column `t_s` ([`ncs_trace::TraceWriter::timed`]: seconds from the
    /// run's epoch, empty until [`Self::set_epoch`]). Only creating the file can fail here;
    /// writing it never fails the caller.
    pub fn create(path: &Path, header: &str) -> io::Result<TraceFile> {
        Ok(TraceFile::over(
            path,
            TraceWriter::timed(File::create(path)?, header)?,
        ))
    }

    /// The run's epoch (reference ns): the rows written from now on have their `t_s`.
    pub fn set_epoch(&mut self, epoch_ns: i64) {
        self.writer.set_epoch(epoch_ns);
    }

    fn over(path: &Path, writer: TraceWriter<File>) -> TraceFile {
        TraceFile {
            path: path.to_owned(),
            writer,
        }
    }

    /// Writes one row; the rows go to disk when a flush is due. A failure closes the trace
    /// (see the module docs) and is logged here, the first time only.
    pub fn write(&mut self, row: &impl TraceRow) {
        let written = self.writer.write(row);
        self.log_failure(written);
    }

    /// Rows given so far.
    pub fn rows(&self) -> u64 {
        self.writer.rows()
    }

    /// Writes everything out: the number of rows, or, when the trace could not be written to
    /// the end, what is missing.
    pub fn finish(mut self) -> Result<u64, IncompleteTrace> {
        let flushed = self.writer.flush();
        self.log_failure(flushed);
        let status = self.writer.status();
        match &status.failure {
            None => Ok(status.rows),
            Some(error) => Err(IncompleteTrace {
                file: self.path.file_name().map_or_else(
                    || self.path.display().to_string(),
                    |name| name.to_string_lossy().into_owned(),
                ),
                rows_written: status.rows_written,
                rows_lost: status.rows_lost(),
                error: error.clone(),
            }),
        }
    }

    fn log_failure(&self, written: Result<(), NotWritten>) {
        if let Err(NotWritten::Failed(error)) = written {
            tracing::error!(
                file = %self.path.display(),
                %error,
                rows_written = self.writer.status().rows_written,
                "Trace write failed: the trace ends here and the run goes on; the stats list it in traces-incomplete"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use serde::{Deserialize, Serialize};

    use super::*;

    #[derive(Serialize, Deserialize)]
    struct Row {
        t: i64,
        #[serde(serialize_with = "ncs_trace::cell::floats")]
        y: Vec<f64>,
    }

    impl TraceRow for Row {
        fn time_ns(&self) -> i64 {
            self.t
        }
    }

    fn row(t: i64, y: f64) -> Row {
        Row { t, y: vec![y] }
    }

    #[test]
    fn the_numbered_columns_are_labelled_with_the_plants_signals() {
        let exp = ncs_experiment::Experiment::load(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml"),
        )
        .unwrap();
        let signals = TraceSignals::of_experiment(&exp);
        assert_eq!(signals.outputs, ["x-position[mm]", "y-position[mm]"]);
        assert_eq!(signals.inputs, ["x-current[mA]", "y-current[mA]"]);
        assert_eq!(
            signals.label(&plant_sim::record::header(2, 2)),
            "k,t_ns,y_true0:x-position[mm],y_true1:y-position[mm],y_meas0:x-position[mm],\
             y_meas1:y-position[mm],u_cmd0:x-current[mA],u_cmd1:y-current[mA],\
             u_applied0:x-current[mA],u_applied1:y-current[mA],faults"
        );
        // The sensor's velocities after its outputs are not labelled.
        assert_eq!(
            signals.label("k,y0,y1,y2,y3"),
            "k,y0:x-position[mm],y1:y-position[mm],y2,y3"
        );
    }

    #[test]
    fn rows_follow_the_header_and_reach_the_disk_every_flush_interval() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        let mut trace = TraceFile::create(&path, &ncs_trace::header::<Row>(&[("y", 1)])).unwrap();
        let on_disk = || std::fs::read_to_string(&path).unwrap();
        assert_eq!(on_disk(), "", "the header waits for the first flush");
        trace.write(&row(0, 0.1));
        assert_eq!(
            on_disk(),
            "t_s,t,y0\n,0,0.1\n",
            "the first row at once, its time column empty: no epoch yet"
        );
        trace.set_epoch(-1_000_000_000);
        trace.write(&row(1, -2.5e-7));
        assert_eq!(
            on_disk(),
            "t_s,t,y0\n,0,0.1\n",
            "a row within the interval stays buffered"
        );
        trace.write(&row(FLUSH_EVERY_NS, 2.0));
        assert_eq!(
            on_disk(),
            format!("t_s,t,y0\n,0,0.1\n1.000000001,1,-0.00000025\n1.5,{FLUSH_EVERY_NS},2\n"),
            "one interval on: every row so far, whole lines only"
        );
        // The writer is still alive: a SIGKILL here would leave these rows.
        assert_eq!(trace.rows(), 3);
        assert_eq!(trace.finish().unwrap(), 3);
    }

    /// `/dev/full`: every write fails with `ENOSPC`, as on a full disk.
    fn full_disk() -> Option<&'static Path> {
        Some(Path::new("/dev/full")).filter(|p| p.exists())
    }

    #[test]
    fn a_full_disk_closes_the_trace_and_finish_says_what_is_missing() {
        let Some(full) = full_disk() else {
            eprintln!("no /dev/full: skipped");
            return;
        };
        let mut trace = TraceFile::create(full, "t,y0").unwrap();
        for k in 0..5 {
            // Never an error for the caller: the run goes on.
            trace.write(&row(k * FLUSH_EVERY_NS, 1.0));
        }
        let incomplete = trace.finish().unwrap_err();
        assert_eq!(
            incomplete,
            IncompleteTrace {
                file: "full".into(),
                rows_written: 0,
                rows_lost: 5,
                error: incomplete.error.clone(),
            }
        );
        assert!(incomplete.error.contains("os error 28"), "{incomplete:?}");
    }
}
