//! The CSV sink every daemon's trace writes through.
//!
//! Each node formats its own rows (hand-written CSV: every field is a number, a keyword or
//! empty, and floats are in Rust's shortest round-trip form, so a value read back is bit for
//! bit the value written) into a line buffer the writer owns, so the tick thread allocates
//! nothing per row. The sink adds the newline, buffers, and writes the buffer out every
//! [`FLUSH_EVERY_NS`] of run time, judged by the rows' own stamps: a node killed with SIGKILL
//! runs no destructor, and its trace then ends at most that long before the kill.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

pub use ncs_trace::FLUSH_EVERY_NS;
use ncs_trace::FlushSchedule;

/// An open trace file with its header written.
#[derive(Debug)]
pub struct CsvTrace {
    out: BufWriter<File>,
    line: String,
    rows: u64,
    flush: FlushSchedule,
}

impl CsvTrace {
    /// Creates `path` with a `buffer`-byte write buffer and writes `header` as its first line.
    pub fn create(path: &Path, header: &str, buffer: usize) -> std::io::Result<CsvTrace> {
        let mut out = BufWriter::with_capacity(buffer, File::create(path)?);
        writeln!(out, "{header}")?;
        Ok(CsvTrace {
            out,
            line: String::with_capacity(512),
            rows: 0,
            flush: FlushSchedule::new(FLUSH_EVERY_NS),
        })
    }

    /// The row buffer, empty: format one row into it (no newline), then [`Self::end_row`].
    pub fn start_row(&mut self) -> &mut String {
        self.line.clear();
        &mut self.line
    }

    /// The row begun with [`Self::start_row`], to append more fields to.
    pub fn row_in_progress(&mut self) -> &mut String {
        &mut self.line
    }

    /// Writes the row, and the buffer out when a flush is due at the row's time `row_ns`.
    pub fn end_row(&mut self, row_ns: i64) -> std::io::Result<()> {
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())?;
        self.rows += 1;
        if self.flush.due(row_ns) {
            self.out.flush()?;
        }
        Ok(())
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Writes everything out; returns the number of rows.
    pub fn finish(mut self) -> std::io::Result<u64> {
        self.out.flush()?;
        Ok(self.rows)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use std::fmt::Write as _;

    use super::*;

    #[test]
    fn rows_follow_the_header_and_reach_the_disk_when_due() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        let mut trace = CsvTrace::create(&path, "k,y0", 1 << 16).unwrap();
        let on_disk = || std::fs::read_to_string(&path).unwrap();
        let _ = write!(trace.start_row(), "0,{}", 0.1);
        trace.end_row(0).unwrap();
        assert_eq!(
            on_disk(),
            "k,y0\n0,0.1\n",
            "the first row is flushed at once"
        );
        let _ = write!(trace.start_row(), "1,{}", -2.5e-7);
        trace.end_row(1).unwrap();
        assert_eq!(
            on_disk(),
            "k,y0\n0,0.1\n",
            "a row within the interval stays buffered"
        );
        let _ = write!(trace.start_row(), "2,");
        trace.end_row(FLUSH_EVERY_NS).unwrap();
        assert_eq!(on_disk(), "k,y0\n0,0.1\n1,-0.00000025\n2,\n");
        assert_eq!(trace.rows(), 3);
        assert_eq!(trace.finish().unwrap(), 3);
    }
}
