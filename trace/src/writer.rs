//! The writer: rows through `csv::Writer`, flushed by row time, closed at its first failure.
//!
//! The rows of one flush interval are serialized by a `csv::Writer` into memory and handed to
//! the output in one `write_all` when the flush schedule says so: the output needs no buffer
//! of its own (a node's tick thread pays for one `write(2)` per interval), and between flushes
//! the file ends at a whole line.
//!
//! A failed write (a full disk: `ENOSPC`; a closed pipe) closes the trace: the error is
//! returned once, nothing more is written, and every later row is counted as lost. Writing on
//! after a failure could leave a gap or a half line in the middle of the file, which no reader
//! can tell from damage; stopping leaves a prefix of the trace (its last line possibly cut),
//! which the reader takes as a killed writer's ([`crate::Trace::parse`]).

use std::io::{self, Write};

use crate::flush::FlushSchedule;
use crate::row::TraceRow;

/// Why a row did not reach the output.
#[derive(Debug, thiserror::Error)]
pub enum NotWritten {
    /// Writing this row, or the rows before it, failed: the trace is closed from this row on
    /// (the only time the error is returned).
    #[error("trace write failed: {0}")]
    Failed(#[source] io::Error),
    /// The trace was closed by an earlier failure; the row is counted as lost.
    #[error("the trace was closed by an earlier write failure")]
    Closed,
}

/// How far a trace got.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TraceStatus {
    /// Rows given to the writer.
    pub rows: u64,
    /// Rows handed to the output by a flush that succeeded: all of them once the writer has
    /// been flushed without a failure.
    pub rows_written: u64,
    /// The failure that closed the trace, if one did.
    pub failure: Option<String>,
}

impl TraceStatus {
    /// Whether every row reached the output.
    pub fn is_complete(&self) -> bool {
        self.failure.is_none() && self.rows_written == self.rows
    }

    /// Rows missing from the output of a closed trace: those after [`Self::rows_written`]
    /// (the flush that failed may have written some of them, the last one cut); none for a
    /// trace that did not fail.
    pub fn rows_lost(&self) -> u64 {
        if self.failure.is_some() {
            self.rows - self.rows_written
        } else {
            0
        }
    }
}

/// A trace: the header on creation, then rows, flushed by row time.
#[derive(Debug)]
pub struct TraceWriter<W: Write> {
    out: W,
    /// The rows since the last flush, serialized (the header too, until the first flush).
    pending: Option<csv::Writer<Vec<u8>>>,
    flush: FlushSchedule,
    status: TraceStatus,
    /// With a [`TIME_COLUMN`] ([`Self::timed`]): the run's epoch once known.
    time_column: Option<Option<i64>>,
}

/// The name of the first column of a [`TraceWriter::timed`] trace: the row's time in seconds
/// from the run's epoch.
pub const TIME_COLUMN: &str = "t_s";

/// `ns` nanoseconds as exact decimal seconds: `0.01`, `-0.0005`, `3`.
pub fn seconds(ns: i64) -> String {
    let mut text = String::new();
    let _ = write_seconds(&mut text, ns);
    text
}

/// [`seconds`] into `out`.
fn write_seconds(out: &mut impl std::fmt::Write, ns: i64) -> std::fmt::Result {
    let sign = if ns < 0 { "-" } else { "" };
    let abs = ns.unsigned_abs();
    let (whole, mut frac) = (abs / 1_000_000_000, abs % 1_000_000_000);
    write!(out, "{sign}{whole}")?;
    if frac == 0 {
        return Ok(());
    }
    let mut digits = 9;
    while frac % 10 == 0 {
        frac /= 10;
        digits -= 1;
    }
    write!(out, ".{frac:0digits$}")
}

/// Seconds formatted on the stack: a row's time cell allocates nothing on the tick path.
#[derive(Default)]
struct SecondsText {
    bytes: [u8; 32],
    len: usize,
}

impl std::fmt::Write for SecondsText {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        let end = self.len + s.len();
        let free = self.bytes.get_mut(self.len..end).ok_or(std::fmt::Error)?;
        free.copy_from_slice(s.as_bytes());
        self.len = end;
        Ok(())
    }
}

/// The time cell of a row: seconds from the epoch, empty while the epoch is not known.
struct TimeCell(Option<i64>);

impl serde::Serialize for TimeCell {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let Some(ns) = self.0 else {
            return serializer.serialize_none();
        };
        // At most 21 characters (`-9223372036.854775808`): always fits.
        let mut text = SecondsText::default();
        match write_seconds(&mut text, ns) {
            Ok(()) => serializer
                .serialize_str(std::str::from_utf8(&text.bytes[..text.len]).unwrap_or_default()),
            Err(std::fmt::Error) => serializer.serialize_str(&seconds(ns)),
        }
    }
}

/// A writer of trace lines into `bytes`.
fn lines_into(bytes: Vec<u8>) -> csv::Writer<Vec<u8>> {
    csv::WriterBuilder::new()
        .has_headers(false)
        // A group of no values (an event that applied no input) leaves its cells out.
        .flexible(true)
        .terminator(csv::Terminator::Any(b'\n'))
        .buffer_capacity(1024)
        .from_writer(bytes)
}

impl<W: Write> TraceWriter<W> {
    /// A trace of `header` (the column names, comma-separated, as [`crate::header`] builds
    /// them) into `out`; the header reaches `out` with the first row's flush, or at
    /// [`Self::flush`].
    pub fn new(out: W, header: &str) -> io::Result<Self> {
        let mut pending = lines_into(Vec::with_capacity(4096));
        pending.write_record(header.split(','))?;
        Ok(TraceWriter {
            out,
            pending: Some(pending),
            flush: FlushSchedule::default(),
            status: TraceStatus::default(),
            time_column: None,
        })
    }

    /// [`Self::new`] with a first column [`TIME_COLUMN`] before `header`'s: each row's
    /// [`TraceRow::time_ns`] less the run's epoch, in exact decimal seconds, once
    /// [`Self::set_epoch`] has given the epoch (empty before). The row's own nanosecond
    /// columns stay as they are.
    pub fn timed(out: W, header: &str) -> io::Result<Self> {
        let mut writer = TraceWriter::new(out, &format!("{TIME_COLUMN},{header}"))?;
        writer.time_column = Some(None);
        Ok(writer)
    }

    /// The run's epoch (ns, the time base of the rows' `time_ns`), for the time column of a
    /// [`Self::timed`] trace; nothing for a trace without one.
    pub fn set_epoch(&mut self, epoch_ns: i64) {
        if let Some(epoch) = &mut self.time_column {
            *epoch = Some(epoch_ns);
        }
    }

    /// Writes one row, and flushes when the schedule says so. An error closes the trace (see
    /// the module docs).
    pub fn write<R: TraceRow>(&mut self, row: &R) -> Result<(), NotWritten> {
        self.status.rows += 1;
        let Some(pending) = &mut self.pending else {
            return Err(NotWritten::Closed);
        };
        let serialized = match self.time_column {
            Some(epoch) => pending.serialize((TimeCell(epoch.map(|e| row.time_ns() - e)), row)),
            None => pending.serialize(row),
        };
        if let Err(error) = serialized {
            return Err(self.close(error.into()));
        }
        if self.flush.due(row.time_ns()) {
            self.flush()?;
        }
        Ok(())
    }

    /// Hands every row so far to the output and flushes it (at the end of a run;
    /// [`Self::write`] flushes on schedule). An error closes the trace as a failed write does.
    pub fn flush(&mut self) -> Result<(), NotWritten> {
        let Some(pending) = self.pending.take() else {
            return Err(NotWritten::Closed);
        };
        let mut bytes = match pending.into_inner() {
            Ok(bytes) => bytes,
            Err(error) => return Err(self.close(error.into_error())),
        };
        if let Err(error) = self.out.write_all(&bytes).and_then(|()| self.out.flush()) {
            return Err(self.close(error));
        }
        bytes.clear();
        self.pending = Some(lines_into(bytes));
        self.status.rows_written = self.status.rows;
        Ok(())
    }

    /// How far the trace got.
    pub fn status(&self) -> &TraceStatus {
        &self.status
    }

    /// Rows given to the writer so far.
    pub fn rows(&self) -> u64 {
        self.status.rows
    }

    /// Flushes and returns the output.
    pub fn finish(mut self) -> Result<W, NotWritten> {
        self.flush()?;
        Ok(self.out)
    }

    /// The output, as it is (nothing flushed).
    pub fn into_inner(self) -> W {
        self.out
    }

    fn close(&mut self, error: io::Error) -> NotWritten {
        self.pending = None;
        self.status.failure = Some(error.to_string());
        NotWritten::Failed(error)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use serde::{Deserialize, Serialize};

    use super::*;
    use crate::header;

    #[derive(Debug, Serialize, Deserialize)]
    struct Row {
        t: i64,
        x: Option<i64>,
        #[serde(serialize_with = "crate::cell::floats")]
        u: Vec<f64>,
    }

    impl TraceRow for Row {
        fn time_ns(&self) -> i64 {
            self.t
        }
    }

    fn row(t: i64) -> Row {
        Row {
            t,
            x: Some(t),
            u: vec![0.5],
        }
    }

    #[test]
    fn header_then_rows_with_empty_unknowns_and_round_trip_floats() {
        let mut w = TraceWriter::new(Vec::new(), &header::<Row>(&[("u", 2)])).unwrap();
        w.write(&Row {
            t: 1,
            x: None,
            u: vec![0.1, -1.0],
        })
        .unwrap();
        w.write(&Row {
            t: 2,
            x: Some(-3),
            u: vec![f64::MIN_POSITIVE, 1e-7],
        })
        .unwrap();
        assert_eq!(w.rows(), 2);
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "t,x,u0,u1");
        assert_eq!(lines[1], "1,,0.1,-1");
        let cells: Vec<&str> = lines[2].split(',').collect();
        assert_eq!(cells[3], "0.0000001");
        let back: f64 = cells[2].parse().unwrap();
        assert_eq!(back.to_bits(), f64::MIN_POSITIVE.to_bits());
    }

    #[test]
    fn a_timed_trace_has_seconds_from_the_epoch_first_once_the_epoch_is_known() {
        let mut w = TraceWriter::timed(Vec::new(), &header::<Row>(&[("u", 1)])).unwrap();
        w.write(&row(5)).unwrap();
        w.set_epoch(1_000_000_000);
        for t in [1_010_000_000, 999_500_000, 4_000_000_000] {
            w.write(&row(t)).unwrap();
        }
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "t_s,t,x,u0");
        assert_eq!(lines[1], ",5,5,0.5");
        assert_eq!(lines[2], "0.01,1010000000,1010000000,0.5");
        assert_eq!(lines[3], "-0.0005,999500000,999500000,0.5");
        assert_eq!(lines[4], "3,4000000000,4000000000,0.5");
        // The reader takes the rows as they are: the extra column is not a field.
        let back = crate::Trace::<Row>::parse(&text).unwrap().unwrap();
        assert_eq!(back.rows.len(), 4);
        assert_eq!(back.rows[1].t, 1_010_000_000);
        assert_eq!(seconds(1), "0.000000001");
        assert_eq!(seconds(-2_500_000_000), "-2.5");
        assert_eq!(seconds(1_230_000_000), "1.23");
        assert_eq!(seconds(i64::MIN), "-9223372036.854775808");
    }

    /// A writer that counts flushes.
    #[derive(Default)]
    struct Flushes(usize);

    impl Write for Flushes {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            self.0 += 1;
            Ok(())
        }
    }

    #[test]
    fn rows_are_flushed_by_row_time() {
        let mut w = TraceWriter::new(Flushes::default(), "t,x,u0").unwrap();
        let step = crate::FLUSH_EVERY_NS / 10;
        for k in 0..=20 {
            w.write(&row(k * step)).unwrap();
            // On the output for sure: the rows up to the last flush.
            let flushed = match k {
                0..10 => 1,
                10..20 => 11,
                _ => 21,
            };
            assert_eq!(w.status().rows_written, flushed, "row {k}");
        }
        // At the first row, then every ten rows.
        assert_eq!(w.out.0, 3);
        assert!(w.status().is_complete());
    }

    /// An output that takes `room` bytes, then fails as a full disk does (the last write
    /// short, the next one `ENOSPC`).
    struct FullAfter {
        taken: Vec<u8>,
        room: usize,
    }

    impl Write for FullAfter {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            let n = buf.len().min(self.room - self.taken.len());
            if n == 0 && !buf.is_empty() {
                return Err(io::Error::from_raw_os_error(28));
            }
            self.taken.extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_full_disk_closes_the_trace_once_and_leaves_a_prefix() {
        let full = FullAfter {
            taken: Vec::new(),
            room: 60,
        };
        let mut w = TraceWriter::new(full, "t,x,u0").unwrap();
        let mut failures = 0;
        let mut closed = 0;
        for k in 0..10 {
            match w.write(&row(k * crate::FLUSH_EVERY_NS)) {
                Ok(()) => {}
                Err(NotWritten::Failed(error)) => {
                    failures += 1;
                    assert_eq!(error.raw_os_error(), Some(28));
                }
                Err(NotWritten::Closed) => closed += 1,
            }
        }
        assert_eq!(failures, 1, "the error is returned once");
        let status = w.status().clone();
        assert_eq!(status.rows, 10);
        assert_eq!(closed, 10 - status.rows_written - 1);
        assert!(!status.is_complete());
        assert_eq!(status.rows_lost(), 10 - status.rows_written);
        assert!(status.failure.as_deref().unwrap().contains("os error 28"));
        assert!(matches!(w.flush(), Err(NotWritten::Closed)));
        // What reached the disk is the header and whole rows up to the failure, then at most
        // part of one line: a prefix of the trace.
        let taken = String::from_utf8(w.into_inner().taken).unwrap();
        let mut expected = String::from("t,x,u0\n");
        for k in 0..10 {
            let t = k * crate::FLUSH_EVERY_NS;
            expected.push_str(&format!("{t},{t},0.5\n"));
        }
        assert_eq!(taken.len(), 60);
        assert!(expected.starts_with(&taken), "{taken:?}");
        // Every row the status counts as written is there, whole.
        let whole_rows = taken.matches('\n').count() as u64 - 1;
        assert_eq!(whole_rows, status.rows_written, "{taken:?} {status:?}");
    }
}
