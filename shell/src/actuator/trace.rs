//! The actuator's traces: one CSV row per tick (`actuator-trace.csv`), one per run-control
//! command (`actuator-events.csv`) and, with `[actuator] apply = "on-arrival"` only, one per
//! input applied on a plan's arrival (`actuator-arrivals.csv`). The tick trace keeps its
//! columns in both modes (readers of existing runs, `ncs report` among them, are unaffected);
//! with on-arrival a tick row's `u` is what the DAQ holds after the tick, and the arrivals file
//! says when each input between ticks took effect.
//!
//! Hand-written CSV: every field is a number, a fixed keyword, or empty; floats in Rust's
//! shortest round-trip form, so an applied value read back is bit-for-bit the one written to
//! the DAQ.
//!
//! Rows go through the shared [`CsvTrace`] sink, flushed every [`FLUSH_EVERY_NS`] of run time
//! by the rows' own time stamps (a tick's deadline, a command's arrival).

use std::fmt::Write as _;
use std::path::Path;

use crate::trace_file::CsvTrace;
pub use crate::trace_file::FLUSH_EVERY_NS;

use actuator_node::actuator::InputSource;
use actuator_node::command::{ActuatorState, SafeReason};

/// Columns of the tick trace before the applied inputs (`u0`, `u1`, ...).
pub const TICK_HEADER: &str = "k,deadline_ns,lateness_ns,source,state,plan_computed_at,tau_ca_ns,buffer_depth,steps_covered,daq_write_ns,tick_to_write_ns,rx_to_write_ns";

/// Columns of the event trace before the inputs applied at once (`u0`, ...; empty if none).
pub const EVENT_HEADER: &str = "received_at_ns,command,outcome,state,rx_to_write_ns";

/// Columns of the on-arrival trace before the applied inputs (`u0`, ...): the plan's arrival
/// (reference time), the actuator's current step then (empty before tick 0), the plan's
/// `computed_at` and the step whose input was applied, its `tau_ca`, the DAQ write's duration
/// and the time from arrival to the write's return (both empty when the write failed).
pub const ARRIVAL_HEADER: &str =
    "arrived_at_ns,current_k,computed_at,plan_step,tau_ca_ns,daq_write_ns,rx_to_write_ns";

/// The trace keyword of a source.
pub fn source_name(source: InputSource) -> &'static str {
    match source {
        InputSource::FreshSlot => "fresh-slot",
        InputSource::Hold => "hold",
        InputSource::Fallback => "fallback",
        InputSource::Safe => "safe",
    }
}

/// The trace keyword of a state.
pub fn state_name(state: ActuatorState) -> &'static str {
    match state {
        ActuatorState::Idle => "idle",
        ActuatorState::Running => "running",
        ActuatorState::Holding => "holding",
        ActuatorState::Safe(SafeReason::Watchdog) => "safe-watchdog",
        ActuatorState::Safe(SafeReason::EmergencyStop) => "safe-emergency-stop",
        ActuatorState::Stopped => "stopped",
    }
}

/// One tick.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TickRow<'a> {
    pub(crate) k: u64,
    pub(crate) deadline_ns: i64,
    pub(crate) lateness_ns: i64,
    pub(crate) source: InputSource,
    pub(crate) state: ActuatorState,
    pub(crate) plan_computed_at: Option<u64>,
    pub(crate) tau_ca_ns: Option<i64>,
    pub(crate) buffer_depth: usize,
    pub(crate) steps_covered: usize,
    /// `None` when the write failed.
    pub(crate) daq_write_ns: Option<i64>,
    pub(crate) tick_to_write_ns: Option<i64>,
    pub(crate) rx_to_write_ns: Option<i64>,
    pub(crate) applied: &'a [f64],
}

/// One command.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct EventRow<'a> {
    pub(crate) received_at_ns: i64,
    pub(crate) command: &'static str,
    /// `accepted` or `refused`.
    pub(crate) outcome: &'static str,
    pub(crate) state: ActuatorState,
    pub(crate) rx_to_write_ns: Option<i64>,
    pub(crate) applied_now: Option<&'a [f64]>,
}

/// One input applied on a plan's arrival.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ArrivalRow<'a> {
    pub(crate) arrived_at_ns: i64,
    pub(crate) current_k: Option<u64>,
    pub(crate) computed_at: u64,
    pub(crate) plan_step: u64,
    pub(crate) tau_ca_ns: Option<i64>,
    /// `None` when the write failed.
    pub(crate) daq_write_ns: Option<i64>,
    pub(crate) rx_to_write_ns: Option<i64>,
    pub(crate) applied: &'a [f64],
}

/// A CSV file with a header written on creation.
#[derive(Debug)]
pub(crate) struct CsvFile {
    csv: CsvTrace,
}

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

impl CsvFile {
    pub(crate) fn create(path: &Path, header: &str, inputs: usize) -> std::io::Result<CsvFile> {
        let mut line = header.to_owned();
        for i in 0..inputs {
            let _ = write!(line, ",u{i}");
        }
        Ok(CsvFile {
            csv: CsvTrace::create(path, &line, 1 << 16)?,
        })
    }

    pub(crate) fn tick(&mut self, row: &TickRow<'_>) -> std::io::Result<()> {
        // Writing to a String cannot fail.
        let _ = write!(
            self.csv.start_row(),
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            row.k,
            row.deadline_ns,
            row.lateness_ns,
            source_name(row.source),
            state_name(row.state),
            opt(row.plan_computed_at),
            opt(row.tau_ca_ns),
            row.buffer_depth,
            row.steps_covered,
            opt(row.daq_write_ns),
            opt(row.tick_to_write_ns),
            opt(row.rx_to_write_ns),
        );
        self.values(row.applied, row.deadline_ns)
    }

    pub(crate) fn event(&mut self, row: &EventRow<'_>) -> std::io::Result<()> {
        let _ = write!(
            self.csv.start_row(),
            "{},{},{},{},{}",
            row.received_at_ns,
            row.command,
            row.outcome,
            state_name(row.state),
            opt(row.rx_to_write_ns),
        );
        self.values(row.applied_now.unwrap_or(&[]), row.received_at_ns)
    }

    pub(crate) fn arrival(&mut self, row: &ArrivalRow<'_>) -> std::io::Result<()> {
        let _ = write!(
            self.csv.start_row(),
            "{},{},{},{},{},{},{}",
            row.arrived_at_ns,
            opt(row.current_k),
            row.computed_at,
            row.plan_step,
            opt(row.tau_ca_ns),
            opt(row.daq_write_ns),
            opt(row.rx_to_write_ns),
        );
        self.values(row.applied, row.arrived_at_ns)
    }

    /// Ends the row with `values`, buffers it, and flushes if due at `row_ns`.
    fn values(&mut self, values: &[f64], row_ns: i64) -> std::io::Result<()> {
        // The row begun by the caller: append to it.
        let line = self.csv.row_in_progress();
        for v in values {
            let _ = write!(line, ",{v}");
        }
        self.csv.end_row(row_ns)
    }

    pub(crate) fn finish(self) -> std::io::Result<()> {
        self.csv.finish().map(|_rows| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_and_event_rows() {
        let dir = tempfile::Builder::new()
            .prefix("actuator-trace-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("t.csv");
        let mut csv = CsvFile::create(&path, TICK_HEADER, 2).unwrap();
        csv.tick(&TickRow {
            k: 7,
            deadline_ns: 70_000_000,
            lateness_ns: 61_000,
            source: InputSource::FreshSlot,
            state: ActuatorState::Running,
            plan_computed_at: Some(6),
            tau_ca_ns: Some(250_000),
            buffer_depth: 3,
            steps_covered: 3,
            daq_write_ns: Some(40_000),
            tick_to_write_ns: Some(110_000),
            rx_to_write_ns: None,
            applied: &[0.25, -1.0],
        })
        .unwrap();
        csv.event(&EventRow {
            received_at_ns: 1,
            command: "emergency-stop",
            outcome: "accepted",
            state: ActuatorState::Safe(SafeReason::EmergencyStop),
            rx_to_write_ns: Some(90_000),
            applied_now: Some(&[0.0, 0.0]),
        })
        .unwrap();
        csv.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], format!("{TICK_HEADER},u0,u1"));
        assert_eq!(
            lines[1],
            "7,70000000,61000,fresh-slot,running,6,250000,3,3,40000,110000,,0.25,-1"
        );
        assert_eq!(
            lines[2],
            "1,emergency-stop,accepted,safe-emergency-stop,90000,0,0"
        );
    }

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

    #[test]
    fn arrival_rows() {
        let dir = tempfile::Builder::new()
            .prefix("actuator-arrivals-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("a.csv");
        let mut csv = CsvFile::create(&path, ARRIVAL_HEADER, 1).unwrap();
        for current_k in [Some(12), None] {
            csv.arrival(&ArrivalRow {
                arrived_at_ns: 127_300_000,
                current_k,
                computed_at: 12,
                plan_step: 12,
                tau_ca_ns: Some(6_800_000),
                daq_write_ns: Some(30_000),
                rx_to_write_ns: None,
                applied: &[-0.5],
            })
            .unwrap();
        }
        csv.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], format!("{ARRIVAL_HEADER},u0"));
        assert_eq!(lines[1], "127300000,12,12,12,6800000,30000,,-0.5");
        assert_eq!(lines[2], "127300000,,12,12,6800000,30000,,-0.5");
        let fields = |l: &str| l.split(',').count();
        assert_eq!(fields(lines[0]), fields(lines[1]));
    }
}
