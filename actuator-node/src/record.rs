//! The actuator's trace rows: one per tick (`actuator-trace.csv`), one per run-control command
//! (`actuator-events.csv`) and, with `[actuator] apply = "on-arrival"` only, one per input
//! applied on a plan's arrival (`actuator-arrivals.csv`).
//!
//! Defined once, here, and written by the daemon and the testbed alike through
//! [`ncs_trace::TraceWriter`]. The tick trace keeps its columns in both application modes
//! (readers of existing runs, `ncs report` among them, are unaffected); with on-arrival a tick
//! row's `u` is what the DAQ holds after the tick, and the arrivals file says when each input
//! between ticks took effect.

use std::fmt::Write as _;

use ncs_trace::{TraceRow, header_with, push_opt, push_values};

use crate::actuator::InputSource;
use crate::command::{ActuatorState, SafeReason};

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

/// The tick trace's header for `inputs` inputs.
pub fn tick_header(inputs: usize) -> String {
    header_with(TICK_HEADER, "u", inputs)
}

/// The event trace's header for `inputs` inputs.
pub fn event_header(inputs: usize) -> String {
    header_with(EVENT_HEADER, "u", inputs)
}

/// The on-arrival trace's header for `inputs` inputs.
pub fn arrival_header(inputs: usize) -> String {
    header_with(ARRIVAL_HEADER, "u", inputs)
}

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
pub struct TickRow<'a> {
    /// The step.
    pub k: u64,
    /// Its deadline (reference time, ns).
    pub deadline_ns: i64,
    /// How late the tick ran.
    pub lateness_ns: i64,
    /// Where the applied input came from.
    pub source: InputSource,
    /// The actuator's state after the tick.
    pub state: ActuatorState,
    /// `computed_at` of the plan whose input was applied.
    pub plan_computed_at: Option<u64>,
    /// That plan's controller-to-actuator delay.
    pub tau_ca_ns: Option<i64>,
    /// Steps buffered ahead.
    pub buffer_depth: usize,
    /// Steps the newest plan covers.
    pub steps_covered: usize,
    /// The DAQ write's duration; `None` when the write failed.
    pub daq_write_ns: Option<i64>,
    /// From the deadline to the write's return.
    pub tick_to_write_ns: Option<i64>,
    /// From the plan's arrival to the write's return.
    pub rx_to_write_ns: Option<i64>,
    /// The inputs written.
    pub applied: &'a [f64],
}

impl TraceRow for TickRow<'_> {
    fn time_ns(&self) -> i64 {
        self.deadline_ns
    }

    fn write_fields(&self, line: &mut String) {
        // Writing to a String cannot fail.
        let _ = write!(
            line,
            "{},{},{},{},{}",
            self.k,
            self.deadline_ns,
            self.lateness_ns,
            source_name(self.source),
            state_name(self.state),
        );
        push_opt(line, self.plan_computed_at);
        push_opt(line, self.tau_ca_ns);
        let _ = write!(line, ",{},{}", self.buffer_depth, self.steps_covered);
        push_opt(line, self.daq_write_ns);
        push_opt(line, self.tick_to_write_ns);
        push_opt(line, self.rx_to_write_ns);
        push_values(line, self.applied);
    }
}

/// One run-control command.
#[derive(Debug, Clone, PartialEq)]
pub struct EventRow<'a> {
    /// Its arrival (reference time, ns).
    pub received_at_ns: i64,
    /// The command's keyword (`start`, `emergency-stop`, ...).
    pub command: &'a str,
    /// Whether the actuator accepted it.
    pub accepted: bool,
    /// The state after it.
    pub state: ActuatorState,
    /// From the arrival to the return of a write it caused.
    pub rx_to_write_ns: Option<i64>,
    /// The inputs written at once (a safe value), if any.
    pub applied_now: Option<&'a [f64]>,
}

impl TraceRow for EventRow<'_> {
    fn time_ns(&self) -> i64 {
        self.received_at_ns
    }

    fn write_fields(&self, line: &mut String) {
        let _ = write!(
            line,
            "{},{},{},{}",
            self.received_at_ns,
            self.command,
            if self.accepted { "accepted" } else { "refused" },
            state_name(self.state),
        );
        push_opt(line, self.rx_to_write_ns);
        push_values(line, self.applied_now.unwrap_or(&[]));
    }
}

/// One input applied on a plan's arrival.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrivalRow<'a> {
    /// The plan's arrival (reference time, ns).
    pub arrived_at_ns: i64,
    /// The actuator's current step then (`None` before tick 0).
    pub current_k: Option<u64>,
    /// The plan's `computed_at`.
    pub computed_at: u64,
    /// The step whose input was applied.
    pub plan_step: u64,
    /// The plan's controller-to-actuator delay.
    pub tau_ca_ns: Option<i64>,
    /// The DAQ write's duration; `None` when the write failed.
    pub daq_write_ns: Option<i64>,
    /// From the arrival to the write's return.
    pub rx_to_write_ns: Option<i64>,
    /// The inputs written.
    pub applied: &'a [f64],
}

impl TraceRow for ArrivalRow<'_> {
    fn time_ns(&self) -> i64 {
        self.arrived_at_ns
    }

    fn write_fields(&self, line: &mut String) {
        let _ = write!(line, "{}", self.arrived_at_ns);
        push_opt(line, self.current_k);
        let _ = write!(line, ",{},{}", self.computed_at, self.plan_step);
        push_opt(line, self.tau_ca_ns);
        push_opt(line, self.daq_write_ns);
        push_opt(line, self.rx_to_write_ns);
        push_values(line, self.applied);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use ncs_trace::TraceWriter;

    use super::*;

    fn lines(out: Vec<u8>) -> Vec<String> {
        String::from_utf8(out)
            .unwrap()
            .lines()
            .map(str::to_owned)
            .collect()
    }

    #[test]
    fn tick_and_event_rows() {
        let mut ticks = TraceWriter::new(Vec::new(), &tick_header(2)).unwrap();
        ticks
            .write(&TickRow {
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
        let ticks = lines(ticks.finish().unwrap());
        assert_eq!(ticks[0], format!("{TICK_HEADER},u0,u1"));
        assert_eq!(
            ticks[1],
            "7,70000000,61000,fresh-slot,running,6,250000,3,3,40000,110000,,0.25,-1"
        );
        let mut events = TraceWriter::new(Vec::new(), &event_header(2)).unwrap();
        events
            .write(&EventRow {
                received_at_ns: 1,
                command: "emergency-stop",
                accepted: true,
                state: ActuatorState::Safe(SafeReason::EmergencyStop),
                rx_to_write_ns: Some(90_000),
                applied_now: Some(&[0.0, 0.0]),
            })
            .unwrap();
        events
            .write(&EventRow {
                received_at_ns: 3,
                command: "start",
                accepted: false,
                state: ActuatorState::Running,
                rx_to_write_ns: None,
                applied_now: None,
            })
            .unwrap();
        let events = lines(events.finish().unwrap());
        assert_eq!(
            events[1],
            "1,emergency-stop,accepted,safe-emergency-stop,90000,0,0"
        );
        // No inputs applied at once: the u columns are absent.
        assert_eq!(events[2], "3,start,refused,running,");
    }

    #[test]
    fn arrival_rows() {
        let mut csv = TraceWriter::new(Vec::new(), &arrival_header(1)).unwrap();
        for current_k in [Some(12), None] {
            csv.write(&ArrivalRow {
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
        let lines = lines(csv.finish().unwrap());
        assert_eq!(lines[0], format!("{ARRIVAL_HEADER},u0"));
        assert_eq!(lines[1], "127300000,12,12,12,6800000,30000,,-0.5");
        assert_eq!(lines[2], "127300000,,12,12,6800000,30000,,-0.5");
        let fields = |l: &str| l.split(',').count();
        assert_eq!(fields(&lines[0]), fields(&lines[1]));
    }
}
