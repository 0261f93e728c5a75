//! The sensor daemon: the shell that drives [`SensorNode`] in real time.
//!
//! What it does, in order:
//!
//! 1. [`SensorDaemon::bind`] builds the node (every configuration problem surfaces here),
//!    opens the node's UDP socket (kernel receive timestamps on) and starts the receive
//!    thread, which hands run-control packets to the node (authenticated when a key is
//!    configured; replays and other runs refused by the node's codec).
//! 2. [`SensorDaemon::run`] waits until the node has taken `Start { epoch, period }` (or gives
//!    it the epoch of the config), then ticks at `epoch + i * h / n` in reference time, `n`
//!    fast samples per control period (1 kHz for the thesis's 10 ms), through the node's time
//!    base.
//! 3. Each tick reads the [`Daq`] and hands the frame to the node; when the node completes a
//!    control step it returns the encoded `SensorSample`, which is sent to the controller, and
//!    a trace row is written (the node's record and this loop's timing). The time from the
//!    start of the DAQ read to the return of `send` is measured for every packet.
//! 4. It ends on `Stop` or after the configured duration, and writes the JSON stats
//!    ([`SensorStats::new`]: the node's snapshot and this loop's measurements).
//!
//! ## Time base
//!
//! Reference time reaches the daemon as a [`MappingHandle`]: on the reference node it holds
//! [`ClockMapping::IDENTITY`](ncs_protocol::time::ClockMapping::IDENTITY) for ever (its clock *is* reference time); on any other node the
//! clocksync client keeps it updated from another thread. The ticker follows the handle (the
//! new mapping is used from the next tick), receive stamps and packet stamps are converted
//! through it. Nothing in here assumes which node is the reference.
//!
//! Files written into the output directory: `sensor-trace.csv` ([`sensor_node::record::SampleRow`]) and
//! `sensor-stats.json` ([`SensorStats`]).

mod run_control;

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use ncs_daq::{Daq, DaqError};
use ncs_protocol::time::{LocalTime, RefTime, TimeDelta};
use ncs_runtime::clock::now_local;
use ncs_runtime::process::{RealtimeReport, apply_realtime};
use ncs_runtime::ticker::{
    LatenessHistogram, LatenessSummary, MappingHandle, Ticker, TickerConfig, TickerError,
    TickerStats,
};
use serde::Serialize;

use crate::exit::{EXIT_CONFIG, EXIT_SOFTWARE, ExitStatus};
use crate::io_error::{IoError, create_error};
use crate::logging::worth_logging;
use crate::receive::{NodeLink, ReceiveThread, SocketSetupError};
use crate::signal;
use crate::stats::write_stats;
use crate::time_base::TimeBase;
use crate::trace_file::{IncompleteTrace, TraceFile};

pub use crate::run::{RunConfig, RunEnd, StartMode};
pub use run_control::ReceiveCounters;
use run_control::{POLL, lock, receive_loop};

use sensor_node::config::SensorConfig;
pub use sensor_node::node::{DaqCounters, SendCounters};
use sensor_node::node::{
    DaqFrame, NodeError, ReadingOutcome, RunState, SensorNode, SensorNodeSnapshot,
};
use sensor_node::record::{SampleRecord, SampleRow, ShellTiming};
use sensor_node::sensor::SensorCounters;

/// Name of the trace file in the output directory.
pub const TRACE_FILE: &str = "sensor-trace.csv";
/// Name of the stats file in the output directory.
pub const STATS_FILE: &str = "sensor-stats.json";

/// Everything the sensor daemon needs, as plain values (the binary builds it from the
/// experiment file).
#[derive(Debug, Clone)]
pub struct SensorDaemonConfig {
    /// `[sensor]`.
    pub sensor: SensorConfig,
    /// The run: ids, key, listen address, period, duration, start, out directory and
    /// real-time settings.
    pub run: RunConfig,
    /// Where to send the samples.
    pub controller: SocketAddr,
    /// Busy-wait before each tick deadline (0: sleep only).
    pub spin: TimeDelta,
}

/// Why the daemon could not run. Problems during the run (a failed DAQ read, a send error, a
/// bad packet) are counted, not errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DaemonError {
    /// The `[sensor]` section is inconsistent, the period is not a whole number of
    /// nanoseconds per fast sample, or the DAQ has another number of outputs than `[sensor]
    /// channels`.
    #[error(transparent)]
    Node(#[from] NodeError),
    /// The sensor's period (`[sensor] period`) is not the run's.
    #[error("sensor period {sensor:?} differs from the run period {run:?}")]
    PeriodMismatch {
        /// From `[sensor]`.
        sensor: TimeDelta,
        /// From `[run]`.
        run: TimeDelta,
    },
    /// The socket could not be set up.
    #[error("could not open the sensor socket")]
    Socket(#[from] SocketSetupError),
    /// The ticker refused its schedule or mapping.
    #[error("could not start the ticker")]
    Ticker(#[from] TickerError),
    /// A file or thread could not be set up or written.
    #[error(transparent)]
    Io(#[from] IoError),
}

impl ExitStatus for DaemonError {
    fn exit_code(&self) -> u8 {
        match self {
            DaemonError::Node(_) | DaemonError::PeriodMismatch { .. } => EXIT_CONFIG,
            DaemonError::Socket(e) => e.exit_code(),
            DaemonError::Io(e) => e.exit_code(),
            _ => EXIT_SOFTWARE,
        }
    }
}

/// The final JSON stats of a run (`sensor-stats.json`).
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SensorStats {
    /// Node id.
    pub node_id: u16,
    /// Run id.
    pub run_id: u32,
    /// The epoch ticked from, if the run started.
    pub epoch_ns: Option<i64>,
    /// The fast sample period.
    pub sample_period_ns: i64,
    /// How the run ended.
    pub ended_by: RunEnd,
    /// Ticks, overruns, skipped ticks and wake-up lateness of the fast ticker.
    pub ticker: TickerStats,
    /// Duration of each DAQ read (every fast tick that read).
    pub daq_read: LatenessSummary,
    /// From the start of the DAQ read to the return of `send`, per packet sent.
    pub read_to_send: LatenessSummary,
    /// DAQ outcomes.
    pub daq: DaqCounters,
    /// The DAQ device's own counters ([`Daq::diagnostics`]), if it keeps any.
    pub daq_device: Option<serde_json::Value>,
    /// The core's counters.
    pub core: SensorCounters,
    /// Packets sent.
    pub send: SendCounters,
    /// Packets received.
    pub receive: ReceiveCounters,
    /// Start commands refused (another period).
    pub starts_refused: u64,
    /// Run-control commands that do not apply to a sensor (Hold, EmergencyStop, Resume).
    pub commands_ignored: u64,
    /// Actuator reports received to relay (`[actuator] report-to = "sensor"`).
    pub reports_received: u64,
    /// Actuator reports relayed in a sample.
    pub reports_relayed: u64,
    /// What real-time scheduling the tick thread got.
    pub realtime: RealtimeReport,
    /// The trace, if it could not be written to the end (a full disk); absent when it was.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub traces_incomplete: Vec<IncompleteTrace>,
}

/// What the engine running the node measures itself: how the run ended, the ticker, the DAQ
/// read and send timing, the DAQ device, the socket and the trace.
#[derive(Debug, Clone)]
pub struct SensorShellStats {
    /// How the run ended.
    pub ended_by: RunEnd,
    /// The fast ticker.
    pub ticker: TickerStats,
    /// Duration of each DAQ read.
    pub daq_read: LatenessSummary,
    /// From the start of the DAQ read to the return of `send`, per packet sent.
    pub read_to_send: LatenessSummary,
    /// The DAQ device's own counters, if it keeps any.
    pub daq_device: Option<serde_json::Value>,
    /// Receive errors other than timeouts.
    pub socket_errors: u64,
    /// What real-time scheduling the tick thread got.
    pub realtime: RealtimeReport,
    /// The trace, if it could not be written to the end.
    pub traces_incomplete: Vec<IncompleteTrace>,
}

impl SensorStats {
    /// The stats file of a run: the node's snapshot and the engine's measurements.
    pub fn new(node: SensorNodeSnapshot, shell: SensorShellStats) -> SensorStats {
        let SensorNodeSnapshot {
            node_id,
            run_id,
            state: _,
            epoch,
            sample_period,
            daq,
            core,
            send,
            decode,
            unexpected_kind,
            starts_refused,
            commands_ignored,
            reports_received,
            reports_relayed,
        } = node;
        let SensorShellStats {
            ended_by,
            ticker,
            daq_read,
            read_to_send,
            daq_device,
            socket_errors,
            realtime,
            traces_incomplete,
        } = shell;
        SensorStats {
            node_id,
            run_id,
            epoch_ns: epoch.map(RefTime::as_nanos),
            sample_period_ns: sample_period.as_nanos(),
            ended_by,
            ticker,
            daq_read,
            read_to_send,
            daq,
            daq_device,
            core,
            send,
            receive: ReceiveCounters {
                decode,
                unexpected_kind,
                // The node takes commands on arrival: nothing waits in a queue.
                queue_full: 0,
                socket_errors,
            },
            starts_refused,
            commands_ignored,
            reports_received,
            reports_relayed,
            realtime,
            traces_incomplete,
        }
    }
}

/// A bound sensor daemon, ready to run.
#[derive(Debug)]
pub struct SensorDaemon {
    config: SensorDaemonConfig,
    local_addr: SocketAddr,
    sender: std::net::UdpSocket,
    node: Arc<Mutex<SensorNode>>,
    receiver: ReceiveThread<RunState, u64>,
    time_base: TimeBase,
}

/// What the tick loop measured, for [`SensorShellStats`].
#[derive(Debug)]
struct Ticking {
    ended_by: RunEnd,
    ticker: TickerStats,
    daq_read: LatenessSummary,
    read_to_send: LatenessSummary,
    realtime: RealtimeReport,
    traces_incomplete: Vec<IncompleteTrace>,
}

impl SensorDaemon {
    /// Checks the configuration, builds the node, opens the socket and starts the receive
    /// thread. `time_base` maps this node's clock to reference time for the whole run (see the
    /// module docs).
    pub fn bind(
        config: SensorDaemonConfig,
        time_base: impl Into<TimeBase>,
    ) -> Result<Self, DaemonError> {
        let time_base = time_base.into();
        let node = SensorNode::new(&config.sensor, config.run.codec_config(), config.run.period)?;
        // The experiment check refuses such a file already; a daemon configured in code is
        // checked here.
        let sensor_period = TimeDelta::from_secs_f64(config.sensor.period_ms * 1e-3);
        if sensor_period != config.run.period {
            return Err(DaemonError::PeriodMismatch {
                sensor: sensor_period,
                run: config.run.period,
            });
        }
        let node = Arc::new(Mutex::new(node));
        let shared = Arc::clone(&node);
        let mapping = time_base.handle().clone();
        let NodeLink {
            local_addr,
            sender,
            receiver,
        } = NodeLink::open(
            config.run.listen,
            POLL,
            "sensor-rx",
            64,
            move |socket, commands, stop| receive_loop(socket, shared, mapping, commands, stop),
        )?;
        Ok(SensorDaemon {
            config,
            local_addr,
            sender,
            node,
            receiver,
            time_base,
        })
    }

    /// The address the socket is bound to (with the port the kernel chose for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Runs until `Stop` or the end of the duration, on the calling thread (which gets the
    /// real-time settings), and writes the stats file. Returns the stats.
    pub fn run<D: Daq>(mut self, mut daq: D) -> Result<SensorStats, DaemonError> {
        let span = tracing::error_span!("sensor-node", run_id = self.config.run.run_id, listen = %self.local_addr);
        let _entered = span.enter();
        let time_base = self.time_base.handle().clone();
        let result = self.run_inner(&mut daq, &time_base);
        let socket_errors = self.receiver.stop();
        let ticking = result?;
        let stats = SensorStats::new(
            lock(&self.node).snapshot(),
            SensorShellStats {
                ended_by: ticking.ended_by,
                ticker: ticking.ticker,
                daq_read: ticking.daq_read,
                read_to_send: ticking.read_to_send,
                daq_device: daq.diagnostics(),
                socket_errors: socket_errors.unwrap_or_default(),
                realtime: ticking.realtime,
                traces_incomplete: ticking.traces_incomplete,
            },
        );
        let clock_sync = self.time_base.finish();
        write_stats(
            &self.config.run.out_dir.join(STATS_FILE),
            &stats,
            clock_sync.as_ref(),
        )?;
        tracing::info!(
            ticks = stats.ticker.ticks,
            sent = stats.send.sent,
            "Sensor run ended"
        );
        Ok(stats)
    }

    fn run_inner<D: Daq>(
        &mut self,
        daq: &mut D,
        time_base: &MappingHandle,
    ) -> Result<Ticking, DaemonError> {
        let config = self.config.clone();
        let (outputs, sample_period) = {
            let node = lock(&self.node);
            node.check_daq_outputs(daq.output_count())?;
            (node.output_count(), node.sample_period())
        };
        std::fs::create_dir_all(&config.run.out_dir).map_err(create_error(format!(
            "creating {}",
            config.run.out_dir.display()
        )))?;
        let trace_path = config.run.out_dir.join(TRACE_FILE);
        let header = config
            .run
            .signals
            .label(&sensor_node::record::header(outputs));
        let mut trace = TraceFile::create(&trace_path, &header)
            .map_err(create_error(format!("creating {}", trace_path.display())))?;

        let realtime = apply_realtime(&config.run.realtime);
        tracing::info!(%realtime, "Real-time set-up");
        let mut ticking = Ticking {
            ended_by: RunEnd::StoppedBeforeStart,
            ticker: TickerStats::default(),
            daq_read: LatenessSummary::default(),
            read_to_send: LatenessSummary::default(),
            realtime,
            traces_incomplete: Vec::new(),
        };

        let node = Arc::clone(&self.node);
        let epoch = config
            .run
            .start
            .epoch(|epoch| lock(&node).start(epoch), || self.wait_for_start());
        let Some(epoch) = epoch else {
            if signal::shutdown_requested() {
                ticking.ended_by = RunEnd::Signal;
            }
            ticking.traces_incomplete.extend(trace.finish().err());
            return Ok(ticking);
        };
        tracing::info!(epoch_ns = epoch.as_nanos(), "Starting");
        trace.set_epoch(epoch.as_nanos());

        let mut ticker = Ticker::with_mapping_handle(
            TickerConfig::new(epoch, sample_period).with_spin(config.spin),
            time_base.clone(),
        )?;
        let end_k_fast = config
            .run
            .duration
            .map(|d| u64::try_from(d.as_nanos() / sample_period.as_nanos()).unwrap_or(0));
        let mut raw = vec![0.0; daq.output_count()];
        let mut daq_read = LatenessHistogram::new();
        let mut read_to_send = LatenessHistogram::new();
        let mut packet = [0u8; ncs_protocol::BUFFER_LEN];
        let mut record = SampleRecord::new(outputs);
        let mut row = SampleRow::default();
        ticking.ended_by = RunEnd::Duration;

        loop {
            let tick = ticker.wait();
            let mapping = time_base.get();
            if end_k_fast.is_some_and(|end| tick.k >= end) {
                break;
            }
            if signal::shutdown_requested() {
                ticking.ended_by = RunEnd::Signal;
                break;
            }
            if lock(&self.node).state() == RunState::Stopped {
                ticking.ended_by = RunEnd::Stop;
                break;
            }

            let read_started = now_local();
            let reading = daq.read(&mut raw);
            let read_done = now_local();
            let reading = match reading {
                Ok(reading) => reading,
                Err(error) => {
                    let count = lock(&self.node).handle_read_error(&error);
                    log_daq_error(&error, count);
                    continue;
                }
            };
            daq_read.record(read_done - read_started);
            // The plant was sampled somewhere inside the request/reply; on a symmetric link
            // the midpoint is the unbiased estimate.
            let sampled_at = mapping.to_ref(midpoint(read_started, read_done));
            let frame = DaqFrame {
                k_fast: tick.k,
                sampled_at,
                values: &raw,
                reading,
            };
            let send_at = mapping.to_ref(now_local());
            let outcome = lock(&self.node).handle_reading(frame, send_at, &mut packet);
            let read_to_send_took = match &outcome {
                ReadingOutcome::Send { len, .. } => {
                    let sent = self.sender.send_to(&packet[..*len], config.controller);
                    let mut node = lock(&self.node);
                    match sent {
                        Ok(_) => {
                            let elapsed = now_local() - read_started;
                            node.handle_sent();
                            read_to_send.record(elapsed);
                            Some(elapsed)
                        }
                        Err(error) => {
                            let count = node.handle_send_failed();
                            if worth_logging(count) {
                                tracing::warn!(?error, count, "Send failed");
                            }
                            None
                        }
                    }
                }
                ReadingOutcome::Unsent { .. } => None,
                ReadingOutcome::Quiet | ReadingOutcome::Refused(_) => continue,
            };
            // Copied out (no allocation: same size) so the lock is not held for the write.
            record.copy_from(lock(&self.node).record());
            row.set(
                &record,
                &ShellTiming {
                    lateness: tick.lateness,
                    daq_read: read_done - read_started,
                    read_to_send: read_to_send_took,
                },
            );
            trace.write(&row);
        }
        ticking.traces_incomplete.extend(trace.finish().err());
        ticking.ticker = ticker.stats();
        ticking.daq_read = daq_read.summary();
        ticking.read_to_send = read_to_send.summary();
        Ok(ticking)
    }

    /// Waits until the node has taken a `Start` with our period; `None` if `Stop` came first
    /// or the receive thread ended.
    fn wait_for_start(&mut self) -> Option<RefTime> {
        self.receiver.wait_for_start(POLL, || {
            let node = lock(&self.node);
            match node.state() {
                RunState::Running => Some(node.epoch()),
                RunState::Stopped => Some(None),
                RunState::Idle => None,
            }
        })
    }
}

fn midpoint(a: LocalTime, b: LocalTime) -> LocalTime {
    a + TimeDelta::from_nanos((b - a).as_nanos() / 2)
}

/// Logs a failed DAQ read, the `count`-th of its kind: the first of each kind, then one in a
/// thousand, so that a dead plant does not flood the log.
fn log_daq_error(error: &DaqError, count: u64) {
    if worth_logging(count) {
        tracing::warn!(%error, count, "DAQ read failed; sample missed");
    }
}

#[cfg(test)]
mod tests {
    use std::net::UdpSocket;
    use std::time::Duration;

    use ncs_daq::DaqReading;
    use ncs_protocol::{Codec, Message, RunControl, SensorSample};

    use super::*;
    use ncs_protocol::CodecConfig;
    use ncs_protocol::Key;
    use ncs_runtime::process::RealtimeRequest;
    use sensor_node::config::FilterKind;

    const KEY: [u8; 32] = [3; 32];

    /// A DAQ whose channels count the reads: `[n, -n]` at the n-th read.
    struct Counting(u64);

    impl Daq for Counting {
        fn output_count(&self) -> usize {
            2
        }
        fn input_count(&self) -> usize {
            0
        }
        fn read(&mut self, out: &mut [f64]) -> Result<DaqReading, DaqError> {
            self.0 += 1;
            out.copy_from_slice(&[self.0 as f64, -(self.0 as f64)]);
            Ok(DaqReading {
                plant_time: None,
                attempts: 1,
            })
        }
        fn write(&mut self, _: &[f64]) -> Result<(), DaqError> {
            Ok(())
        }
    }

    fn now_ref() -> RefTime {
        RefTime::from_nanos(now_local().as_nanos())
    }

    /// A config whose `out_dir` is the returned scratch directory, removed when it drops.
    fn config(
        controller: SocketAddr,
        start: StartMode,
        name: &str,
    ) -> (tempfile::TempDir, SensorDaemonConfig) {
        let mut sensor = SensorConfig::default();
        sensor.filter.kind = FilterKind::None;
        let scratch = tempfile::Builder::new()
            .prefix(&format!("sensor-daemon-{name}-"))
            .tempdir()
            .unwrap();
        let out_dir = scratch.path().to_path_buf();
        let config = SensorDaemonConfig {
            sensor,
            controller,
            spin: TimeDelta::ZERO,
            run: RunConfig {
                node_id: 2,
                run_id: 9,
                key: Some(Key::from_bytes(KEY)),
                routes: ncs_protocol::Routes::default()
                    .sending(ncs_protocol::wire::MessageKind::SensorSample, 3),
                listen: "127.0.0.1:0".parse().unwrap(),
                period: TimeDelta::from_millis(10),
                duration: Some(TimeDelta::from_millis(200)),
                start,
                out_dir,
                realtime: RealtimeRequest::default(),
                signals: Default::default(),
            },
        };
        (scratch, config)
    }

    fn controller() -> (UdpSocket, Codec) {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let codec = Codec::new(CodecConfig::new(3, 9).with_key(Key::from_bytes(KEY)));
        (socket, codec)
    }

    #[test]
    fn sends_one_authenticated_sample_per_step_until_the_duration() {
        let (socket, mut codec) = controller();
        let start = StartMode::At(now_ref() + TimeDelta::from_millis(30));
        let (_scratch, config) = config(socket.local_addr().unwrap(), start, "duration");
        let out_dir = config.run.out_dir.clone();
        let time_base = TimeBase::identity().unwrap();
        let daemon = SensorDaemon::bind(config, time_base).unwrap();
        let runner = std::thread::spawn(move || daemon.run(Counting(0)));
        let mut samples: Vec<SensorSample> = Vec::new();
        let mut buf = [0u8; 2048];
        while !runner.is_finished() {
            if let Ok((n, _)) = socket.recv_from(&mut buf)
                && let Ok(received) = codec.decode(&buf[..n], now_ref())
                && let Message::SensorSample(sample) = received.message
            {
                samples.push(sample);
            }
        }
        let stats = runner.join().unwrap().unwrap();
        assert_eq!(stats.ended_by, RunEnd::Duration);
        // Bounds loose enough for a VM that stalls for 100 ms: ticks are skipped, never doubled
        // (200 ticks of work, and the tick at the end of the duration that ends the loop).
        assert!(
            stats.ticker.ticks >= 20 && stats.ticker.ticks <= 201,
            "{stats:?}"
        );
        assert!(samples.len() >= 5, "{} samples", samples.len());
        for pair in samples.windows(2) {
            assert!(pair[0].k < pair[1].k);
            assert!(pair[0].sampled_at < pair[1].sampled_at);
        }
        for sample in &samples {
            // Unfiltered, each step carries one read, both channels from the same read.
            assert_eq!(sample.outputs[0], -sample.outputs[1]);
            assert!(sample.k < 20);
        }
        assert_eq!(stats.send.sent, samples.len() as u64);
        let trace = std::fs::read_to_string(out_dir.join(TRACE_FILE)).unwrap();
        assert_eq!(trace.lines().count(), samples.len() + 1);
        assert!(out_dir.join(STATS_FILE).exists());
    }

    #[test]
    fn waits_for_start_refuses_another_period_and_stops_before_starting() {
        let (socket, mut codec) = controller();
        let (_scratch, config) = config(
            socket.local_addr().unwrap(),
            StartMode::WaitForStart,
            "stop",
        );
        let time_base = TimeBase::identity().unwrap();
        let daemon = SensorDaemon::bind(config, time_base).unwrap();
        let addr = daemon.local_addr();
        let runner = std::thread::spawn(move || daemon.run(Counting(0)));
        let mut out = [0u8; ncs_protocol::BUFFER_LEN];
        let mut forger = Codec::new(CodecConfig::new(3, 9).with_key(Key::from_bytes([4; 32])));
        for (codec, command) in [
            (
                &mut codec,
                RunControl::Start {
                    epoch: now_ref(),
                    period: TimeDelta::from_millis(5),
                },
            ),
            // A forged Stop must not stop it.
            (&mut forger, RunControl::Stop),
        ] {
            let bytes = codec
                .encode_to(&command.into(), 2, now_ref(), &mut out)
                .unwrap();
            socket.send_to(bytes, addr).unwrap();
        }
        std::thread::sleep(Duration::from_millis(100));
        assert!(!runner.is_finished());
        let bytes = codec
            .encode_to(&RunControl::Stop.into(), 2, now_ref(), &mut out)
            .unwrap();
        socket.send_to(bytes, addr).unwrap();
        let stats = runner.join().unwrap().unwrap();
        assert_eq!(stats.ended_by, RunEnd::StoppedBeforeStart);
        assert_eq!(stats.starts_refused, 1);
        assert_eq!(stats.ticker.ticks, 0);
        assert_eq!(stats.receive.decode.bad_tag, 1);
        assert_eq!(stats.receive.decode.accepted, 2);
    }

    #[test]
    fn the_stats_file_has_the_documented_keys_in_order() {
        let mut node = SensorNode::new(
            &SensorConfig::default(),
            CodecConfig::new(2, 9),
            TimeDelta::from_millis(10),
        )
        .unwrap();
        node.start(RefTime::from_nanos(5_000)).unwrap();
        let shell = SensorShellStats {
            ended_by: RunEnd::Duration,
            ticker: TickerStats::default(),
            daq_read: LatenessSummary::default(),
            read_to_send: LatenessSummary::default(),
            daq_device: Some(serde_json::json!({"retries": 2})),
            socket_errors: 4,
            realtime: apply_realtime(&RealtimeRequest::default()),
            traces_incomplete: Vec::new(),
        };
        let text = serde_json::to_string(&SensorStats::new(node.snapshot(), shell)).unwrap();
        let keys = [
            "node-id",
            "run-id",
            "epoch-ns",
            "sample-period-ns",
            "ended-by",
            "ticker",
            "daq-read",
            "read-to-send",
            "daq",
            "daq-device",
            "core",
            "send",
            "receive",
            "starts-refused",
            "commands-ignored",
            "reports-received",
            "reports-relayed",
            "realtime",
        ];
        let value = crate::stats::assert_top_level_keys(&text, &keys);
        assert_eq!(value["node-id"], 2);
        assert_eq!(value["run-id"], 9);
        assert_eq!(value["epoch-ns"], 5_000);
        assert_eq!(value["sample-period-ns"], 1_000_000);
        assert_eq!(value["receive"]["socket-errors"], 4);
        assert_eq!(value["daq-device"]["retries"], 2);
        let receive: Vec<&String> = value["receive"].as_object().unwrap().keys().collect();
        assert_eq!(receive.len(), 4, "{receive:?}");
    }

    #[test]
    fn a_trace_on_a_full_disk_is_counted_in_the_stats_and_the_run_goes_on() {
        // Every write to /dev/full fails with ENOSPC, as on a full disk.
        let full = std::path::Path::new("/dev/full");
        if !full.exists() {
            eprintln!("no /dev/full: skipped");
            return;
        }
        let (socket, mut codec) = controller();
        let start = StartMode::At(now_ref() + TimeDelta::from_millis(30));
        let (_scratch, config) = config(socket.local_addr().unwrap(), start, "full-disk");
        let out_dir = config.run.out_dir.clone();
        // The trace's path leads there; the stats file goes to a disk with room.
        std::os::unix::fs::symlink(full, out_dir.join(TRACE_FILE)).unwrap();
        let daemon = SensorDaemon::bind(config, TimeBase::identity().unwrap()).unwrap();
        let runner = std::thread::spawn(move || daemon.run(Counting(0)));
        let mut received = 0;
        let mut buf = [0u8; 2048];
        while !runner.is_finished() {
            if let Ok((n, _)) = socket.recv_from(&mut buf)
                && codec.decode(&buf[..n], now_ref()).is_ok()
            {
                received += 1;
            }
        }
        let stats = runner.join().unwrap().unwrap();
        assert_eq!(
            stats.ended_by,
            RunEnd::Duration,
            "the run went on to its end"
        );
        assert!(received >= 5, "{received} samples");
        assert_eq!(stats.send.sent, received);
        let [incomplete] = stats.traces_incomplete.as_slice() else {
            panic!("{:?}", stats.traces_incomplete);
        };
        assert_eq!(incomplete.file, TRACE_FILE);
        assert_eq!(incomplete.rows_written, 0, "the first flush failed");
        assert!(incomplete.rows_lost >= received, "{incomplete:?}");
        assert!(incomplete.error.contains("os error 28"), "{incomplete:?}");
        let text = std::fs::read_to_string(out_dir.join(STATS_FILE)).unwrap();
        let value: serde_json::Value = serde_json::from_str(&text).unwrap();
        let listed = &value["traces-incomplete"][0];
        assert_eq!(listed["file"], TRACE_FILE);
        assert_eq!(listed["rows-lost"], incomplete.rows_lost);
    }

    #[test]
    fn a_period_other_than_the_runs_is_refused_at_bind() {
        let (_scratch, base) = config(
            "127.0.0.1:9".parse().unwrap(),
            StartMode::WaitForStart,
            "bad",
        );
        let mut config = base;
        config.run.period = TimeDelta::from_millis(20);
        let time_base = TimeBase::identity().unwrap();
        assert!(matches!(
            SensorDaemon::bind(config, time_base),
            Err(DaemonError::PeriodMismatch { .. })
        ));
    }
}
