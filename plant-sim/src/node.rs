//! [`PlantNode`]: the plant-sim node's datagram core, the one piece of plant code both engines
//! drive.
//!
//! The node owns the physics ([`GridPlant`]) behind the virtual DAQ server
//! ([`VirtualDaqServer`]), the run-control [`Codec`], the ground-truth steps waiting to be
//! written, the list of stroke-limit contacts and every counter of the plant's stats file. It
//! reads no clock and touches no socket or file:
//!
//! - [`PlantNode::handle_datagram`]`(now, bytes, out)`: a datagram that arrived at `now`
//!   (reference time). A datagram that starts with the ncs envelope's magic is run control
//!   (`Start { epoch, period }`, `Stop`; decoded and, with a key, authenticated by the codec);
//!   anything else is a DAQ request, whose reply (if it has one) is written into `out`.
//!   Everything refused is counted and returned as a [`DropReason`]; nothing a peer sends can
//!   make it panic.
//! - [`PlantNode::handle_timeout`]`(now)`: reference time has reached `now`; the physics takes
//!   every step that ends by then, so the plant keeps moving when nobody asks.
//!   [`PlantNode::poll_timeout`] says when the next step ends.
//! - [`PlantNode::drain_trace`]: the steps taken since the last drain, one ground-truth row
//!   each. Stroke-limit contacts are listed when a step is taken, not when it is drained.
//! - [`PlantNode::snapshot`]: everything it counts, for the stats file.
//!
//! The real-time daemon (`ncs_shell::plant`) hands it the datagrams of its socket at their
//! kernel receive stamps; the virtual-time testbed encodes the sensor's and the actuator's
//! DAQ requests ([`ncs_daq::wire::encode_request`]) and hands them over at the round trip's
//! midpoint. Both therefore run the same request decoding, the same physics stepping and the
//! same counting.
//!
//! ```
//! use ncs_daq::wire::{Reply, Request, decode_reply, encode_request, MAX_PACKET_LEN};
//! use ncs_protocol::CodecConfig;
//! use ncs_protocol::time::{RefTime, TimeDelta};
//! use plant_sim::{Handled, PlantConfig, PlantNode, PlantNodeConfig, SimulatedPlant};
//!
//! let config: PlantConfig = toml::from_str("[model]\nkind = \"thesis-arx\"").unwrap();
//! let timing = PlantNodeConfig {
//!     physics_step: TimeDelta::from_millis(1),
//!     period: TimeDelta::from_millis(10),
//!     duration: Some(TimeDelta::from_millis(100)),
//!     daq_writer: Some(4),
//! };
//! let plant = SimulatedPlant::new(&config, 1).unwrap();
//! let mut node = PlantNode::new(plant, CodecConfig::new(1, 7), timing).unwrap();
//! node.start(RefTime::from_nanos(0)).unwrap();
//! let (mut request, mut out) = ([0u8; MAX_PACKET_LEN], [0u8; MAX_PACKET_LEN]);
//! // A read from the sensor (node 2), untagged since the codec has no key.
//! let len = encode_request(&Request::ReadOutputs { id: 1 }, 2, None, &mut request).unwrap();
//! let now = RefTime::from_nanos(5_500_000);
//! if let Ok(Handled::Daq(served)) = node.handle_datagram(now, &request[..len], &mut out) {
//!     let reply = decode_reply(&out[..served.reply_len().unwrap()], None).unwrap().message;
//!     assert!(matches!(reply, Reply::Outputs { plant_time_ns: 5_000_000, .. }));
//! }
//! for step in node.drain_trace() {
//!     // write GroundTruthRow::new(&step) to plant-trace.csv
//! #   let _ = step;
//! }
//! ```
//!
//! Run states: before the epoch is known the plant rests at its initial state (reads return
//! it, writes are held for the first step). `Start` (or [`PlantNode::start`]) sets the epoch
//! once; a repeated `Start` with the same epoch is harmless, another epoch or another period is
//! refused. `Stop` is final: the physics is advanced to the `Stop`'s arrival and no further, and
//! every later datagram is refused ([`DropReason::Stopped`]). `Hold`, `EmergencyStop` and
//! `Resume` act on the controller and the actuator; the physics does not pause for them, so the
//! node counts them as ignored.

use ncs_daq::wire::WireError;
use ncs_daq::{DaqAccess, DaqPlant, LinkKey, ServeError, Served, ServerCounters, VirtualDaqServer};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    Codec, CodecConfig, CommandOutcome, DecodeError, DropCounters, Message, NodeRunState,
    RunControl, RunControlAck, node_id,
};
use serde::Serialize;

use crate::grid::{GridError, GridPlant, StartError};
use crate::plant::Signal;
use crate::record::{GroundTruthStep, StrokeLimitRecord};
use crate::simulated::{PlantCounters, SimulatedPlant};

/// Most stroke-limit contacts listed one by one; the rest are only counted.
pub const MAX_LISTED_FAULTS: usize = 1000;

/// The run's timing as the node needs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlantNodeConfig {
    /// The physics grid (`ncs_shell::plant::DEFAULT_PHYSICS_STEP`, 1 ms, in both engines).
    pub physics_step: TimeDelta,
    /// The run's control period h: a `Start` with another period is refused.
    pub period: TimeDelta,
    /// The physics stops this long after the epoch (`None`: only a `Stop` ends it).
    pub duration: Option<TimeDelta>,
    /// The node id of the only DAQ client whose writes move the plant (the actuator); `None`:
    /// any client. With a key in the codec configuration, the DAQ link is authenticated with
    /// a key derived from it ([`ncs_daq::wire::LinkKey`]).
    pub daq_writer: Option<u16>,
}

/// Why the node cannot be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NodeError {
    /// The physics step does not suit the model.
    #[error("invalid physics step")]
    Grid(#[from] GridError),
    /// The plant has more channels than the virtual DAQ protocol carries.
    #[error("the plant does not fit the virtual DAQ protocol")]
    Channels(#[from] WireError),
}

/// Where the run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunState {
    /// No epoch yet: the plant rests at its initial state.
    Idle,
    /// The epoch is set; the physics follows reference time (up to the duration, if any).
    Running,
    /// `Stop` arrived: the physics goes no further and datagrams are refused.
    Stopped,
}

/// What an accepted datagram did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Handled {
    /// A DAQ request was served; a reply to send back is `out[..len]` with `len` from
    /// [`Served::reply_len`].
    Daq(Served),
    /// A run-control command was applied; the state is now `state`.
    Command {
        /// The command.
        command: RunControl,
        /// The state after it.
        state: RunState,
    },
    /// A valid run-control command that does not apply to the plant (`Hold`,
    /// `EmergencyStop`, `Resume`); counted as ignored.
    Ignored {
        /// The command.
        command: RunControl,
    },
}

/// Why a datagram was dropped. Each is counted ([`PlantNodeSnapshot`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DropReason {
    /// A DAQ request that could not be served (counted in the server's counters).
    #[error("DAQ request dropped: {0}")]
    Daq(ServeError),
    /// Run control refused by the codec: malformed, unauthenticated, of another run, stale,
    /// replayed (counted by cause in the codec's counters).
    #[error("run-control packet refused by the codec: {0}")]
    Decode(DecodeError),
    /// A valid packet of a kind the plant does not take.
    #[error("unexpected {0:?} packet")]
    UnexpectedKind(MessageKind),
    /// A `Start` that does not apply: another period, or another epoch once started.
    #[error("start refused: {0}")]
    StartRefused(&'static str),
    /// The run has stopped; nothing more is served.
    #[error("the run has stopped")]
    Stopped,
}

/// Name and unit of one plant signal.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SignalInfo {
    /// E.g. `"x-position"`.
    pub name: String,
    /// E.g. `"mm"`.
    pub unit: String,
}

impl From<&Signal> for SignalInfo {
    fn from(s: &Signal) -> Self {
        SignalInfo {
            name: s.name.clone(),
            unit: s.unit.clone(),
        }
    }
}

/// Run-control packets received (on the DAQ socket, in the daemon).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct RunControlCounters {
    /// Decoding outcomes by cause (accepted, unauthenticated, replayed, malformed, ...).
    pub decode: DropCounters,
    /// `Start`s that started the run or repeated its epoch.
    pub starts: u64,
    /// `Start`s refused: another period, or another epoch once started.
    pub starts_refused: u64,
    /// `Stop`s.
    pub stops: u64,
    /// Commands that do not apply to the plant (`Hold`, `EmergencyStop`, `Resume`).
    pub commands_ignored: u64,
    /// Valid packets of a kind the plant does not take.
    pub unexpected_kind: u64,
}

/// Everything the node knows and counted, for the stats file (`ncs_shell::plant::PlantStats`
/// adds what only the engine measures).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct PlantNodeSnapshot {
    /// The node id (the codec's sender id).
    pub node_id: u16,
    /// The run id.
    pub run_id: u32,
    /// The run state.
    pub state: RunState,
    /// The run's epoch, once started.
    pub epoch: Option<RefTime>,
    /// The physics step (and trace row spacing).
    pub physics_step: TimeDelta,
    /// The plant's time since the epoch.
    pub plant_time: TimeDelta,
    /// Ground-truth rows handed out by [`PlantNode::drain_trace`] (one per physics step).
    pub trace_rows: u64,
    /// The outputs, in trace order.
    pub outputs: Vec<SignalInfo>,
    /// The inputs, in trace order.
    pub inputs: Vec<SignalInfo>,
    /// The true outputs now.
    pub true_outputs: Vec<f64>,
    /// The plant's counters (steps, stroke-limit faults, saturated inputs, ...).
    pub plant: PlantCounters,
    /// Steps the model refused ([`GridPlant::advance`]).
    pub step_errors: u64,
    /// Every stroke-limit contact, up to [`MAX_LISTED_FAULTS`].
    pub stroke_limits: Vec<StrokeLimitRecord>,
    /// Contacts beyond [`MAX_LISTED_FAULTS`], counted only.
    pub stroke_limits_not_listed: u64,
    /// The DAQ server's counters (reads, writes, refused, malformed, ...).
    pub daq: ServerCounters,
    /// Run-control packets.
    pub run_control: RunControlCounters,
    /// Datagrams refused because the run had stopped.
    pub refused_after_stop: u64,
}

/// The plant-sim node core. See the module docs.
#[derive(Debug)]
pub struct PlantNode {
    server: VirtualDaqServer<GridPlant>,
    codec: Codec,
    config: PlantNodeConfig,
    stopped: bool,
    run_control: RunControlCounters,
    refused_after_stop: u64,
    stroke_limits: Vec<StrokeLimitRecord>,
    stroke_limits_not_listed: u64,
    /// Steps taken and not yet drained, oldest first.
    steps: Vec<GroundTruthStep>,
    trace_rows: u64,
    run_control_ack: Option<RunControlAck>,
}

impl PlantNode {
    /// The node for `plant` (at its start), speaking run control as `codec` says (node id,
    /// run id, key), with the run's timing. Fails if the physics step does not suit the model
    /// or the plant has more channels than the DAQ protocol carries.
    pub fn new(
        plant: SimulatedPlant,
        codec: CodecConfig,
        config: PlantNodeConfig,
    ) -> Result<Self, NodeError> {
        let grid = GridPlant::new(plant, config.physics_step)?;
        let server = VirtualDaqServer::new(grid)?.with_access(DaqAccess {
            key: codec.key.as_ref().map(LinkKey::derive),
            writer: config.daq_writer,
        });
        Ok(PlantNode {
            server,
            codec: Codec::new(codec),
            config,
            stopped: false,
            run_control: RunControlCounters::default(),
            refused_after_stop: 0,
            stroke_limits: Vec::new(),
            stroke_limits_not_listed: 0,
            steps: Vec::new(),
            trace_rows: 0,
            run_control_ack: None,
        })
    }

    /// The physics and the plant in it.
    pub fn grid(&self) -> &GridPlant {
        self.server.plant()
    }

    /// Outputs a DAQ read returns.
    pub fn output_count(&self) -> usize {
        self.grid().output_count()
    }

    /// Inputs a DAQ write takes.
    pub fn input_count(&self) -> usize {
        self.grid().input_count()
    }

    /// The run state.
    pub fn state(&self) -> RunState {
        if self.stopped {
            RunState::Stopped
        } else if self.grid().epoch().is_some() {
            RunState::Running
        } else {
            RunState::Idle
        }
    }

    /// The run's epoch, once started.
    pub fn epoch(&self) -> Option<RefTime> {
        self.grid().epoch()
    }

    /// Whether the physics has reached the end of the run's duration.
    pub fn finished(&self) -> bool {
        self.grid().finished()
    }

    /// Starts the run at `epoch` without a `Start` packet (an epoch from the configuration);
    /// the duration counts from it. The same epoch again is harmless; another is refused.
    pub fn start(&mut self, epoch: RefTime) -> Result<RunState, StartError> {
        let duration = self.config.duration;
        let grid = self.server.plant_mut();
        let first = grid.epoch().is_none();
        grid.start(epoch)?;
        if let Some(duration) = duration {
            grid.end_after(duration);
        }
        if first {
            tracing::info!(epoch_ns = epoch.as_nanos(), "Starting");
        }
        Ok(self.state())
    }

    /// Handles one datagram that arrived at `now` (reference time). A DAQ request's reply, if
    /// it has one, is written into `out` (give it [`ncs_daq::wire::MAX_PACKET_LEN`] bytes):
    /// send `out[..len]` back to the sender, `len` from [`Served::reply_len`]. Every refusal is
    /// counted. Drain the steps it took with [`PlantNode::drain_trace`].
    pub fn handle_datagram(
        &mut self,
        now: RefTime,
        bytes: &[u8],
        out: &mut [u8],
    ) -> Result<Handled, DropReason> {
        if self.stopped {
            self.refused_after_stop += 1;
            return Err(DropReason::Stopped);
        }
        let result = if bytes.starts_with(&ncs_protocol::wire::MAGIC) {
            self.handle_run_control(now, bytes)
        } else {
            self.server
                .serve(bytes, now, out)
                .map(Handled::Daq)
                .map_err(DropReason::Daq)
        };
        self.collect_steps();
        result
    }

    /// Reference time has reached `now`: takes every physics step that ends by then (none
    /// before the start, after the end of the duration or after `Stop`). Returns the number of
    /// steps taken; drain them with [`PlantNode::drain_trace`].
    pub fn handle_timeout(&mut self, now: RefTime) -> usize {
        if self.stopped {
            return 0;
        }
        let taken = self.server.plant_mut().advance(now);
        self.collect_steps();
        taken
    }

    /// When the next physics step ends: the latest the engine should call
    /// [`PlantNode::handle_timeout`]. `None` before the start, after the end and after `Stop`.
    pub fn poll_timeout(&self) -> Option<RefTime> {
        if self.stopped {
            return None;
        }
        self.grid().poll_timeout()
    }

    /// The steps taken since the last drain, oldest first: one ground-truth row each
    /// ([`crate::record::GroundTruthRow`]). Counted as trace rows as they are taken from the
    /// iterator.
    /// Call it after every `handle_*`, or the steps pile up.
    pub fn drain_trace(&mut self) -> impl Iterator<Item = GroundTruthStep> + '_ {
        let rows = &mut self.trace_rows;
        self.steps.drain(..).inspect(move |_| *rows += 1)
    }

    /// Steps refused by the plant so far, and the last reason.
    pub fn step_errors(&self) -> (u64, Option<&crate::plant::StepError>) {
        self.grid().step_errors()
    }

    /// Everything the node counted, as one value.
    pub fn snapshot(&self) -> PlantNodeSnapshot {
        let grid = self.grid();
        let plant = grid.plant();
        let model = plant.model();
        let codec = self.codec.config();
        PlantNodeSnapshot {
            node_id: codec.node,
            run_id: codec.run_id,
            state: self.state(),
            epoch: grid.epoch(),
            physics_step: grid.step(),
            plant_time: plant.elapsed(),
            trace_rows: self.trace_rows,
            outputs: model
                .output_signals()
                .iter()
                .map(SignalInfo::from)
                .collect(),
            inputs: model.input_signals().iter().map(SignalInfo::from).collect(),
            true_outputs: plant.true_outputs().to_vec(),
            plant: plant.counters(),
            step_errors: grid.step_errors().0,
            stroke_limits: self.stroke_limits.clone(),
            stroke_limits_not_listed: self.stroke_limits_not_listed,
            daq: self.server.counters(),
            run_control: RunControlCounters {
                decode: *self.codec.counters(),
                ..self.run_control
            },
            refused_after_stop: self.refused_after_stop,
        }
    }

    /// The acknowledgement of the run-control command [`PlantNode::handle_datagram`] took
    /// last, encoded into `out` for the supervisor and stamped `now`: `out[..len]` goes to
    /// the address the command came from. `None` when none is waiting. A command that does
    /// not act on the plant (`Hold`, `EmergencyStop`, `Resume`) is answered as applied, with
    /// the plant's state. Call it after every datagram; one not polled is replaced by the
    /// next.
    pub fn poll_run_control_ack(
        &mut self,
        now: RefTime,
        out: &mut [u8],
    ) -> Option<Result<usize, ncs_protocol::EncodeError>> {
        let ack = self.run_control_ack.take()?;
        Some(
            self.codec
                .encode_to(&Message::RunControlAck(ack), node_id::SUPERVISOR, now, out)
                .map(<[u8]>::len),
        )
    }

    fn handle_run_control(&mut self, now: RefTime, bytes: &[u8]) -> Result<Handled, DropReason> {
        let received = self.codec.decode(bytes, now).map_err(DropReason::Decode)?;
        let command = match received.message {
            Message::RunControl(command) => command,
            other => {
                self.run_control.unexpected_kind += 1;
                return Err(DropReason::UnexpectedKind(other.kind()));
            }
        };
        let result = self.apply_run_control(now, command);
        self.run_control_ack = Some(RunControlAck {
            seq: received.header.seq,
            command,
            state: match self.state() {
                RunState::Idle => NodeRunState::Idle,
                RunState::Running => NodeRunState::Running,
                RunState::Stopped => NodeRunState::Stopped,
            },
            outcome: match &result {
                Ok(_) => CommandOutcome::Applied,
                Err(error) => CommandOutcome::refused(error.to_string()),
            },
        });
        result
    }

    fn apply_run_control(
        &mut self,
        now: RefTime,
        command: RunControl,
    ) -> Result<Handled, DropReason> {
        match command {
            RunControl::Start { epoch, period } => {
                if period != self.config.period {
                    self.run_control.starts_refused += 1;
                    tracing::warn!(?period, expected = ?self.config.period, "Start with another period refused");
                    return Err(DropReason::StartRefused("its period is not the run's"));
                }
                match self.start(epoch) {
                    Ok(state) => {
                        self.run_control.starts += 1;
                        Ok(Handled::Command { command, state })
                    }
                    Err(StartError::AlreadyStarted { current, requested }) => {
                        self.run_control.starts_refused += 1;
                        tracing::warn!(
                            current_ns = current.as_nanos(),
                            requested_ns = requested.as_nanos(),
                            "Start with another epoch refused: the plant is running"
                        );
                        Err(DropReason::StartRefused(
                            "the plant runs from another epoch",
                        ))
                    }
                }
            }
            RunControl::Stop => {
                self.run_control.stops += 1;
                tracing::info!(at_ns = now.as_nanos(), "Stop");
                // The physics runs up to the Stop's arrival, and no further.
                self.server.plant_mut().advance(now);
                self.stopped = true;
                Ok(Handled::Command {
                    command,
                    state: RunState::Stopped,
                })
            }
            RunControl::Hold | RunControl::EmergencyStop | RunControl::Resume => {
                // They act on the controller and the actuator; the plant's physics does not
                // pause for them.
                self.run_control.commands_ignored += 1;
                tracing::info!(?command, "Command does not apply to the plant");
                Ok(Handled::Ignored { command })
            }
        }
    }

    /// Moves the grid's new steps to the node's queue, listing their stroke-limit contacts.
    fn collect_steps(&mut self) {
        let grid = self.server.plant_mut();
        let (Some(epoch), step) = (grid.epoch(), grid.step()) else {
            return;
        };
        for record in grid.drain_records() {
            let taken = GroundTruthStep {
                record,
                epoch,
                step,
            };
            for contact in taken.stroke_limits() {
                if self.stroke_limits.len() < MAX_LISTED_FAULTS {
                    self.stroke_limits.push(contact);
                } else {
                    self.stroke_limits_not_listed += 1;
                }
            }
            self.steps.push(taken);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ModelConfig, PlantConfig};
    use crate::measurement::MeasurementConfig;
    use crate::thesis_arx::{ArxVariant, ThesisArxConfig};
    use crate::uncertainty::Uncertainty;
    use ncs_daq::wire::{MAX_PACKET_LEN, Reply, Request, decode_reply, encode_request};
    use ncs_protocol::{BUFFER_LEN, Key, SensorSample};

    const MS: TimeDelta = TimeDelta::from_millis(1);
    const PERIOD: TimeDelta = TimeDelta::from_millis(10);
    const EPOCH: RefTime = RefTime::from_nanos(2_000_000_000);
    const KEY: [u8; 32] = [9; 32];

    fn plant_config(variant: ArxVariant) -> PlantConfig {
        PlantConfig {
            model: ModelConfig::ThesisArx(ThesisArxConfig {
                variant,
                ..ThesisArxConfig::default()
            }),
            uncertainty: Uncertainty::default(),
            measurement: MeasurementConfig {
                noise_std: vec![0.01, 0.01],
                quantisation: vec![0.025, 0.025],
            },
            disturbances: Vec::new(),
        }
    }

    fn node(variant: ArxVariant, duration: Option<TimeDelta>) -> PlantNode {
        let plant = SimulatedPlant::new(&plant_config(variant), 5).unwrap();
        let codec = CodecConfig::new(1, 7).with_key(Key::from_bytes(KEY));
        let config = PlantNodeConfig {
            physics_step: MS,
            period: PERIOD,
            duration,
            daq_writer: Some(4),
        };
        PlantNode::new(plant, codec, config).unwrap()
    }

    fn at_us(us: i64) -> RefTime {
        EPOCH + TimeDelta::from_micros(us)
    }

    fn link_key() -> ncs_daq::wire::LinkKey {
        ncs_daq::wire::LinkKey::derive(&Key::from_bytes(KEY))
    }

    /// Sends `request` at `now`; the decoded reply, if any.
    fn ask(node: &mut PlantNode, now: RefTime, request: &Request) -> Option<Reply> {
        let mut bytes = [0u8; MAX_PACKET_LEN];
        let len = encode_request(request, 4, Some(&link_key()), &mut bytes).unwrap();
        let mut out = [0u8; MAX_PACKET_LEN];
        match node.handle_datagram(now, &bytes[..len], &mut out).unwrap() {
            Handled::Daq(served) => served.reply_len().map(|len| {
                decode_reply(&out[..len], Some(&link_key()))
                    .unwrap()
                    .message
            }),
            other => panic!("not a DAQ request: {other:?}"),
        }
    }

    /// The supervisor (node 9) with `key`, in run `run_id`.
    struct Supervisor(Codec);

    impl Supervisor {
        fn new(key: [u8; 32], run_id: u32) -> Self {
            Supervisor(Codec::new(
                CodecConfig::new(9, run_id).with_key(Key::from_bytes(key)),
            ))
        }

        fn encode(&mut self, command: RunControl, now: RefTime) -> Vec<u8> {
            let mut buf = [0u8; BUFFER_LEN];
            self.0
                .encode_to(&Message::RunControl(command), 1, now, &mut buf)
                .unwrap()
                .to_vec()
        }
    }

    fn send(node: &mut PlantNode, now: RefTime, bytes: &[u8]) -> Result<Handled, DropReason> {
        node.handle_datagram(now, bytes, &mut [0u8; MAX_PACKET_LEN])
    }

    #[test]
    fn a_read_request_is_answered_with_the_plants_outputs_at_its_grid_instant() {
        let mut node = node(ArxVariant::Nominal, None);
        node.start(EPOCH).unwrap();
        // The same plant stepped directly, with the same write and read instants.
        let mut offline = GridPlant::new(
            SimulatedPlant::new(&plant_config(ArxVariant::Nominal), 5).unwrap(),
            MS,
        )
        .unwrap();
        offline.start(EPOCH).unwrap();

        let write = Request::WriteInputs {
            id: 1,
            ack: true,
            inputs: vec![4.0, -3.0],
        };
        assert_eq!(
            ask(&mut node, at_us(10_040), &write),
            Some(Reply::Written { id: 1 })
        );
        offline.write_inputs(at_us(10_040), &[4.0, -3.0]);

        let reply = ask(&mut node, at_us(250_700), &Request::ReadOutputs { id: 2 });
        let mut expected = vec![0.0; 2];
        offline.read_outputs(at_us(250_700), &mut expected);
        assert_eq!(
            reply,
            Some(Reply::Outputs {
                id: 2,
                // The outputs are those of the last grid instant at or before the read.
                plant_time_ns: at_us(250_000).as_nanos(),
                values: expected.clone(),
            })
        );
        assert!(expected.iter().all(|y| y.abs() > 0.1), "{expected:?}");
        let daq = node.snapshot().daq;
        assert_eq!((daq.reads, daq.writes, daq.malformed), (1, 1, 0));
    }

    #[test]
    fn malformed_and_forged_datagrams_are_counted_and_dropped() {
        let mut node = node(ArxVariant::Nominal, None);
        let now = at_us(0);
        // DAQ garbage: a bad magic, a DAQ header with a bad body, a version we do not speak.
        for bytes in [&b"hello"[..], &[0xDA, 2, 1, 4, 0, 9, 9], &[0xDA, 7, 1, 0]] {
            assert!(matches!(
                send(&mut node, now, bytes),
                Err(DropReason::Daq(_))
            ));
        }
        // Run control that does not authenticate, of another run, and cut short.
        let forged = Supervisor::new([4; 32], 7).encode(RunControl::Stop, now);
        let other_run = Supervisor::new(KEY, 8).encode(RunControl::Stop, now);
        let valid = Supervisor::new(KEY, 7).encode(RunControl::Stop, now);
        for bytes in [&forged[..], &other_run[..], &valid[..valid.len() - 3]] {
            assert!(matches!(
                send(&mut node, now, bytes),
                Err(DropReason::Decode(_))
            ));
        }
        // A valid packet of a kind the plant does not take.
        let mut sensor = Codec::new(CodecConfig::new(2, 7).with_key(Key::from_bytes(KEY)));
        let mut buf = [0u8; BUFFER_LEN];
        let sample = Message::SensorSample(SensorSample {
            k: 0,
            sampled_at: now,
            outputs: vec![1.0],
            actuator: None,
        });
        let bytes = sensor
            .encode_to(&sample, 1, now, &mut buf)
            .unwrap()
            .to_vec();
        assert!(matches!(
            send(&mut node, now, &bytes),
            Err(DropReason::UnexpectedKind(MessageKind::SensorSample))
        ));

        let snapshot = node.snapshot();
        assert_eq!(snapshot.state, RunState::Idle, "nothing stopped the plant");
        assert_eq!(
            (snapshot.daq.malformed, snapshot.daq.unsupported_version),
            (2, 1)
        );
        let decode = snapshot.run_control.decode;
        assert_eq!(
            (decode.bad_tag, decode.wrong_run, decode.accepted),
            (1, 1, 1)
        );
        assert_eq!(snapshot.run_control.unexpected_kind, 1);
        assert_eq!(snapshot.run_control.stops, 0);
    }

    #[test]
    fn start_is_checked_and_stop_ends_the_plant() {
        let mut node = node(ArxVariant::Nominal, None);
        let wrong_period = RunControl::Start {
            epoch: EPOCH,
            period: TimeDelta::from_millis(20),
        };
        let start = RunControl::Start {
            epoch: EPOCH,
            period: PERIOD,
        };
        let other_epoch = RunControl::Start {
            epoch: EPOCH + MS,
            period: PERIOD,
        };
        let now = EPOCH - MS;
        let mut supervisor = Supervisor::new(KEY, 7);
        assert!(matches!(
            send(&mut node, now, &supervisor.encode(wrong_period, now)),
            Err(DropReason::StartRefused(_))
        ));
        assert_eq!(node.state(), RunState::Idle);
        assert_eq!(
            send(&mut node, now, &supervisor.encode(start, now)).unwrap(),
            Handled::Command {
                command: start,
                state: RunState::Running
            }
        );
        assert!(matches!(
            send(&mut node, now, &supervisor.encode(other_epoch, now)),
            Err(DropReason::StartRefused(_))
        ));
        let hold = supervisor.encode(RunControl::Hold, now);
        assert!(matches!(
            send(&mut node, now, &hold),
            Ok(Handled::Ignored { .. })
        ));
        assert_eq!(node.epoch(), Some(EPOCH));

        // The physics follows time; Stop takes it up to the Stop's arrival and no further.
        node.handle_timeout(at_us(30_000));
        let stop_at = at_us(45_500);
        assert_eq!(
            send(
                &mut node,
                stop_at,
                &supervisor.encode(RunControl::Stop, stop_at)
            )
            .unwrap(),
            Handled::Command {
                command: RunControl::Stop,
                state: RunState::Stopped
            }
        );
        assert_eq!(node.grid().plant_time(), Some(at_us(45_000)));
        assert_eq!(node.handle_timeout(at_us(900_000)), 0);
        assert_eq!(node.poll_timeout(), None);
        let mut request = [0u8; MAX_PACKET_LEN];
        let len = encode_request(
            &Request::ReadOutputs { id: 1 },
            2,
            Some(&link_key()),
            &mut request,
        )
        .unwrap();
        assert!(matches!(
            send(&mut node, at_us(900_000), &request[..len]),
            Err(DropReason::Stopped)
        ));
        assert_eq!(node.grid().plant_time(), Some(at_us(45_000)));
        assert_eq!(node.drain_trace().count(), 45);

        let snapshot = node.snapshot();
        assert_eq!(snapshot.state, RunState::Stopped);
        let rc = snapshot.run_control;
        assert_eq!(
            (rc.starts, rc.starts_refused, rc.stops, rc.commands_ignored),
            (1, 2, 1, 1)
        );
        assert_eq!(rc.decode.accepted, 5);
        assert_eq!(snapshot.refused_after_stop, 1);
        assert_eq!(snapshot.daq.reads, 0);
        assert_eq!(snapshot.trace_rows, 45);
        assert_eq!(snapshot.plant_time, TimeDelta::from_millis(45));
    }

    #[test]
    fn every_step_is_drained_once_and_contacts_are_listed_when_taken() {
        // The integrating model under a large constant current runs into the +25 mm stop.
        let mut node = node(
            ArxVariant::Integrating,
            Some(TimeDelta::from_millis(20_000)),
        );
        node.start(EPOCH).unwrap();
        let write = Request::WriteInputs {
            id: 1,
            ack: false,
            inputs: vec![40.0, 0.0],
        };
        assert_eq!(ask(&mut node, EPOCH, &write), None);
        assert_eq!(node.poll_timeout(), Some(at_us(1_000)));
        assert_eq!(node.handle_timeout(at_us(30_000_000)), 20_000);
        assert!(node.finished());
        assert_eq!(node.poll_timeout(), None);
        // Listed when the step was taken, before anything was drained.
        let snapshot = node.snapshot();
        assert_eq!(snapshot.stroke_limits.len(), 1);
        assert_eq!(snapshot.plant.stroke_limit_faults, 1);
        assert_eq!(snapshot.trace_rows, 0);
        let contact = snapshot.stroke_limits[0];
        assert_eq!(
            (contact.axis, contact.end),
            (0, crate::fault::StrokeEnd::Upper)
        );

        let steps: Vec<GroundTruthStep> = node.drain_trace().collect();
        assert_eq!(steps.len(), 20_000);
        for (n, step) in steps.iter().enumerate() {
            assert_eq!(step.end(), EPOCH + MS.saturating_mul(n as i64 + 1));
            assert_eq!(step.epoch, EPOCH);
        }
        let with_contact: Vec<_> = steps
            .iter()
            .flat_map(|step| step.stroke_limits().map(move |c| (step.end(), c)))
            .collect();
        assert_eq!(with_contact.len(), 1);
        let (end, listed) = with_contact[0];
        assert_eq!(listed, contact);
        assert!(listed.t_ns <= end.as_nanos() && listed.t_ns > (end - MS).as_nanos());
        assert_eq!(node.drain_trace().count(), 0);
        assert_eq!(node.snapshot().trace_rows, 20_000);
        assert_eq!(node.snapshot().true_outputs[0], 25.0);
    }
}
