//! The controller daemon: the shell that drives [`ControllerNode`] in real time.
//!
//! Two threads share the core behind a mutex:
//!
//! * the **receive thread** (`receive.rs`) stamps each datagram on arrival (kernel timestamp,
//!   mapped to reference time) and hands it to [`ControllerNode::handle_datagram`]; bad packets
//!   are dropped and counted by the core;
//! * the **tick thread** (the caller of [`ControllerDaemon::run`]) waits for
//!   `Start { epoch, period }` (or takes the epoch from its configuration), then ticks at
//!   `epoch + k h + tick-offset` in reference time: it calls [`ControllerNode::handle_tick`],
//!   measures the call with the monotonic clock (the compute time), sends the control sequence
//!   to the actuator and writes a trace row.
//!
//! It ends on `Stop` or after the configured duration, and writes the JSON stats.
//!
//! ## Time base
//!
//! Reference time reaches the daemon as a [`MappingHandle`](ncs_runtime::ticker::MappingHandle) from this node's clock. The
//! reference node is the actuator by default, so the controller's handle is kept updated by
//! the clocksync service (to be wired in); the ticker follows it from the next tick and the
//! receive stamps are converted through it. On one host every process reads the same
//! `CLOCK_MONOTONIC`, so the identity mapping ([`TimeBase::identity`]) is exact there.
//!
//! ## Measured
//!
//! * `compute`: the duration of [`ControllerNode::handle_tick_with_deadline`] (strategy,
//!   estimator, GPC or QP, encoding; the lock is taken before the clock is read), per tick in
//!   the trace and as percentiles in the stats;
//!
//! ## QP budget
//!
//! The `mpc` strategy solves a QP every tick. The daemon gives it a wall-clock budget from
//! the tick's start (`controller.mpc.qp-budget`, default a fifth of the period): the
//! deadline closure reads the monotonic clock here, in the shell, and the core polls it once
//! per QP iteration. When it is spent the best feasible plan so far is sent (never a partial
//! or non-finite one); such ticks are counted in the stats' `node.core.mpc.deadline-exhausted`.
//! The testbed calls [`ControllerNode::handle_tick`] instead: no wall clock, only the iteration
//! cap, so virtual-time runs stay deterministic.
//! * `tick-to-send`: from the tick's deadline to the return of `send` (wake-up lateness and
//!   compute included): the controller's share of `tau_ca`.
//!
//! With `[controller.servo] supervision = "remote"` the tick thread also sends the servo's
//! state to the supervisor node when the core has a datagram due
//! ([`ControllerNode::poll_servo_state`]); its commands arrive on the receive thread like
//! the web service's, and their acknowledgements go back to the address they came from.
//!
//! Files in the output directory: `controller-trace.csv` ([`controller_node::record::TickRow`]) and
//! `controller-stats.json` ([`ControllerStats`]).

mod receive;
pub mod telemetry;

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_runtime::clock::now_local;
use ncs_runtime::process::{RealtimeReport, apply_realtime};
use ncs_runtime::ticker::{
    LatenessHistogram, LatenessSummary, Ticker, TickerConfig, TickerError, TickerStats,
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
pub use receive::ReceiveCounters;
use receive::{POLL, lock, receive_loop};
use telemetry::TelemetrySender;
pub use telemetry::{TelemetryCounters, TelemetryError, TelemetryTarget};

use controller_node::config::{ConfigError, ControllerConfig, StrategyKind};
use controller_node::node::{ControllerNode, NodeSnapshot, RunState, TickOutcome};
use controller_node::record::TickRecord;
use controller_node::telemetry::{ParameterWatch, TickSample};

/// Name of the tick trace in the output directory.
pub const TRACE_FILE: &str = "controller-trace.csv";
/// Name of the stats file in the output directory.
pub const STATS_FILE: &str = "controller-stats.json";

/// Everything the controller daemon needs, as plain values (the binary builds it from the
/// experiment file).
#[derive(Debug, Clone)]
pub struct ControllerDaemonConfig {
    /// `[controller]`.
    pub controller: ControllerConfig,
    /// The run: ids, key, listen address, period, duration, start, out directory and
    /// real-time settings.
    pub run: RunConfig,
    /// Where to send the control sequences.
    pub actuator: SocketAddr,
    /// Busy-wait before each tick deadline (0: sleep only).
    pub spin: TimeDelta,
    /// Where to send live telemetry (none: nowhere).
    pub telemetry: Option<TelemetryTarget>,
    /// The supervisor node, for the servo's state (`[controller.servo] supervision =
    /// "remote"`; none: nowhere).
    pub supervisor: Option<SocketAddr>,
}

/// Why the daemon could not run. Problems during the run (a bad packet, a send error, a tick
/// without a plan) are counted, not errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DaemonError {
    /// The `[controller]` section is unusable with this period.
    #[error("invalid controller configuration")]
    Config(#[from] ConfigError),
    /// The socket could not be set up.
    #[error("could not open the controller socket")]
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
            DaemonError::Config(_) => EXIT_CONFIG,
            DaemonError::Socket(e) => e.exit_code(),
            DaemonError::Io(e) => e.exit_code(),
            _ => EXIT_SOFTWARE,
        }
    }
}

/// A time base that never changes: the identity on the reference node or on one host (every
/// process shares `CLOCK_MONOTONIC`), or a fixed mapping in tests. Elsewhere the clocksync
/// service keeps the handle updated instead.
//
// FIXME: `MappingHandle` has no public constructor yet; a handle is taken from a ticker that is
// never run (as sensor-node and actuator-node do). Replace with `MappingHandle::new` once
// ncs-runtime has it.
/// Control sequences sent to the actuator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SendCounters {
    /// Datagrams sent.
    pub sent: u64,
    /// `send` failures.
    pub send_errors: u64,
    /// Servo-state datagrams sent to the supervisor node.
    pub servo_states: u64,
    /// Servo-state `send` failures.
    pub servo_state_errors: u64,
}

/// The final JSON stats of a run (`controller-stats.json`).
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct ControllerStats {
    /// Node id.
    pub node_id: u16,
    /// Run id.
    pub run_id: u32,
    /// The strategy.
    pub strategy: StrategyKind,
    /// The epoch ticked from, if the run started.
    pub epoch_ns: Option<i64>,
    /// The control period.
    pub period_ns: i64,
    /// The tick offset after `epoch + k h`.
    pub tick_offset_ns: i64,
    /// How the run ended.
    pub ended_by: RunEnd,
    /// Ticks, overruns, skipped ticks and wake-up lateness.
    pub ticker: TickerStats,
    /// Duration of `handle_tick` (the compute time per tick).
    pub compute: LatenessSummary,
    /// Tick deadline to `send` returned.
    pub tick_to_send: LatenessSummary,
    /// Datagrams sent.
    pub send: SendCounters,
    /// Live telemetry, when it was configured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub telemetry: Option<TelemetryCounters>,
    /// The core's state and counters (samples, reports, drops by cause, plans, silent ticks).
    pub node: NodeSnapshot,
    /// Datagrams received and socket errors.
    pub receive: ReceiveCounters,
    /// What real-time scheduling the tick thread got.
    pub realtime: RealtimeReport,
    /// The trace, if it could not be written to the end (a full disk); absent when it was.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub traces_incomplete: Vec<IncompleteTrace>,
}

/// A bound controller daemon, ready to run.
#[derive(Debug)]
pub struct ControllerDaemon {
    config: ControllerDaemonConfig,
    local_addr: SocketAddr,
    sender: std::net::UdpSocket,
    node: Arc<Mutex<ControllerNode>>,
    receiver: ReceiveThread<RunState, ReceiveCounters>,
    time_base: TimeBase,
}

/// Binds and runs: [`ControllerDaemon::bind`] then [`ControllerDaemon::run`].
pub fn run(
    config: ControllerDaemonConfig,
    time_base: impl Into<TimeBase>,
) -> Result<ControllerStats, DaemonError> {
    ControllerDaemon::bind(config, time_base)?.run()
}

impl ControllerDaemon {
    /// Checks the configuration, builds the core, opens the socket and starts the receive
    /// thread. `time_base` maps this node's clock to reference time for the whole run (see
    /// the module docs).
    pub fn bind(
        config: ControllerDaemonConfig,
        time_base: impl Into<TimeBase>,
    ) -> Result<Self, DaemonError> {
        let time_base = time_base.into();
        let codec = config.run.codec_config();
        let node = ControllerNode::new(&config.controller, codec, config.run.period)?;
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
            "controller-rx",
            64,
            move |socket, commands, stop| receive_loop(socket, shared, mapping, commands, stop),
        )?;
        Ok(ControllerDaemon {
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
    pub fn run(mut self) -> Result<ControllerStats, DaemonError> {
        let span = tracing::error_span!(
            "controller-node",
            run_id = self.config.run.run_id,
            listen = %self.local_addr
        );
        let _entered = span.enter();
        let result = self.run_inner();
        let receive = self.receiver.stop();
        let mut stats = result?;
        stats.receive = receive.unwrap_or_default();
        stats.node = lock(&self.node).snapshot();
        let clock_sync = self.time_base.finish();
        write_stats(
            &self.config.run.out_dir.join(STATS_FILE),
            &stats,
            clock_sync.as_ref(),
        )?;
        tracing::info!(
            ticks = stats.ticker.ticks,
            plans = stats.node.node.plans,
            compute_p50_ns = stats.compute.p50_ns,
            "Controller run ended"
        );
        Ok(stats)
    }

    fn run_inner(&mut self) -> Result<ControllerStats, DaemonError> {
        let config = self.config.clone();
        std::fs::create_dir_all(&config.run.out_dir).map_err(create_error(format!(
            "creating {}",
            config.run.out_dir.display()
        )))?;
        let (p, m) = {
            let node = lock(&self.node);
            (node.outputs(), node.inputs())
        };
        let trace_path = config.run.out_dir.join(TRACE_FILE);
        let header = config
            .run
            .signals
            .label(&controller_node::record::trace_header(p, m));
        let mut trace = TraceFile::create(&trace_path, &header)
            .map_err(create_error(format!("creating {}", trace_path.display())))?;
        let realtime = apply_realtime(&config.run.realtime);
        if !realtime.all_applied() {
            tracing::warn!(%realtime, "Real-time settings not all applied");
        }
        let offset = config.controller.tick_offset();
        let qp_budget = qp_budget(&config.controller, config.run.period);
        let mut stats = ControllerStats {
            node_id: config.run.node_id,
            run_id: config.run.run_id,
            strategy: config.controller.strategy,
            epoch_ns: None,
            period_ns: config.run.period.as_nanos(),
            tick_offset_ns: offset.as_nanos(),
            ended_by: RunEnd::StoppedBeforeStart,
            ticker: TickerStats::default(),
            compute: LatenessSummary::default(),
            tick_to_send: LatenessSummary::default(),
            send: SendCounters::default(),
            telemetry: None,
            node: lock(&self.node).snapshot(),
            receive: ReceiveCounters::default(),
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
                stats.ended_by = RunEnd::Signal;
            }
            stats.traces_incomplete.extend(trace.finish().err());
            return Ok(stats);
        };
        stats.epoch_ns = Some(epoch.as_nanos());
        tracing::info!(epoch_ns = epoch.as_nanos(), "Starting");
        trace.set_epoch(epoch.as_nanos());

        let mut mapping = self.time_base.handle().get();
        let mut ticker = Ticker::new(
            TickerConfig::new(epoch + offset, config.run.period).with_spin(config.spin),
            mapping,
        )?;
        let end_k = config
            .run
            .duration
            .map(|d| u64::try_from(d.as_nanos() / config.run.period.as_nanos()).unwrap_or(0));
        let mut compute = LatenessHistogram::new();
        let mut tick_to_send = LatenessHistogram::new();
        let mut packet = [0u8; ncs_protocol::BUFFER_LEN];
        let mut servo_packet = [0u8; ncs_protocol::BUFFER_LEN];
        let mut record = TickRecord::new(p, m);
        let mut row = controller_node::record::TickRow::default();
        let telemetry = match config.telemetry {
            Some(target) => match telemetry::start(
                target,
                config.run.codec_config(),
                epoch,
                config.run.period,
                self.time_base.handle().clone(),
            ) {
                Ok(sender) => {
                    tracing::info!(to = %target.to, rate_hz = target.rate_hz, "Sending telemetry");
                    Some(sender)
                }
                Err(error) => {
                    // The loop runs without its monitor rather than not at all.
                    tracing::error!(%error, "No telemetry");
                    None
                }
            },
            None => None,
        };
        let mut sync_bound_ns = None;
        let mut sync_read = false;
        let mut parameter_watch = ParameterWatch::default();
        stats.ended_by = RunEnd::Duration;
        loop {
            let latest = self.time_base.handle().get();
            if latest != mapping && ticker.set_mapping(latest).is_ok() {
                mapping = latest;
            }
            let tick = ticker.wait();
            if end_k.is_some_and(|end| tick.k >= end) {
                break;
            }
            if signal::shutdown_requested() {
                stats.ended_by = RunEnd::Signal;
                break;
            }
            let now = mapping.to_ref(now_local());
            let outcome = {
                let mut node = lock(&self.node);
                if node.state() == RunState::Stopped {
                    stats.ended_by = RunEnd::Stop;
                    break;
                }
                let started = now_local();
                // The QP's wall-clock budget from this tick's start (mpc; the others ignore
                // it): the best feasible plan so far is sent once it is spent.
                let qp_deadline = started + qp_budget;
                let outcome = node.handle_tick_with_deadline(tick.k, now, &mut packet, || {
                    now_local() >= qp_deadline
                });
                let took = now_local() - started;
                node.record_mut().compute = Some(took);
                compute.record(took);
                // Copy out (no allocation: same sizes) so the lock is not held for I/O.
                record.copy_from(node.record());
                let counters = node.counters();
                let arrived = counters.samples + counters.samples_stale;
                // The law's parameters after a command or a switch (no allocation otherwise).
                let parameters = telemetry.as_ref().and_then(|_| parameter_watch.poll(&node));
                (outcome, arrived, node.actuator_view(), parameters)
            };
            let (outcome, samples_arrived, actuator_view, parameters) = outcome;
            let sent_after = match outcome {
                TickOutcome::Send { len, .. } => {
                    match self.sender.send_to(&packet[..len], config.actuator) {
                        Ok(_) => {
                            stats.send.sent += 1;
                            let after = now_local() - tick.deadline_local;
                            tick_to_send.record(after);
                            Some(after)
                        }
                        Err(error) => {
                            stats.send.send_errors += 1;
                            if worth_logging(stats.send.send_errors) {
                                tracing::warn!(
                                    ?error,
                                    count = stats.send.send_errors,
                                    "Control sequence send failed"
                                );
                            }
                            None
                        }
                    }
                }
                TickOutcome::Silent(_) => None,
            };
            if let Some(to) = config.supervisor {
                let encoded = lock(&self.node).poll_servo_state(now, &mut servo_packet);
                if let Some(Ok(len)) = encoded {
                    match self.sender.send_to(&servo_packet[..len], to) {
                        Ok(_) => stats.send.servo_states += 1,
                        Err(error) => {
                            stats.send.servo_state_errors += 1;
                            if worth_logging(stats.send.servo_state_errors) {
                                tracing::warn!(?error, %to, "Servo state send failed");
                            }
                        }
                    }
                }
            }
            let shell = controller_node::record::ShellTiming {
                deadline_ns: tick.deadline_ref.as_nanos(),
                lateness: tick.lateness,
                tick_to_send: sent_after,
            };
            row.set(&record, &shell);
            trace.write(&row);
            if let Some(telemetry) = &telemetry {
                // The clock-sync bound every 100 ticks (the service's snapshot takes a lock).
                if tick.k % 100 == 0 || !sync_read {
                    sync_bound_ns = self.time_base.sync_bound_ns().map(|b| b.max(0.0) as u64);
                    sync_read = true;
                }
                let mut sample = TickSample::from_record(&record, tick.deadline_ref);
                sample.samples_arrived = samples_arrived;
                sample.plans_sent = stats.send.sent;
                sample.actuator = actuator_view;
                sample.lateness = tick.lateness;
                sample.missed = u64::from(tick.overdue) + tick.skipped;
                sample.sync_bound_ns = sync_bound_ns;
                sample.parameters = parameters;
                telemetry.offer(sample);
            }
        }
        stats.telemetry = telemetry.map(TelemetrySender::finish);
        stats.traces_incomplete.extend(trace.finish().err());
        stats.ticker = ticker.stats();
        stats.compute = compute.summary();
        stats.tick_to_send = tick_to_send.summary();
        Ok(stats)
    }

    /// Waits until the core has accepted a `Start`; `None` if `Stop` came first or the
    /// receive thread ended.
    fn wait_for_start(&mut self) -> Option<RefTime> {
        self.receiver.wait_for_start(POLL, || {
            let node = lock(&self.node);
            match node.state() {
                RunState::Running | RunState::Holding => Some(node.epoch()),
                RunState::Stopped => Some(None),
                RunState::Idle | RunState::EmergencyStopped => None,
            }
        })
    }
}

/// The `mpc` QP's compute budget per tick: `controller.mpc.qp-budget`, or by default a
/// fifth of the period (2 ms at the thesis's 10 ms), which leaves the rest of the period for
/// the send, the trace and a late wake-up.
fn qp_budget(controller: &ControllerConfig, period: TimeDelta) -> TimeDelta {
    match controller.mpc.qp_budget_us {
        Some(us) => TimeDelta::from_micros(i64::try_from(us).unwrap_or(i64::MAX)),
        None => TimeDelta::from_nanos(period.as_nanos() / DEFAULT_QP_BUDGET_DIVISOR),
    }
}

/// The default QP budget is the period divided by this.
const DEFAULT_QP_BUDGET_DIVISOR: i64 = 5;
