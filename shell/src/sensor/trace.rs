//! The sensor's per-step trace: one CSV row per measurement sent.
//!
//! Hand-written CSV (every field is a number or empty), so that the tick thread formats into a
//! buffer it owns and nothing else; floats are written in Rust's shortest round-trip form, so
//! a value read back is bit-for-bit the value sent.
//!
//! Rows go through the shared [`CsvTrace`] sink, flushed every [`FLUSH_EVERY_NS`] of run time
//! by the rows' `sampled_at_ns`.

use std::fmt::Write as _;
use std::path::Path;

use crate::trace_file::CsvTrace;
pub use crate::trace_file::FLUSH_EVERY_NS;

/// Columns before the outputs.
pub const HEADER: &str =
    "k,k_fast,sampled_at_ns,plant_time_ns,lateness_ns,daq_read_ns,sent_at_ns,read_to_send_ns";

/// One row.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Row<'a> {
    pub(crate) k: u64,
    pub(crate) k_fast: u64,
    pub(crate) sampled_at_ns: i64,
    pub(crate) plant_time_ns: Option<i64>,
    pub(crate) lateness_ns: i64,
    pub(crate) daq_read_ns: i64,
    /// `None` when the packet could not be sent.
    pub(crate) sent_at_ns: Option<i64>,
    pub(crate) read_to_send_ns: Option<i64>,
    pub(crate) outputs: &'a [f64],
}

/// The trace file.
#[derive(Debug)]
pub(crate) struct Trace {
    csv: CsvTrace,
}

impl Trace {
    pub(crate) fn create(path: &Path, outputs: usize) -> std::io::Result<Trace> {
        let mut header = HEADER.to_owned();
        for i in 0..outputs {
            let _ = write!(header, ",y{i}");
        }
        Ok(Trace {
            csv: CsvTrace::create(path, &header, 1 << 16)?,
        })
    }

    pub(crate) fn write(&mut self, row: &Row<'_>) -> std::io::Result<()> {
        let line = self.csv.start_row();
        let opt = |v: Option<i64>| v.map(|v| v.to_string()).unwrap_or_default();
        // Writing to a String cannot fail.
        let _ = write!(
            line,
            "{},{},{},{},{},{},{},{}",
            row.k,
            row.k_fast,
            row.sampled_at_ns,
            opt(row.plant_time_ns),
            row.lateness_ns,
            row.daq_read_ns,
            opt(row.sent_at_ns),
            opt(row.read_to_send_ns),
        );
        for y in row.outputs {
            let _ = write!(line, ",{y}");
        }
        self.csv.end_row(row.sampled_at_ns)
    }

    pub(crate) fn finish(self) -> std::io::Result<()> {
        self.csv.finish().map(|_rows| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_numbers_with_empty_missing_fields() {
        let dir = tempfile::Builder::new()
            .prefix("sensor-trace-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("t.csv");
        let mut trace = Trace::create(&path, 2).unwrap();
        trace
            .write(&Row {
                k: 3,
                k_fast: 30,
                sampled_at_ns: 30_000_123,
                plant_time_ns: None,
                lateness_ns: 52_000,
                daq_read_ns: 40_000,
                sent_at_ns: Some(30_100_000),
                read_to_send_ns: None,
                outputs: &[0.1, -2.5e-7],
            })
            .unwrap();
        trace.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], format!("{HEADER},y0,y1"));
        assert_eq!(
            lines[1],
            "3,30,30000123,,52000,40000,30100000,,0.1,-0.00000025"
        );
        let back: f64 = lines[1].rsplit(',').next().unwrap().parse().unwrap();
        assert_eq!(back, -2.5e-7);
    }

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
