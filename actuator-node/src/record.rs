//! The actuator's records and trace rows: one row per tick (`actuator-trace.csv`), one per
//! run-control command (`actuator-events.csv`) and, with `[actuator] apply = "on-arrival"` only,
//! one per input applied on a plan's arrival (`actuator-arrivals.csv`).
//!
//! Each row is what the node decided, as a record the node fills ([`TickRecord`],
//! [`EventRecord`], [`ArrivalRecord`], from [`crate::ActuatorNode`]), plus what only the engine
//! driving it can measure: the deadline and lateness of its wake-up and the timing of its DAQ
//! write ([`TickTiming`], [`EventTiming`], [`ArrivalTiming`]). The rows ([`TickRow`],
//! [`EventRow`], [`ArrivalRow`]) are defined once, here: written by the daemon and the
//! testbed alike through [`ncs_trace::TraceWriter`], so both engines' files have the same
//! columns filled from the same record, and read back by the report.
//!
//! The tick trace keeps its columns in both application modes (readers of existing runs,
//! `ncs report` among them, are unaffected); with on-arrival a tick row's `u` is what the DAQ
//! holds after the tick, and the arrivals file says when each input between ticks took effect.

use std::borrow::Cow;

use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_trace::TraceRow;
use serde::{Deserialize, Serialize};

use crate::actuator::InputSource;
use crate::command::{ActuatorState, Command, SafeReason};

/// The tick trace's header for `inputs` inputs.
pub fn tick_header(inputs: usize) -> String {
    ncs_trace::header::<TickRow>(&[("u", inputs)])
}

/// The event trace's header for `inputs` inputs.
pub fn event_header(inputs: usize) -> String {
    ncs_trace::header::<EventRow>(&[("u", inputs)])
}

/// The on-arrival trace's header for `inputs` inputs.
pub fn arrival_header(inputs: usize) -> String {
    ncs_trace::header::<ArrivalRow>(&[("u", inputs)])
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

/// A row of `actuator-trace.csv`: a tick's record and the engine's timing of it. The fields
/// are the columns.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TickRow {
    /// The step.
    pub k: u64,
    /// The tick's deadline (reference time).
    pub deadline_ns: i64,
    /// How late the tick ran.
    pub lateness_ns: i64,
    /// Where the inputs came from ([`source_name`]).
    pub source: Cow<'static, str>,
    /// The state after the tick ([`state_name`]).
    pub state: Cow<'static, str>,
    /// `computed_at` of the plan whose input was applied.
    pub plan_computed_at: Option<u64>,
    /// The newest plan's controller-to-actuator delay.
    pub tau_ca_ns: Option<i64>,
    /// Steps buffered ahead.
    pub buffer_depth: usize,
    /// Consecutive steps from `k + 1` the buffer covers.
    pub steps_covered: usize,
    /// The DAQ write's duration; empty when the write failed.
    pub daq_write_ns: Option<i64>,
    /// From the deadline to the write's return; empty when the write failed.
    pub tick_to_write_ns: Option<i64>,
    /// From the applied plan's arrival to the write's return; empty when no buffered plan was
    /// applied or the write failed.
    pub rx_to_write_ns: Option<i64>,
    /// The inputs written (`u0`, `u1`, ...); with on-arrival, what the DAQ holds after the
    /// tick.
    #[serde(default, serialize_with = "ncs_trace::cell::floats")]
    pub u: Vec<f64>,
}

impl TickRow {
    /// The row of `record` and `timing`.
    pub fn new(record: &TickRecord, timing: &TickTiming) -> TickRow {
        let mut row = TickRow::default();
        row.set(record, timing);
        row
    }

    /// Overwrites the row with `record` and `timing`, reusing the inputs' buffer.
    pub fn set(&mut self, record: &TickRecord, timing: &TickTiming) {
        self.k = record.k;
        self.deadline_ns = timing.deadline.as_nanos();
        self.lateness_ns = timing.lateness.as_nanos();
        self.source = Cow::Borrowed(source_name(record.source));
        self.state = Cow::Borrowed(state_name(record.state));
        self.plan_computed_at = record.plan_computed_at;
        self.tau_ca_ns = record.tau_ca.map(TimeDelta::as_nanos);
        self.buffer_depth = record.buffer_depth;
        self.steps_covered = record.steps_covered;
        self.daq_write_ns = timing.daq_write.map(TimeDelta::as_nanos);
        self.tick_to_write_ns = timing.tick_to_write.map(TimeDelta::as_nanos);
        self.rx_to_write_ns = timing.rx_to_write.map(TimeDelta::as_nanos);
        self.u.clone_from(&record.applied);
    }
}

impl TraceRow for TickRow {
    fn time_ns(&self) -> i64 {
        self.deadline_ns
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

/// A row of `actuator-events.csv`: a command's record and the engine's timing of it. The
/// fields are the columns.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EventRow {
    /// The command's arrival (reference time), or when the engine gave it.
    pub received_at_ns: i64,
    /// The command ([`Command::name`]).
    pub command: Cow<'static, str>,
    /// `accepted` or `refused` by the core.
    pub outcome: Cow<'static, str>,
    /// The state after it ([`state_name`]).
    pub state: Cow<'static, str>,
    /// From the arrival to the return of the write it caused; empty when it caused none, the
    /// write failed, or the engine does not measure it.
    pub rx_to_write_ns: Option<i64>,
    /// The inputs written at once (`u0`, ...: the safe input of a Stop or EmergencyStop); a
    /// command that wrote none has these cells empty, so that every line has the header's
    /// columns.
    #[serde(default, serialize_with = "ncs_trace::cell::opt_floats")]
    pub u: Vec<Option<f64>>,
}

impl EventRow {
    /// The row of `record` and `timing`, for an actuator of `inputs` inputs (the width of the
    /// `u` columns).
    pub fn new(record: &EventRecord, timing: &EventTiming, inputs: usize) -> EventRow {
        EventRow {
            received_at_ns: record.received_at.as_nanos(),
            command: Cow::Borrowed(record.command.name()),
            outcome: Cow::Borrowed(if record.accepted {
                "accepted"
            } else {
                "refused"
            }),
            state: Cow::Borrowed(state_name(record.state)),
            rx_to_write_ns: timing.rx_to_write.map(TimeDelta::as_nanos),
            u: match &record.apply_now {
                Some(u) => u.iter().copied().map(Some).collect(),
                None => vec![None; inputs],
            },
        }
    }
}

impl TraceRow for EventRow {
    fn time_ns(&self) -> i64 {
        self.received_at_ns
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
/// The fields are the columns.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ArrivalRow {
    /// The plan's arrival (reference time).
    pub arrived_at_ns: i64,
    /// The actuator's current step then; empty before tick 0.
    pub current_k: Option<u64>,
    /// The plan's `computed_at`.
    pub computed_at: u64,
    /// The plan's step whose input was applied.
    pub plan_step: u64,
    /// The plan's controller-to-actuator delay.
    pub tau_ca_ns: Option<i64>,
    /// The DAQ write's duration; empty when the write failed.
    pub daq_write_ns: Option<i64>,
    /// From the arrival to the write's return; empty when the write failed.
    pub rx_to_write_ns: Option<i64>,
    /// The inputs applied (`u0`, ...).
    #[serde(default, serialize_with = "ncs_trace::cell::floats")]
    pub u: Vec<f64>,
}

impl ArrivalRow {
    /// The row of `record` and `timing`.
    pub fn new(record: &ArrivalRecord, timing: &ArrivalTiming) -> ArrivalRow {
        ArrivalRow {
            arrived_at_ns: record.arrived_at.as_nanos(),
            current_k: record.current_k,
            computed_at: record.computed_at,
            plan_step: record.plan_step,
            tau_ca_ns: record.tau_ca.map(TimeDelta::as_nanos),
            daq_write_ns: timing.daq_write.map(TimeDelta::as_nanos),
            rx_to_write_ns: timing.rx_to_write.map(TimeDelta::as_nanos),
            u: record.applied.clone(),
        }
    }
}

impl TraceRow for ArrivalRow {
    fn time_ns(&self) -> i64 {
        self.arrived_at_ns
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
        let tick = TickRow::new(
            &record,
            &TickTiming {
                deadline: RefTime::from_nanos(70_000_000),
                lateness: ns(61_000),
                daq_write: Some(ns(40_000)),
                tick_to_write: Some(ns(110_000)),
                rx_to_write: None,
            },
        );
        ticks.write(&tick).unwrap();
        let text = String::from_utf8(ticks.finish().unwrap()).unwrap();
        let back = ncs_trace::Trace::<TickRow>::parse(&text).unwrap().unwrap();
        assert_eq!(back.rows, [tick]);
        let ticks = lines(text.into_bytes());
        assert_eq!(
            ticks[0],
            "k,deadline_ns,lateness_ns,source,state,plan_computed_at,tau_ca_ns,buffer_depth,steps_covered,daq_write_ns,tick_to_write_ns,rx_to_write_ns,u0,u1"
        );
        assert_eq!(
            ticks[1],
            "7,70000000,61000,fresh-slot,running,6,250000,3,3,40000,110000,,0.25,-1"
        );
        let mut events = TraceWriter::new(Vec::new(), &event_header(2)).unwrap();
        let stop = EventRow::new(
            &EventRecord {
                received_at: RefTime::from_nanos(1),
                command: Command::EmergencyStop,
                accepted: true,
                state: ActuatorState::Safe(SafeReason::EmergencyStop),
                apply_now: Some(vec![0.0, 0.0]),
            },
            &EventTiming {
                rx_to_write: Some(ns(90_000)),
            },
            2,
        );
        let start = EventRow::new(
            &EventRecord {
                received_at: RefTime::from_nanos(3),
                command: Command::Start {
                    epoch: RefTime::from_nanos(0),
                    period: ns(10_000_000),
                },
                accepted: false,
                state: ActuatorState::Running,
                apply_now: None,
            },
            &EventTiming::default(),
            2,
        );
        events.write(&stop).unwrap();
        events.write(&start).unwrap();
        let text = String::from_utf8(events.finish().unwrap()).unwrap();
        let back = ncs_trace::Trace::<EventRow>::parse(&text).unwrap().unwrap();
        assert_eq!(back.rows, [stop, start]);
        let events = lines(text.into_bytes());
        assert_eq!(
            events[0],
            "received_at_ns,command,outcome,state,rx_to_write_ns,u0,u1"
        );
        assert_eq!(
            events[1],
            "1,emergency-stop,accepted,safe-emergency-stop,90000,0,0"
        );
        // No inputs applied at once: the u cells are there, empty; every line has the
        // header's columns.
        assert_eq!(events[2], "3,start,refused,running,,,");
        let fields = |l: &String| l.split(',').count();
        assert!(
            events.iter().all(|l| fields(l) == fields(&events[0])),
            "{events:?}"
        );
    }

    #[test]
    fn arrival_rows() {
        let mut csv = TraceWriter::new(Vec::new(), &arrival_header(1)).unwrap();
        let rows = [Some(12), None].map(|current_k| {
            ArrivalRow::new(
                &ArrivalRecord {
                    arrived_at: RefTime::from_nanos(127_300_000),
                    current_k,
                    computed_at: 12,
                    plan_step: 12,
                    tau_ca: Some(ns(6_800_000)),
                    applied: vec![-0.5],
                },
                &ArrivalTiming {
                    daq_write: Some(ns(30_000)),
                    rx_to_write: None,
                },
            )
        });
        for row in &rows {
            csv.write(row).unwrap();
        }
        let text = String::from_utf8(csv.finish().unwrap()).unwrap();
        let back = ncs_trace::Trace::<ArrivalRow>::parse(&text)
            .unwrap()
            .unwrap();
        assert_eq!(back.rows, rows);
        let lines = lines(text.into_bytes());
        assert_eq!(
            lines[0],
            "arrived_at_ns,current_k,computed_at,plan_step,tau_ca_ns,daq_write_ns,rx_to_write_ns,u0"
        );
        assert_eq!(lines[1], "127300000,12,12,12,6800000,30000,,-0.5");
        assert_eq!(lines[2], "127300000,,12,12,6800000,30000,,-0.5");
        let fields = |l: &str| l.split(',').count();
        assert_eq!(fields(&lines[0]), fields(&lines[1]));
    }
}
