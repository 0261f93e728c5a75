//! The plant-sim daemon: the plant-sim node on a local UDP socket.
//!
//! What it does, in order:
//!
//! 1. [`PlantDaemon::bind`] builds the plant from `[plant]` and the run's seed, wraps it in
//!    the sans-IO [`PlantNode`] (the physics grid, see [`plant_sim::grid`] for why a fixed
//!    1 ms grid in reference time rather than a ticker thread or exact per-request
//!    integration, behind the virtual DAQ server, with run control), and binds the socket
//!    (kernel receive timestamps on). Every configuration problem surfaces here, before a file
//!    is written.
//! 2. [`PlantDaemon::run`] serves on the calling thread: each datagram is stamped with its
//!    arrival in reference time (the kernel's stamp through the node's time base) and handed
//!    to the node at that time; a DAQ request's reply goes back to its sender. Datagrams that
//!    start with the ncs envelope's magic are run control instead (`Start { epoch, period }`,
//!    `Stop`), so a supervisor reaches the plant at the same address as the nodes do. The node
//!    counts and drops malformed datagrams of either kind; nothing a peer sends can make the
//!    loop panic.
//! 3. Between datagrams (the socket's read timeout is one physics step) and after each one the
//!    node's physics is advanced to the current reference time
//!    ([`PlantNode::handle_timeout`]), so physics and the trace keep going when nobody asks.
//!    Every step taken becomes a row of the ground-truth trace ([`PlantNode::drain_trace`]).
//! 4. It ends on `Stop`, on the shutdown flag (the binary raises it on SIGINT/SIGTERM), or
//!    when the physics reaches `epoch + duration`, flushes the trace and writes the stats
//!    ([`PlantStats::new`]: the node's snapshot and this loop's timing and socket counters).
//!
//! The epoch comes from a `Start` (the normal case) or from the configuration
//! ([`StartMode::At`]). Before it, reads return the initial state and writes are held for the
//! first step.
//!
//! Files written into the output directory: [`TRACE_FILE`] (columns in
//! [`plant_sim::record`]) and [`STATS_FILE`] ([`PlantStats`]).
//!
//! One thread does everything: a DAQ request costs a decode, at most a few plant steps and an
//! encode (microseconds), and one thread means the node needs no lock and requests are served
//! in arrival order. The trace goes through a 256 KiB buffer, so a `write(2)` happens about
//! every 2.5 s of run.

mod stats;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use ncs_daq::wire::MAX_PACKET_LEN;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_runtime::clock::now_local;
use ncs_runtime::process::apply_realtime;
use ncs_runtime::socket::UdpEndpoint;
use ncs_runtime::ticker::LatenessHistogram;

use crate::exit::{EXIT_CONFIG, ExitStatus};
use crate::io_error::{IoError, create_error};
use crate::logging::worth_logging;
use crate::receive::{NodeSocket, SocketSetupError, send_run_control_ack};
use crate::stats::write_stats;
use crate::time_base::TimeBase;
use crate::trace_file::TraceFile;

pub use crate::run::{RunConfig, RunEnd, StartMode};
pub use plant_sim::grid::{GridError, GridPlant, StartError};
pub use stats::{
    MAX_LISTED_FAULTS, PlantShellStats, PlantStats, RunControlCounters, SignalInfo, SocketCounters,
    StrokeLimitRecord,
};

use plant_sim::config::PlantConfig;
use plant_sim::error::ModelError;
use plant_sim::node::{Handled, NodeError, PlantNode, PlantNodeConfig, RunState};
use plant_sim::record::GroundTruthRow;
use plant_sim::simulated::SimulatedPlant;

/// Name of the ground-truth trace in the output directory.
pub const TRACE_FILE: &str = "plant-trace.csv";
/// Name of the stats file in the output directory.
pub const STATS_FILE: &str = "plant-stats.json";
/// The physics step the daemon uses unless told otherwise: the thesis's 1 kHz sampling.
pub const DEFAULT_PHYSICS_STEP: TimeDelta = TimeDelta::from_millis(1);

/// Everything the daemon needs, as plain values (the binary builds it from the experiment
/// file).
#[derive(Debug, Clone)]
pub struct PlantDaemonConfig {
    /// `[plant]`.
    pub plant: PlantConfig,
    /// The run: ids, key, listen address, period, duration, start, out directory and
    /// real-time settings.
    pub run: RunConfig,
    /// The run's seed (`[run] seed`): measurement noise.
    pub seed: u64,
    /// The physics grid ([`DEFAULT_PHYSICS_STEP`]).
    pub physics_step: TimeDelta,
    /// The node id of the only DAQ client whose writes move the plant (the actuator's).
    pub daq_writer: Option<u16>,
}

/// Why the daemon could not run. Problems during the run (bad datagrams, failed sends) are
/// counted, not errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DaemonError {
    /// The `[plant]` section does not build.
    #[error("invalid plant")]
    Plant(#[from] ModelError),
    /// The physics step does not suit the model, or the plant has more channels than the
    /// virtual DAQ protocol carries.
    #[error(transparent)]
    Node(#[from] NodeError),
    /// The socket could not be set up.
    #[error("could not open the DAQ socket")]
    Socket(#[from] SocketSetupError),
    /// A file could not be created or written.
    #[error(transparent)]
    Io(#[from] IoError),
}

impl ExitStatus for DaemonError {
    fn exit_code(&self) -> u8 {
        match self {
            DaemonError::Plant(_) | DaemonError::Node(_) => EXIT_CONFIG,
            DaemonError::Socket(e) => e.exit_code(),
            DaemonError::Io(e) => e.exit_code(),
        }
    }
}

/// A bound plant daemon, ready to serve.
#[derive(Debug)]
pub struct PlantDaemon {
    config: PlantDaemonConfig,
    endpoint: UdpEndpoint,
    local_addr: SocketAddr,
    node: PlantNode,
    time_base: TimeBase,
}

impl PlantDaemon {
    /// Builds the plant and binds the socket. `time_base` maps this node's clock to reference
    /// time for the whole run (the identity on the reference node; clocksync keeps it updated
    /// elsewhere).
    pub fn bind(
        config: PlantDaemonConfig,
        time_base: impl Into<TimeBase>,
    ) -> Result<Self, DaemonError> {
        let time_base = time_base.into();
        let plant = SimulatedPlant::new(&config.plant, config.seed)?;
        let node = PlantNode::new(
            plant,
            config.run.codec_config(),
            PlantNodeConfig {
                physics_step: config.physics_step,
                period: config.run.period,
                duration: config.run.duration,
                daq_writer: config.daq_writer,
            },
        )?;
        // Wake up at least once per physics step so that the plant follows reference time.
        // (Linux rounds the timeout up to a jiffy; a late wake-up only delays when steps are
        // computed, not what they are.)
        let step_ns = u64::try_from(config.physics_step.as_nanos()).unwrap_or(1_000_000);
        let socket = NodeSocket::bind(config.run.listen, Duration::from_nanos(step_ns.max(1)))?;
        let (endpoint, local_addr) = (socket.endpoint, socket.local_addr);
        Ok(PlantDaemon {
            config,
            endpoint,
            local_addr,
            node,
            time_base,
        })
    }

    /// The address the socket is bound to (with the port the kernel chose for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Serves until `Stop`, `shutdown` or the end of the duration, on the calling thread (which
    /// gets the real-time settings); writes the trace and the stats file and returns the stats.
    pub fn run(mut self, shutdown: &AtomicBool) -> Result<PlantStats, DaemonError> {
        let span = tracing::error_span!("plant-sim", run_id = self.config.run.run_id, listen = %self.local_addr);
        let _entered = span.enter();
        let out_dir = self.config.run.out_dir.clone();
        std::fs::create_dir_all(&out_dir)
            .map_err(create_error(format!("creating {}", out_dir.display())))?;
        let trace_path = out_dir.join(TRACE_FILE);
        let trace = TraceFile::create(
            &trace_path,
            &self.config.run.signals.label(&plant_sim::record::header(
                self.node.output_count(),
                self.node.input_count(),
            )),
        )
        .map_err(create_error(format!("creating {}", trace_path.display())))?;
        let realtime = apply_realtime(&self.config.run.realtime);
        tracing::info!(%realtime, "Real-time set-up");

        if let StartMode::At(epoch) = self.config.run.start
            && let Err(error) = self.node.start(epoch)
        {
            tracing::warn!(%error, "Configured start refused");
        }
        let mut serving = Serving {
            trace,
            row: GroundTruthRow::default(),
            step_errors_logged: 0,
            service_time: LatenessHistogram::new(),
            handling_time: LatenessHistogram::new(),
            physics_lag: LatenessHistogram::new(),
            socket: SocketCounters::default(),
        };
        let ended_by = self.serve(&mut serving, shutdown);

        let traces_incomplete = serving.trace.finish().err().into_iter().collect();
        let stats = PlantStats::new(
            self.node.snapshot(),
            PlantShellStats {
                ended_by,
                service_time: serving.service_time.summary(),
                handling_time: serving.handling_time.summary(),
                physics_lag: serving.physics_lag.summary(),
                socket: serving.socket,
                rx_timestamps: self.endpoint.rx_timestamps().as_str().to_owned(),
                realtime,
                traces_incomplete,
            },
        );
        let clock_sync = self.time_base.finish();
        write_stats(&out_dir.join(STATS_FILE), &stats, clock_sync.as_ref())?;
        tracing::info!(
            ended_by = ?stats.ended_by,
            rows = stats.trace_rows,
            reads = stats.daq.reads,
            writes = stats.daq.writes,
            stroke_limit_faults = stats.plant.stroke_limit_faults,
            "Plant run ended"
        );
        Ok(stats)
    }

    /// The serving loop; returns how it ended.
    fn serve(&mut self, serving: &mut Serving, shutdown: &AtomicBool) -> RunEnd {
        // Room for any datagram of either protocol; longer ones are cut and dropped.
        let mut buf = [0u8; 2048];
        let mut reply = [0u8; MAX_PACKET_LEN];
        let mut ack = [0u8; ncs_protocol::BUFFER_LEN];
        loop {
            if shutdown.load(Ordering::Relaxed) {
                let now = self.now();
                self.node.handle_timeout(now);
                self.write_steps(serving);
                return RunEnd::Signal;
            }
            match self.endpoint.recv(&mut buf) {
                Ok(received) => {
                    let picked_up = now_local();
                    serving.socket.datagrams += 1;
                    let at = self.time_base.handle().get().to_ref(received.at);
                    if received.truncated {
                        serving.socket.truncated += 1;
                    } else {
                        let handled =
                            self.node
                                .handle_datagram(at, &buf[..received.len], &mut reply);
                        let encoded = self.node.poll_run_control_ack(at, &mut ack);
                        // Logged when it cannot be sent; the supervisor retransmits.
                        let _ = send_run_control_ack(&self.endpoint, received.from, &ack, encoded);
                        match handled {
                            Ok(Handled::Daq(served)) => {
                                if let Some(bytes) = served.reply_len().and_then(|n| reply.get(..n))
                                {
                                    match self.endpoint.send_to(bytes, received.from) {
                                        Ok(_) => {
                                            let sent = now_local();
                                            serving.service_time.record(sent - received.at);
                                            serving.handling_time.record(sent - picked_up);
                                        }
                                        Err(error) => {
                                            serving.socket.send_errors += 1;
                                            if worth_logging(serving.socket.send_errors) {
                                                tracing::warn!(?error, to = %received.from, "Reply not sent");
                                            }
                                        }
                                    }
                                }
                            }
                            Ok(_) => {}
                            Err(error) => {
                                tracing::debug!(%error, from = %received.from, "Dropped datagram");
                            }
                        }
                        self.write_steps(serving);
                        if self.node.state() == RunState::Stopped {
                            return RunEnd::Stop;
                        }
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) => {}
                Err(error) => {
                    serving.socket.recv_errors += 1;
                    if worth_logging(serving.socket.recv_errors) {
                        tracing::warn!(?error, "Receive failed");
                    }
                    // Do not spin on a persistent error.
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            let now = self.now();
            self.node.handle_timeout(now);
            self.write_steps(serving);
            if self.node.finished() {
                return RunEnd::Duration;
            }
        }
    }

    /// Reference time now, through the node's time base.
    fn now(&self) -> RefTime {
        self.time_base.handle().get().to_ref(now_local())
    }

    /// Writes the steps the node has taken to the trace, measures how far behind reference
    /// time each was computed, and logs stroke-limit contacts and refused steps.
    fn write_steps(&mut self, serving: &mut Serving) {
        let (errors, last_error) = self.node.step_errors();
        if errors > serving.step_errors_logged {
            serving.step_errors_logged = errors;
            if worth_logging(errors) {
                tracing::error!(error = ?last_error, count = errors, "The plant refused a step");
            }
        }
        let mut computed_at = None;
        let time_base = &self.time_base;
        if let Some(epoch) = self.node.epoch() {
            serving.trace.set_epoch(epoch.as_nanos());
        }
        for step in self.node.drain_trace() {
            serving.row.set(&step);
            serving.trace.write(&serving.row);
            let computed_at =
                *computed_at.get_or_insert_with(|| time_base.handle().get().to_ref(now_local()));
            serving.physics_lag.record(computed_at - step.end());
            for contact in step.stroke_limits() {
                tracing::warn!(axis = contact.axis, end = ?contact.end, t_ns = contact.t_ns, "Stroke limit");
            }
        }
    }
}

/// The serving loop's measurements and files.
#[derive(Debug)]
struct Serving {
    trace: TraceFile,
    /// The row being written, its buffers reused step after step.
    row: GroundTruthRow,
    /// Refused steps already logged.
    step_errors_logged: u64,
    service_time: LatenessHistogram,
    handling_time: LatenessHistogram,
    physics_lag: LatenessHistogram,
    socket: SocketCounters,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daq_client::{VirtualDaq, VirtualDaqConfig};
    use ncs_daq::Daq;
    use ncs_runtime::process::RealtimeRequest;
    use plant_sim::config::ModelConfig;
    use plant_sim::thesis_arx::ThesisArxConfig;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha20Rng;
    use std::path::PathBuf;
    use std::sync::Arc;

    fn now_ref() -> RefTime {
        RefTime::from_nanos(now_local().as_nanos())
    }

    fn config(out_dir: PathBuf) -> PlantDaemonConfig {
        PlantDaemonConfig {
            plant: PlantConfig {
                model: ModelConfig::ThesisArx(ThesisArxConfig::default()),
                uncertainty: Default::default(),
                measurement: Default::default(),
                disturbances: Vec::new(),
            },
            seed: 1,
            physics_step: DEFAULT_PHYSICS_STEP,
            daq_writer: Some(4),
            run: RunConfig {
                node_id: 1,
                run_id: 77,
                key: None,
                routes: Default::default(),
                listen: "127.0.0.1:0".parse().unwrap(),
                period: TimeDelta::from_millis(10),
                duration: Some(TimeDelta::from_millis(60_000)),
                start: StartMode::At(now_ref()),
                out_dir,
                realtime: RealtimeRequest::default(),
                signals: Default::default(),
            },
        }
    }

    #[test]
    fn garbage_of_every_shape_is_dropped_and_serving_goes_on() {
        let dir = tempfile::Builder::new()
            .prefix("plant-daemon-garbage-")
            .tempdir()
            .unwrap();
        let time_base = TimeBase::identity().unwrap();
        let daemon = PlantDaemon::bind(config(dir.path().to_path_buf()), time_base).unwrap();
        let addr = daemon.local_addr();
        let shutdown = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&shutdown);
        let serving = std::thread::spawn(move || daemon.run(&flag));

        // Random datagrams, a third of them behind a valid DAQ header, a third behind the
        // envelope's magic and version, paced so that loopback does not drop them.
        let mut rng = ChaCha20Rng::seed_from_u64(5);
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut sent = 0u64;
        for i in 0..300 {
            let len = rng.random_range(0..700);
            let mut bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
            let prefix: &[u8] = match i % 3 {
                0 => &[ncs_daq::wire::MAGIC, ncs_daq::wire::VERSION],
                1 => b"NC\x01",
                _ => &[],
            };
            bytes.splice(0..0, prefix.iter().copied());
            if !bytes.is_empty() {
                socket.send_to(&bytes, addr).unwrap();
                sent += 1;
            }
            if i % 20 == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        // Still serving: a client connects, writes and reads.
        let mut daq = VirtualDaq::connect(VirtualDaqConfig {
            timeout: Duration::from_millis(100),
            ..VirtualDaqConfig::new(addr, 4, None)
        })
        .unwrap();
        daq.write(&[1.0, 1.0]).unwrap();
        let mut y = [f64::NAN; 2];
        daq.read(&mut y).unwrap();
        assert!(y.iter().all(|v| v.is_finite()));

        shutdown.store(true, Ordering::Relaxed);
        let stats = serving.join().unwrap().unwrap();
        assert_eq!(stats.ended_by, RunEnd::Signal);
        assert!(stats.socket.datagrams >= 3 && stats.socket.datagrams <= sent + 3 + 6);
        let daq_dropped = stats.daq.malformed + stats.daq.unsupported_version;
        let control = stats.run_control.decode;
        let control_dropped: u64 = match serde_json::to_value(control).unwrap() {
            serde_json::Value::Object(fields) => fields
                .iter()
                .filter(|(name, _)| name.as_str() != "accepted")
                .filter_map(|(_, v)| v.as_u64())
                .sum(),
            other => panic!("{other}"),
        };
        assert!(daq_dropped > 150, "{:?}", stats.daq);
        assert!(control_dropped > 50, "{control:?}");
        assert_eq!(stats.daq.writes, 1);
        // The trace was written up to the flag.
        let trace = std::fs::read_to_string(dir.path().join(TRACE_FILE)).unwrap();
        assert_eq!(trace.lines().count() as u64, stats.trace_rows + 1);
    }
}
