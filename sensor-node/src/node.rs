//! [`SensorNode`]: the sensor node's datagram core, the one piece of sensor code both engines
//! drive.
//!
//! It owns the signal path ([`SensorCore`]), the node's protocol [`Codec`] and every counter of
//! the sensor's stats file, and reads no clock, DAQ or socket:
//!
//! - [`SensorNode::handle_reading`]`(frame, send_at, out)`: a DAQ frame read at an explicit
//!   sample instant ([`DaqFrame`]). When it completes a control step, the encoded
//!   `SensorSample` (header stamped `send_at`) is written into `out`
//!   ([`ReadingOutcome::Send`]) and the step's [`SampleRecord`] is in
//!   [`SensorNode::record`]. The engine sends the datagram and reports how that went
//!   ([`SensorNode::handle_sent`], [`SensorNode::handle_send_failed`]); a read that failed is
//!   reported with [`SensorNode::handle_read_error`].
//! - [`SensorNode::handle_datagram`]`(now, bytes)`: what the sensor receives, which is run
//!   control: `Start { epoch, period }` with the run's period starts the run, `Stop` ends it,
//!   `Hold`, `EmergencyStop` and `Resume` act on the actuator and the controller and are
//!   counted as ignored (the sensor keeps measuring, which is what an operator wants to see
//!   meanwhile). Everything refused (malformed, forged, replayed, another run, another kind)
//!   is counted and returned as a [`DropReason`].
//! - [`SensorNode::snapshot`]: everything it counts, for the stats file.
//!
//! The real-time daemon (`ncs_shell::sensor`) calls it from its tick thread with the DAQ's
//! readings and from its receive thread with the datagrams; the virtual-time testbed calls it
//! with the plant's outputs at the simulated DAQ round trip's midpoint. The trace row is the
//! node's record plus the engine's timing ([`crate::record::SampleRow`]).
//!
//! ```
//! use ncs_daq::DaqReading;
//! use ncs_protocol::CodecConfig;
//! use ncs_protocol::time::{RefTime, TimeDelta};
//! use sensor_node::{DaqFrame, ReadingOutcome, SensorConfig, SensorNode};
//!
//! let period = TimeDelta::from_millis(10);
//! let mut node = SensorNode::new(&SensorConfig::default(), CodecConfig::new(2, 7), period)?;
//! let mut out = [0u8; ncs_protocol::BUFFER_LEN];
//! let at = RefTime::from_nanos(20_000);
//! let frame = DaqFrame {
//!     k_fast: 0,
//!     sampled_at: at,
//!     values: &[1.0, 2.0],
//!     reading: DaqReading { plant_time: None, attempts: 1 },
//! };
//! if let ReadingOutcome::Send { len, .. } = node.handle_reading(frame, at, &mut out) {
//!     // send out[..len] to the controller, then:
//!     node.handle_sent();
//! }
//! # Ok::<(), sensor_node::NodeError>(())
//! ```

use ncs_daq::{DaqError, DaqReading};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    Codec, CodecConfig, CommandOutcome, DecodeError, DropCounters, EncodeError, Message,
    NodeRunState, RelayedReport, RunControl, RunControlAck, SensorSample, node_id,
};
use serde::Serialize;

use crate::config::{ConfigError, SensorConfig};
use crate::record::SampleRecord;
use crate::sensor::{SampleError, SensorCore, SensorCounters};

/// Why the node cannot be built, or does not fit its DAQ.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NodeError {
    /// The `[sensor]` section is inconsistent.
    #[error("invalid sensor configuration")]
    Config(#[from] ConfigError),
    /// The control period is not a whole number of nanoseconds per fast sample.
    #[error("period {period:?} is not divisible into {samples} fast samples")]
    SamplePeriod {
        /// The control period.
        period: TimeDelta,
        /// Fast samples per period.
        samples: u64,
    },
    /// The DAQ has another number of outputs than `[sensor] channels`.
    #[error("the DAQ has {daq} outputs, [sensor] channels = {configured}")]
    Channels {
        /// What the DAQ reports.
        daq: usize,
        /// What the config says.
        configured: usize,
    },
}

/// Where the run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunState {
    /// Waiting for `Start`.
    Idle,
    /// Started: the engine ticks from the epoch.
    Running,
    /// `Stop` arrived: the engine ends the run.
    Stopped,
}

impl RunState {
    /// The state as a run-control acknowledgement reports it.
    pub fn acknowledged(self) -> NodeRunState {
        match self {
            RunState::Idle => NodeRunState::Idle,
            RunState::Running => NodeRunState::Running,
            RunState::Stopped => NodeRunState::Stopped,
        }
    }
}

/// A DAQ frame as the engine read it.
#[derive(Debug, Clone, Copy)]
pub struct DaqFrame<'a> {
    /// The fast sample index (sample `k_fast` is due at `epoch + k_fast / sample_rate`).
    pub k_fast: u64,
    /// When the plant was sampled, in reference time (the engine's estimate, e.g. the DAQ
    /// round trip's midpoint).
    pub sampled_at: RefTime,
    /// One value per channel.
    pub values: &'a [f64],
    /// What the DAQ said besides the values.
    pub reading: DaqReading,
}

/// What a frame led to.
#[derive(Debug, Clone, PartialEq, Eq)]
#[must_use = "a sample to send is in the output buffer"]
pub enum ReadingOutcome {
    /// Send `out[..len]` to the controller: the `SensorSample` of step `k`. Its record is in
    /// [`SensorNode::record`]; report the send with [`SensorNode::handle_sent`] or
    /// [`SensorNode::handle_send_failed`].
    Send {
        /// The control step.
        k: u64,
        /// Datagram length.
        len: usize,
    },
    /// The measurement of step `k` could not be encoded (counted); its record, with nothing
    /// sent, is in [`SensorNode::record`].
    Unsent {
        /// The control step.
        k: u64,
        /// Why.
        error: EncodeError,
    },
    /// The frame was filtered; no measurement is due.
    Quiet,
    /// The signal path refused the frame (counted; nothing changed).
    Refused(SampleError),
}

impl ReadingOutcome {
    /// Whether the frame produced a measurement, i.e. a record and a trace row.
    pub fn has_record(&self) -> bool {
        matches!(
            self,
            ReadingOutcome::Send { .. } | ReadingOutcome::Unsent { .. }
        )
    }
}

/// What an accepted datagram did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Handled {
    /// A run-control command was applied (or repeated one in force); the state is now
    /// `state`.
    Command {
        /// The command.
        command: RunControl,
        /// The state after it.
        state: RunState,
    },
    /// A valid command that does not apply to the sensor (`Hold`, `EmergencyStop`, `Resume`);
    /// counted as ignored.
    Ignored {
        /// The command.
        command: RunControl,
    },
    /// An actuator report (`[actuator] report-to = "sensor"`), kept to be relayed in the next
    /// sample after its step if it is the newest so far.
    Report {
        /// Its step.
        step: u64,
    },
}

/// Why a received datagram was dropped. Each is counted ([`SensorNodeSnapshot`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DropReason {
    /// Malformed, unauthenticated, of another run, stale or replayed (counted by cause in the
    /// codec's counters).
    #[error("refused by the codec: {0}")]
    Decode(#[from] DecodeError),
    /// A valid packet of a kind the sensor does not take.
    #[error("unexpected {0:?} packet")]
    UnexpectedKind(MessageKind),
    /// A `Start` that does not apply: another period, or the run has ended.
    #[error("start refused: {0}")]
    StartRefused(&'static str),
}

/// DAQ read outcomes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct DaqCounters {
    /// Reads that returned values.
    pub reads: u64,
    /// Extra requests those reads needed.
    pub read_retries: u64,
    /// Reads that timed out (the sample is missed).
    pub read_timeouts: u64,
    /// Reads that failed otherwise.
    pub read_errors: u64,
}

/// Samples sent to the controller.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SendCounters {
    /// `SensorSample`s sent.
    pub sent: u64,
    /// Samples the codec refused to encode.
    pub encode_errors: u64,
    /// `send` failures.
    pub send_errors: u64,
}

/// Everything the node knows and counted, for the stats file (`ncs_shell::sensor::SensorStats`
/// adds what only the engine measures).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SensorNodeSnapshot {
    /// The node id (the codec's sender id).
    pub node_id: u16,
    /// The run id.
    pub run_id: u32,
    /// The run state.
    pub state: RunState,
    /// The epoch, once started.
    pub epoch: Option<RefTime>,
    /// The fast sample period.
    pub sample_period: TimeDelta,
    /// DAQ read outcomes.
    pub daq: DaqCounters,
    /// The signal path's counters.
    pub core: SensorCounters,
    /// Samples sent.
    pub send: SendCounters,
    /// The codec's counters for what was received (accepted, and dropped by cause).
    pub decode: DropCounters,
    /// Valid packets of a kind the sensor does not take.
    pub unexpected_kind: u64,
    /// `Start`s refused (another period).
    pub starts_refused: u64,
    /// Run-control commands that do not apply to a sensor (`Hold`, `EmergencyStop`,
    /// `Resume`).
    pub commands_ignored: u64,
    /// Actuator reports received (`[actuator] report-to = "sensor"`).
    pub reports_received: u64,
    /// Actuator reports relayed in a sample.
    pub reports_relayed: u64,
}

/// The sensor node core. See the module docs.
#[derive(Debug)]
pub struct SensorNode {
    core: SensorCore,
    codec: Codec,
    period: TimeDelta,
    sample_period: TimeDelta,
    channels: usize,
    state: RunState,
    epoch: Option<RefTime>,
    outgoing: Message,
    record: SampleRecord,
    daq: DaqCounters,
    send: SendCounters,
    unexpected_kind: u64,
    starts_refused: u64,
    commands_ignored: u64,
    /// The newest actuator report not yet relayed.
    relay: Option<RelayedReport>,
    reports_received: u64,
    reports_relayed: u64,
    run_control_ack: Option<RunControlAck>,
}

impl SensorNode {
    /// A node running `config` in a run of control period `period`, speaking the protocol as
    /// `codec` says (node id, run id, key). Fails on an inconsistent `[sensor]` section or a
    /// period that is not a whole number of nanoseconds per fast sample.
    pub fn new(
        config: &SensorConfig,
        codec: CodecConfig,
        period: TimeDelta,
    ) -> Result<Self, NodeError> {
        let core = SensorCore::new(config)?;
        let samples = core.samples_per_period();
        let fast_ns = i64::try_from(samples)
            .ok()
            .filter(|&n| n > 0 && period.as_nanos() % n == 0)
            .map(|n| period.as_nanos() / n)
            .ok_or(NodeError::SamplePeriod { period, samples })?;
        let outputs = core.output_count();
        Ok(SensorNode {
            outgoing: Message::SensorSample(SensorSample {
                k: 0,
                sampled_at: RefTime::from_nanos(0),
                outputs: Vec::with_capacity(outputs),
                actuator: None,
            }),
            record: SampleRecord::new(outputs),
            core,
            codec: Codec::new(codec),
            period,
            sample_period: TimeDelta::from_nanos(fast_ns),
            channels: config.channels,
            state: RunState::Idle,
            epoch: None,
            daq: DaqCounters::default(),
            send: SendCounters::default(),
            unexpected_kind: 0,
            starts_refused: 0,
            commands_ignored: 0,
            relay: None,
            reports_received: 0,
            reports_relayed: 0,
            run_control_ack: None,
        })
    }

    /// Checks that a DAQ with `outputs` outputs gives one value per configured channel.
    pub fn check_daq_outputs(&self, outputs: usize) -> Result<(), NodeError> {
        if outputs == self.channels {
            Ok(())
        } else {
            Err(NodeError::Channels {
                daq: outputs,
                configured: self.channels,
            })
        }
    }

    /// Raw channels per frame (`[sensor] channels`).
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Values per measurement sent (channels, then velocities).
    pub fn output_count(&self) -> usize {
        self.core.output_count()
    }

    /// Fast samples per control period.
    pub fn samples_per_period(&self) -> u64 {
        self.core.samples_per_period()
    }

    /// The fast sample period: the control period over [`SensorNode::samples_per_period`].
    pub fn sample_period(&self) -> TimeDelta {
        self.sample_period
    }

    /// The run state.
    pub fn state(&self) -> RunState {
        self.state
    }

    /// The epoch of the run, once started.
    pub fn epoch(&self) -> Option<RefTime> {
        self.epoch
    }

    /// Starts the run with fast sample `k_fast` due at `epoch + k_fast * sample_period`: what
    /// a `Start { epoch, period }` with the run's period does (the engine calls it directly
    /// when the epoch comes from its configuration). A started run keeps its epoch; a stopped
    /// one stays stopped.
    pub fn start(&mut self, epoch: RefTime) -> Result<RunState, DropReason> {
        match self.state {
            RunState::Idle => {
                self.epoch = Some(epoch);
                self.state = RunState::Running;
                Ok(self.state)
            }
            // A repeated Start (the supervisor retries) changes nothing.
            RunState::Running => Ok(self.state),
            RunState::Stopped => Err(DropReason::StartRefused("the run has stopped")),
        }
    }

    /// The record of the last measurement (see [`SampleRecord`]).
    pub fn record(&self) -> &SampleRecord {
        &self.record
    }

    /// Feeds a DAQ frame; when it completes a control step, writes the encoded
    /// `SensorSample`, its header stamped `send_at`, into `out` (give it
    /// [`ncs_protocol::BUFFER_LEN`] bytes). See [`ReadingOutcome`].
    pub fn handle_reading(
        &mut self,
        frame: DaqFrame<'_>,
        send_at: RefTime,
        out: &mut [u8],
    ) -> ReadingOutcome {
        self.daq.reads += 1;
        self.daq.read_retries += u64::from(frame.reading.attempts.saturating_sub(1));
        let sample = match self
            .core
            .handle_sample(frame.sampled_at, frame.k_fast, frame.values)
        {
            Ok(Some(sample)) => sample,
            Ok(None) => return ReadingOutcome::Quiet,
            Err(error) => {
                tracing::warn!(%error, "Frame refused by the core");
                return ReadingOutcome::Refused(error);
            }
        };
        let record = &mut self.record;
        record.k = sample.k;
        record.k_fast = frame.k_fast;
        record.sampled_at = sample.sampled_at;
        record.plant_time = frame.reading.plant_time;
        record.outputs.clear();
        record.outputs.extend_from_slice(&sample.outputs);
        record.sent_at = None;
        if let Message::SensorSample(message) = &mut self.outgoing {
            message.k = sample.k;
            message.sampled_at = sample.sampled_at;
            message.outputs.clear();
            message.outputs.extend_from_slice(&sample.outputs);
            // The newest report of a step before k goes with sample k, once (thesis §1.3 of
            // the timing model: S_k carries what the actuator applied at k - 1).
            message.actuator = match self.relay.take() {
                Some(report) if report.step < sample.k => {
                    self.reports_relayed += 1;
                    Some(report)
                }
                kept => {
                    self.relay = kept;
                    None
                }
            };
        }
        match self.codec.encode(&self.outgoing, send_at, out) {
            Ok(bytes) => {
                self.record.sent_at = Some(send_at);
                ReadingOutcome::Send {
                    k: sample.k,
                    len: bytes.len(),
                }
            }
            Err(error) => {
                self.send.encode_errors += 1;
                tracing::warn!(%error, k = sample.k, "Could not encode sample");
                ReadingOutcome::Unsent { k: sample.k, error }
            }
        }
    }

    /// The datagram of the last [`ReadingOutcome::Send`] was sent.
    pub fn handle_sent(&mut self) {
        self.send.sent += 1;
    }

    /// The datagram of the last [`ReadingOutcome::Send`] could not be sent: counted, and the
    /// record says nothing was sent. Returns the send failures so far (for the engine's log).
    pub fn handle_send_failed(&mut self) -> u64 {
        self.send.send_errors += 1;
        self.record.sent_at = None;
        self.send.send_errors
    }

    /// A DAQ read failed (the sample is missed): counted by kind. Returns the failures of
    /// that kind so far (for the engine's log).
    pub fn handle_read_error(&mut self, error: &DaqError) -> u64 {
        match error {
            DaqError::Timeout { .. } => {
                self.daq.read_timeouts += 1;
                self.daq.read_timeouts
            }
            _ => {
                self.daq.read_errors += 1;
                self.daq.read_errors
            }
        }
    }

    /// Handles one received datagram that arrived at `now` (reference time). See the module
    /// docs; every refusal is counted.
    pub fn handle_datagram(&mut self, now: RefTime, bytes: &[u8]) -> Result<Handled, DropReason> {
        let received = self.codec.decode(bytes, now)?;
        let command = match received.message {
            Message::RunControl(command) => command,
            Message::ActuatorReport(report) => {
                self.reports_received += 1;
                let step = report.step;
                if self.relay.as_ref().is_none_or(|r| step > r.step) {
                    self.relay = Some(RelayedReport {
                        step,
                        applied: report.applied,
                        tau_ca: report.tau_ca,
                    });
                }
                return Ok(Handled::Report { step });
            }
            other => {
                self.unexpected_kind += 1;
                return Err(DropReason::UnexpectedKind(other.kind()));
            }
        };
        let result = self.on_run_control(now, command);
        self.run_control_ack = Some(RunControlAck {
            seq: received.header.seq,
            command,
            state: self.state.acknowledged(),
            outcome: match &result {
                Ok(_) => CommandOutcome::Applied,
                Err(error) => CommandOutcome::refused(error.to_string()),
            },
        });
        result
    }

    /// The acknowledgement of the run-control command [`SensorNode::handle_datagram`] took
    /// last, encoded into `out` for the supervisor and stamped `now`: `out[..len]` goes to
    /// the address the command came from. `None` when none is waiting. A command that does
    /// not act on the sensor (`Hold`, `EmergencyStop`, `Resume`) is answered as applied, with
    /// the sensor's state. Call it after every datagram; one not polled is replaced by the
    /// next.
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

    fn on_run_control(&mut self, now: RefTime, command: RunControl) -> Result<Handled, DropReason> {
        match command {
            RunControl::Start { epoch, period } => {
                if self.state == RunState::Idle && period != self.period {
                    self.starts_refused += 1;
                    tracing::warn!(?period, expected = ?self.period, "Start with another period refused");
                    return Err(DropReason::StartRefused("its period is not the run's"));
                }
                let state = self
                    .start(epoch)
                    .inspect_err(|_| self.starts_refused += 1)?;
                Ok(Handled::Command { command, state })
            }
            RunControl::Stop => {
                tracing::info!(at_ns = now.as_nanos(), "Stop");
                self.state = RunState::Stopped;
                Ok(Handled::Command {
                    command,
                    state: self.state,
                })
            }
            RunControl::Hold | RunControl::EmergencyStop | RunControl::Resume => {
                // They act on the actuator and the controller; the sensor keeps measuring.
                self.commands_ignored += 1;
                tracing::info!(?command, "Command does not apply to the sensor");
                Ok(Handled::Ignored { command })
            }
        }
    }

    /// Everything the node counted, as one value.
    pub fn snapshot(&self) -> SensorNodeSnapshot {
        let codec = self.codec.config();
        SensorNodeSnapshot {
            node_id: codec.node,
            run_id: codec.run_id,
            state: self.state,
            epoch: self.epoch,
            sample_period: self.sample_period,
            daq: self.daq,
            core: self.core.counters(),
            send: self.send,
            decode: *self.codec.counters(),
            unexpected_kind: self.unexpected_kind,
            starts_refused: self.starts_refused,
            commands_ignored: self.commands_ignored,
            reports_received: self.reports_received,
            reports_relayed: self.reports_relayed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::FilterKind;
    use ncs_protocol::wire::MessageKind;
    use ncs_protocol::{ActuatorReport, BUFFER_LEN, Key};

    const PERIOD: TimeDelta = TimeDelta::from_millis(10);
    const KEY: [u8; 32] = [5; 32];

    fn unfiltered() -> SensorConfig {
        let mut config = SensorConfig::default();
        config.filter.kind = FilterKind::None;
        config
    }

    fn node() -> SensorNode {
        let codec = CodecConfig::new(2, 7)
            .with_key(Key::from_bytes(KEY))
            .sending(MessageKind::SensorSample, 3);
        SensorNode::new(&unfiltered(), codec, PERIOD).unwrap()
    }

    fn at_us(us: i64) -> RefTime {
        RefTime::from_nanos(1_000_000_000) + TimeDelta::from_micros(us)
    }

    fn reading(plant_time: Option<RefTime>) -> DaqReading {
        DaqReading {
            plant_time,
            attempts: 2,
        }
    }

    /// Encodes `message` with `codec`, to the sensor (node 2).
    fn datagram(codec: &mut Codec, message: Message, now: RefTime) -> Vec<u8> {
        let mut buf = [0u8; BUFFER_LEN];
        codec
            .encode_to(&message, 2, now, &mut buf)
            .unwrap()
            .to_vec()
    }

    fn supervisor(key: [u8; 32], run_id: u32) -> Codec {
        Codec::new(CodecConfig::new(9, run_id).with_key(Key::from_bytes(key)))
    }

    #[test]
    fn actuator_reports_go_with_the_next_sample_after_their_step_once() {
        // `[actuator] report-to = "sensor"`: the actuator (node 4) reports to the sensor.
        let codec = CodecConfig::new(2, 7)
            .with_key(Key::from_bytes(KEY))
            .sending(MessageKind::SensorSample, 3)
            .accepting(MessageKind::ActuatorReport, 4);
        let mut node = SensorNode::new(&unfiltered(), codec, PERIOD).unwrap();
        node.start(at_us(0)).unwrap();
        let mut actuator = Codec::new(CodecConfig::new(4, 7).with_key(Key::from_bytes(KEY)));
        let mut controller = Codec::new(CodecConfig::new(3, 7).with_key(Key::from_bytes(KEY)));
        let report = |step: u64| ActuatorReport {
            step,
            applied: vec![step as f64 + 0.5],
            source: ncs_protocol::AppliedSource::FreshSlot,
            newest_plan: Some(step),
            tau_ca: Some(TimeDelta::from_micros(7_000 + step as i64)),
            buffer_depth: 3,
            counters: ncs_protocol::ActuatorCounters::default(),
        };
        let mut out = [0u8; BUFFER_LEN];
        let mut relayed = Vec::new();
        for k_fast in 0..40u64 {
            let t = at_us(k_fast as i64 * 1_000 + 20);
            // Reports of steps 1 and 2, each in just before the sample of its own step: that
            // sample cannot carry it (its step is not before the sample's), and report 2
            // replaces report 1 before sample 2 goes, so only report 2 is relayed, by sample 3.
            if k_fast % 10 == 0 && (1..=2).contains(&(k_fast / 10)) {
                let k = k_fast / 10;
                let bytes = datagram(&mut actuator, report(k).into(), t);
                assert_eq!(
                    node.handle_datagram(t, &bytes),
                    Ok(Handled::Report { step: k })
                );
            }
            let values = [0.0, 0.0];
            let frame = DaqFrame {
                k_fast,
                sampled_at: t,
                values: &values,
                reading: reading(None),
            };
            if let ReadingOutcome::Send { k, len } = node.handle_reading(frame, t, &mut out) {
                node.handle_sent();
                let Message::SensorSample(sample) =
                    controller.decode(&out[..len], t).unwrap().message
                else {
                    panic!("not a sample");
                };
                relayed.push((k, sample.actuator.map(|r| (r.step, r.applied, r.tau_ca))));
            }
        }
        let tau = |step: i64| Some(TimeDelta::from_micros(7_000 + step));
        assert_eq!(
            relayed,
            vec![
                (0, None),
                (1, None),
                (2, None),
                (3, Some((2, vec![2.5], tau(2)))),
            ]
        );
        assert_eq!(node.snapshot().reports_received, 2);
        assert_eq!(node.snapshot().reports_relayed, 1);
    }

    #[test]
    fn a_reading_that_completes_a_step_is_sent_as_an_encoded_sample() {
        let mut node = node();
        node.start(at_us(0)).unwrap();
        let mut controller = Codec::new(CodecConfig::new(3, 7).with_key(Key::from_bytes(KEY)));
        let mut out = [0u8; BUFFER_LEN];
        let mut sent = Vec::new();
        for k_fast in 0..20u64 {
            let sampled_at = at_us(k_fast as i64 * 1_000 + 20);
            let values = [k_fast as f64, -2.0 * k_fast as f64];
            let frame = DaqFrame {
                k_fast,
                sampled_at,
                values: &values,
                reading: reading(Some(at_us(k_fast as i64 * 1_000))),
            };
            let send_at = sampled_at + TimeDelta::from_micros(25);
            match node.handle_reading(frame, send_at, &mut out) {
                ReadingOutcome::Send { k, len } => {
                    node.handle_sent();
                    let received = controller.decode(&out[..len], send_at).unwrap();
                    assert_eq!(received.header.timestamp, send_at);
                    assert_eq!(received.header.sender, 2);
                    sent.push((k, received.message, node.record().clone()));
                }
                ReadingOutcome::Quiet => {}
                other => panic!("k_fast {k_fast}: {other:?}"),
            }
        }
        assert_eq!(sent.len(), 2);
        for (step, (k, message, record)) in sent.into_iter().enumerate() {
            let k_fast = step as u64 * 10;
            let sampled_at = at_us(k_fast as i64 * 1_000 + 20);
            assert_eq!(k, step as u64);
            assert_eq!(
                message,
                Message::SensorSample(SensorSample {
                    k,
                    sampled_at,
                    outputs: vec![k_fast as f64, -2.0 * k_fast as f64],
                    actuator: None,
                })
            );
            assert_eq!(
                record,
                SampleRecord {
                    k,
                    k_fast,
                    sampled_at,
                    plant_time: Some(at_us(k_fast as i64 * 1_000)),
                    outputs: vec![k_fast as f64, -2.0 * k_fast as f64],
                    sent_at: Some(sampled_at + TimeDelta::from_micros(25)),
                }
            );
        }
        let snapshot = node.snapshot();
        assert_eq!((snapshot.daq.reads, snapshot.daq.read_retries), (20, 20));
        assert_eq!(
            snapshot.send,
            SendCounters {
                sent: 2,
                encode_errors: 0,
                send_errors: 0
            }
        );
        assert_eq!(snapshot.core.emitted, 2);
        assert_eq!(snapshot.sample_period, TimeDelta::from_millis(1));
    }

    #[test]
    fn a_refused_frame_or_a_failed_send_leaves_no_sample_sent() {
        let mut node = node();
        let mut out = [0u8; BUFFER_LEN];
        let frame = |k_fast, values: &'static [f64]| DaqFrame {
            k_fast,
            sampled_at: at_us(0),
            values,
            reading: reading(None),
        };
        assert!(matches!(
            node.handle_reading(frame(0, &[1.0]), at_us(1), &mut out),
            ReadingOutcome::Refused(SampleError::ChannelCount {
                expected: 2,
                got: 1
            })
        ));
        let outcome = node.handle_reading(frame(0, &[1.0, 2.0]), at_us(1), &mut out);
        assert!(outcome.has_record(), "{outcome:?}");
        assert_eq!(node.record().sent_at, Some(at_us(1)));
        assert_eq!(node.handle_send_failed(), 1);
        assert_eq!(node.record().sent_at, None, "nothing left the node");
        assert_eq!(
            node.handle_read_error(&DaqError::Timeout {
                operation: "read",
                attempts: 3
            }),
            1
        );
        assert_eq!(
            node.handle_read_error(&DaqError::NonFiniteInput { index: 0 }),
            1
        );
        let snapshot = node.snapshot();
        assert_eq!(snapshot.send.sent, 0);
        assert_eq!(snapshot.send.send_errors, 1);
        assert_eq!(snapshot.core.wrong_channel_count, 1);
        assert_eq!(
            snapshot.daq,
            DaqCounters {
                reads: 2,
                read_retries: 2,
                read_timeouts: 1,
                read_errors: 1
            }
        );
    }

    #[test]
    fn malformed_and_forged_datagrams_are_counted_and_dropped() {
        let mut node = node();
        let now = at_us(0);
        let garbage: &[u8] = b"NC\x01garbage";
        assert!(matches!(
            node.handle_datagram(now, garbage),
            Err(DropReason::Decode(_))
        ));
        assert!(matches!(
            node.handle_datagram(now, &[]),
            Err(DropReason::Decode(_))
        ));
        let forged = datagram(&mut supervisor([6; 32], 7), RunControl::Stop.into(), now);
        let other_run = datagram(&mut supervisor(KEY, 8), RunControl::Stop.into(), now);
        for bytes in [forged, other_run] {
            assert!(matches!(
                node.handle_datagram(now, &bytes),
                Err(DropReason::Decode(_))
            ));
        }
        let sample = Message::SensorSample(SensorSample {
            k: 0,
            sampled_at: now,
            outputs: vec![0.0],
            actuator: None,
        });
        let sample = datagram(&mut supervisor(KEY, 7), sample, now);
        assert_eq!(
            node.handle_datagram(now, &sample),
            Err(DropReason::UnexpectedKind(MessageKind::SensorSample))
        );
        assert_eq!(node.state(), RunState::Idle, "no forged Stop took effect");
        let snapshot = node.snapshot();
        assert_eq!(
            (
                snapshot.decode.bad_tag,
                snapshot.decode.wrong_run,
                snapshot.decode.accepted
            ),
            (1, 1, 1)
        );
        assert_eq!(snapshot.unexpected_kind, 1);
    }

    #[test]
    fn run_control_starts_with_the_runs_period_ignores_hold_and_stops() {
        let mut node = node();
        let mut supervisor = supervisor(KEY, 7);
        let now = at_us(0);
        let mut send = |node: &mut SensorNode, command: RunControl| {
            let bytes = datagram(&mut supervisor, command.into(), now);
            node.handle_datagram(now, &bytes)
        };
        let epoch = at_us(100_000);
        let start = |epoch, period| RunControl::Start { epoch, period };
        assert!(matches!(
            send(&mut node, start(epoch, TimeDelta::from_millis(5))),
            Err(DropReason::StartRefused(_))
        ));
        assert_eq!(
            send(&mut node, RunControl::Hold),
            Ok(Handled::Ignored {
                command: RunControl::Hold
            })
        );
        assert_eq!(node.state(), RunState::Idle);
        assert_eq!(
            send(&mut node, start(epoch, PERIOD)),
            Ok(Handled::Command {
                command: start(epoch, PERIOD),
                state: RunState::Running
            })
        );
        // A repeated Start changes nothing, whatever it says.
        assert!(send(&mut node, start(at_us(7), PERIOD)).is_ok());
        assert_eq!(node.epoch(), Some(epoch));
        assert_eq!(
            send(&mut node, RunControl::Stop),
            Ok(Handled::Command {
                command: RunControl::Stop,
                state: RunState::Stopped
            })
        );
        assert!(matches!(
            send(&mut node, start(epoch, PERIOD)),
            Err(DropReason::StartRefused(_))
        ));
        assert_eq!(node.state(), RunState::Stopped);
        // The last command, the refused Start, is acknowledged with its reason and the
        // stopped state; one acknowledgement per copy.
        let mut out = [0u8; ncs_protocol::BUFFER_LEN];
        let len = node.poll_run_control_ack(now, &mut out).unwrap().unwrap();
        assert!(node.poll_run_control_ack(now, &mut out).is_none());
        let (header, message) =
            ncs_protocol::decode_packet(&out[..len], Some(&ncs_protocol::Key::from_bytes(KEY)))
                .unwrap();
        assert_eq!(header.destination, node_id::SUPERVISOR);
        let Message::RunControlAck(ack) = message else {
            panic!("not a run-control ack: {message:?}");
        };
        assert_eq!(ack.command, start(epoch, PERIOD));
        assert_eq!(ack.state, NodeRunState::Stopped);
        assert!(
            matches!(&ack.outcome, CommandOutcome::Refused { reason } if reason.contains("stopped")),
            "{ack:?}"
        );
        let snapshot = node.snapshot();
        assert_eq!((snapshot.starts_refused, snapshot.commands_ignored), (2, 1));
        assert_eq!(snapshot.decode.accepted, 6);
    }

    #[test]
    fn a_period_the_fast_rate_does_not_divide_and_a_wrong_daq_are_refused() {
        let codec = CodecConfig::new(2, 7).sending(MessageKind::SensorSample, 3);
        let odd = PERIOD + TimeDelta::from_nanos(1);
        assert!(matches!(
            SensorNode::new(&unfiltered(), codec.clone(), odd),
            Err(NodeError::SamplePeriod { samples: 10, .. })
        ));
        let node = SensorNode::new(&unfiltered(), codec, PERIOD).unwrap();
        assert!(node.check_daq_outputs(2).is_ok());
        assert!(matches!(
            node.check_daq_outputs(3),
            Err(NodeError::Channels {
                daq: 3,
                configured: 2
            })
        ));
    }
}
