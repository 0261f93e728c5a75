//! The actuator daemon: the shell that drives [`ActuatorNode`] in real time.
//!
//! Two threads share the node behind a mutex:
//!
//! * the **receive thread** (module `receive`) stamps each datagram on arrival (kernel
//!   timestamp, mapped to reference time) and hands it to the node at once, which decodes and
//!   authenticates it and buffers a plan or applies a command; bad packets are dropped and
//!   counted by the node there. What must be written to the DAQ now (a `Stop`'s or
//!   `EmergencyStop`'s safe input, an input applied on arrival), and every command for its
//!   trace row, is queued for the tick thread (bounded queue);
//! * the **tick thread** (the caller of [`ActuatorDaemon::run`]) writes the safe input to the
//!   DAQ at once, waits for the node to accept a `Start { epoch, period }` (with a configured
//!   epoch, [`StartMode::At`], the node's run starts when the daemon is bound, before the
//!   receive thread, so that no plan finds it idle), then ticks every `h` at `epoch + k h`
//!   (plus `[actuator] tick-offset`) in reference time: it writes what the receive thread
//!   queued, calls [`ActuatorNode::handle_tick`], writes the chosen inputs to the [`Daq`], sends
//!   the tick's [`ActuatorReport`](ncs_protocol::ActuatorReport) (encoded by the node,
//!   [`ActuatorNode::poll_report`]) to the controller and writes a trace row.
//!
//! With `[actuator] apply = "on-arrival"` a plan that the node applies at once (the newest so
//! far, while running: see [`actuator_node::actuator`]) is applied when the receive thread
//! hands it over, and written to the DAQ as soon as the tick thread takes it from the queue,
//! through the same write path as a tick's, with a row in `actuator-arrivals.csv`. The tick
//! thread waits on the queue until 1 ms before each tick (`IMMEDIATE_POLL`); an input queued
//! in that last millisecond is written right after the tick's wake-up, before the tick itself,
//! so its write is late by up to that much. The queue is taken under the node's lock before
//! each tick, so an input applied before a tick is never written after the tick's own.
//!
//! `Stop` and `EmergencyStop` do not wait for a tick: the node is in the new state as soon as
//! the receive thread has handed the command over, and the safe input it returns is written as
//! soon as the tick thread sees the queued command (it waits on the queue between ticks, so
//! the delay is bounded by that wait, not by `h`). `Stop` and the end of the configured
//! duration end the run; `EmergencyStop` latches the safe state until `Resume`. A `Start` with
//! another period than the run's is refused by the node and counted (`starts-refused`).
//!
//! ## Time base
//!
//! As for the sensor: a [`MappingHandle`](ncs_runtime::ticker::MappingHandle) from this node's
//! clock to reference time. The actuator is the default reference node (`[clock] reference =
//! "actuator"`), so it normally gets a handle that holds
//! [`ClockMapping::IDENTITY`](ncs_protocol::time::ClockMapping::IDENTITY) for ever; elsewhere
//! the clocksync client keeps the handle updated and the ticker follows it from the next tick.
//!
//! ## Latencies measured
//!
//! * `tick-to-write`: from the tick's deadline to the return of the DAQ write (the shell's
//!   actuation latency, wake-up lateness included);
//! * `rx-to-core`: from a plan's arrival (kernel stamp) to its hand-over to the node;
//! * `rx-to-write`: from the arrival of the plan whose slot was applied to the return of that
//!   DAQ write, in reference time (the node remembers the arrival stamps; for the reference
//!   node the mapping is the identity, so this is the local clock's span). This includes the
//!   time the plan waited in the buffer for its step, which is set by the schedule (a plan for
//!   step `k + 1` arriving mid-period waits about half a period), so it is a property of the
//!   loop more than of this shell;
//! * `immediate-write`: from the arrival of a Stop or EmergencyStop to the return of its
//!   `apply_now` write;
//! * `on-arrival-write`: from the arrival of a plan applied on arrival to the return of its
//!   DAQ write (`apply = "on-arrival"` only).
//!
//! Files in the output directory: `actuator-trace.csv` ([`record::TickRow`]),
//! `actuator-events.csv` ([`record::EventRow`]), with `apply = "on-arrival"`
//! `actuator-arrivals.csv` ([`record::ArrivalRow`]), and `actuator-stats.json`
//! ([`ActuatorStats`], built by [`ActuatorStats::new`] from the node's snapshot and what this
//! shell measured, as the testbed builds it from its own measurements).

mod receive;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ncs_daq::{Daq, DaqError};
use ncs_protocol::time::{ClockMapping, LocalTime, RefTime, TimeDelta};
use ncs_runtime::clock::now_local;
use ncs_runtime::process::{RealtimeReport, apply_realtime};
use ncs_runtime::ticker::{
    LatenessHistogram, LatenessSummary, Ticker, TickerConfig, TickerError, TickerStats,
};
use serde::Serialize;

use crate::exit::{EXIT_CONFIG, EXIT_SOFTWARE, ExitStatus};
use crate::io_error::{IoError, create_error};
use crate::logging::worth_logging;
use crate::receive::{NodeLink, QueueCounters, ReceiveThread, SocketSetupError};
use crate::signal;
use crate::stats::write_stats;
use crate::time_base::TimeBase;
use crate::trace_file::{IncompleteTrace, TraceFile};
use actuator_node::record;
use actuator_node::record::{
    ArrivalRecord, ArrivalRow, ArrivalTiming, EventRecord, EventRow, EventTiming, TickRow,
    TickTiming,
};

pub use crate::run::{RunConfig, RunEnd, StartMode};
use receive::{Immediate, POLL, ReceiveThreadCounters, lock, receive_loop};

use actuator_node::actuator::ActuatorCounters;
use actuator_node::command::{ActuatorState, Command};
use actuator_node::config::{ActuatorConfig, ApplyMode, ConfigError};
use actuator_node::node::{ActuatorNode, NodeSnapshot, ReportOutcome};
use actuator_node::telemetry::{ActuatorSample, ActuatorTelemetryWindow};
use ncs_protocol::Message;
use ncs_protocol::wire::MessageKind;

pub use crate::telemetry::{TelemetryCounters, TelemetryError, TelemetryTarget};

/// The tick thread's end of the actuator's telemetry.
type TelemetrySender = crate::telemetry::TelemetrySender<ActuatorSample>;

/// The actuator's windows on the telemetry thread.
struct Windows(ActuatorTelemetryWindow);

impl crate::telemetry::Windowing for Windows {
    type Sample = ActuatorSample;
    const KIND: MessageKind = MessageKind::ActuatorTelemetry;

    fn push(&mut self, sample: ActuatorSample, dropped: u64) -> Option<Message> {
        self.0.push(sample, dropped).map(Message::ActuatorTelemetry)
    }
}

/// Name of the tick trace in the output directory.
pub const TRACE_FILE: &str = "actuator-trace.csv";
/// Name of the command trace in the output directory.
pub const EVENTS_FILE: &str = "actuator-events.csv";
/// Name of the on-arrival trace in the output directory (`apply = "on-arrival"` only).
pub const ARRIVALS_FILE: &str = "actuator-arrivals.csv";
/// Name of the stats file in the output directory.
pub const STATS_FILE: &str = "actuator-stats.json";

/// What the receive side saw: the node's decoding and kind counts, and the engine's queue and
/// socket counts.
pub type ReceiveCounters = QueueCounters;

/// Everything the actuator daemon needs, as plain values (the binary builds it from the
/// experiment file).
#[derive(Debug, Clone)]
pub struct ActuatorDaemonConfig {
    /// `[actuator]`.
    pub actuator: ActuatorConfig,
    /// The run: ids, key, listen address, period, duration, start, out directory and
    /// real-time settings.
    pub run: RunConfig,
    /// Where to send the actuator reports: the controller, or the sensor with `[actuator]
    /// report-to = "sensor"`.
    pub controller: SocketAddr,
    /// Busy-wait before each tick deadline (0: sleep only).
    pub spin: TimeDelta,
    /// Where to send live telemetry (none: nowhere).
    pub telemetry: Option<TelemetryTarget>,
}

/// Why the daemon could not run. Problems during the run (a failed DAQ write, a bad packet, a
/// refused plan) are counted, not errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DaemonError {
    /// The `[actuator]` section is inconsistent.
    #[error("invalid actuator configuration")]
    Config(#[from] ConfigError),
    /// The DAQ has another number of inputs than `[actuator] inputs`.
    #[error("the DAQ has {daq} inputs, [actuator] inputs = {configured}")]
    Channels {
        /// What the DAQ reports.
        daq: usize,
        /// What the config says.
        configured: usize,
    },
    /// The period is not positive.
    #[error("the control period must be positive, got {0:?}")]
    Period(TimeDelta),
    /// The socket could not be set up.
    #[error("could not open the actuator socket")]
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
            DaemonError::Config(_) | DaemonError::Period(_) | DaemonError::Channels { .. } => {
                EXIT_CONFIG
            }
            DaemonError::Socket(e) => e.exit_code(),
            DaemonError::Io(e) => e.exit_code(),
            _ => EXIT_SOFTWARE,
        }
    }
}

/// DAQ outcomes as the shell sees them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct DaqCounters {
    /// Writes that succeeded.
    pub writes: u64,
    /// Writes that timed out (the plant keeps the previous inputs).
    pub write_timeouts: u64,
    /// Writes that failed otherwise.
    pub write_errors: u64,
}

/// Reports sent to the controller.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SendCounters {
    /// `ActuatorReport`s sent: encoded by the node and accepted by `send`.
    pub sent: u64,
    /// Reports the codec refused to encode.
    pub encode_errors: u64,
    /// `send` failures.
    pub send_errors: u64,
}

/// The final JSON stats of a run (`actuator-stats.json`), from [`ActuatorStats::new`].
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct ActuatorStats {
    /// Node id.
    pub node_id: u16,
    /// Run id.
    pub run_id: u32,
    /// The epoch ticked from, if the run started.
    pub epoch_ns: Option<i64>,
    /// The control period.
    pub period_ns: i64,
    /// How the run ended.
    pub ended_by: RunEnd,
    /// The state at the end.
    pub final_state: &'static str,
    /// Ticks, overruns, skipped ticks and wake-up lateness.
    pub ticker: TickerStats,
    /// Duration of each DAQ write.
    pub daq_write: LatenessSummary,
    /// Tick deadline to DAQ write returned.
    pub tick_to_write: LatenessSummary,
    /// Plan arrival to hand-over to the node.
    pub rx_to_core: LatenessSummary,
    /// Arrival of the applied plan to its DAQ write (includes the wait for its step).
    pub rx_to_write: LatenessSummary,
    /// Arrival of Stop/EmergencyStop to the write of the safe input.
    pub immediate_write: LatenessSummary,
    /// Arrival of a plan applied on arrival to its DAQ write (`apply = "on-arrival"`).
    pub on_arrival_write: LatenessSummary,
    /// DAQ outcomes.
    pub daq: DaqCounters,
    /// The DAQ device's own counters ([`Daq::diagnostics`]), if it keeps any.
    pub daq_device: Option<serde_json::Value>,
    /// The core's counters.
    pub core: ActuatorCounters,
    /// Reports sent.
    pub send: SendCounters,
    /// Packets received.
    pub receive: ReceiveCounters,
    /// Start commands refused for another period than the run's.
    pub starts_refused: u64,
    /// What real-time scheduling the tick thread got.
    pub realtime: RealtimeReport,
    /// The traces that could not be written to the end (a full disk); absent when none.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub traces_incomplete: Vec<IncompleteTrace>,
    /// Live telemetry, when it was configured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub telemetry: Option<TelemetryCounters>,
}

/// What only the engine driving the node measures and counts: the other half of
/// [`ActuatorStats`] (the daemon's from its clocks, sockets and DAQ, the testbed's from its
/// simulation).
#[derive(Debug, Clone)]
pub struct EngineMeasurements {
    /// How the run ended.
    pub ended_by: RunEnd,
    /// Ticks, overruns, skipped ticks and wake-up lateness.
    pub ticker: TickerStats,
    /// Duration of each DAQ write.
    pub daq_write: LatenessSummary,
    /// Tick deadline to DAQ write returned.
    pub tick_to_write: LatenessSummary,
    /// Plan arrival to hand-over to the node.
    pub rx_to_core: LatenessSummary,
    /// Arrival of the applied plan to its DAQ write.
    pub rx_to_write: LatenessSummary,
    /// Arrival of Stop/EmergencyStop to the write of the safe input.
    pub immediate_write: LatenessSummary,
    /// Arrival of a plan applied on arrival to its DAQ write.
    pub on_arrival_write: LatenessSummary,
    /// DAQ outcomes.
    pub daq: DaqCounters,
    /// The DAQ device's own counters, if it keeps any.
    pub daq_device: Option<serde_json::Value>,
    /// Items dropped because the tick thread's queue was full.
    pub queue_full: u64,
    /// Socket errors other than timeouts.
    pub socket_errors: u64,
    /// Reports the socket failed to send.
    pub send_errors: u64,
    /// What real-time scheduling the tick thread got.
    pub realtime: RealtimeReport,
    /// The traces that could not be written to the end.
    pub traces_incomplete: Vec<IncompleteTrace>,
    /// Live telemetry, when it was configured.
    pub telemetry: Option<TelemetryCounters>,
}

impl ActuatorStats {
    /// The stats of a run: what the node counted (its snapshot at the end) and what the engine
    /// measured. The one place `actuator-stats.json` is assembled, for the daemon and the
    /// testbed alike.
    pub fn new(node: &NodeSnapshot, engine: EngineMeasurements) -> ActuatorStats {
        ActuatorStats {
            node_id: node.node_id,
            run_id: node.run_id,
            epoch_ns: node.epoch.map(RefTime::as_nanos),
            period_ns: node.period.as_nanos(),
            ended_by: engine.ended_by,
            final_state: record::state_name(node.state),
            ticker: engine.ticker,
            daq_write: engine.daq_write,
            tick_to_write: engine.tick_to_write,
            rx_to_core: engine.rx_to_core,
            rx_to_write: engine.rx_to_write,
            immediate_write: engine.immediate_write,
            on_arrival_write: engine.on_arrival_write,
            daq: engine.daq,
            daq_device: engine.daq_device,
            core: node.core,
            send: SendCounters {
                sent: node.node.reports.saturating_sub(engine.send_errors),
                encode_errors: node.node.report_encode_errors,
                send_errors: engine.send_errors,
            },
            receive: ReceiveCounters {
                decode: node.decode,
                unexpected_kind: node.node.unexpected_kind,
                queue_full: engine.queue_full,
                socket_errors: engine.socket_errors,
            },
            starts_refused: node.node.starts_refused,
            realtime: engine.realtime,
            traces_incomplete: engine.traces_incomplete,
            telemetry: engine.telemetry,
        }
    }
}

/// A bound actuator daemon, ready to run.
#[derive(Debug)]
pub struct ActuatorDaemon {
    config: ActuatorDaemonConfig,
    local_addr: SocketAddr,
    sender: std::net::UdpSocket,
    node: Arc<Mutex<ActuatorNode>>,
    receiver: ReceiveThread<Immediate, ReceiveThreadCounters>,
    /// Raised (under the node's lock) when the tick thread has ended the run: the receive
    /// thread then hands nothing more to the node.
    run_over: Arc<AtomicBool>,
    /// The configured `Start` ([`StartMode::At`]), applied in [`ActuatorDaemon::bind`], and
    /// its time on this node's clock; its trace row is written when the run begins.
    configured_start: Option<(EventRecord, LocalTime)>,
    time_base: TimeBase,
}

/// The tick thread's state besides the node: the DAQ, the traces it writes between ticks and
/// what it measures there.
struct Run<'a, D> {
    daq: &'a mut D,
    daq_counters: DaqCounters,
    events_csv: TraceFile,
    /// `actuator-arrivals.csv`, with `apply = "on-arrival"` only.
    arrivals_csv: Option<TraceFile>,
    immediate_write: LatenessHistogram,
    on_arrival_write: LatenessHistogram,
    send_errors: u64,
}

impl ActuatorDaemon {
    /// Checks the configuration, builds the node, opens the socket and starts the receive
    /// thread. `time_base` maps this node's clock to reference time for the whole run (see
    /// the module docs). With a configured epoch ([`StartMode::At`]) the node's run starts
    /// here, before the receive thread, so plans that arrive before [`ActuatorDaemon::run`]
    /// are buffered rather than refused by an idle node.
    pub fn bind(
        config: ActuatorDaemonConfig,
        time_base: impl Into<TimeBase>,
    ) -> Result<Self, DaemonError> {
        let time_base = time_base.into();
        config.actuator.check()?;
        if config.run.period <= TimeDelta::ZERO {
            return Err(DaemonError::Period(config.run.period));
        }
        let mut node = ActuatorNode::new(
            config.actuator.clone(),
            config.run.codec_config(),
            config.run.period,
        )?;
        let configured_start = match config.run.start {
            StartMode::At(epoch) => {
                let start = Command::Start {
                    epoch,
                    period: config.run.period,
                };
                let at_local = now_local();
                let at_ref = time_base.handle().get().to_ref(at_local);
                // The period is the run's: the node does not drop this Start.
                node.handle_command(at_ref, start)
                    .ok()
                    .map(|event| (event, at_local))
            }
            StartMode::WaitForStart => None,
        };
        let node = Arc::new(Mutex::new(node));
        let run_over = Arc::new(AtomicBool::new(false));
        let (shared, over) = (Arc::clone(&node), Arc::clone(&run_over));
        let mapping = time_base.handle().clone();
        let NodeLink {
            local_addr,
            sender,
            receiver,
        } = NodeLink::open(
            config.run.listen,
            POLL,
            "actuator-rx",
            1024,
            move |socket, queue, stop| receive_loop(socket, shared, mapping, queue, over, stop),
        )?;
        Ok(ActuatorDaemon {
            config,
            local_addr,
            sender,
            node,
            receiver,
            run_over,
            configured_start,
            time_base,
        })
    }

    /// The address the socket is bound to (with the port the kernel chose for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Runs until `Stop` or the end of the duration, on the calling thread (which gets the
    /// real-time settings), and writes the stats file. Returns the stats.
    pub fn run<D: Daq>(mut self, mut daq: D) -> Result<ActuatorStats, DaemonError> {
        let span = tracing::error_span!("actuator-node", run_id = self.config.run.run_id, listen = %self.local_addr);
        let _entered = span.enter();
        let result = self.run_inner(&mut daq);
        self.close();
        let receive = self.receiver.stop().unwrap_or_default();
        let measured = result?;
        let snapshot = lock(&self.node).snapshot();
        let stats = ActuatorStats::new(
            &snapshot,
            EngineMeasurements {
                rx_to_core: receive.rx_to_core.summary(),
                queue_full: receive.queue_full,
                socket_errors: receive.socket_errors,
                ..measured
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
            fresh = stats.core.ticks_fresh,
            "Actuator run ended"
        );
        Ok(stats)
    }

    /// Ends the node's part of the run: from now on the receive thread hands it nothing.
    fn close(&self) {
        let _node = lock(&self.node);
        self.run_over.store(true, Ordering::Relaxed);
    }

    /// The tick thread's run; the receive thread's measurements are left at zero for
    /// [`ActuatorDaemon::run`] to fill in once that thread has ended.
    fn run_inner<D: Daq>(&mut self, daq: &mut D) -> Result<EngineMeasurements, DaemonError> {
        let config = self.config.clone();
        if daq.input_count() != config.actuator.inputs {
            return Err(DaemonError::Channels {
                daq: daq.input_count(),
                configured: config.actuator.inputs,
            });
        }
        std::fs::create_dir_all(&config.run.out_dir).map_err(create_error(format!(
            "creating {}",
            config.run.out_dir.display()
        )))?;
        let trace_path = config.run.out_dir.join(TRACE_FILE);
        let (labels, inputs) = (&config.run.signals, config.actuator.inputs);
        let mut ticks_csv =
            TraceFile::create(&trace_path, &labels.label(&record::tick_header(inputs)))
                .map_err(create_error(format!("creating {}", trace_path.display())))?;
        let events_path = config.run.out_dir.join(EVENTS_FILE);
        let events_csv =
            TraceFile::create(&events_path, &labels.label(&record::event_header(inputs)))
                .map_err(create_error(format!("creating {}", events_path.display())))?;
        let arrivals_csv = match config.actuator.apply {
            ApplyMode::OnTick => None,
            ApplyMode::OnArrival => {
                let path = config.run.out_dir.join(ARRIVALS_FILE);
                Some(
                    TraceFile::create(&path, &labels.label(&record::arrival_header(inputs)))
                        .map_err(create_error(format!("creating {}", path.display())))?,
                )
            }
        };

        let realtime = apply_realtime(&config.run.realtime);
        tracing::info!(%realtime, "Real-time set-up");
        let mut run = Run {
            daq,
            daq_counters: DaqCounters::default(),
            events_csv,
            arrivals_csv,
            immediate_write: LatenessHistogram::new(),
            on_arrival_write: LatenessHistogram::new(),
            send_errors: 0,
        };
        let mut measured = EngineMeasurements {
            ended_by: RunEnd::StoppedBeforeStart,
            ticker: TickerStats::default(),
            daq_write: LatenessSummary::default(),
            tick_to_write: LatenessSummary::default(),
            rx_to_core: LatenessSummary::default(),
            rx_to_write: LatenessSummary::default(),
            immediate_write: LatenessSummary::default(),
            on_arrival_write: LatenessSummary::default(),
            daq: DaqCounters::default(),
            daq_device: None,
            queue_full: 0,
            socket_errors: 0,
            send_errors: 0,
            realtime,
            traces_incomplete: Vec::new(),
            telemetry: None,
        };

        // The plant starts from the safe input, whatever it held before this process.
        let safe = lock(&self.node).last_applied().to_vec();
        run.write_daq(&safe);

        let epoch = match config.run.start {
            StartMode::At(epoch) => match self.configured_start.take() {
                Some((event, at_local)) => {
                    run.on_command(&event, at_local);
                    event.accepted.then_some(epoch)
                }
                None => None,
            },
            StartMode::WaitForStart => self.wait_for_start(&mut run),
        };
        let Some(epoch) = epoch else {
            if signal::shutdown_requested() {
                measured.ended_by = RunEnd::Signal;
            }
            return Ok(run.finish(ticks_csv, measured));
        };
        tracing::info!(epoch_ns = epoch.as_nanos(), "Starting");
        ticks_csv.set_epoch(epoch.as_nanos());
        run.events_csv.set_epoch(epoch.as_nanos());
        if let Some(arrivals) = &mut run.arrivals_csv {
            arrivals.set_epoch(epoch.as_nanos());
        }

        // Tick k is due at epoch + k h + tick-offset (the stats keep the run's epoch).
        let mut ticker = Ticker::with_mapping_handle(
            TickerConfig::new(epoch + config.actuator.tick_offset(), config.run.period)
                .with_spin(config.spin),
            self.time_base.handle().clone(),
        )?;
        let end_k = config
            .run
            .duration
            .map(|d| u64::try_from(d.as_nanos() / config.run.period.as_nanos()).unwrap_or(0));
        let mut daq_write = LatenessHistogram::new();
        let mut tick_to_write = LatenessHistogram::new();
        let mut rx_to_write = LatenessHistogram::new();
        let mut tick_row = TickRow::default();
        let mut packet = [0u8; ncs_protocol::BUFFER_LEN];
        measured.ended_by = RunEnd::Duration;
        let telemetry = config.telemetry.and_then(|target| {
            let window = ActuatorTelemetryWindow::new(epoch, config.run.period, target.rate_hz);
            let started = window
                .map_err(|e| TelemetryError::Rate(e.to_string()))
                .and_then(|window| {
                    TelemetrySender::start(
                        "actuator-telemetry",
                        target,
                        config.run.codec_config(),
                        Windows(window),
                        self.time_base.handle().clone(),
                    )
                });
            match started {
                Ok(sender) => {
                    tracing::info!(to = %target.to, rate_hz = target.rate_hz, "Sending telemetry");
                    Some(sender)
                }
                Err(error) => {
                    // The actuator runs without its monitor rather than not at all.
                    tracing::error!(%error, "No telemetry");
                    None
                }
            }
        });
        let mut sync_bound_ns = None;
        let mut sync_read = false;

        'ticks: loop {
            // Wait for the tick, but look at the queue meanwhile, so that Stop and
            // EmergencyStop are written at once rather than at the next tick.
            let deadline = ticker
                .schedule()
                .deadline_local(ticker.schedule().plan(now_local()).k);
            while now_local() + IMMEDIATE_POLL < deadline {
                match self.receiver.queue().recv_timeout(Duration::from_nanos(
                    (deadline - now_local() - IMMEDIATE_POLL).as_nanos().max(0) as u64,
                )) {
                    Ok(item) => {
                        if run.on_immediate(item) {
                            measured.ended_by = RunEnd::Stop;
                            break 'ticks;
                        }
                    }
                    Err(RecvTimeoutError::Timeout) => break,
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            }
            let tick = ticker.wait();
            let mapping = self.time_base.handle().get();
            if end_k.is_some_and(|end| tick.k >= end) {
                break;
            }
            if signal::shutdown_requested() {
                measured.ended_by = RunEnd::Signal;
                break;
            }
            let record = {
                let mut node = lock(&self.node);
                // Whatever the node applied before this tick is written before it.
                while let Ok(item) = self.receiver.queue().try_recv() {
                    if run.on_immediate(item) {
                        measured.ended_by = RunEnd::Stop;
                        break 'ticks;
                    }
                }
                if node.state() == ActuatorState::Stopped {
                    // A Stop whose queue item was dropped (queue full).
                    measured.ended_by = RunEnd::Stop;
                    break 'ticks;
                }
                let now = mapping.to_ref(now_local());
                let record = node.handle_tick(tick.k, now).clone();
                let sample = telemetry
                    .as_ref()
                    .map(|_| ActuatorSample::new(&node, &record, tick.deadline_ref));
                (record, sample)
            };
            let (record, sample) = record;
            let write_started = now_local();
            let written = run.write_daq(&record.applied);
            let write_done = now_local();
            let mut timing = TickTiming {
                deadline: tick.deadline_ref,
                lateness: tick.lateness,
                daq_write: None,
                tick_to_write: None,
                rx_to_write: None,
            };
            if written {
                let rx = record.rx_to_write(mapping.to_ref(write_done));
                daq_write.record(write_done - write_started);
                tick_to_write.record(write_done - tick.deadline_local);
                if let Some(rx) = rx {
                    rx_to_write.record(rx);
                }
                timing.daq_write = Some(write_done - write_started);
                timing.tick_to_write = Some(write_done - tick.deadline_local);
                timing.rx_to_write = rx;
            }
            self.send_report(&mut run, &mapping, &mut packet);
            tick_row.set(&record, &timing);
            ticks_csv.write(&tick_row);
            if let (Some(telemetry), Some(mut sample)) = (&telemetry, sample) {
                // The clock-sync bound every 100 ticks (the service's snapshot takes a lock).
                if tick.k % 100 == 0 || !sync_read {
                    sync_bound_ns = self.time_base.sync_bound_ns().map(|b| b.max(0.0) as u64);
                    sync_read = true;
                }
                sample.lateness = tick.lateness;
                sample.missed = u64::from(tick.overdue) + tick.skipped;
                sample.sync_bound_ns = sync_bound_ns;
                telemetry.offer(sample);
            }
        }
        measured.telemetry = telemetry.map(TelemetrySender::finish);
        // The run is over: nothing more reaches the node; what it applied meanwhile is
        // written, and at the end of the duration, or on SIGINT/SIGTERM, the plant goes to the
        // safe input as a Stop would take it there.
        let stop = {
            let mut node = lock(&self.node);
            self.run_over.store(true, Ordering::Relaxed);
            while let Ok(item) = self.receiver.queue().try_recv() {
                run.on_immediate(item);
            }
            matches!(measured.ended_by, RunEnd::Duration | RunEnd::Signal).then(|| {
                let at_local = now_local();
                let at_ref = self.time_base.handle().get().to_ref(at_local);
                (node.handle_command(at_ref, Command::Stop), at_local)
            })
        };
        if let Some((Ok(event), at_local)) = stop {
            run.on_command(&event, at_local);
        }
        measured.ticker = ticker.stats();
        measured.daq_write = daq_write.summary();
        measured.tick_to_write = tick_to_write.summary();
        measured.rx_to_write = rx_to_write.summary();
        Ok(run.finish(ticks_csv, measured))
    }

    /// Waits for the node to accept a `Start` (with the run's period), writing and tracing
    /// everything else the receive thread queues meanwhile; `None` if `Stop` came first or the
    /// receive thread ended.
    fn wait_for_start<D: Daq>(&mut self, run: &mut Run<'_, D>) -> Option<RefTime> {
        loop {
            if signal::shutdown_requested() {
                return None;
            }
            let item = match self.receiver.queue().recv_timeout(POLL) {
                Ok(item) => item,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => return None,
            };
            let started = match &item {
                Immediate::Command {
                    event:
                        EventRecord {
                            command: Command::Start { epoch, .. },
                            accepted: true,
                            ..
                        },
                    ..
                } => Some(*epoch),
                _ => None,
            };
            if run.on_immediate(item) {
                return None;
            }
            if started.is_some() {
                return started;
            }
        }
    }

    /// Sends the tick's report, encoded by the node and stamped now (after the DAQ write).
    fn send_report<D>(&mut self, run: &mut Run<'_, D>, mapping: &ClockMapping, packet: &mut [u8]) {
        let now = mapping.to_ref(now_local());
        let outcome = lock(&self.node).poll_report(now, packet);
        // An encode failure is counted and logged by the node.
        if let ReportOutcome::Send { len } = outcome
            && let Err(error) = self.sender.send_to(&packet[..len], self.config.controller)
        {
            run.send_errors += 1;
            if worth_logging(run.send_errors) {
                tracing::warn!(?error, count = run.send_errors, "Report send failed");
            }
        }
    }
}

/// How close to a tick deadline the tick thread stops looking at the queue and sleeps for
/// the tick itself.
const IMMEDIATE_POLL: TimeDelta = TimeDelta::from_millis(1);

impl<D: Daq> Run<'_, D> {
    /// Writes to the DAQ; `false` (counted, logged) on failure.
    fn write_daq(&mut self, inputs: &[f64]) -> bool {
        write_daq(self.daq, &mut self.daq_counters, inputs)
    }

    /// Writes and traces one item the receive thread queued; `true` when it ends the run
    /// (Stop).
    fn on_immediate(&mut self, item: Immediate) -> bool {
        match item {
            Immediate::Command { event, at_local } => {
                self.on_command(&event, at_local);
                event.command == Command::Stop
            }
            Immediate::Arrival { record, at_local } => {
                self.write_on_arrival(&record, at_local);
                false
            }
        }
    }

    /// Writes a command's `apply_now` at once, and its row in the event trace.
    fn on_command(&mut self, event: &EventRecord, at_local: LocalTime) {
        let mut timing = EventTiming::default();
        if let Some(inputs) = &event.apply_now
            && self.write_daq(inputs)
        {
            let elapsed = now_local() - at_local;
            self.immediate_write.record(elapsed);
            timing.rx_to_write = Some(elapsed);
        }
        let inputs = self.daq.input_count();
        self.events_csv
            .write(&EventRow::new(event, &timing, inputs));
    }

    /// Writes the input the node applied on a plan's arrival at once, and traces it.
    fn write_on_arrival(&mut self, record: &ArrivalRecord, at_local: LocalTime) {
        let write_started = now_local();
        let written = self.write_daq(&record.applied);
        let write_done = now_local();
        let mut timing = ArrivalTiming::default();
        if written {
            let rx_to_write = write_done - at_local;
            self.on_arrival_write.record(rx_to_write);
            timing.daq_write = Some(write_done - write_started);
            timing.rx_to_write = Some(rx_to_write);
        }
        if let Some(csv) = &mut self.arrivals_csv {
            csv.write(&ArrivalRow::new(record, &timing));
        }
    }

    /// Flushes the traces and completes the tick thread's measurements.
    fn finish(self, ticks_csv: TraceFile, measured: EngineMeasurements) -> EngineMeasurements {
        let traces = [Some(ticks_csv), Some(self.events_csv), self.arrivals_csv];
        let traces_incomplete = traces
            .into_iter()
            .flatten()
            .filter_map(|trace| trace.finish().err())
            .collect();
        EngineMeasurements {
            daq: self.daq_counters,
            daq_device: self.daq.diagnostics(),
            immediate_write: self.immediate_write.summary(),
            on_arrival_write: self.on_arrival_write.summary(),
            send_errors: self.send_errors,
            traces_incomplete,
            ..measured
        }
    }
}

/// Writes to the DAQ, counting the outcome; `false` (logged) on failure.
fn write_daq<D: Daq>(daq: &mut D, counters: &mut DaqCounters, inputs: &[f64]) -> bool {
    match daq.write(inputs) {
        Ok(()) => {
            counters.writes += 1;
            true
        }
        Err(error) => {
            let count = if matches!(error, DaqError::Timeout { .. }) {
                counters.write_timeouts += 1;
                counters.write_timeouts
            } else {
                counters.write_errors += 1;
                counters.write_errors
            };
            if worth_logging(count) {
                tracing::warn!(%error, count, "DAQ write failed; the plant keeps its inputs");
            }
            false
        }
    }
}

pub use actuator_node::report::applied_source;

/// Whether a state is one of the safe ones (for logs and tests).
pub fn is_safe(state: ActuatorState) -> bool {
    matches!(state, ActuatorState::Safe(_))
}

#[cfg(test)]
mod tests {
    use std::net::UdpSocket;
    use std::sync::Mutex;

    use ncs_daq::DaqReading;
    use ncs_protocol::{Codec, ControlSequence, Message, RunControl};
    use ncs_runtime::process::Outcome;

    use super::*;
    use ncs_protocol::AppliedSource;
    use ncs_protocol::CodecConfig;
    use ncs_protocol::Key;
    use ncs_runtime::process::RealtimeRequest;
    use std::sync::Arc;

    const KEY: [u8; 32] = [5; 32];

    /// A DAQ that records every write.
    #[derive(Clone, Default)]
    struct Recording(Arc<Mutex<Vec<Vec<f64>>>>);

    impl Daq for Recording {
        fn output_count(&self) -> usize {
            0
        }
        fn input_count(&self) -> usize {
            1
        }
        fn read(&mut self, _: &mut [f64]) -> Result<DaqReading, DaqError> {
            Ok(DaqReading {
                plant_time: None,
                attempts: 1,
            })
        }
        fn write(&mut self, inputs: &[f64]) -> Result<(), DaqError> {
            self.0.lock().unwrap().push(inputs.to_vec());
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
    ) -> (tempfile::TempDir, ActuatorDaemonConfig) {
        let scratch = tempfile::Builder::new()
            .prefix(&format!("actuator-daemon-{name}-"))
            .tempdir()
            .unwrap();
        let actuator = ActuatorConfig {
            inputs: 1,
            safe_input: vec![-1.0],
            watchdog_ms: 10_000.0,
            ..ActuatorConfig::default()
        };
        let config = ActuatorDaemonConfig {
            actuator,
            controller,
            spin: TimeDelta::ZERO,
            telemetry: None,
            run: RunConfig {
                node_id: 4,
                run_id: 11,
                key: Some(Key::from_bytes(KEY)),
                routes: ncs_protocol::Routes::default()
                    .sending(ncs_protocol::wire::MessageKind::ActuatorReport, 3),
                listen: "127.0.0.1:0".parse().unwrap(),
                period: TimeDelta::from_millis(10),
                duration: Some(TimeDelta::from_millis(400)),
                start,
                out_dir: scratch.path().to_path_buf(),
                realtime: RealtimeRequest::default(),
                signals: Default::default(),
            },
        };
        (scratch, config)
    }

    #[test]
    fn applies_a_long_plan_then_an_emergency_stop_at_once() {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let mut codec = Codec::new(CodecConfig::new(3, 11).with_key(Key::from_bytes(KEY)));
        let epoch = now_ref() + TimeDelta::from_millis(50);
        let (_scratch, config) =
            config(socket.local_addr().unwrap(), StartMode::At(epoch), "estop");
        let out_dir = config.run.out_dir.clone();
        let time_base = TimeBase::identity().unwrap();
        let daemon = ActuatorDaemon::bind(config, time_base).unwrap();
        let addr = daemon.local_addr();
        let daq = Recording::default();
        let writes = Arc::clone(&daq.0);
        let runner = std::thread::spawn(move || daemon.run(daq));

        // One plan for steps 0..40, value 100 + step.
        let values: Vec<[f64; 1]> = (0..40).map(|j| [100.0 + j as f64]).collect();
        let steps: Vec<&[f64]> = values.iter().map(|v| &v[..]).collect();
        let plan = ControlSequence::from_steps(0, 0, &steps);
        let mut out = [0u8; ncs_protocol::BUFFER_LEN];
        let bytes = codec
            .encode_to(&plan.into(), 4, now_ref(), &mut out)
            .unwrap();
        socket.send_to(bytes, addr).unwrap();

        // Reports arrive; after a few fresh ones, stop the plant.
        let mut buf = [0u8; 2048];
        let mut fresh = 0;
        let mut safe_reports = 0;
        let mut stopped = false;
        while !runner.is_finished() {
            let Ok((n, _)) = socket.recv_from(&mut buf) else {
                continue;
            };
            let Ok(received) = codec.decode(&buf[..n], now_ref()) else {
                continue;
            };
            let Message::ActuatorReport(report) = received.message else {
                continue;
            };
            match report.source {
                AppliedSource::FreshSlot => {
                    assert_eq!(report.applied, vec![100.0 + report.step as f64]);
                    fresh += 1;
                }
                AppliedSource::Safe if stopped => safe_reports += 1,
                other => assert!(fresh == 0 || stopped, "{other:?} at {}", report.step),
            }
            if fresh == 5 && !stopped {
                let bytes = codec
                    .encode_to(&RunControl::EmergencyStop.into(), 4, now_ref(), &mut out)
                    .unwrap();
                socket.send_to(bytes, addr).unwrap();
                stopped = true;
            }
        }
        let stats = runner.join().unwrap().unwrap();
        assert!(stopped && safe_reports > 0);
        assert_eq!(stats.ended_by, RunEnd::Duration);
        assert_eq!(stats.final_state, "safe-emergency-stop");
        assert_eq!(stats.core.emergency_stops, 1);
        assert_eq!(stats.immediate_write.count, 1);
        let writes = writes.lock().unwrap();
        // Safe at start-up, plan values, then the safe input for good.
        assert_eq!(writes[0], vec![-1.0]);
        assert_eq!(*writes.last().unwrap(), vec![-1.0]);
        assert!(writes.iter().any(|w| w[0] >= 100.0));
        let events = std::fs::read_to_string(out_dir.join(EVENTS_FILE)).unwrap();
        let commands: Vec<&str> = events
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(2).unwrap())
            .collect();
        assert_eq!(commands, ["start", "emergency-stop", "stop"]);
        assert!(events.contains("emergency-stop,accepted,safe-emergency-stop,"));
    }

    #[test]
    fn waits_for_start_and_stop_before_start_ends_cleanly() {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut codec = Codec::new(CodecConfig::new(3, 11).with_key(Key::from_bytes(KEY)));
        let (_scratch, config) = config(
            socket.local_addr().unwrap(),
            StartMode::WaitForStart,
            "wait",
        );
        let time_base = TimeBase::identity().unwrap();
        let daemon = ActuatorDaemon::bind(config, time_base).unwrap();
        let addr = daemon.local_addr();
        let daq = Recording::default();
        let writes = Arc::clone(&daq.0);
        let runner = std::thread::spawn(move || daemon.run(daq));
        let mut out = [0u8; ncs_protocol::BUFFER_LEN];
        // A plan before Start is refused by the core (Idle), a Start with another period by
        // the shell.
        let plan = ControlSequence::from_steps(0, 0, &[&[5.0]]);
        let wrong = RunControl::Start {
            epoch: now_ref(),
            period: TimeDelta::from_millis(20),
        };
        for message in [plan.into(), wrong.into(), RunControl::Stop.into()] {
            let bytes = codec.encode_to(&message, 4, now_ref(), &mut out).unwrap();
            socket.send_to(bytes, addr).unwrap();
        }
        let stats = runner.join().unwrap().unwrap();
        assert_eq!(stats.ended_by, RunEnd::StoppedBeforeStart);
        assert_eq!(stats.starts_refused, 1);
        assert_eq!(stats.core.plans_not_accepting, 1);
        assert_eq!(stats.ticker.ticks, 0);
        assert_eq!(*writes.lock().unwrap(), vec![vec![-1.0]]);
    }

    #[test]
    fn forged_and_malformed_packets_are_counted_and_change_nothing() {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut codec = Codec::new(CodecConfig::new(3, 11).with_key(Key::from_bytes(KEY)));
        let mut unkeyed = Codec::new(CodecConfig::new(3, 11));
        let (_scratch, config) = config(
            socket.local_addr().unwrap(),
            StartMode::WaitForStart,
            "forged",
        );
        let out_dir = config.run.out_dir.clone();
        let daemon = ActuatorDaemon::bind(config, TimeBase::identity().unwrap()).unwrap();
        let addr = daemon.local_addr();
        let daq = Recording::default();
        let writes = Arc::clone(&daq.0);
        let runner = std::thread::spawn(move || daemon.run(daq));
        let mut out = [0u8; ncs_protocol::BUFFER_LEN];
        // A flood of forged Stops (a flipped tag byte each), an unauthenticated Stop and
        // garbage; then the genuine Stop, which alone ends the run.
        let stop: Message = RunControl::Stop.into();
        for _ in 0..100 {
            let mut forged = codec
                .encode_to(&stop, 4, now_ref(), &mut out)
                .unwrap()
                .to_vec();
            *forged.last_mut().unwrap() ^= 1;
            socket.send_to(&forged, addr).unwrap();
        }
        let bytes = unkeyed.encode_to(&stop, 4, now_ref(), &mut out).unwrap();
        socket.send_to(bytes, addr).unwrap();
        socket.send_to(&[0xa5; 64], addr).unwrap();
        let bytes = codec.encode_to(&stop, 4, now_ref(), &mut out).unwrap();
        socket.send_to(bytes, addr).unwrap();
        let stats = runner.join().unwrap().unwrap();
        assert_eq!(stats.ended_by, RunEnd::StoppedBeforeStart);
        let decode = stats.receive.decode;
        assert_eq!(
            (decode.bad_tag, decode.missing_tag, decode.accepted),
            (100, 1, 1),
            "{decode:?}"
        );
        assert_eq!(decode.bad_magic + decode.truncated + decode.oversize, 1);
        assert_eq!(stats.receive.queue_full, 0);
        let events = std::fs::read_to_string(out_dir.join(EVENTS_FILE)).unwrap();
        assert_eq!(events.lines().count(), 2, "one genuine Stop: {events}");
        assert_eq!(*writes.lock().unwrap(), vec![vec![-1.0]]);
    }

    #[test]
    fn datagrams_longer_than_a_packet_are_counted_oversize_whatever_their_start() {
        // A genuine, tagged Stop with bytes appended: cut to the longest packet it would be
        // checked against a tag that is not its own (`bad_tag`); it must be refused as too
        // long instead, and change nothing.
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut codec = Codec::new(CodecConfig::new(3, 11).with_key(Key::from_bytes(KEY)));
        let (_scratch, config) = config(
            socket.local_addr().unwrap(),
            StartMode::WaitForStart,
            "oversize",
        );
        let daemon = ActuatorDaemon::bind(config, TimeBase::identity().unwrap()).unwrap();
        let addr = daemon.local_addr();
        let daq = Recording::default();
        let writes = Arc::clone(&daq.0);
        let runner = std::thread::spawn(move || daemon.run(daq));
        let mut out = [0u8; ncs_protocol::BUFFER_LEN];
        let stop: Message = RunControl::Stop.into();
        for len in [ncs_protocol::BUFFER_LEN + 1, 2000, 65_000] {
            let mut long = codec
                .encode_to(&stop, 4, now_ref(), &mut out)
                .unwrap()
                .to_vec();
            long.resize(len, 0);
            socket.send_to(&long, addr).unwrap();
        }
        let bytes = codec.encode_to(&stop, 4, now_ref(), &mut out).unwrap();
        socket.send_to(bytes, addr).unwrap();
        let stats = runner.join().unwrap().unwrap();
        assert_eq!(stats.ended_by, RunEnd::StoppedBeforeStart);
        let decode = stats.receive.decode;
        assert_eq!((decode.oversize, decode.accepted), (3, 1), "{decode:?}");
        assert_eq!(decode.dropped(), 3, "{decode:?}");
        assert_eq!(*writes.lock().unwrap(), vec![vec![-1.0]]);
    }

    #[test]
    fn the_stats_take_the_nodes_counts_and_the_engines_measurements() {
        let node = ActuatorNode::new(
            ActuatorConfig {
                inputs: 1,
                ..ActuatorConfig::default()
            },
            CodecConfig::new(4, 11),
            TimeDelta::from_millis(10),
        )
        .unwrap();
        let mut snapshot = node.snapshot();
        snapshot.node.reports = 9;
        snapshot.node.report_encode_errors = 2;
        snapshot.node.unexpected_kind = 3;
        snapshot.node.starts_refused = 1;
        snapshot.decode.bad_tag = 5;
        snapshot.core.ticks_fresh = 8;
        let realtime = RealtimeReport {
            request: RealtimeRequest::default(),
            fifo: Outcome::NotRequested,
            lock_memory: Outcome::NotRequested,
            cpu_affinity: Outcome::NotRequested,
        };
        let stats = ActuatorStats::new(
            &snapshot,
            EngineMeasurements {
                ended_by: RunEnd::Stop,
                ticker: TickerStats::default(),
                daq_write: LatenessSummary::default(),
                tick_to_write: LatenessSummary::default(),
                rx_to_core: LatenessSummary::default(),
                rx_to_write: LatenessSummary::default(),
                immediate_write: LatenessSummary::default(),
                on_arrival_write: LatenessSummary::default(),
                daq: DaqCounters {
                    writes: 7,
                    ..DaqCounters::default()
                },
                daq_device: None,
                queue_full: 4,
                socket_errors: 6,
                send_errors: 1,
                realtime,
                traces_incomplete: Vec::new(),
                telemetry: None,
            },
        );
        assert_eq!(
            (stats.node_id, stats.run_id, stats.period_ns),
            (4, 11, 10_000_000)
        );
        assert_eq!((stats.epoch_ns, stats.final_state), (None, "idle"));
        assert_eq!(
            stats.send,
            SendCounters {
                sent: 8,
                encode_errors: 2,
                send_errors: 1
            }
        );
        assert_eq!(stats.receive.decode.bad_tag, 5);
        assert_eq!(
            (
                stats.receive.unexpected_kind,
                stats.receive.queue_full,
                stats.receive.socket_errors
            ),
            (3, 4, 6)
        );
        assert_eq!((stats.starts_refused, stats.core.ticks_fresh), (1, 8));
        assert_eq!(stats.daq.writes, 7);
        // The keys of actuator-stats.json.
        let json = serde_json::to_value(&stats).unwrap();
        let keys: Vec<&str> = json
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        let mut expected = vec![
            "node-id",
            "run-id",
            "epoch-ns",
            "period-ns",
            "ended-by",
            "final-state",
            "ticker",
            "daq-write",
            "tick-to-write",
            "rx-to-core",
            "rx-to-write",
            "immediate-write",
            "on-arrival-write",
            "daq",
            "daq-device",
            "core",
            "send",
            "receive",
            "starts-refused",
            "realtime",
        ];
        expected.sort_unstable();
        let mut keys = keys;
        keys.sort_unstable();
        assert_eq!(keys, expected);
        let receive: Vec<&str> = json["receive"]
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        assert_eq!(
            receive.len(),
            4,
            "decode, queue-full, socket-errors, unexpected-kind: {receive:?}"
        );
    }

    #[test]
    fn on_arrival_writes_the_daq_before_the_next_tick() {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut codec = Codec::new(CodecConfig::new(3, 11).with_key(Key::from_bytes(KEY)));
        let epoch = now_ref() + TimeDelta::from_millis(30);
        let (_scratch, mut config) = config(
            socket.local_addr().unwrap(),
            StartMode::At(epoch),
            "arrival",
        );
        config.actuator.apply = ApplyMode::OnArrival;
        config.run.period = TimeDelta::from_millis(50);
        let out_dir = config.run.out_dir.clone();
        let time_base = TimeBase::identity().unwrap();
        let daemon = ActuatorDaemon::bind(config, time_base).unwrap();
        let addr = daemon.local_addr();
        let daq = Recording::default();
        let writes = Arc::clone(&daq.0);
        let runner = std::thread::spawn(move || daemon.run(daq));

        // A one-input plan computed at step 0, sent 20 ms into the 50 ms step.
        let send_at = epoch + TimeDelta::from_millis(20);
        let wait = (send_at - now_ref()).as_nanos().max(0) as u64;
        std::thread::sleep(Duration::from_nanos(wait));
        let plan = ControlSequence::from_steps(0, 0, &[&[7.0]]);
        let mut out = [0u8; ncs_protocol::BUFFER_LEN];
        let bytes = codec
            .encode_to(&plan.into(), 4, now_ref(), &mut out)
            .unwrap();
        socket.send_to(bytes, addr).unwrap();
        let stats = runner.join().unwrap().unwrap();

        assert_eq!(stats.core.applied_on_arrival, 1);
        assert_eq!(stats.on_arrival_write.count, 1);
        let arrivals = std::fs::read_to_string(out_dir.join(ARRIVALS_FILE)).unwrap();
        let rows: Vec<Vec<&str>> = arrivals.lines().map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), 2, "{arrivals}");
        assert_eq!(
            rows[0].join(","),
            format!("t_s,{}", record::arrival_header(1))
        );
        // `t_s` first, then the row's fields.
        let arrived_at: i64 = rows[1][1].parse().unwrap();
        assert_eq!((rows[1][3], rows[1][8]), ("0", "7"), "computed_at, u0");
        // The DAQ saw: the start-up safe input, one write per tick before the arrival, then
        // the plan's input, written by the arrival and not by a tick.
        let ticks = std::fs::read_to_string(out_dir.join(TRACE_FILE)).unwrap();
        let ticks: Vec<(i64, String, String)> = ticks
            .lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                // t_s, k, deadline_ns, lateness_ns, source, ..., u0.
                (f[2].parse().unwrap(), f[4].to_owned(), f[13].to_owned())
            })
            .collect();
        let before = ticks.iter().filter(|t| t.0 <= arrived_at).count();
        assert!(before < ticks.len(), "the plan arrived after the last tick");
        let writes = writes.lock().unwrap();
        assert!(
            writes[..=before].iter().all(|w| *w == vec![-1.0]),
            "{writes:?}"
        );
        assert_eq!(writes[1 + before], vec![7.0], "{writes:?}");
        // The following ticks hold it (an empty slot, the hold fallback).
        for (_, source, u) in &ticks[before..] {
            assert_eq!((source.as_str(), u.as_str()), ("hold", "7"));
        }
        assert_eq!(*writes.last().unwrap(), vec![-1.0], "the Stop at the end");
    }
}
