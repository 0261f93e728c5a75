//! The controller node's sans-IO core: datagrams in, control-sequence datagrams out.
//!
//! [`ControllerNode`] is the one piece of code both engines drive: the real-time daemon
//! ([`crate::daemon`]) with kernel receive stamps and a ticker, and the virtual-time testbed
//! with simulated clocks. It owns the strategy and the node's protocol [`Codec`], and
//! translates between them:
//!
//! - [`ControllerNode::handle_datagram`]`(now, bytes)`: a received datagram, stamped with its
//!   arrival in reference time. Sensor samples go to the strategy (`y(k)`), actuator reports
//!   too (what was applied at a step, and the newest measured `tau_ca`), run-control commands
//!   change the run state, supervisory commands (a parameter, the control mode, the law, the
//!   set-points, a re-arm; [`crate::command`]) are applied or refused and acknowledged
//!   ([`ControllerNode::poll_command_ack`] gives the acknowledgement to send back), and so
//!   is run control ([`ControllerNode::poll_run_control_ack`]: the command, the state after
//!   it, or the refusal). Everything
//!   refused is counted by cause and returned as a [`DropReason`]; nothing refused changes the
//!   strategy's state.
//! - [`ControllerNode::handle_tick`]`(k, now, out)`: tick `k` at `now`; writes the encoded
//!   `ControlSequence` into `out` when there is one to send ([`TickOutcome::Send`]) and fills
//!   the per-tick [`TickRecord`] for the trace.
//!
//! ```
//! use controller_node::{ControllerConfig, ControllerNode, TickOutcome};
//! use ncs_protocol::{CodecConfig, time::{RefTime, TimeDelta}};
//!
//! let h = TimeDelta::from_millis(10);
//! let mut node = ControllerNode::new(&ControllerConfig::default(), CodecConfig::new(3, 7), h)
//!     .unwrap();
//! node.start(RefTime::from_nanos(0)).unwrap();
//! let mut out = [0u8; ncs_protocol::BUFFER_LEN];
//! // ... node.handle_datagram(arrival, bytes) for every datagram received ...
//! match node.handle_tick(0, RefTime::from_nanos(0), &mut out) {
//!     TickOutcome::Send { len, steps } => { /* send out[..len] to the actuator */ }
//!     TickOutcome::Silent(why) => { /* nothing to send; counted */ }
//! }
//! ```
//!
//! The running law is a [`ControlLaw`] trait object ([`ControllerNode::law`],
//! [`ControllerNode::law_mut`] to read and tune its parameters). The operator's set-points
//! (`set-reference`) are kept by the node for the rest of the run and handed to every law
//! switched in, so a switch does not bring the configured reference back. A `[[controller.switch]]`
//! schedule replaces it at the scheduled ticks with a law built at construction, handing the
//! loop's history over and rate-limiting the first plans of the new law ([`crate::switch`]);
//! both engines pass the same tick indices, so they switch at the same tick.
//!
//! The hot path allocates nothing (a switch allocates its hand-over once): the plan, the outgoing message and the record are buffers
//! sized once at construction (the codec's decoder allocates the few bytes of a received
//! message's value list, bounded by the protocol's limits).
//!
//! Run states follow the actuator's (`actuator-node`'s `command` module): `Start` from idle or
//! stopped begins ticking (new laws and the switch schedule from its start if the old one has
//! run, so a new run starts from empty histories); `Hold` and `EmergencyStop` stop the sending (the actuator refuses plans
//! then anyway) until `Resume`, while the strategy keeps running on the samples and on the
//! reports of the held or safe input, so its histories stay whole (a PID's integrator, which
//! would wind up meanwhile, is reset on `Resume`); `Stop` ends the run. The thesis's `Hold` also
//! freezes the reference; ncs-control's cores evaluate the reference at the tick index and
//! offer no way to freeze it, so after `Resume` the reference continues where time has moved
//! it to.

use std::collections::VecDeque;

use ncs_control::horizon::delay_steps;
use ncs_control::law::{ControlLaw, SampleError, SentPlan};
use ncs_control::reference::Reference;
use ncs_protocol::messages::MAX_CONTROL_MODE;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    Codec, CodecConfig, Command, CommandAck, CommandAction, CommandOutcome, ControlSequence,
    DecodeError, DropCounters, EncodeError, Message, RunControl, RunControlAck, SensorSample,
    SeqNum, node_id,
};
use serde::Serialize;

use crate::command::{CommandLog, PENDING_ACKS, acknowledgement, permitted_from, strategy_named};
use crate::config::{ConfigError, ControllerConfig, StrategyKind};
use crate::record::TickRecord;
pub use crate::run_state::RunState;
use crate::servo_state::ServoStateWindow;
use crate::strategy::{NoPlan, RunLaws, ScheduledSwitch, StrategyCounters};
use crate::switch::HandOverLimiter;
use ncs_supervisor::law::SupervisionSite;

/// Why a received datagram was dropped. Each is counted ([`ControllerNode::counters`], and the
/// codec's [`DropCounters`] for decode errors).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DropReason {
    /// Malformed, unauthenticated, of another run, stale or from the future (header stamp
    /// beyond the freshness bound), replayed or duplicated (same sequence number).
    #[error("refused by the codec: {0}")]
    Decode(#[from] DecodeError),
    /// The strategy refused the sample: wrong width, non-finite, from the future, duplicated
    /// (same `k`), older than the history.
    #[error("sensor sample refused: {0}")]
    Sample(SampleError),
    /// Fewer outputs than the strategy uses.
    #[error("sensor sample has {got} outputs, the controller uses the first {want}")]
    TooFewOutputs {
        /// Outputs in the sample.
        got: usize,
        /// Outputs used.
        want: usize,
    },
    /// The strategy refused the actuator report.
    #[error("actuator report refused: {0}")]
    Report(SampleError),
    /// A valid packet of a kind the controller does not take.
    #[error("unexpected {0:?} packet")]
    UnexpectedKind(MessageKind),
    /// A run-control command that does not apply in this state.
    #[error("{command} refused: {reason}")]
    CommandRefused {
        /// The command.
        command: &'static str,
        /// Why.
        reason: &'static str,
    },
}

/// What an accepted datagram did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Handled {
    /// A sensor sample `y(k)` was taken.
    Sample {
        /// Its index.
        k: u64,
    },
    /// An actuator report was taken.
    Report {
        /// The step it reports.
        step: u64,
    },
    /// A supervisory command was handled: applied or refused, with its acknowledgement
    /// waiting in [`ControllerNode::poll_command_ack`].
    Supervisory {
        /// The command's id.
        id: u32,
        /// Whether it is (or, for a repeat, was) applied.
        applied: bool,
        /// A retransmission of a command already handled: answered again, not applied again.
        repeated: bool,
    },
    /// A run-control command was applied; the state is now `state`.
    Command {
        /// The command.
        command: RunControl,
        /// The state after it.
        state: RunState,
    },
}

/// Why a tick sent nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Silence {
    /// Before `Start` or after `Stop`.
    NotRunning,
    /// `Hold` or `EmergencyStop` in force.
    Suspended,
    /// The strategy produced no plan.
    NoPlan(NoPlan),
    /// The plan could not be encoded (a non-finite value reached the codec, or a plan longer
    /// than one packet).
    Encode(EncodeError),
}

impl Silence {
    /// Trace keyword.
    pub fn name(self) -> &'static str {
        match self {
            Silence::NotRunning => "not-running",
            Silence::Suspended => "suspended",
            Silence::NoPlan(no_plan) => no_plan.name(),
            Silence::Encode(_) => "encode-failed",
        }
    }
}

/// The result of a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use = "a plan to send is in the output buffer"]
pub enum TickOutcome {
    /// Send `out[..len]` to the actuator: a `ControlSequence` of `steps` steps from `k`.
    Send {
        /// Datagram length.
        len: usize,
        /// Steps in the plan (`Hu + 1` for `gpc-ncs`, 1 for the baselines).
        steps: usize,
    },
    /// Nothing to send.
    Silent(Silence),
}

/// Event counters of the node (serde snapshot for the stats file).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct NodeCounters {
    /// Datagrams handed to the node.
    pub datagrams: u64,
    /// Refused by the codec (by cause in the codec's counters).
    pub decode_dropped: u64,
    /// Sensor samples taken.
    pub samples: u64,
    /// Samples refused: wrong width or too few outputs.
    pub samples_bad_width: u64,
    /// Samples refused: non-finite value.
    pub samples_non_finite: u64,
    /// Samples refused: index in the future.
    pub samples_future: u64,
    /// Samples refused: index already measured.
    pub samples_duplicate: u64,
    /// Samples refused: older than the history.
    pub samples_stale: u64,
    /// Actuator reports taken.
    pub reports: u64,
    /// Actuator reports refused (any cause).
    pub reports_dropped: u64,
    /// Run-control commands applied.
    pub commands: u64,
    /// Run-control commands refused.
    pub commands_refused: u64,
    /// Valid packets of another kind.
    pub unexpected_kind: u64,
    /// Ticks handed to the node.
    pub ticks: u64,
    /// Control sequences produced.
    pub plans: u64,
    /// Ticks before `Start` or after `Stop`.
    pub ticks_not_running: u64,
    /// Ticks during `Hold` or `EmergencyStop`.
    pub ticks_suspended: u64,
    /// Ticks whose index did not increase.
    pub ticks_not_monotonic: u64,
    /// Ticks with too many samples missing.
    pub ticks_sensor_link_failed: u64,
    /// Ticks where the solver failed.
    pub ticks_solver_failed: u64,
    /// Ticks whose result was non-finite.
    pub ticks_non_finite: u64,
    /// Ticks before any measurement (`pid`).
    pub ticks_no_measurement: u64,
    /// Ticks whose plan could not be encoded.
    pub ticks_encode_failed: u64,
    /// Plan values cut to `input-limit`.
    pub values_clamped: u64,
    /// Samples and reports kept for the next tick because the core's last tick was behind
    /// real time (counted again, as taken or dropped, when delivered).
    pub deferred: u64,
    /// Deferred items dropped because too many were waiting.
    pub deferred_overflow: u64,
    /// Control-law switches of the schedule applied (`[[controller.switch]]`).
    pub law_switches: u64,
    /// Plan values cut by the hand-over rate limit after a switch.
    pub values_rate_limited: u64,
    /// Supervisory commands applied (first copies).
    pub supervisory_applied: u64,
    /// Supervisory commands refused (first copies).
    pub supervisory_refused: u64,
    /// Retransmitted copies of commands already handled, answered again.
    pub supervisory_repeated: u64,
    /// Supervisory commands refused because their sender may not send them (the supervisor
    /// node sends gain sets and `mrfc[i]` only); counted in `supervisory-refused` too.
    pub supervisory_not_permitted: u64,
    /// Acknowledgements dropped because too many were waiting to be sent.
    pub acks_dropped: u64,
    /// Servo-state datagrams encoded for the supervisor node.
    pub servo_states: u64,
    /// Servo-state datagrams that could not be encoded (a non-finite value).
    pub servo_states_failed: u64,
}

/// Everything observable about the node (serde snapshot).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct NodeSnapshot {
    /// The strategy running (after any switches so far).
    pub strategy: StrategyKind,
    /// The run state.
    pub state: RunState,
    /// The node's counters.
    pub node: NodeCounters,
    /// The codec's counters (accepted and dropped by cause).
    pub decode: DropCounters,
    /// The running law's counters.
    pub core: StrategyCounters,
}

/// Why a switch asked for during the run ([`crate::ControllerNode::switch_law`]) was refused;
/// the running law stays.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SwitchError {
    /// That law is the one running (or the one a pending switch starts).
    #[error("{0:?} is already running")]
    SameStrategy(StrategyKind),
    /// The law's own section does not build.
    #[error("cannot build {strategy:?} from its section")]
    Build {
        /// The law asked for.
        strategy: StrategyKind,
        /// Why.
        #[source]
        source: Box<ConfigError>,
    },
    /// The law drives another number of outputs or inputs than the running one.
    #[error("{strategy:?} uses {p} outputs and {m} inputs, the running law {want_p} and {want_m}")]
    Shape {
        /// The law asked for.
        strategy: StrategyKind,
        /// Its outputs.
        p: usize,
        /// Its inputs.
        m: usize,
        /// The running law's outputs.
        want_p: usize,
        /// The running law's inputs.
        want_m: usize,
    },
}

/// The controller node core. See the module docs.
#[derive(Debug)]
pub struct ControllerNode {
    config: ControllerConfig,
    period: TimeDelta,
    law: Box<dyn ControlLaw>,
    active: StrategyKind,
    switches: Vec<ScheduledSwitch>,
    next_switch: usize,
    plan: Vec<f64>,
    limiter: HandOverLimiter,
    law_has_run: bool,
    limits: Vec<f64>,
    references: Vec<Reference>,
    codec: Codec,
    state: RunState,
    resume_to: RunState,
    epoch: Option<RefTime>,
    newest_sample: Option<(u64, RefTime)>,
    newest_outputs: Vec<f64>,
    newest_report: Option<u64>,
    tau_ca: Option<TimeDelta>,
    outgoing: Message,
    record: TickRecord,
    counters: NodeCounters,
    actuator_view: Option<ActuatorView>,
    logged: u16,
    deferred: VecDeque<Deferred>,
    last_tick: Option<u64>,
    command_log: CommandLog,
    pending_acks: VecDeque<(u16, CommandAck)>,
    servo_state: Option<ServoStateWindow>,
    run_control_ack: Option<RunControlAck>,
    /// The operator's set-points (`set-reference`) in force this run, handed to every law
    /// switched in.
    set_points: Option<Vec<f64>>,
}

/// What the newest actuator report said of the plans (for the telemetry's plan losses).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActuatorView {
    /// `computed_at` of the newest plan the actuator had received.
    pub newest_plan: Option<u64>,
    /// Plans the actuator had accepted.
    pub plans_received: u64,
}

/// Most samples and reports kept for a core whose tick is late (a few periods' worth).
const MAX_DEFERRED: usize = 64;

/// A sample or report whose step has begun in real time but is past the core's last tick + 1
/// (the tick thread was late, e.g. a VM stall): kept for the core's next tick.
#[derive(Debug)]
enum Deferred {
    Sample {
        k: u64,
        stamp: RefTime,
        outputs: Vec<f64>,
    },
    Report {
        step: u64,
        applied: Vec<f64>,
        tau_ca: Option<TimeDelta>,
    },
}

impl ControllerNode {
    /// A node running `config` with control period `period`, speaking the protocol as `codec`
    /// says (node id, run id, key). Fails with the first configuration problem.
    pub fn new(
        config: &ControllerConfig,
        codec: CodecConfig,
        period: TimeDelta,
    ) -> Result<Self, ConfigError> {
        let RunLaws {
            first,
            limits,
            rates,
            switches,
        } = config.build(period)?;
        let (p, m) = (first.outputs(), first.inputs());
        let references = config.reference.build(p, period)?;
        let max_values = switches
            .iter()
            .map(|s| s.law.max_plan_steps())
            .chain([first.max_plan_steps()])
            .max()
            .unwrap_or(1)
            * m;
        let outgoing = Message::ControlSequence(ControlSequence {
            computed_at: 0,
            first_step: 0,
            // Checked against the protocol's bound (8) when the config was built.
            inputs_per_step: u8::try_from(m).unwrap_or(u8::MAX),
            inputs: Vec::with_capacity(max_values),
        });
        Ok(ControllerNode {
            config: config.clone(),
            period,
            law: first,
            active: config.strategy,
            switches,
            next_switch: 0,
            plan: Vec::with_capacity(max_values),
            limiter: HandOverLimiter::new(rates, max_values),
            law_has_run: false,
            limits,
            references,
            codec: Codec::new(codec),
            state: RunState::Idle,
            resume_to: RunState::Idle,
            epoch: None,
            newest_sample: None,
            newest_outputs: vec![0.0; p],
            newest_report: None,
            tau_ca: None,
            outgoing,
            record: TickRecord::new(p, m),
            counters: NodeCounters::default(),
            actuator_view: None,
            logged: 0,
            deferred: VecDeque::with_capacity(MAX_DEFERRED),
            last_tick: None,
            command_log: CommandLog::default(),
            pending_acks: VecDeque::with_capacity(PENDING_ACKS),
            servo_state: (config.strategy == StrategyKind::Servo
                && config.servo.supervision == SupervisionSite::Remote)
                .then(|| ServoStateWindow::new(config.servo.channels)),
            run_control_ack: None,
            set_points: None,
        })
    }

    /// Outputs used (`p`): the first `p` values of each sensor sample.
    pub fn outputs(&self) -> usize {
        self.law.outputs()
    }

    /// Inputs per step (`m`).
    pub fn inputs(&self) -> usize {
        self.law.inputs()
    }

    /// The strategy running now (the configured one until the first switch).
    pub fn strategy(&self) -> StrategyKind {
        self.active
    }

    /// The running law, to read its parameters and state.
    pub fn law(&self) -> &dyn ControlLaw {
        self.law.as_ref()
    }

    /// The running law, to change its parameters
    /// ([`ControlLaw::set_parameter`]; checked, applied from the next tick).
    pub fn law_mut(&mut self) -> &mut dyn ControlLaw {
        self.law.as_mut()
    }

    /// The control period.
    pub fn period(&self) -> TimeDelta {
        self.period
    }

    /// The run state.
    pub fn state(&self) -> RunState {
        self.state
    }

    /// The epoch of the run, once started.
    pub fn epoch(&self) -> Option<RefTime> {
        self.epoch
    }

    /// The newest `tau_ca` the actuator reported.
    pub fn tau_ca(&self) -> Option<TimeDelta> {
        self.tau_ca
    }

    /// What the newest actuator report (sent to this node, not relayed by the sensor) said
    /// of the plans it received.
    pub fn actuator_view(&self) -> Option<ActuatorView> {
        self.actuator_view
    }

    /// The node's counters.
    pub fn counters(&self) -> &NodeCounters {
        &self.counters
    }

    /// The codec's counters.
    pub fn decode_counters(&self) -> &DropCounters {
        self.codec.counters()
    }

    /// Everything observable, as one serde value.
    pub fn snapshot(&self) -> NodeSnapshot {
        NodeSnapshot {
            strategy: self.active,
            state: self.state,
            node: self.counters,
            decode: *self.codec.counters(),
            core: self.law.counters(),
        }
    }

    /// The record of the last tick (see [`TickRecord`]); the shell fills in the compute time.
    pub fn record(&self) -> &TickRecord {
        &self.record
    }

    /// The record of the last tick, to fill in what only the shell knows.
    pub fn record_mut(&mut self) -> &mut TickRecord {
        &mut self.record
    }

    /// Starts the run with tick `k` due at `epoch + k h`: what a `Start { epoch, period }`
    /// with this node's period does (the daemon calls it directly when the epoch comes from
    /// its configuration).
    pub fn start(&mut self, epoch: RefTime) -> Result<RunState, DropReason> {
        let refused = |reason| DropReason::CommandRefused {
            command: "start",
            reason,
        };
        match self.state {
            RunState::Idle | RunState::Stopped => {
                if self.law_has_run {
                    // A new run: fresh histories (tick indices restart from the new epoch) and
                    // the switch schedule from its start.
                    let laws = self
                        .config
                        .build(self.period)
                        .map_err(|_| refused("the configuration no longer builds"))?;
                    self.law = laws.first;
                    self.switches = laws.switches;
                    self.next_switch = 0;
                    self.active = self.config.strategy;
                    self.limiter.reset();
                    self.law_has_run = false;
                    self.newest_sample = None;
                    self.newest_report = None;
                    self.tau_ca = None;
                    self.deferred.clear();
                    self.last_tick = None;
                    self.set_points = None;
                    self.references = self
                        .config
                        .reference
                        .build(self.law.outputs(), self.period)
                        .map_err(|_| refused("the configuration no longer builds"))?;
                }
                self.epoch = Some(epoch);
                self.state = RunState::Running;
                Ok(self.state)
            }
            RunState::Running | RunState::Holding if self.epoch == Some(epoch) => Ok(self.state),
            RunState::Running | RunState::Holding => {
                Err(refused("already running with another epoch (stop first)"))
            }
            RunState::EmergencyStopped => Err(refused("emergency stop in force (resume first)")),
        }
    }

    /// Handles one received datagram that arrived at `now` (reference time). See the module
    /// docs; every refusal is counted.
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
            Message::SensorSample(sample) => {
                // A report the sensor relays (`[actuator] report-to = "sensor"`) is taken
                // first, as a report of its own: what was applied before the sample's step.
                if let Some(report) = &sample.actuator {
                    let _ = self.on_report(now, report.step, &report.applied, report.tau_ca);
                }
                self.handle_sample(now, &sample)
            }
            Message::ActuatorReport(report) => {
                self.actuator_view = Some(ActuatorView {
                    newest_plan: report.newest_plan,
                    plans_received: report.counters.plans_received,
                });
                self.on_report(now, report.step, &report.applied, report.tau_ca)
            }
            Message::RunControl(command) => self.on_run_control(received.header.seq, command),
            Message::Command(command) => {
                Ok(self.handle_command(now, received.header.sender, command))
            }
            other => {
                self.counters.unexpected_kind += 1;
                Err(DropReason::UnexpectedKind(other.kind()))
            }
        }
    }

    /// The next acknowledgement to send, encoded into `out` (at least
    /// [`ncs_protocol::BUFFER_LEN`] bytes) for the command's sender (the web service or the
    /// supervisor node) and stamped `now`: `out[..len]` goes to the address the command came
    /// from. `None` when none is waiting. Call it after every datagram
    /// [`ControllerNode::handle_datagram`] took.
    pub fn poll_command_ack(
        &mut self,
        now: RefTime,
        out: &mut [u8],
    ) -> Option<Result<usize, EncodeError>> {
        let (to, ack) = self.pending_acks.pop_front()?;
        Some(
            self.codec
                .encode_to(&Message::CommandAck(ack), to, now, out)
                .map(<[u8]>::len),
        )
    }

    /// The servo's recent ticks for the supervisor node, encoded into `out` (at least
    /// [`ncs_protocol::BUFFER_LEN`] bytes) and stamped `now`, when a datagram is due
    /// ([`crate::servo_state`]; only with `[controller.servo] supervision = "remote"`).
    /// Call it after every tick.
    pub fn poll_servo_state(
        &mut self,
        now: RefTime,
        out: &mut [u8],
    ) -> Option<Result<usize, EncodeError>> {
        let message = self.servo_state.as_mut()?.take_due()?;
        let encoded = self
            .codec
            .encode_to(message, node_id::SUPERVISION, now, out)
            .map(<[u8]>::len);
        match encoded {
            Ok(_) => self.counters.servo_states += 1,
            Err(_) => self.counters.servo_states_failed += 1,
        }
        Some(encoded)
    }

    /// The acknowledgement of the run-control command [`ControllerNode::handle_datagram`] took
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

    /// A supervisory command (see [`crate::command`]): a repeat is answered with the stored
    /// acknowledgement, a new one applied, counted and acknowledged.
    fn handle_command(&mut self, now: RefTime, from: u16, command: Command) -> Handled {
        let id = command.id;
        if let Some(ack) = self.command_log.find(from, id).cloned() {
            self.counters.supervisory_repeated += 1;
            let applied = ack.outcome.is_applied();
            self.queue_ack(from, ack);
            return Handled::Supervisory {
                id,
                applied,
                repeated: true,
            };
        }
        let action = command.action.name();
        let result = match permitted_from(from, &command.action) {
            Ok(()) => self.apply_command(command.action),
            Err(reason) => {
                self.counters.supervisory_not_permitted += 1;
                Err(reason)
            }
        };
        let ack = acknowledgement(id, self.effective_tick(now), result);
        let applied = ack.outcome.is_applied();
        match &ack.outcome {
            ncs_protocol::CommandOutcome::Applied => {
                self.counters.supervisory_applied += 1;
                tracing::info!(id, action, from = ?ack.effective_tick, "Command applied");
            }
            ncs_protocol::CommandOutcome::Refused { reason } => {
                self.counters.supervisory_refused += 1;
                tracing::warn!(id, action, %reason, "Command refused");
            }
        }
        self.command_log.record(from, ack.clone());
        self.queue_ack(from, ack);
        Handled::Supervisory {
            id,
            applied,
            repeated: false,
        }
    }

    /// The first tick a command applied now is in force at: the tick after the last one
    /// run, or the step due now before the first; `None` while the run does not tick.
    fn effective_tick(&self, now: RefTime) -> Option<u64> {
        if !self.is_live() {
            return None;
        }
        Some(match self.last_tick {
            Some(k) => k.saturating_add(1),
            None => self
                .current_step(now)
                .map_or(0, |step| u64::try_from(step).unwrap_or(0)),
        })
    }

    fn apply_command(&mut self, action: CommandAction) -> Result<(), String> {
        match action {
            CommandAction::SetParameter { name, value } => self
                .law
                .set_parameter(&name, value)
                .map_err(|e| e.to_string()),
            CommandAction::SetControlMode { mode } if mode == MAX_CONTROL_MODE => self
                .switch_law(StrategyKind::GpcNcs)
                .map_err(|e| format!("control mode {mode} (GPC): {e}")),
            CommandAction::SetControlMode { mode } => self.law.handle_control_mode(mode),
            CommandAction::SetLaw { strategy } => {
                let strategy = strategy_named(&strategy)?;
                self.switch_law(strategy).map_err(|e| e.to_string())
            }
            CommandAction::SetReference { values } => {
                // The law checks the count and the values; nothing changes when it refuses.
                self.law.handle_set_reference(&values)?;
                for (reference, &v) in self.references.iter_mut().zip(&values) {
                    *reference = Reference::Constant(v);
                }
                self.set_points = Some(values);
                Ok(())
            }
            CommandAction::SetGains {
                channel,
                kp,
                ki,
                kd,
            } => self
                .law
                .handle_set_gains(usize::from(channel), [kp, ki, kd]),
            CommandAction::Rearm => match self.law.handle_rearm() {
                Ok(true) => Ok(()),
                Ok(false) => Err("nothing to re-arm: no safety fallback is latched".into()),
                Err(reason) => Err(reason),
            },
        }
    }

    fn queue_ack(&mut self, to: u16, ack: CommandAck) {
        if self.pending_acks.len() == PENDING_ACKS {
            self.pending_acks.pop_front();
            self.counters.acks_dropped += 1;
        }
        self.pending_acks.push_back((to, ack));
    }

    /// The step due at `now`, if the run has an epoch: `floor((now - epoch) / h)`.
    fn current_step(&self, now: RefTime) -> Option<i64> {
        let epoch = self.epoch?;
        Some((now - epoch).as_nanos().div_euclid(self.period.as_nanos()))
    }

    fn handle_sample(
        &mut self,
        now: RefTime,
        sample: &SensorSample,
    ) -> Result<Handled, DropReason> {
        let p = self.law.outputs();
        if sample.outputs.len() < p {
            let result = Err(DropReason::TooFewOutputs {
                got: sample.outputs.len(),
                want: p,
            });
            self.count_sample(&result);
            return result;
        }
        // A sample for a step that has not begun yet (one step of slack for clock error)
        // comes from a sensor with a wrong clock or a forger; the core's own check only knows
        // the tick index, not the time, and would take it before the first tick.
        if self.is_ahead_of_time(now, sample.k) {
            let result = Err(DropReason::Sample(SampleError::Future(sample.k)));
            self.count_sample(&result);
            return result;
        }
        // The outputs after the first p (e.g. the sensor's velocity estimates) are not used.
        let outputs = &sample.outputs[..p];
        let result = self.feed_sample(sample.k, sample.sampled_at, outputs);
        if matches!(result, Err(DropReason::Sample(SampleError::Future(_)))) && self.is_live() {
            // Its step has begun but the core's last tick is behind (the tick thread was
            // late): keep it for the core's next tick instead of losing a measurement.
            self.defer(Deferred::Sample {
                k: sample.k,
                stamp: sample.sampled_at,
                outputs: outputs.to_vec(),
            });
            return Ok(Handled::Sample { k: sample.k });
        }
        self.count_sample(&result);
        result
    }

    /// Whether the run has started and not stopped (the core ticks).
    fn is_live(&self) -> bool {
        !matches!(self.state, RunState::Idle | RunState::Stopped)
    }

    /// Whether index `k` is more than one step ahead of the step due at `now`.
    fn is_ahead_of_time(&self, now: RefTime, k: u64) -> bool {
        self.current_step(now)
            .is_some_and(|current| i128::from(k) > i128::from(current) + 1)
    }

    fn feed_sample(
        &mut self,
        k: u64,
        stamp: RefTime,
        outputs: &[f64],
    ) -> Result<Handled, DropReason> {
        self.law
            .handle_sample(k, outputs)
            .map_err(DropReason::Sample)?;
        if self.newest_sample.is_none_or(|(newest, _)| k > newest) {
            self.newest_sample = Some((k, stamp));
            self.newest_outputs.copy_from_slice(outputs);
        }
        Ok(Handled::Sample { k })
    }

    fn count_sample(&mut self, result: &Result<Handled, DropReason>) {
        let c = &mut self.counters;
        match result {
            Ok(_) => c.samples += 1,
            Err(DropReason::TooFewOutputs { .. })
            | Err(DropReason::Sample(SampleError::Width { .. })) => c.samples_bad_width += 1,
            Err(DropReason::Sample(SampleError::NonFinite)) => c.samples_non_finite += 1,
            Err(DropReason::Sample(SampleError::Future(_))) => c.samples_future += 1,
            Err(DropReason::Sample(SampleError::Duplicate(_))) => c.samples_duplicate += 1,
            Err(_) => c.samples_stale += 1,
        }
    }

    fn on_report(
        &mut self,
        now: RefTime,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<Handled, DropReason> {
        if self.is_ahead_of_time(now, step) {
            self.counters.reports_dropped += 1;
            return Err(DropReason::Report(SampleError::Future(step)));
        }
        let result = self.feed_report(step, applied, tau_ca);
        if matches!(result, Err(DropReason::Report(SampleError::Future(_)))) && self.is_live() {
            self.defer(Deferred::Report {
                step,
                applied: applied.to_vec(),
                tau_ca,
            });
            return Ok(Handled::Report { step });
        }
        self.count_report(&result);
        result
    }

    fn feed_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<Handled, DropReason> {
        self.law
            .handle_actuator_report(step, applied, tau_ca)
            .map_err(DropReason::Report)?;
        if self.newest_report.is_none_or(|s| step > s) {
            self.newest_report = Some(step);
            if tau_ca.is_some() {
                self.tau_ca = tau_ca;
            }
        }
        Ok(Handled::Report { step })
    }

    fn count_report(&mut self, result: &Result<Handled, DropReason>) {
        match result {
            Ok(_) => self.counters.reports += 1,
            Err(_) => self.counters.reports_dropped += 1,
        }
    }

    fn defer(&mut self, item: Deferred) {
        if self.deferred.len() == MAX_DEFERRED {
            self.deferred.pop_front();
            self.counters.deferred_overflow += 1;
        }
        self.counters.deferred += 1;
        self.deferred.push_back(item);
    }

    /// Hands the deferred samples and reports the core can now take (index up to `k + 1`
    /// after its tick `k`) to it, in arrival order.
    fn deliver_deferred(&mut self, k: u64) {
        for _ in 0..self.deferred.len() {
            let Some(item) = self.deferred.pop_front() else {
                break;
            };
            let index = match &item {
                Deferred::Sample { k, .. } => *k,
                Deferred::Report { step, .. } => *step,
            };
            if index > k.saturating_add(1) {
                self.deferred.push_back(item);
                continue;
            }
            match item {
                Deferred::Sample { k, stamp, outputs } => {
                    let result = self.feed_sample(k, stamp, &outputs);
                    self.count_sample(&result);
                }
                Deferred::Report {
                    step,
                    applied,
                    tau_ca,
                } => {
                    let result = self.feed_report(step, &applied, tau_ca);
                    self.count_report(&result);
                }
            }
        }
    }

    fn on_run_control(&mut self, seq: SeqNum, command: RunControl) -> Result<Handled, DropReason> {
        let result = self.apply(command);
        self.run_control_ack = Some(RunControlAck {
            seq,
            command,
            state: self.state.acknowledged(),
            outcome: match &result {
                Ok(_) => CommandOutcome::Applied,
                Err(error) => CommandOutcome::refused(error.to_string()),
            },
        });
        match result {
            Ok(state) => {
                self.counters.commands += 1;
                tracing::info!(?command, state = state.name(), "Run control");
                Ok(Handled::Command { command, state })
            }
            Err(error) => {
                self.counters.commands_refused += 1;
                tracing::warn!(%error, "Run control refused");
                Err(error)
            }
        }
    }

    fn apply(&mut self, command: RunControl) -> Result<RunState, DropReason> {
        let refused = |command, reason| DropReason::CommandRefused { command, reason };
        match command {
            RunControl::Start { epoch, period } => {
                if period != self.period {
                    return Err(refused("start", "its period is not the run's"));
                }
                self.start(epoch)
            }
            RunControl::Stop => {
                self.state = RunState::Stopped;
                Ok(self.state)
            }
            RunControl::Hold => match self.state {
                RunState::Running => {
                    self.state = RunState::Holding;
                    Ok(self.state)
                }
                RunState::Holding => Ok(self.state),
                _ => Err(refused("hold", "only a running controller can hold")),
            },
            RunControl::EmergencyStop => {
                if self.state != RunState::EmergencyStopped {
                    self.resume_to = match self.state {
                        RunState::Holding => RunState::Running,
                        other => other,
                    };
                    self.state = RunState::EmergencyStopped;
                }
                Ok(self.state)
            }
            RunControl::Resume => {
                let before = self.state;
                match self.state {
                    RunState::Holding => self.state = RunState::Running,
                    RunState::EmergencyStopped => self.state = self.resume_to,
                    _ => {}
                }
                if before != RunState::Running && self.state == RunState::Running {
                    self.law.handle_resume();
                }
                // The operator's re-arm of a latched safety fallback (the servo's).
                match self.law.handle_rearm() {
                    Ok(true) => tracing::info!("Safety fallback re-armed by the operator"),
                    Ok(false) => {}
                    Err(reason) => {
                        tracing::warn!(%reason, "Safety fallback not re-armed");
                        if before == RunState::Running {
                            return Err(refused(
                                "resume",
                                "the safety fallback's latch time has not passed",
                            ));
                        }
                    }
                }
                Ok(self.state)
            }
        }
    }

    /// Runs tick `k` at `now` (reference time). On [`TickOutcome::Send`], `out[..len]` is the
    /// encoded `ControlSequence` to send to the actuator (give `out` at least
    /// [`ncs_protocol::BUFFER_LEN`] bytes); its header is stamped `now`. The tick's
    /// [`TickRecord`] is in [`ControllerNode::record`] afterwards.
    pub fn handle_tick(&mut self, k: u64, now: RefTime, out: &mut [u8]) -> TickOutcome {
        self.tick(k, now, out, None::<fn() -> bool>)
    }

    /// As [`ControllerNode::handle_tick`], with a compute budget for the strategies that solve
    /// an optimisation per tick (`mpc`): `deadline` is polled once per QP iteration, and once
    /// it returns `true` the best feasible plan found so far is sent, whole and finite (the
    /// active-set iterates are feasible; counted in the core's `budget-exhausted` and
    /// `deadline-exhausted`). The core reads no clock: the daemon builds `deadline` from
    /// its monotonic clock and `controller.mpc.qp-budget`; the virtual-time testbed calls
    /// [`ControllerNode::handle_tick`], so its runs stay deterministic (the iteration cap
    /// `max-iterations` is then the only budget). The other strategies never call it.
    pub fn handle_tick_with_deadline(
        &mut self,
        k: u64,
        now: RefTime,
        out: &mut [u8],
        deadline: impl FnMut() -> bool,
    ) -> TickOutcome {
        self.tick(k, now, out, Some(deadline))
    }

    fn tick(
        &mut self,
        k: u64,
        now: RefTime,
        out: &mut [u8],
        deadline: Option<impl FnMut() -> bool>,
    ) -> TickOutcome {
        self.counters.ticks += 1;
        self.record.begin(k, now, self.state);
        if matches!(self.state, RunState::Idle | RunState::Stopped) {
            self.counters.ticks_not_running += 1;
            self.record.outcome = Silence::NotRunning.name();
            return TickOutcome::Silent(Silence::NotRunning);
        }
        self.last_tick = Some(k);
        // While suspended the strategy still runs, so its histories stay in step with the
        // samples and with the actuator's reports of the held or safe input; only the sending
        // stops (the actuator refuses plans then).
        self.law_has_run = true;
        self.switch_if_due(k);
        self.record.law = self.active.as_str();
        self.fill_record_inputs(k, now);
        let m = self.law.inputs();
        // The plan is copied out so that the law is free for the deferred items below.
        let result = {
            let planned = match deadline {
                Some(mut deadline) => self.law.tick_with_deadline(k, &mut deadline),
                None => self.law.tick(k),
            };
            planned.map(|plan| {
                self.plan.clear();
                self.plan.extend_from_slice(plan.inputs);
            })
        };
        self.deliver_deferred(k);
        let info = self.law.tick_info();
        self.record.hu = info.hu;
        self.record.h2 = info.h2;
        self.record.weight = info.weight;
        self.record.estimated_valid = self.law.estimated_output(k, &mut self.record.estimated);
        self.record.supervised = self.law.supervision_tick(&mut self.record.supervision);
        if self.state != RunState::Running {
            self.counters.ticks_suspended += 1;
            self.record.outcome = Silence::Suspended.name();
            return TickOutcome::Silent(Silence::Suspended);
        }
        if let Err(no_plan) = result {
            return self.silent(Silence::NoPlan(no_plan));
        }
        if let Some(window) = &mut self.servo_state
            && self.record.supervised
            && let Some(y) = self.record.measured_output()
        {
            window.push(k, &self.record.reference, y, &self.record.supervision);
        }
        let plan = &self.plan;
        let Message::ControlSequence(sequence) = &mut self.outgoing else {
            // Built as a ControlSequence in `new` and never replaced.
            return TickOutcome::Silent(Silence::NotRunning);
        };
        sequence.computed_at = k;
        sequence.first_step = k;
        sequence.inputs.clear();
        let mut clamped = 0;
        for (i, v) in plan.iter().enumerate() {
            let limit = self.limits[i % m];
            let c = v.clamp(-limit, limit);
            if c != *v {
                clamped += 1;
            }
            sequence.inputs.push(c);
        }
        self.counters.values_clamped += clamped;
        if self.limiter.is_active() {
            let delay = self.tau_ca.map_or(0, |tau| delay_steps(tau, self.period));
            self.counters.values_rate_limited +=
                self.limiter.limit(k, delay, m, &mut sequence.inputs);
        }
        let steps = sequence.inputs.len() / m;
        if sequence.inputs.iter().any(|v| !v.is_finite()) {
            return self.silent(Silence::NoPlan(NoPlan::NonFinite));
        }
        self.record.plan_steps = steps;
        self.record.u.copy_from_slice(&sequence.inputs[..m]);
        self.record.u_valid = true;
        match self.codec.encode(&self.outgoing, now, out) {
            Ok(bytes) => {
                let len = bytes.len();
                if let Message::ControlSequence(sent) = &self.outgoing {
                    self.limiter.sent(k, m, &sent.inputs);
                }
                self.counters.plans += 1;
                self.record.outcome = "sent";
                TickOutcome::Send { len, steps }
            }
            Err(error) => self.silent(Silence::Encode(error)),
        }
    }

    /// Switches to `strategy` at the next tick, with the hand-over and the rate limit of a
    /// scheduled switch ([`crate::switch`]); the switches of the schedule still follow at
    /// their ticks. The law is built from its section of the node's configuration now (this
    /// allocates: it is a command, not the tick path) and must drive as many outputs and
    /// inputs as the running one. For a supervisor or a web front end.
    pub fn switch_law(&mut self, strategy: StrategyKind) -> Result<(), SwitchError> {
        let pending = self
            .switches
            .get(self.next_switch)
            .filter(|s| s.tick == 0)
            .map(|s| s.strategy);
        if pending.unwrap_or(self.active) == strategy {
            return Err(SwitchError::SameStrategy(strategy));
        }
        if pending.is_some() && strategy == self.active {
            // Back to the running law before the pending switch took place: cancel it.
            self.switches.remove(self.next_switch);
            return Ok(());
        }
        let (law, _) = self
            .config
            .build_kind(strategy, self.period)
            .map_err(|source| SwitchError::Build {
                strategy,
                source: Box::new(source),
            })?;
        let (want_p, want_m) = (self.law.outputs(), self.law.inputs());
        if (law.outputs(), law.inputs()) != (want_p, want_m) {
            return Err(SwitchError::Shape {
                strategy,
                p: law.outputs(),
                m: law.inputs(),
                want_p,
                want_m,
            });
        }
        let values = law.max_plan_steps() * want_m;
        self.plan.reserve(values.saturating_sub(self.plan.len()));
        if let Message::ControlSequence(sequence) = &mut self.outgoing {
            sequence
                .inputs
                .reserve(values.saturating_sub(sequence.inputs.len()));
        }
        // Tick 0 is due at any tick; inserted before the schedule's next entry, it keeps the
        // list in tick order. A second request before that tick replaces the first.
        let switch = ScheduledSwitch {
            tick: 0,
            strategy,
            law,
        };
        match pending {
            Some(_) => self.switches[self.next_switch] = switch,
            None => self.switches.insert(self.next_switch, switch),
        }
        Ok(())
    }

    /// Applies the switches of the schedule due at tick `k`: the outgoing law hands its
    /// history, the node's newest `τ_ca` and the plan sent last to the incoming one, which
    /// runs from this tick on; the rate limit holds until the new law's plan is reached.
    fn switch_if_due(&mut self, k: u64) {
        while let Some(next) = self.switches.get_mut(self.next_switch)
            && next.tick <= k
        {
            let mut handed = self.law.hand_over();
            let m = self.law.inputs();
            handed.last_plan = self
                .limiter
                .last_sent()
                .map(|(first_step, inputs)| SentPlan {
                    first_step,
                    m,
                    inputs: inputs.to_vec(),
                });
            if handed.tau_ca.is_none() {
                handed.tau_ca = self.tau_ca;
            }
            next.law.take_over(&handed);
            if let Some(values) = &self.set_points
                && let Err(reason) = next.law.handle_set_reference(values)
            {
                tracing::warn!(%reason, to = next.strategy.as_str(), "Set-points not taken by the new law");
            }
            std::mem::swap(&mut self.law, &mut next.law);
            let from = std::mem::replace(&mut self.active, next.strategy);
            self.next_switch += 1;
            self.counters.law_switches += 1;
            self.limiter.begin();
            tracing::info!(
                k,
                from = from.as_str(),
                to = self.active.as_str(),
                "Control law switched"
            );
        }
    }

    fn fill_record_inputs(&mut self, k: u64, now: RefTime) {
        let k_i = i64::try_from(k).unwrap_or(i64::MAX);
        if !self.law.tracked_reference(k, &mut self.record.reference) {
            for (r, reference) in self.record.reference.iter_mut().zip(&self.references) {
                *r = reference.value(k_i);
            }
        }
        if let Some((k_new, stamp)) = self.newest_sample {
            self.record.measured_k = Some(k_new);
            self.record.measured.copy_from_slice(&self.newest_outputs);
            self.record.tau_sc = Some(now - stamp);
            self.record.tau_sc_steps = Some(i128::from(k) - i128::from(k_new));
        }
        self.record.tau_ca = self.tau_ca;
    }

    /// Counts a silent tick, logs the first of each kind, and records it.
    fn silent(&mut self, silence: Silence) -> TickOutcome {
        let (counter, bit) = match silence {
            Silence::NoPlan(NoPlan::NotMonotonic) => (&mut self.counters.ticks_not_monotonic, 0),
            Silence::NoPlan(NoPlan::SensorLinkFailed) => {
                (&mut self.counters.ticks_sensor_link_failed, 1)
            }
            Silence::NoPlan(NoPlan::SolverFailed) => (&mut self.counters.ticks_solver_failed, 2),
            Silence::NoPlan(NoPlan::NonFinite) => (&mut self.counters.ticks_non_finite, 3),
            Silence::NoPlan(NoPlan::NoMeasurement) => (&mut self.counters.ticks_no_measurement, 4),
            // A reason without a counter of its own: counted with the non-finite results.
            Silence::NoPlan(_) => (&mut self.counters.ticks_non_finite, 3),
            Silence::Encode(_) => (&mut self.counters.ticks_encode_failed, 5),
            Silence::NotRunning => (&mut self.counters.ticks_not_running, 6),
            Silence::Suspended => (&mut self.counters.ticks_suspended, 7),
        };
        *counter += 1;
        if self.logged & (1 << bit) == 0 {
            self.logged |= 1 << bit;
            tracing::warn!(
                k = self.record.k,
                reason = silence.name(),
                "No control sequence sent (logged once per reason; counted)"
            );
        }
        self.record.outcome = silence.name();
        TickOutcome::Silent(silence)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ncs_protocol::{BUFFER_LEN, SensorSample};

    const H: TimeDelta = TimeDelta::from_millis(10);

    fn at(k: i64) -> RefTime {
        RefTime::from_nanos(0) + H.saturating_mul(k)
    }

    /// An `mpc` node (the thesis's design), started, with the state packet `x(0)` taken.
    fn mpc_node(y_mm: f64) -> (ControllerNode, Codec) {
        let config = ControllerConfig {
            strategy: StrategyKind::Mpc,
            ..ControllerConfig::default()
        };
        let mut node = ControllerNode::new(
            &config,
            CodecConfig::new(3, 7).sending(MessageKind::ControlSequence, 4),
            H,
        )
        .unwrap();
        node.start(at(0)).unwrap();
        let mut sensor = Codec::new(CodecConfig::new(2, 7));
        let mut buf = [0u8; BUFFER_LEN];
        let sample = Message::SensorSample(SensorSample {
            k: 0,
            sampled_at: at(0),
            outputs: vec![y_mm, 0.0, 0.0, 0.0],
            actuator: None,
        });
        let bytes = sensor
            .encode_to(&sample, 3, at(0), &mut buf)
            .unwrap()
            .to_vec();
        node.handle_datagram(at(0), &bytes).unwrap();
        (node, Codec::new(CodecConfig::new(4, 7)))
    }

    fn mpc_counters(node: &ControllerNode) -> ncs_control::mpc::MpcCounters {
        match node.snapshot().core {
            StrategyCounters::Mpc(c) => c,
            other => panic!("not mpc: {other:?}"),
        }
    }

    #[test]
    fn a_spent_qp_budget_still_sends_a_whole_finite_feasible_plan_and_counts_it() {
        // A deadline already spent at the first poll, and one spent after three QP
        // iterations: both send the whole plan of H = 15 steps, finite and inside the input
        // bound, and count the tick as deadline-exhausted.
        for polls_allowed in [0, 3] {
            let (mut node, mut actuator) = mpc_node(5.0);
            let mut out = [0u8; BUFFER_LEN];
            let mut polls = 0;
            let outcome = node.handle_tick_with_deadline(0, at(0), &mut out, || {
                polls += 1;
                polls > polls_allowed
            });
            let TickOutcome::Send { len, steps } = outcome else {
                panic!("no plan sent: {outcome:?}");
            };
            assert_eq!(steps, 15);
            let Message::ControlSequence(plan) =
                actuator.decode(&out[..len], at(0)).unwrap().message
            else {
                panic!("not a control sequence");
            };
            assert_eq!(plan.inputs.len(), 15);
            assert!(
                plan.inputs
                    .iter()
                    .all(|u| u.is_finite() && u.abs() <= 0.2 * 42.0 + 1e-9),
                "{:?}",
                plan.inputs
            );
            let c = mpc_counters(&node);
            assert_eq!(
                (c.plans, c.budget_exhausted, c.deadline_exhausted),
                (1, 1, 1),
                "{c:?}"
            );
            assert!(polls > polls_allowed);
        }
    }

    #[test]
    fn without_a_deadline_the_tick_is_bounded_by_iterations_only() {
        // What the testbed does: `handle_tick`, no clock. The same state solves to optimality and
        // nothing is counted as exhausted.
        let (mut node, _) = mpc_node(5.0);
        let mut out = [0u8; BUFFER_LEN];
        assert!(matches!(
            node.handle_tick(0, at(0), &mut out),
            TickOutcome::Send { steps: 15, .. }
        ));
        let c = mpc_counters(&node);
        assert_eq!(
            (c.plans, c.budget_exhausted, c.deadline_exhausted),
            (1, 0, 0)
        );
    }
}
