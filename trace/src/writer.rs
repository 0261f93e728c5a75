//! The row trait and the writer.

use std::fmt::{Display, Write as _};
use std::io::{self, Write};

use crate::flush::FlushSchedule;

/// One row of a trace: its fields, and the time stamp that drives the flush schedule.
pub trait TraceRow {
    /// The row's time stamp in ns (reference time, or any clock that increases with the run).
    fn time_ns(&self) -> i64;
    /// Appends the row's fields, comma-separated, without a line end.
    fn write_fields(&self, line: &mut String);
}

/// A trace: the header on creation, then rows, flushed by row time.
#[derive(Debug)]
pub struct TraceWriter<W: Write> {
    out: W,
    line: String,
    rows: u64,
    flush: FlushSchedule,
}

impl<W: Write> TraceWriter<W> {
    /// Writes `header` (without its line end) to `out` and returns the writer. `out` should be
    /// buffered (a `BufWriter` around a file): rows reach it line by line.
    pub fn new(mut out: W, header: &str) -> io::Result<Self> {
        writeln!(out, "{header}")?;
        Ok(TraceWriter {
            out,
            line: String::with_capacity(256),
            rows: 0,
            flush: FlushSchedule::default(),
        })
    }

    /// Writes one row, and flushes `out` when the schedule says so.
    pub fn write<R: TraceRow + ?Sized>(&mut self, row: &R) -> io::Result<()> {
        self.line.clear();
        row.write_fields(&mut self.line);
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())?;
        self.rows += 1;
        if self.flush.due(row.time_ns()) {
            self.out.flush()?;
        }
        Ok(())
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Flushes and returns the output.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// `columns` followed by `,{prefix}0`, ..., `,{prefix}{n-1}`: a header whose last columns are
/// a vector of `n` values (`u0,u1`, `y0,y1`).
pub fn header_with(columns: &str, prefix: &str, n: usize) -> String {
    let mut header = columns.to_owned();
    for i in 0..n {
        // Writing to a String cannot fail.
        let _ = write!(header, ",{prefix}{i}");
    }
    header
}

/// Appends `,value`, or a bare `,` for an unknown value.
pub fn push_opt<T: Display>(line: &mut String, value: Option<T>) {
    line.push(',');
    if let Some(v) = value {
        let _ = write!(line, "{v}");
    }
}

/// Appends `,v` for each value (floats in Rust's shortest round-trip form).
pub fn push_values(line: &mut String, values: &[f64]) {
    for v in values {
        let _ = write!(line, ",{v}");
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    struct Row {
        t: i64,
        x: Option<i64>,
        u: Vec<f64>,
    }

    impl TraceRow for Row {
        fn time_ns(&self) -> i64 {
            self.t
        }
        fn write_fields(&self, line: &mut String) {
            let _ = write!(line, "{}", self.t);
            push_opt(line, self.x);
            push_values(line, &self.u);
        }
    }

    #[test]
    fn header_then_rows_with_empty_unknowns_and_round_trip_floats() {
        let mut w = TraceWriter::new(Vec::new(), &header_with("t,x", "u", 2)).unwrap();
        w.write(&Row {
            t: 1,
            x: None,
            u: vec![0.1, -1.0],
        })
        .unwrap();
        w.write(&Row {
            t: 2,
            x: Some(-3),
            u: vec![f64::MIN_POSITIVE, 1e300],
        })
        .unwrap();
        assert_eq!(w.rows(), 2);
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "t,x,u0,u1");
        assert_eq!(lines[1], "1,,0.1,-1");
        let back: f64 = lines[2].split(',').nth(2).unwrap().parse().unwrap();
        assert_eq!(back.to_bits(), f64::MIN_POSITIVE.to_bits());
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
        let mut w = TraceWriter::new(Flushes::default(), "t").unwrap();
        let step = crate::FLUSH_EVERY_NS / 10;
        for k in 0..=20 {
            w.write(&Row {
                t: k * step,
                x: None,
                u: vec![],
            })
            .unwrap();
        }
        // At the first row, then every ten rows.
        assert_eq!(w.out.0, 3);
    }
}
