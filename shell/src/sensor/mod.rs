//! The sensor daemon: the shell that drives [`SensorCore`] in real time.
//!
//! What it does, in order:
//!
//! 1. [`SensorDaemon::bind`] opens the node's UDP socket (kernel receive timestamps on) and
//!    starts the receive thread, which decodes run-control packets (authenticated when a key
//!    is configured; replays and other runs refused by the [`Codec`]) and queues them.
//! 2. [`SensorDaemon::run`] waits for `Start { epoch, period }` (or takes the epoch from the
//!    config), then ticks at `epoch + i * h / n` in reference time, `n` fast samples per
//!    control period (1 kHz for the thesis's 10 ms), through the node's time base.
//! 3. Each tick reads the [`Daq`], feeds the core, and when the core completes a control step
//!    sends a [`SensorSample`] to the controller and writes a trace row. The time from the
//!    start of the DAQ read to the return of `send` is measured for every packet.
//! 4. It ends on `Stop` or after the configured duration, and writes the JSON stats.
//!
//! ## Time base
//!
//! Reference time reaches the daemon as a [`MappingHandle`]: on the reference node it holds
//! [`ClockMapping::IDENTITY`](ncs_protocol::time::ClockMapping::IDENTITY) for ever (its clock *is* reference time); on any other node the
//! clocksync client keeps it updated from another thread. The ticker follows the handle (the
//! new mapping is used from the next tick), receive stamps and packet stamps are converted
//! through it. Nothing in here assumes which node is the reference.
//!
//! Files written into the output directory: `sensor-trace.csv` (see [`sensor_node::record::HEADER`]) and
//! `sensor-stats.json` ([`SensorStats`]).

mod run_control;

use std::net::SocketAddr;
use std::sync::mpsc::RecvTimeoutError;

use ncs_daq::{Daq, DaqError};
use ncs_protocol::time::{LocalTime, RefTime, TimeDelta};
use ncs_protocol::{Codec, RunControl, SensorSample};
use ncs_runtime::clock::now_local;
use ncs_runtime::process::{RealtimeReport, apply_realtime};
use ncs_runtime::ticker::{
    LatenessHistogram, LatenessSummary, MappingHandle, Ticker, TickerConfig, TickerError,
    TickerStats,
};
use serde::Serialize;

use crate::exit::{EXIT_CONFIG, EXIT_FAILURE, ExitStatus};
use crate::io_error::{IoError, io_error};
use crate::logging::worth_logging;
use crate::receive::{NodeLink, ReceiveThread, SocketSetupError};
use crate::stats::write_stats;
use crate::time_base::TimeBase;
use crate::trace_file::TraceFile;

pub use crate::run::{RunConfig, RunEnd, StartMode};
pub use run_control::ReceiveCounters;
use run_control::{ControlEvent, POLL, receive_loop};

use sensor_node::config::{ConfigError, SensorConfig};
use sensor_node::sensor::{SensorCore, SensorCounters};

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
    /// The sensor's period (`[sensor] period-ms`) is not the run's.
    #[error("sensor period {sensor:?} differs from the run period {run:?}")]
    PeriodMismatch {
        /// From `[sensor]`.
        sensor: TimeDelta,
        /// From `[run]`.
        run: TimeDelta,
    },
    /// The DAQ has another number of outputs than `[sensor] channels`.
    #[error("the DAQ has {daq} outputs, [sensor] channels = {configured}")]
    Channels {
        /// What the DAQ reports.
        daq: usize,
        /// What the config says.
        configured: usize,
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
            DaemonError::Config(_)
            | DaemonError::PeriodMismatch { .. }
            | DaemonError::SamplePeriod { .. }
            | DaemonError::Channels { .. } => EXIT_CONFIG,
            _ => EXIT_FAILURE,
        }
    }
}

/// DAQ outcomes as the shell sees them.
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

/// Packets sent to the controller.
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
    /// What real-time scheduling the tick thread got.
    pub realtime: RealtimeReport,
}

/// A bound sensor daemon, ready to run.
#[derive(Debug)]
pub struct SensorDaemon {
    config: SensorDaemonConfig,
    local_addr: SocketAddr,
    sender: std::net::UdpSocket,
    receiver: ReceiveThread<ControlEvent, ReceiveCounters>,
    codec: Codec,
    time_base: TimeBase,
}

impl SensorDaemon {
    /// Checks the configuration, opens the socket and starts the receive thread. `time_base`
    /// maps this node's clock to reference time for the whole run (see the module docs).
    pub fn bind(
        config: SensorDaemonConfig,
        time_base: impl Into<TimeBase>,
    ) -> Result<Self, DaemonError> {
        let time_base = time_base.into();
        config.sensor.check()?;
        let sensor_period = TimeDelta::from_secs_f64(config.sensor.period_ms * 1e-3);
        if sensor_period != config.run.period {
            return Err(DaemonError::PeriodMismatch {
                sensor: sensor_period,
                run: config.run.period,
            });
        }
        let codec_config = config.run.codec_config();
        let codec = Codec::new(codec_config.clone());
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
            move |socket, events, stop| receive_loop(socket, codec, mapping, events, stop),
        )?;
        Ok(SensorDaemon {
            config,
            local_addr,
            sender,
            receiver,
            codec: Codec::new(codec_config),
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
        let receive = self.receiver.stop();
        let mut stats = result?;
        stats.receive = receive.unwrap_or_default();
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
    ) -> Result<SensorStats, DaemonError> {
        let config = self.config.clone();
        let mut core = SensorCore::new(&config.sensor)?;
        if daq.output_count() != config.sensor.channels {
            return Err(DaemonError::Channels {
                daq: daq.output_count(),
                configured: config.sensor.channels,
            });
        }
        let samples = core.samples_per_period();
        let period_ns = config.run.period.as_nanos();
        if samples == 0 || period_ns % samples as i64 != 0 {
            return Err(DaemonError::SamplePeriod {
                period: config.run.period,
                samples,
            });
        }
        let sample_period = TimeDelta::from_nanos(period_ns / samples as i64);
        std::fs::create_dir_all(&config.run.out_dir).map_err(io_error(format!(
            "creating {}",
            config.run.out_dir.display()
        )))?;
        let trace_path = config.run.out_dir.join(TRACE_FILE);
        let mut trace = TraceFile::create(
            &trace_path,
            &sensor_node::record::header(core.output_count()),
        )
        .map_err(io_error(format!("creating {}", trace_path.display())))?;

        let realtime = apply_realtime(&config.run.realtime);
        tracing::info!(%realtime, "Real-time set-up");
        let mut stats = SensorStats {
            node_id: config.run.node_id,
            run_id: config.run.run_id,
            epoch_ns: None,
            sample_period_ns: sample_period.as_nanos(),
            ended_by: RunEnd::StoppedBeforeStart,
            ticker: TickerStats::default(),
            daq_read: LatenessSummary::default(),
            read_to_send: LatenessSummary::default(),
            daq: DaqCounters::default(),
            daq_device: None,
            core: core.counters(),
            send: SendCounters::default(),
            receive: ReceiveCounters::default(),
            starts_refused: 0,
            commands_ignored: 0,
            realtime,
        };

        let epoch = match config.run.start {
            StartMode::At(epoch) => epoch,
            StartMode::WaitForStart => match self.wait_for_start(&mut stats) {
                Some(epoch) => epoch,
                None => {
                    trace.finish().map_err(io_error("writing the trace"))?;
                    stats.daq_device = daq.diagnostics();
                    return Ok(stats);
                }
            },
        };
        stats.epoch_ns = Some(epoch.as_nanos());
        tracing::info!(epoch_ns = epoch.as_nanos(), "Starting");

        let mut ticker = Ticker::with_mapping_handle(
            TickerConfig::new(epoch, sample_period).with_spin(config.spin),
            time_base.clone(),
        )?;
        let end_k_fast = config
            .run
            .duration
            .map(|d| u64::try_from(d.as_nanos() / sample_period.as_nanos()).unwrap_or(0));
        let mut raw = vec![0.0; config.sensor.channels];
        let mut daq_read = LatenessHistogram::new();
        let mut read_to_send = LatenessHistogram::new();
        let mut packet = [0u8; ncs_protocol::BUFFER_LEN];
        stats.ended_by = RunEnd::Duration;

        'ticks: loop {
            let tick = ticker.wait();
            let mapping = time_base.get();
            if end_k_fast.is_some_and(|end| tick.k >= end) {
                break;
            }
            while let Ok(event) = self.receiver.queue().try_recv() {
                if self.on_command_while_running(event, &mut stats) {
                    stats.ended_by = RunEnd::Stop;
                    break 'ticks;
                }
            }

            let read_started = now_local();
            let reading = daq.read(&mut raw);
            let read_done = now_local();
            let reading = match reading {
                Ok(reading) => {
                    stats.daq.reads += 1;
                    stats.daq.read_retries += u64::from(reading.attempts.saturating_sub(1));
                    reading
                }
                Err(error) => {
                    count_daq_error(&mut stats.daq, &error);
                    continue;
                }
            };
            daq_read.record(read_done - read_started);
            // The plant was sampled somewhere inside the request/reply; on a symmetric link
            // the midpoint is the unbiased estimate.
            let sampled_local = midpoint(read_started, read_done);
            let sampled_at = mapping.to_ref(sampled_local);
            let sample = match core.handle_sample(sampled_at, tick.k, &raw) {
                Ok(Some(sample)) => sample,
                Ok(None) => continue,
                Err(error) => {
                    tracing::warn!(%error, "Frame refused by the core");
                    continue;
                }
            };
            let message = SensorSample {
                k: sample.k,
                sampled_at: sample.sampled_at,
                outputs: sample.outputs,
            };
            let send_at = mapping.to_ref(now_local());
            let (sent_at_ns, read_to_send_ns) =
                match self
                    .codec
                    .encode(&message.clone().into(), send_at, &mut packet)
                {
                    Ok(bytes) => match self.sender.send_to(bytes, config.controller) {
                        Ok(_) => {
                            let sent = now_local();
                            stats.send.sent += 1;
                            let elapsed = sent - read_started;
                            read_to_send.record(elapsed);
                            (Some(send_at.as_nanos()), Some(elapsed.as_nanos()))
                        }
                        Err(error) => {
                            stats.send.send_errors += 1;
                            if worth_logging(stats.send.send_errors) {
                                tracing::warn!(
                                    ?error,
                                    count = stats.send.send_errors,
                                    "Send failed"
                                );
                            }
                            (None, None)
                        }
                    },
                    Err(error) => {
                        stats.send.encode_errors += 1;
                        tracing::warn!(%error, k = message.k, "Could not encode sample");
                        (None, None)
                    }
                };
            trace
                .write(&sensor_node::record::SampleRow {
                    k: message.k,
                    k_fast: tick.k,
                    sampled_at_ns: message.sampled_at.as_nanos(),
                    plant_time_ns: reading.plant_time.map(RefTime::as_nanos),
                    lateness_ns: tick.lateness.as_nanos(),
                    daq_read_ns: (read_done - read_started).as_nanos(),
                    sent_at_ns,
                    read_to_send_ns,
                    outputs: &message.outputs,
                })
                .map_err(io_error("writing the trace"))?;
        }
        trace.finish().map_err(io_error("writing the trace"))?;
        stats.ticker = ticker.stats();
        stats.daq_read = daq_read.summary();
        stats.read_to_send = read_to_send.summary();
        stats.core = core.counters();
        stats.daq_device = daq.diagnostics();
        Ok(stats)
    }

    /// Waits for `Start` with our period; `None` if `Stop` came first or the receive thread
    /// ended.
    fn wait_for_start(&mut self, stats: &mut SensorStats) -> Option<RefTime> {
        loop {
            let event = match self.receiver.queue().recv_timeout(POLL) {
                Ok(event) => event,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => return None,
            };
            match event.command {
                RunControl::Start { epoch, period } if period == self.config.run.period => {
                    return Some(epoch);
                }
                RunControl::Start { period, .. } => {
                    stats.starts_refused += 1;
                    tracing::warn!(?period, expected = ?self.config.run.period, "Start with another period refused");
                }
                RunControl::Stop => return None,
                other => {
                    stats.commands_ignored += 1;
                    tracing::info!(command = ?other, "Command ignored before start");
                }
            }
        }
    }

    /// Handles a command during the run; `true` means stop.
    fn on_command_while_running(&self, event: ControlEvent, stats: &mut SensorStats) -> bool {
        match event.command {
            RunControl::Stop => {
                tracing::info!(at_ns = event.received_at.as_nanos(), "Stop");
                true
            }
            RunControl::Start { .. } => {
                // A repeated Start (the supervisor retries) changes nothing.
                false
            }
            other => {
                // Hold, EmergencyStop and Resume act on the actuator and the controller; the
                // sensor keeps measuring, which is what an operator wants to see meanwhile.
                stats.commands_ignored += 1;
                tracing::info!(command = ?other, "Command does not apply to the sensor");
                false
            }
        }
    }
}

fn midpoint(a: LocalTime, b: LocalTime) -> LocalTime {
    a + TimeDelta::from_nanos((b - a).as_nanos() / 2)
}

fn count_daq_error(counters: &mut DaqCounters, error: &DaqError) {
    let count = match error {
        DaqError::Timeout { .. } => {
            counters.read_timeouts += 1;
            counters.read_timeouts
        }
        _ => {
            counters.read_errors += 1;
            counters.read_errors
        }
    };
    // The first of each kind, then one in a thousand: a dead plant must not flood the log.
    if worth_logging(count) {
        tracing::warn!(%error, count, "DAQ read failed; sample missed");
    }
}

#[cfg(test)]
mod tests {
    use std::net::UdpSocket;
    use std::time::Duration;

    use ncs_daq::DaqReading;
    use ncs_protocol::{Message, SensorSample};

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
                listen: "127.0.0.1:0".parse().unwrap(),
                period: TimeDelta::from_millis(10),
                duration: Some(TimeDelta::from_millis(200)),
                start,
                out_dir,
                realtime: RealtimeRequest::default(),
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
            let bytes = codec.encode(&command.into(), now_ref(), &mut out).unwrap();
            socket.send_to(bytes, addr).unwrap();
        }
        std::thread::sleep(Duration::from_millis(100));
        assert!(!runner.is_finished());
        let bytes = codec
            .encode(&RunControl::Stop.into(), now_ref(), &mut out)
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
