//! The actuator's records and trace rows: one row per tick (`actuator-trace.csv`), one per
//! run-control command (`actuator-events.csv`) and, with `[actuator] apply = "on-arrival"` only,
//! one per input applied on a plan's arrival (`actuator-arrivals.csv`).
//!
//! Each row is what the node decided, as a record the node fills ([`TickRecord`],
//! [`EventRecord`], [`ArrivalRecord`], from [`crate::ActuatorNode`]), plus what only the engine
//! driving it can measure: the deadline and lateness of its wake-up and the timing of its DAQ
//! write ([`TickTiming`], [`EventTiming`], [`ArrivalTiming`]). The rows ([`TickLine`],
//! [`EventLine`], [`ArrivalLine`]) are defined once, here, and written by the daemon and the
//! testbed alike through [`ncs_trace::TraceWriter`], so both engines' files have the same
//! columns filled from the same record.
//!
//! The tick trace keeps its columns in both application modes (readers of existing runs,
//! `ncs report` among them, are unaffected); with on-arrival a tick row's `u` is what the DAQ
//! holds after the tick, and the arrivals file says when each input between ticks took effect.

use std::fmt::Write as _;

use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_trace::{TraceRow, header_with, push_opt, push_values};

use crate::actuator::InputSource;
use crate::command::{ActuatorState, Command, SafeReason};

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

/// One tick, as the node decided it ([`crate::ActuatorNode::handle_tick`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TickRecord {
    /// The step.
    pub k: u64,
    /// When the tick ran (reference time), as given to `handle_tick`.
    pub now: RefTime,
    /// The inputs to write to the DAQ.
    pub applied: Vec<f64>,
    /// Where they came from.
    pub source: InputSource,
    /// The actuator's state after the tick.
    pub state: ActuatorState,
    /// `computed_at` of the plan whose input was applied (a buffered slot).
    pub plan_computed_at: Option<u64>,
    /// When that plan arrived (reference time), if the node still remembers it.
    pub plan_arrived_at: Option<RefTime>,
    /// The newest plan's controller-to-actuator delay.
    pub tau_ca: Option<TimeDelta>,
    /// Steps buffered ahead.
    pub buffer_depth: usize,
    /// Consecutive steps from `k + 1` the buffer covers.
    pub steps_covered: usize,
}

impl TickRecord {
    /// From the applied plan's arrival to `written`, the return of the tick's DAQ write
    /// (reference time): the tick's `rx-to-write`. `None` when no buffered plan was applied.
    pub fn rx_to_write(&self, written: RefTime) -> Option<TimeDelta> {
        self.plan_arrived_at.map(|arrived| written - arrived)
    }
}

/// What the engine measured of a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickTiming {
    /// The tick's deadline (reference time).
    pub deadline: RefTime,
    /// How late the tick ran.
    pub lateness: TimeDelta,
    /// The DAQ write's duration; `None` when the write failed.
    pub daq_write: Option<TimeDelta>,
    /// From the deadline to the write's return; `None` when the write failed.
    pub tick_to_write: Option<TimeDelta>,
    /// From the applied plan's arrival to the write's return ([`TickRecord::rx_to_write`]);
    /// `None` when no buffered plan was applied or the write failed.
    pub rx_to_write: Option<TimeDelta>,
}

/// A row of `actuator-trace.csv`: a tick's record and the engine's timing of it.
#[derive(Debug, Clone, Copy)]
pub struct TickLine<'a> {
    /// What the node decided.
    pub record: &'a TickRecord,
    /// What the engine measured.
    pub timing: &'a TickTiming,
}

impl TraceRow for TickLine<'_> {
    fn time_ns(&self) -> i64 {
        self.timing.deadline.as_nanos()
    }

    fn write_fields(&self, line: &mut String) {
        let (r, t) = (self.record, self.timing);
        // Writing to a String cannot fail.
        let _ = write!(
            line,
            "{},{},{},{},{}",
            r.k,
            t.deadline.as_nanos(),
            t.lateness.as_nanos(),
            source_name(r.source),
            state_name(r.state),
        );
        push_opt(line, r.plan_computed_at);
        push_opt(line, r.tau_ca.map(TimeDelta::as_nanos));
        let _ = write!(line, ",{},{}", r.buffer_depth, r.steps_covered);
        push_opt(line, t.daq_write.map(TimeDelta::as_nanos));
        push_opt(line, t.tick_to_write.map(TimeDelta::as_nanos));
        push_opt(line, t.rx_to_write.map(TimeDelta::as_nanos));
        push_values(line, &r.applied);
    }
}

/// One run-control command, as the node handled it (accepted or refused by the core).
#[derive(Debug, Clone, PartialEq)]
pub struct EventRecord {
    /// Its arrival (reference time), or when the engine gave it.
    pub received_at: RefTime,
    /// The command.
    pub command: Command,
    /// Whether the core accepted it (a refusal is counted in the core's `commands-refused`).
    pub accepted: bool,
    /// The state after it.
    pub state: ActuatorState,
    /// The inputs to write to the DAQ at once (the safe input of a Stop or EmergencyStop).
    pub apply_now: Option<Vec<f64>>,
}

/// What the engine measured of a command.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EventTiming {
    /// From the command's arrival to the return of the write it caused; `None` when it
    /// caused none, the write failed, or the engine does not measure it.
    pub rx_to_write: Option<TimeDelta>,
}

/// A row of `actuator-events.csv`: a command's record and the engine's timing of it.
#[derive(Debug, Clone, Copy)]
pub struct EventLine<'a> {
    /// What the node did.
    pub record: &'a EventRecord,
    /// What the engine measured.
    pub timing: &'a EventTiming,
}

impl TraceRow for EventLine<'_> {
    fn time_ns(&self) -> i64 {
        self.record.received_at.as_nanos()
    }

    fn write_fields(&self, line: &mut String) {
        let r = self.record;
        let _ = write!(
            line,
            "{},{},{},{}",
            r.received_at.as_nanos(),
            r.command.name(),
            if r.accepted { "accepted" } else { "refused" },
            state_name(r.state),
        );
        push_opt(line, self.timing.rx_to_write.map(TimeDelta::as_nanos));
        push_values(line, r.apply_now.as_deref().unwrap_or(&[]));
    }
}

/// One input applied on a plan's arrival (`apply = "on-arrival"`), as the node applied it.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrivalRecord {
    /// The plan's arrival (reference time).
    pub arrived_at: RefTime,
    /// The actuator's current step then (`None` before tick 0).
    pub current_k: Option<u64>,
    /// The plan's `computed_at`.
    pub computed_at: u64,
    /// The plan's step whose input was applied.
    pub plan_step: u64,
    /// The plan's controller-to-actuator delay.
    pub tau_ca: Option<TimeDelta>,
    /// The inputs to write to the DAQ at once.
    pub applied: Vec<f64>,
}

/// What the engine measured of a write on arrival.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ArrivalTiming {
    /// The DAQ write's duration; `None` when the write failed.
    pub daq_write: Option<TimeDelta>,
    /// From the arrival to the write's return; `None` when the write failed.
    pub rx_to_write: Option<TimeDelta>,
}

/// A row of `actuator-arrivals.csv`: an on-arrival write's record and the engine's timing.
#[derive(Debug, Clone, Copy)]
pub struct ArrivalLine<'a> {
    /// What the node applied.
    pub record: &'a ArrivalRecord,
    /// What the engine measured.
    pub timing: &'a ArrivalTiming,
}

impl TraceRow for ArrivalLine<'_> {
    fn time_ns(&self) -> i64 {
        self.record.arrived_at.as_nanos()
    }

    fn write_fields(&self, line: &mut String) {
        let r = self.record;
        let _ = write!(line, "{}", r.arrived_at.as_nanos());
        push_opt(line, r.current_k);
        let _ = write!(line, ",{},{}", r.computed_at, r.plan_step);
        push_opt(line, r.tau_ca.map(TimeDelta::as_nanos));
        push_opt(line, self.timing.daq_write.map(TimeDelta::as_nanos));
        push_opt(line, self.timing.rx_to_write.map(TimeDelta::as_nanos));
        push_values(line, &r.applied);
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

    fn ns(v: i64) -> TimeDelta {
        TimeDelta::from_nanos(v)
    }

    #[test]
    fn tick_and_event_rows() {
        let mut ticks = TraceWriter::new(Vec::new(), &tick_header(2)).unwrap();
        let record = TickRecord {
            k: 7,
            now: RefTime::from_nanos(70_061_000),
            applied: vec![0.25, -1.0],
            source: InputSource::FreshSlot,
            state: ActuatorState::Running,
            plan_computed_at: Some(6),
            plan_arrived_at: Some(RefTime::from_nanos(65_000_000)),
            tau_ca: Some(ns(250_000)),
            buffer_depth: 3,
            steps_covered: 3,
        };
        assert_eq!(
            record.rx_to_write(RefTime::from_nanos(70_110_000)),
            Some(ns(5_110_000))
        );
        ticks
            .write(&TickLine {
                record: &record,
                timing: &TickTiming {
                    deadline: RefTime::from_nanos(70_000_000),
                    lateness: ns(61_000),
                    daq_write: Some(ns(40_000)),
                    tick_to_write: Some(ns(110_000)),
                    rx_to_write: None,
                },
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
            .write(&EventLine {
                record: &EventRecord {
                    received_at: RefTime::from_nanos(1),
                    command: Command::EmergencyStop,
                    accepted: true,
                    state: ActuatorState::Safe(SafeReason::EmergencyStop),
                    apply_now: Some(vec![0.0, 0.0]),
                },
                timing: &EventTiming {
                    rx_to_write: Some(ns(90_000)),
                },
            })
            .unwrap();
        events
            .write(&EventLine {
                record: &EventRecord {
                    received_at: RefTime::from_nanos(3),
                    command: Command::Start {
                        epoch: RefTime::from_nanos(0),
                        period: ns(10_000_000),
                    },
                    accepted: false,
                    state: ActuatorState::Running,
                    apply_now: None,
                },
                timing: &EventTiming::default(),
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
            csv.write(&ArrivalLine {
                record: &ArrivalRecord {
                    arrived_at: RefTime::from_nanos(127_300_000),
                    current_k,
                    computed_at: 12,
                    plan_step: 12,
                    tau_ca: Some(ns(6_800_000)),
                    applied: vec![-0.5],
                },
                timing: &ArrivalTiming {
                    daq_write: Some(ns(30_000)),
                    rx_to_write: None,
                },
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
