//! A trace file: the rows of a node's record types (defined once in the node's core crate, see
//! [`ncs_trace`]) through one [`TraceWriter`] around a buffered file. Every daemon's traces and
//! the testbed's are written by this one type.
//!
//! Rows reach the disk every [`FLUSH_EVERY_NS`] of run time, by the rows' own time stamps (no
//! clock is read): a node killed with SIGKILL runs no destructor, and its trace then ends at
//! most that long before the kill.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use ncs_trace::{TraceRow, TraceWriter};

pub use ncs_trace::FLUSH_EVERY_NS;

/// The write buffer of a trace file: the tick thread pays for a `write(2)` about once per
/// flush interval.
pub const TRACE_BUFFER: usize = 1 << 16;

/// An open trace file with its header written.
#[derive(Debug)]
pub struct TraceFile(TraceWriter<BufWriter<File>>);

impl TraceFile {
    /// Creates `path` with a [`TRACE_BUFFER`]-byte write buffer and writes `header` as its
    /// first line.
    pub fn create(path: &Path, header: &str) -> std::io::Result<TraceFile> {
        Self::with_buffer(path, header, TRACE_BUFFER)
    }

    /// As [`Self::create`], with a `buffer`-byte write buffer.
    pub fn with_buffer(path: &Path, header: &str, buffer: usize) -> std::io::Result<TraceFile> {
        let out = BufWriter::with_capacity(buffer, File::create(path)?);
        Ok(TraceFile(TraceWriter::new(out, header)?))
    }

    /// Writes one row; the buffer goes to disk when a flush is due.
    pub fn write(&mut self, row: &impl TraceRow) -> std::io::Result<()> {
        self.0.write(row)
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.0.rows()
    }

    /// Writes everything out; returns the number of rows.
    pub fn finish(self) -> std::io::Result<u64> {
        let rows = self.0.rows();
        self.0.finish()?;
        Ok(rows)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    struct Row(i64, f64);

    impl TraceRow for Row {
        fn time_ns(&self) -> i64 {
            self.0
        }
        fn write_fields(&self, line: &mut String) {
            line.push_str(&format!("{},{}", self.0, self.1));
        }
    }

    #[test]
    fn rows_follow_the_header_and_reach_the_disk_every_flush_interval() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        let mut trace = TraceFile::create(&path, "t,y0").unwrap();
        let on_disk = || std::fs::read_to_string(&path).unwrap();
        trace.write(&Row(0, 0.1)).unwrap();
        assert_eq!(on_disk(), "t,y0\n0,0.1\n", "the first row at once");
        trace.write(&Row(1, -2.5e-7)).unwrap();
        assert_eq!(
            on_disk(),
            "t,y0\n0,0.1\n",
            "a row within the interval stays buffered"
        );
        trace.write(&Row(FLUSH_EVERY_NS, 2.0)).unwrap();
        assert_eq!(
            on_disk(),
            format!("t,y0\n0,0.1\n1,-0.00000025\n{FLUSH_EVERY_NS},2\n"),
            "one interval on: every row so far, whole lines only"
        );
        // The writer is still alive: a SIGKILL here would leave these rows.
        assert_eq!(trace.rows(), 3);
        assert_eq!(trace.finish().unwrap(), 3);
    }
}
