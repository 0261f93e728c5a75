//! The actuator node's sans-IO core: datagrams in, DAQ writes and report datagrams out.
//!
//! [`ActuatorNode`] is the one piece of code both engines drive: the real-time daemon
//! (`ncs_shell::actuator`) with kernel receive stamps, a ticker and a DAQ, and the virtual-time
//! testbed with simulated clocks and a simulated plant. It owns the plan-level
//! [`ActuatorCore`], the node's protocol [`Codec`], the memory of recent plan arrivals and the
//! node's counters, and translates between datagrams and the core:
//!
//! - [`ActuatorNode::handle_datagram`]`(now, bytes)`: a received datagram, stamped with its
//!   arrival in reference time. It is decoded and authenticated; a control sequence goes to
//!   the core as a plan, a run-control message as a [`Command`]. What the engine must do at
//!   once is in the returned [`Handled`] ([`Handled::write_now`]: the safe input of a `Stop` or
//!   `EmergencyStop`, or with `apply = "on-arrival"` the input a newest plan brings), with the
//!   record of the trace row it makes. Everything refused is counted by cause and returned as
//!   a [`DropReason`]; nothing refused changes what the actuator applies.
//! - [`ActuatorNode::handle_command`]`(now, command)`: a command the engine gives itself (the
//!   daemon's configured `Start`, both engines' `Stop` at the end of the run).
//! - [`ActuatorNode::handle_tick`]`(k, now)`: tick `k` at `now`; returns the [`TickRecord`]
//!   whose `applied` inputs the engine writes to the DAQ.
//! - [`ActuatorNode::poll_report`]`(now, out)`: after the tick's write, the tick's
//!   `ActuatorReport` encoded into `out`, stamped `now` (the report says what was applied, so
//!   it is stamped and sent once the write has returned, and the engine tells the node when
//!   that was).
//!
//! ```
//! use actuator_node::{ActuatorConfig, ActuatorNode, Command, ReportOutcome};
//! use ncs_protocol::{CodecConfig, time::{RefTime, TimeDelta}};
//!
//! # fn write_daq(_: &[f64]) {}
//! let h = TimeDelta::from_millis(10);
//! let mut node = ActuatorNode::new(ActuatorConfig::default(), CodecConfig::new(4, 7), h)?;
//! let epoch = RefTime::from_nanos(0);
//! let start = node.handle_command(epoch, Command::Start { epoch, period: h });
//! let mut out = [0u8; ncs_protocol::BUFFER_LEN];
//! // ... for every datagram received: node.handle_datagram(arrival, bytes), and write
//! // `handled.write_now()` to the DAQ at once when it is some ...
//! let tick = node.handle_tick(0, epoch);
//! write_daq(&tick.applied);
//! if let ReportOutcome::Send { len } = node.poll_report(epoch, &mut out) {
//!     // send out[..len] to the controller
//! }
//! # Ok::<(), actuator_node::ConfigError>(())
//! ```
//!
//! The node remembers when each of the last plans it accepted arrived, so that a tick that
//! applies a buffered slot can say when the plan behind it arrived
//! ([`TickRecord::plan_arrived_at`]); the engine measures from there to its DAQ write's return
//! (`rx-to-write`, in reference time). A `Start` whose period is not the run's is refused
//! (counted in [`NodeCounters::starts_refused`]): the period is the run's, set when the node is
//! built.
//!
//! The node reads no clock and does no I/O: every instant is an argument, and the engine
//! measures the durations of its own writes and sends.

use std::collections::VecDeque;

use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    Codec, CodecConfig, CommandOutcome, DecodeError, DropCounters, EncodeError, Message, PlanView,
    RunControlAck, node_id,
};
use serde::Serialize;

use crate::actuator::{ActuatorCore, ActuatorCounters, InputSource, PlanOutcome};
use crate::command::{ActuatorState, Command};
use crate::config::{ActuatorConfig, ConfigError};
use crate::plan::PlanError;
use crate::record::{ArrivalRecord, EventRecord, TickRecord};

/// Why a received datagram (or a command) was dropped. Each is counted
/// ([`ActuatorNode::counters`], the codec's [`DropCounters`] for decode errors, the core's
/// [`ActuatorCounters`] for refused plans).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DropReason {
    /// Malformed, unauthenticated, of another run, stale or from the future, replayed or
    /// duplicated.
    #[error("refused by the codec: {0}")]
    Decode(#[from] DecodeError),
    /// The core refused the plan (another run, its shape, a non-finite value, too far ahead,
    /// or a state that takes no plans).
    #[error("plan refused: {0}")]
    Plan(#[from] PlanError),
    /// A `Start` with another period than the run's.
    #[error("start with period {got:?} refused: the run's period is {want:?}")]
    StartPeriod {
        /// The period of the `Start`.
        got: TimeDelta,
        /// The run's.
        want: TimeDelta,
    },
    /// A valid packet of a kind the actuator does not take.
    #[error("unexpected {0:?} packet")]
    UnexpectedKind(MessageKind),
}

/// What an accepted datagram did, and what the engine must do now.
#[derive(Debug, Clone, PartialEq)]
#[must_use = "an input may have to be written to the DAQ at once"]
pub enum Handled {
    /// A plan was taken into the buffer.
    Plan {
        /// Its `computed_at`.
        computed_at: u64,
        /// What it did, slot by slot.
        outcome: PlanOutcome,
        /// With `apply = "on-arrival"`, the input the plan brought at once (write
        /// `applied` to the DAQ now) and the record of its `actuator-arrivals.csv` row.
        applied_now: Option<ArrivalRecord>,
    },
    /// A run-control command, accepted or refused by the core (both are traced in
    /// `actuator-events.csv`); a `Stop` or `EmergencyStop` brings the safe input to write now.
    Command(EventRecord),
}

impl Handled {
    /// The inputs to write to the DAQ at once, if any.
    pub fn write_now(&self) -> Option<&[f64]> {
        match self {
            Handled::Plan { applied_now, .. } => applied_now.as_ref().map(|a| a.applied.as_slice()),
            Handled::Command(event) => event.apply_now.as_deref(),
        }
    }
}

/// What [`ActuatorNode::poll_report`] gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use = "a report to send may be in the output buffer"]
pub enum ReportOutcome {
    /// Send `out[..len]` to the controller: the last tick's `ActuatorReport`.
    Send {
        /// Datagram length.
        len: usize,
    },
    /// The report could not be encoded (counted in [`NodeCounters::report_encode_errors`]).
    EncodeFailed(EncodeError),
    /// No tick since the last report was polled.
    NoTick,
}

/// The node's own counters (the core's are [`ActuatorCounters`], the codec's
/// [`DropCounters`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct NodeCounters {
    /// Datagrams handed to the node.
    pub datagrams: u64,
    /// Refused by the codec (by cause in the codec's counters).
    pub decode_dropped: u64,
    /// Valid packets of a kind the actuator does not take.
    pub unexpected_kind: u64,
    /// `Start` commands with another period than the run's.
    pub starts_refused: u64,
    /// `ActuatorReport`s encoded for sending.
    pub reports: u64,
    /// Reports the codec refused to encode.
    pub report_encode_errors: u64,
}

/// Everything the node counts and its state (serde snapshot, for the stats file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct NodeSnapshot {
    /// The node id it sends as.
    pub node_id: u16,
    /// The run id.
    pub run_id: u32,
    /// The run's control period.
    pub period: TimeDelta,
    /// The epoch of the run's schedule, once a `Start` was accepted.
    pub epoch: Option<RefTime>,
    /// The state.
    pub state: ActuatorState,
    /// The node's counters.
    pub node: NodeCounters,
    /// The codec's counters (accepted, and dropped by cause).
    pub decode: DropCounters,
    /// The core's counters.
    pub core: ActuatorCounters,
}

/// Plans accepted recently, by `computed_at`, with their arrival: to find the arrival of the
/// plan whose slot a tick applies. A plan applies within the buffer's reach, so the last few
/// hundred are plenty.
#[derive(Debug, Default)]
struct RecentArrivals(VecDeque<(u64, RefTime)>);

impl RecentArrivals {
    const KEEP: usize = 256;

    fn note(&mut self, computed_at: u64, at: RefTime) {
        if self.0.len() == Self::KEEP {
            self.0.pop_front();
        }
        self.0.push_back((computed_at, at));
    }

    fn of(&self, computed_at: u64) -> Option<RefTime> {
        self.0
            .iter()
            .rev()
            .find(|(c, _)| *c == computed_at)
            .map(|(_, at)| *at)
    }
}

/// The actuator node core. See the module docs.
#[derive(Debug)]
pub struct ActuatorNode {
    core: ActuatorCore,
    codec: Codec,
    period: TimeDelta,
    arrivals: RecentArrivals,
    counters: NodeCounters,
    record: TickRecord,
    /// The last tick's report, until it is polled.
    report: Option<Message>,
    /// The acknowledgement of the last run-control command, until it is polled.
    run_control_ack: Option<RunControlAck>,
}

impl ActuatorNode {
    /// A node running `config` in a run of period `period`, speaking the protocol as `codec`
    /// says (node id, run id, key), in the Idle state (applying the safe input).
    pub fn new(
        config: ActuatorConfig,
        codec: CodecConfig,
        period: TimeDelta,
    ) -> Result<Self, ConfigError> {
        let core = ActuatorCore::new(config, codec.run_id)?;
        let record = TickRecord {
            k: 0,
            now: RefTime::from_nanos(0),
            applied: core.last_applied().to_vec(),
            source: InputSource::Safe,
            state: core.state(),
            plan_computed_at: None,
            plan_arrived_at: None,
            tau_ca: None,
            buffer_depth: 0,
            steps_covered: 0,
        };
        Ok(ActuatorNode {
            core,
            codec: Codec::new(codec),
            period,
            arrivals: RecentArrivals::default(),
            counters: NodeCounters::default(),
            record,
            report: None,
            run_control_ack: None,
        })
    }

    /// The plan-level core (read-only: every change goes through the node).
    pub fn core(&self) -> &ActuatorCore {
        &self.core
    }

    /// The state.
    pub fn state(&self) -> ActuatorState {
        self.core.state()
    }

    /// The inputs applied last (by a tick, a command or an arrival).
    pub fn last_applied(&self) -> &[f64] {
        self.core.last_applied()
    }

    /// The run's control period.
    pub fn period(&self) -> TimeDelta {
        self.period
    }

    /// The node's counters.
    pub fn counters(&self) -> &NodeCounters {
        &self.counters
    }

    /// The codec's counters.
    pub fn decode_counters(&self) -> &DropCounters {
        self.codec.counters()
    }

    /// The record of the last tick.
    pub fn record(&self) -> &TickRecord {
        &self.record
    }

    /// Everything the node counts, and its state, as one serde value.
    pub fn snapshot(&self) -> NodeSnapshot {
        let config = self.codec.config();
        NodeSnapshot {
            node_id: config.node,
            run_id: config.run_id,
            period: self.period,
            epoch: self.core.epoch(),
            state: self.core.state(),
            node: self.counters,
            decode: *self.codec.counters(),
            core: self.core.counters(),
        }
    }

    /// Handles one received datagram that arrived at `now` (reference time: the kernel's
    /// receive stamp, mapped). See the module docs; every refusal is counted.
    pub fn handle_datagram(&mut self, now: RefTime, bytes: &[u8]) -> Result<Handled, DropReason> {
        self.counters.datagrams += 1;
        let received = match self.codec.decode(bytes, now) {
            Ok(received) => received,
            Err(error) => {
                self.counters.decode_dropped += 1;
                return Err(DropReason::Decode(error));
            }
        };
        match received.message {
            Message::ControlSequence(sequence) => self.handle_plan(
                sequence.view(),
                received.header.run_id,
                received.header.timestamp,
                now,
            ),
            Message::RunControl(control) => {
                let result = self.apply_command(now, Command::from(control));
                let (state, outcome) = match &result {
                    Ok((event, None)) => (event.state, CommandOutcome::Applied),
                    Ok((event, Some(reason))) => (event.state, CommandOutcome::refused(reason)),
                    Err(error) => (
                        self.core.state(),
                        CommandOutcome::refused(error.to_string()),
                    ),
                };
                self.run_control_ack = Some(RunControlAck {
                    seq: received.header.seq,
                    command: control,
                    state: state.acknowledged(),
                    outcome,
                });
                result.map(|(event, _)| Handled::Command(event))
            }
            other => {
                self.counters.unexpected_kind += 1;
                Err(DropReason::UnexpectedKind(other.kind()))
            }
        }
    }

    fn handle_plan(
        &mut self,
        plan: PlanView<'_>,
        run_id: u32,
        sent_at: RefTime,
        now: RefTime,
    ) -> Result<Handled, DropReason> {
        let outcome = self.core.handle_plan(plan, run_id, sent_at, now)?;
        self.arrivals.note(plan.computed_at, now);
        let applied_now = outcome.applied_now.map(|applied| ArrivalRecord {
            arrived_at: now,
            current_k: applied.current_step,
            computed_at: plan.computed_at,
            plan_step: applied.plan_step,
            tau_ca: self.core.tau_ca(),
            applied: self.core.last_applied().to_vec(),
        });
        Ok(Handled::Plan {
            computed_at: plan.computed_at,
            outcome,
            applied_now,
        })
    }

    /// Handles a command received or given at `now` (reference time). A command the core
    /// refuses is still a record (`accepted = false`, counted in the core's
    /// `commands-refused`); only a `Start` with another period than the run's is dropped.
    pub fn handle_command(
        &mut self,
        now: RefTime,
        command: Command,
    ) -> Result<EventRecord, DropReason> {
        self.apply_command(now, command).map(|(event, _)| event)
    }

    /// As [`ActuatorNode::handle_command`], with the core's reason when it refused the
    /// command (the event is then not accepted).
    fn apply_command(
        &mut self,
        now: RefTime,
        command: Command,
    ) -> Result<(EventRecord, Option<String>), DropReason> {
        if let Command::Start { period, .. } = command
            && period != self.period
        {
            self.counters.starts_refused += 1;
            tracing::warn!(?period, expected = ?self.period, "Start with another period refused");
            return Err(DropReason::StartPeriod {
                got: period,
                want: self.period,
            });
        }
        let (accepted, state, apply_now, refusal) = match self.core.handle_command(command, now) {
            Ok(outcome) => {
                tracing::info!(
                    command = command.name(),
                    state = outcome.state.name(),
                    "Command"
                );
                (true, outcome.state, outcome.apply_now, None)
            }
            Err(error) => {
                tracing::warn!(%error, command = command.name(), "Command refused");
                (false, self.core.state(), None, Some(error.to_string()))
            }
        };
        let event = EventRecord {
            received_at: now,
            command,
            accepted,
            state,
            apply_now,
        };
        Ok((event, refusal))
    }

    /// The acknowledgement of the run-control command [`ActuatorNode::handle_datagram`] took
    /// last (applied or refused), encoded into `out` for the supervisor and stamped `now`:
    /// `out[..len]` goes to the address the command came from. `None` when none is waiting.
    /// Call it after every datagram; an acknowledgement not polled is replaced by the next.
    pub fn poll_run_control_ack(
        &mut self,
        now: RefTime,
        out: &mut [u8],
    ) -> Option<Result<usize, EncodeError>> {
        let ack = self.run_control_ack.take()?;
        Some(
            self.codec
                .encode_to(&Message::RunControlAck(ack), node_id::SUPERVISOR, now, out)
                .map(<[u8]>::len),
        )
    }

    /// Runs tick `k` at `now` (reference time): the engine writes the returned record's
    /// `applied` to the DAQ, then polls the tick's report ([`ActuatorNode::poll_report`]).
    pub fn handle_tick(&mut self, k: u64, now: RefTime) -> &TickRecord {
        let out = self.core.handle_tick(k, now);
        self.report = Some(Message::ActuatorReport(self.core.report(&out)));
        self.record = TickRecord {
            k: out.k,
            now,
            plan_arrived_at: out.plan_computed_at.and_then(|c| self.arrivals.of(c)),
            applied: out.applied,
            source: out.source,
            state: out.state,
            plan_computed_at: out.plan_computed_at,
            tau_ca: out.tau_ca,
            buffer_depth: out.buffer_depth,
            steps_covered: out.steps_covered,
        };
        &self.record
    }

    /// The last tick's `ActuatorReport`, encoded into `out` (give it at least
    /// [`ncs_protocol::BUFFER_LEN`] bytes) with its header stamped `now`, when the tick's DAQ
    /// write has returned. Once per tick: a second poll gives [`ReportOutcome::NoTick`].
    pub fn poll_report(&mut self, now: RefTime, out: &mut [u8]) -> ReportOutcome {
        let Some(report) = self.report.take() else {
            return ReportOutcome::NoTick;
        };
        match self.codec.encode(&report, now, out) {
            Ok(bytes) => {
                self.counters.reports += 1;
                ReportOutcome::Send { len: bytes.len() }
            }
            Err(error) => {
                self.counters.report_encode_errors += 1;
                tracing::warn!(%error, k = self.record.k, "Could not encode report");
                ReportOutcome::EncodeFailed(error)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use ncs_protocol::wire::MessageKind;
    use ncs_protocol::{AppliedSource, BUFFER_LEN, ControlSequence, Key, RunControl, SensorSample};

    use super::*;
    use crate::command::SafeReason;
    use crate::config::ApplyMode;

    const RUN: u32 = 7;
    const KEY: [u8; 32] = [9; 32];
    const H: TimeDelta = TimeDelta::from_millis(10);

    fn ms(v: i64) -> RefTime {
        RefTime::from_nanos(v * 1_000_000)
    }

    /// Node `node`'s codec; the actuator (4) sends its reports to the controller (3).
    fn codec(node: u16) -> CodecConfig {
        CodecConfig::new(node, RUN)
            .with_key(Key::from_bytes(KEY))
            .sending(MessageKind::ActuatorReport, 3)
    }

    fn config(apply: ApplyMode) -> ActuatorConfig {
        ActuatorConfig {
            inputs: 1,
            safe_input: vec![-1.0],
            watchdog_ms: 1e6,
            apply,
            ..ActuatorConfig::default()
        }
    }

    /// A node started at epoch 0, and the controller's codec to send to it.
    fn started(apply: ApplyMode) -> (ActuatorNode, Codec) {
        let mut node = ActuatorNode::new(config(apply), codec(4), H).unwrap();
        let start = node
            .handle_command(
                ms(0),
                Command::Start {
                    epoch: ms(0),
                    period: H,
                },
            )
            .unwrap();
        assert!(start.accepted);
        (node, Codec::new(codec(3)))
    }

    /// Encodes `message` with `codec`, to the actuator (node 4).
    fn encode(codec: &mut Codec, message: Message, at: RefTime) -> Vec<u8> {
        let mut buf = [0u8; BUFFER_LEN];
        codec.encode_to(&message, 4, at, &mut buf).unwrap().to_vec()
    }

    fn plan(computed_at: u64, values: &[f64]) -> Message {
        let steps: Vec<&[f64]> = values.chunks(1).collect();
        Message::ControlSequence(ControlSequence::from_steps(
            computed_at,
            computed_at,
            &steps,
        ))
    }

    #[test]
    fn a_plan_datagram_is_buffered_and_applied_at_its_ticks() {
        let (mut node, mut controller) = started(ApplyMode::OnTick);
        let bytes = encode(&mut controller, plan(1, &[5.0, 6.0, 7.0]), ms(10));
        let handled = node.handle_datagram(ms(13), &bytes).unwrap();
        let Handled::Plan {
            computed_at,
            outcome,
            applied_now,
        } = &handled
        else {
            panic!("not a plan: {handled:?}");
        };
        assert_eq!(
            (*computed_at, outcome.fresh, outcome.slots.written),
            (1, true, 3)
        );
        assert_eq!(*applied_now, None, "on-tick: nothing applied at once");
        assert_eq!(handled.write_now(), None);
        let _ = node.handle_tick(0, ms(0));
        let tick = node.handle_tick(1, ms(20));
        assert_eq!(tick.applied, vec![5.0]);
        assert_eq!(tick.source, InputSource::FreshSlot);
        assert_eq!(tick.plan_computed_at, Some(1));
        assert_eq!(
            tick.plan_arrived_at,
            Some(ms(13)),
            "the arrival it remembers"
        );
        assert_eq!(tick.tau_ca, Some(TimeDelta::from_millis(3)));
        assert_eq!(tick.rx_to_write(ms(21)), Some(TimeDelta::from_millis(8)));
        assert_eq!(node.core().counters().plans_accepted, 1);
        assert_eq!(node.decode_counters().accepted, 1);
    }

    #[test]
    fn forged_malformed_and_foreign_datagrams_are_counted_and_dropped() {
        let (mut node, mut controller) = started(ApplyMode::OnTick);
        let genuine = encode(&mut controller, plan(0, &[5.0]), ms(0));
        // A forged tag: the last byte flipped.
        let mut forged = genuine.clone();
        *forged.last_mut().unwrap() ^= 0x55;
        assert!(matches!(
            node.handle_datagram(ms(1), &forged),
            Err(DropReason::Decode(DecodeError::BadTag))
        ));
        // Without a tag, from a sender with another key, garbage, and nothing at all.
        let mut unkeyed = Codec::new(CodecConfig::new(3, RUN));
        let untagged = encode(&mut unkeyed, plan(0, &[5.0]), ms(0));
        let mut other_key = Codec::new(CodecConfig::new(3, RUN).with_key(Key::from_bytes([1; 32])));
        let wrong_key = encode(&mut other_key, plan(0, &[5.0]), ms(0));
        for bytes in [&untagged[..], &wrong_key, &[0xff; 40], &[]] {
            assert!(matches!(
                node.handle_datagram(ms(1), bytes),
                Err(DropReason::Decode(_))
            ));
        }
        // A valid packet of a kind the actuator does not take.
        let sample = Message::SensorSample(SensorSample {
            k: 0,
            sampled_at: ms(0),
            outputs: vec![1.0],
            actuator: None,
        });
        let sample = encode(&mut controller, sample, ms(0));
        assert_eq!(
            node.handle_datagram(ms(1), &sample),
            Err(DropReason::UnexpectedKind(MessageKind::SensorSample))
        );
        // A genuine plan of another width: refused by the core, counted there.
        let wide = Message::ControlSequence(ControlSequence::from_steps(0, 0, &[&[1.0, 2.0]]));
        let wide = encode(&mut controller, wide, ms(0));
        assert!(matches!(
            node.handle_datagram(ms(1), &wide),
            Err(DropReason::Plan(PlanError::Shape { .. }))
        ));
        let counters = *node.counters();
        assert_eq!(
            (
                counters.datagrams,
                counters.decode_dropped,
                counters.unexpected_kind
            ),
            (7, 5, 1)
        );
        let decode = node.decode_counters();
        assert_eq!((decode.bad_tag, decode.missing_tag), (2, 1), "{decode:?}");
        assert_eq!(node.core().counters().plans_bad_shape, 1);
        assert_eq!(node.core().counters().plans_received, 1);
        // Nothing refused reached the buffer: the tick applies the hold fallback.
        let tick = node.handle_tick(0, ms(0));
        assert_eq!(tick.source, InputSource::Hold);
        assert_eq!(tick.applied, vec![-1.0]);
        // The genuine packet still decodes: the forgeries did not poison the replay window.
        assert!(node.handle_datagram(ms(2), &genuine).is_ok());
    }

    #[test]
    fn a_tick_gives_a_report_that_decodes_to_what_was_applied() {
        let (mut node, mut controller) = started(ApplyMode::OnTick);
        let bytes = encode(&mut controller, plan(0, &[2.5, 3.5]), ms(0));
        let _ = node.handle_datagram(ms(4), &bytes).unwrap();
        let mut out = [0u8; BUFFER_LEN];
        assert_eq!(node.poll_report(ms(4), &mut out), ReportOutcome::NoTick);
        let tick = node.handle_tick(0, ms(0)).clone();
        let ReportOutcome::Send { len } = node.poll_report(ms(1), &mut out) else {
            panic!("no report");
        };
        assert_eq!(
            node.poll_report(ms(1), &mut out),
            ReportOutcome::NoTick,
            "once per tick"
        );
        let received = controller.decode(&out[..len], ms(2)).unwrap();
        assert_eq!(received.header.timestamp, ms(1), "stamped when polled");
        assert_eq!(received.header.sender, 4);
        let Message::ActuatorReport(report) = received.message else {
            panic!("not a report");
        };
        assert_eq!(report.step, 0);
        assert_eq!(report.applied, tick.applied);
        assert_eq!(report.applied, vec![2.5]);
        assert_eq!(report.source, AppliedSource::FreshSlot);
        assert_eq!(report.newest_plan, Some(0));
        assert_eq!(report.tau_ca, Some(TimeDelta::from_millis(4)));
        assert_eq!(report.buffer_depth, 1);
        assert_eq!(report.counters.plans_received, 1);
        assert_eq!(report.counters.slots_missed, 0);
        assert_eq!(node.counters().reports, 1);
    }

    #[test]
    fn an_emergency_stop_datagram_brings_the_safe_input_at_once() {
        let (mut node, mut controller) = started(ApplyMode::OnTick);
        let bytes = encode(&mut controller, plan(0, &[5.0, 5.0, 5.0]), ms(0));
        let _ = node.handle_datagram(ms(1), &bytes).unwrap();
        let _ = node.handle_tick(0, ms(0));
        assert_eq!(node.last_applied(), &[5.0]);
        let stop = encode(&mut controller, RunControl::EmergencyStop.into(), ms(5));
        let handled = node.handle_datagram(ms(5), &stop).unwrap();
        assert_eq!(
            handled.write_now(),
            Some(&[-1.0][..]),
            "the safe input, now"
        );
        let Handled::Command(event) = handled else {
            panic!("not a command");
        };
        assert_eq!(event.command, Command::EmergencyStop);
        assert!(event.accepted);
        assert_eq!(event.received_at, ms(5));
        assert_eq!(event.state, ActuatorState::Safe(SafeReason::EmergencyStop));
        // Latched: the next tick applies the safe input although the buffer had step 1.
        let tick = node.handle_tick(1, ms(10));
        assert_eq!(
            (tick.source, tick.applied.clone()),
            (InputSource::Safe, vec![-1.0])
        );
        // A refused command is a record too; a Start of another period is dropped.
        let hold = encode(&mut controller, RunControl::Hold.into(), ms(11));
        let Ok(Handled::Command(hold)) = node.handle_datagram(ms(11), &hold) else {
            panic!("hold not traced");
        };
        assert!(!hold.accepted);
        let start = RunControl::Start {
            epoch: ms(0),
            period: TimeDelta::from_millis(20),
        };
        let start = encode(&mut controller, start.into(), ms(12));
        assert!(matches!(
            node.handle_datagram(ms(12), &start),
            Err(DropReason::StartPeriod { .. })
        ));
        assert_eq!(node.counters().starts_refused, 1);
        // Every command is acknowledged to the supervisor: the refused Start with the reason
        // and the latched state, the sequence number of the copy answered.
        let mut out = [0u8; BUFFER_LEN];
        let len = node
            .poll_run_control_ack(ms(12), &mut out)
            .unwrap()
            .unwrap();
        assert!(
            node.poll_run_control_ack(ms(12), &mut out).is_none(),
            "one per copy"
        );
        let (header, message) =
            ncs_protocol::decode_packet(&out[..len], Some(&Key::from_bytes(KEY))).unwrap();
        assert_eq!(
            (header.sender, header.destination),
            (4, ncs_protocol::node_id::SUPERVISOR)
        );
        let Message::RunControlAck(ack) = message else {
            panic!("not a run-control ack: {message:?}");
        };
        let start_seq = ncs_protocol::wire::Header::parse(
            &ncs_protocol::wire::Packet::new_checked(&start[..]).unwrap(),
        )
        .unwrap()
        .seq;
        assert_eq!(ack.seq, start_seq);
        assert_eq!(ack.state, ncs_protocol::NodeRunState::EmergencyStopped);
        let CommandOutcome::Refused { reason } = &ack.outcome else {
            panic!("applied: {ack:?}");
        };
        assert!(reason.contains("period"), "{reason}");
        let snapshot = node.snapshot();
        assert_eq!(snapshot.core.emergency_stops, 1);
        assert_eq!(snapshot.core.commands_refused, 1);
        assert_eq!(snapshot.epoch, Some(ms(0)));
        assert_eq!(
            (snapshot.node_id, snapshot.run_id, snapshot.period),
            (4, RUN, H)
        );
    }

    #[test]
    fn on_arrival_a_newest_plan_brings_its_input_and_its_arrival_record() {
        let (mut node, mut controller) = started(ApplyMode::OnArrival);
        let _ = node.handle_tick(0, ms(0));
        let bytes = encode(&mut controller, plan(0, &[0.5]), ms(0));
        let handled = node.handle_datagram(ms(7), &bytes).unwrap();
        assert_eq!(handled.write_now(), Some(&[0.5][..]));
        let Handled::Plan {
            applied_now: Some(arrival),
            ..
        } = handled
        else {
            panic!("not applied on arrival");
        };
        assert_eq!(
            arrival,
            ArrivalRecord {
                arrived_at: ms(7),
                current_k: Some(0),
                computed_at: 0,
                plan_step: 0,
                tau_ca: Some(TimeDelta::from_millis(7)),
                applied: vec![0.5],
            }
        );
        // A duplicate of it (same `computed_at`, a new packet) is not newest: never applied
        // at once.
        let bytes = encode(&mut controller, plan(0, &[0.5]), ms(0));
        let again = node.handle_datagram(ms(8), &bytes).unwrap();
        assert_eq!(again.write_now(), None);
    }
}
