//! The controller's tick trace (`controller-trace.csv`): one row per tick from the node's
//! [`TickRecord`] plus the shell's timing.
//!
//! Hand-written CSV, as the other nodes': every field is a number, a fixed keyword, or empty
//! (not known this tick); floats in Rust's shortest round-trip form, so a value read back is
//! bit-for-bit the one computed.
//!
//! Rows go through the shared [`CsvTrace`] sink, flushed every [`FLUSH_EVERY_NS`] of run time
//! by the rows' own deadlines: one `write(2)` of about 50 rows every half second on the tick
//! thread.

use std::fmt::Write as _;
use std::path::Path;

use crate::trace_file::CsvTrace;
pub use crate::trace_file::FLUSH_EVERY_NS;

use ncs_protocol::time::TimeDelta;

use controller_node::record::TickRecord;

/// Columns before the per-channel ones. Then `r0..` (reference), `y0..` (newest measurement),
/// `yhat0..` (the strategy's `y(k)`, measured or estimated; `gpc-ncs` only) and `u0..` (the
/// plan's first step as sent).
pub const HEADER: &str = "k,now_ns,deadline_ns,lateness_ns,state,outcome,measured_k,tau_sc_ns,tau_sc_steps,tau_ca_ns,hu,h2,weight,plan_steps,compute_ns,tick_to_send_ns";

/// What the shell adds to a record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShellTiming {
    /// The tick's deadline, reference time (ns).
    pub deadline_ns: i64,
    /// Wake-up lateness.
    pub lateness: TimeDelta,
    /// From the deadline to the return of `send` (`None` when nothing was sent).
    pub tick_to_send: Option<TimeDelta>,
}

/// The trace file.
#[derive(Debug)]
pub struct TraceFile {
    csv: CsvTrace,
}

fn opt<T: std::fmt::Display>(line: &mut String, v: Option<T>) {
    line.push(',');
    if let Some(v) = v {
        // Writing to a String cannot fail.
        let _ = write!(line, "{v}");
    }
}

impl TraceFile {
    /// Creates the file and writes the header for `p` outputs and `m` inputs.
    pub fn create(path: &Path, p: usize, m: usize) -> std::io::Result<TraceFile> {
        Ok(TraceFile {
            csv: CsvTrace::create(path, &header(p, m), 1 << 16)?,
        })
    }

    /// One row; the buffer goes to disk when a flush is due (see [`FLUSH_EVERY_NS`]).
    pub fn row(&mut self, r: &TickRecord, shell: &ShellTiming) -> std::io::Result<()> {
        let line = self.csv.start_row();
        let _ = write!(
            line,
            "{},{},{},{},{},{}",
            r.k,
            r.now.as_nanos(),
            shell.deadline_ns,
            shell.lateness.as_nanos(),
            r.state.name(),
            r.outcome
        );
        opt(line, r.measured_k);
        opt(line, r.tau_sc.map(TimeDelta::as_nanos));
        opt(line, r.tau_sc_steps);
        opt(line, r.tau_ca.map(TimeDelta::as_nanos));
        opt(line, r.hu);
        opt(line, r.h2);
        opt(line, r.weight);
        opt(line, Some(r.plan_steps));
        opt(line, r.compute.map(TimeDelta::as_nanos));
        opt(line, shell.tick_to_send.map(TimeDelta::as_nanos));
        for v in &r.reference {
            opt(line, v.is_finite().then_some(*v));
        }
        for v in &r.measured {
            opt(line, r.measured_k.map(|_| *v));
        }
        for v in &r.estimated {
            opt(line, r.estimated_valid.then_some(*v));
        }
        for v in &r.u {
            opt(line, r.u_valid.then_some(*v));
        }
        self.csv.end_row(shell.deadline_ns)
    }

    /// Flushes.
    pub fn finish(self) -> std::io::Result<()> {
        self.csv.finish().map(|_rows| ())
    }
}

/// The full header for `p` outputs and `m` inputs.
pub fn header(p: usize, m: usize) -> String {
    let mut h = HEADER.to_owned();
    for (name, n) in [("r", p), ("y", p), ("yhat", p), ("u", m)] {
        for i in 0..n {
            let _ = write!(h, ",{name}{i}");
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use ncs_protocol::time::RefTime;

    use super::*;
    use controller_node::node::RunState;

    #[test]
    fn a_row_has_a_value_or_an_empty_cell_per_column() {
        let dir = tempfile::Builder::new()
            .prefix("controller-trace-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("t.csv");
        let mut csv = TraceFile::create(&path, 2, 2).unwrap();
        let mut r = TickRecord::new(2, 2);
        r.k = 7;
        r.now = RefTime::from_nanos(70_000_100);
        r.state = RunState::Running;
        r.outcome = "sent";
        r.reference.copy_from_slice(&[1.5, -2.0]);
        r.measured_k = Some(5);
        r.measured.copy_from_slice(&[1.25, -1.75]);
        r.tau_sc = Some(TimeDelta::from_micros(20_100));
        r.tau_sc_steps = Some(2);
        r.hu = Some(6);
        r.h2 = Some(7);
        r.weight = Some(0.1);
        r.plan_steps = 7;
        r.u.copy_from_slice(&[3.0, 4.5]);
        r.u_valid = true;
        r.compute = Some(TimeDelta::from_nanos(12_345));
        let shell = ShellTiming {
            deadline_ns: 70_000_000,
            lateness: TimeDelta::from_nanos(100),
            tick_to_send: Some(TimeDelta::from_nanos(30_000)),
        };
        csv.row(&r, &shell).unwrap();
        csv.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], format!("{HEADER},r0,r1,y0,y1,yhat0,yhat1,u0,u1"));
        assert_eq!(
            lines[1],
            "7,70000100,70000000,100,running,sent,5,20100000,2,,6,7,0.1,7,12345,30000,1.5,-2,1.25,-1.75,,,3,4.5"
        );
        assert_eq!(
            lines[0].split(',').count(),
            lines[1].split(',').count(),
            "one cell per column"
        );
    }

    #[test]
    fn rows_reach_the_disk_every_flush_interval_without_dropping_the_writer() {
        let dir = tempfile::Builder::new()
            .prefix("controller-flush-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("t.csv");
        let mut csv = TraceFile::create(&path, 1, 1).unwrap();
        let record = TickRecord::new(1, 1);
        let on_disk = || std::fs::read_to_string(&path).unwrap().lines().count();
        let at = |ms: i64| ShellTiming {
            deadline_ns: ms * 1_000_000,
            lateness: TimeDelta::ZERO,
            tick_to_send: None,
        };
        csv.row(&record, &at(0)).unwrap();
        assert_eq!(on_disk(), 2, "the header and the first row at once");
        for ms in (10..FLUSH_EVERY_NS / 1_000_000).step_by(10) {
            csv.row(&record, &at(ms)).unwrap();
        }
        assert_eq!(on_disk(), 2, "rows within the interval stay buffered");
        csv.row(&record, &at(FLUSH_EVERY_NS / 1_000_000)).unwrap();
        let rows = 2 + (FLUSH_EVERY_NS / 10_000_000) as usize;
        assert_eq!(on_disk(), rows, "one interval on: every row so far");
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.ends_with('\n'), "whole lines only");
        // The writer is still alive: a SIGKILL here would leave these rows.
        csv.row(&record, &at(510)).unwrap();
        assert_eq!(on_disk(), rows);
    }
}
