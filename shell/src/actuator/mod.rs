//! The actuator daemon: the shell that drives [`ActuatorCore`] in real time.
//!
//! Two threads:
//!
//! * the **receive thread** (module `receive`) stamps each datagram on arrival (kernel timestamp,
//!   mapped to reference time), decodes and authenticates it, and queues plans and run-control
//!   commands for the tick thread; bad packets are dropped and counted there;
//! * the **tick thread** (the caller of [`ActuatorDaemon::run`]) writes the safe input to the
//!   DAQ at once, waits for `Start { epoch, period }`, then ticks every `h` at `epoch + k h` (plus `[actuator] tick-offset-us`) in
//!   reference time: it hands the queued plans and commands to the core, calls
//!   [`ActuatorCore::handle_tick`], writes the chosen inputs to the [`Daq`], sends an
//!   [`ActuatorReport`] to the controller and writes a trace row.
//!
//! With `[actuator] apply = "on-arrival"` a plan that the core applies at once (the newest so
//! far, while running: see [`actuator_node::actuator`]) is written to the DAQ as soon as the tick
//! thread hands it over, through the same write path as a tick's, and gets a row in
//! `actuator-arrivals.csv`. The tick thread looks at the queue until 1 ms before each tick
//! (`IMMEDIATE_POLL`); a plan arriving in that last millisecond is handed over right after
//! the tick's wake-up, before the tick itself, so its write is late by up to that much.
//!
//! `Stop` and `EmergencyStop` do not wait for a tick: the safe input the core returns in
//! `apply_now` is written as soon as the tick thread sees the command (it looks between ticks
//! too, every few milliseconds, so the delay is bounded by that poll, not by `h`). `Stop`
//! and the end of the configured duration end the run; `EmergencyStop` latches the safe state
//! until `Resume`.
//!
//! ## Time base
//!
//! As for the sensor: a [`MappingHandle`](ncs_runtime::ticker::MappingHandle) from this node's clock to reference time. The
//! actuator is the default reference node (`[clock] reference = "actuator"`), so it normally
//! gets a handle that holds [`ClockMapping::IDENTITY`](ncs_protocol::time::ClockMapping::IDENTITY) for ever; elsewhere the clocksync client keeps
//! the handle updated and the ticker follows it from the next tick.
//!
//! ## Latencies measured
//!
//! * `tick-to-write`: from the tick's deadline to the return of the DAQ write (the shell's
//!   actuation latency, wake-up lateness included);
//! * `rx-to-core`: from a plan's arrival (kernel stamp) to its hand-over to the core;
//! * `rx-to-write`: from the arrival of the plan whose slot was applied to the return of that
//!   DAQ write. This includes the time the plan waited in the buffer for its step, which is
//!   set by the schedule (a plan for step `k + 1` arriving mid-period waits about half a
//!   period), so it is a property of the loop more than of this shell;
//! * `immediate-write`: from the arrival of a Stop or EmergencyStop to the return of its
//!   `apply_now` write;
//! * `on-arrival-write`: from the arrival of a plan applied on arrival to the return of its
//!   DAQ write (`apply = "on-arrival"` only).
//!
//! Files in the output directory: `actuator-trace.csv` ([`record::TICK_HEADER`]),
//! `actuator-events.csv` ([`record::EVENT_HEADER`]), with `apply = "on-arrival"`
//! `actuator-arrivals.csv` ([`record::ARRIVAL_HEADER`]), and `actuator-stats.json`
//! ([`ActuatorStats`]).

mod receive;

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::mpsc::RecvTimeoutError;
use std::time::Duration;

use ncs_daq::{Daq, DaqError};
use ncs_protocol::Codec;
use ncs_protocol::time::{ClockMapping, LocalTime, RefTime, TimeDelta};
use ncs_runtime::clock::now_local;
use ncs_runtime::process::{RealtimeReport, apply_realtime};
use ncs_runtime::ticker::{
    LatenessHistogram, LatenessSummary, Ticker, TickerConfig, TickerError, TickerStats,
};
use serde::Serialize;

use crate::exit::{EXIT_CONFIG, EXIT_FAILURE, ExitStatus};
use crate::io_error::{IoError, io_error};
use crate::logging::worth_logging;
use crate::receive::{NodeLink, ReceiveThread, SocketSetupError};
use crate::stats::write_stats;
use crate::time_base::TimeBase;
use crate::trace_file::TraceFile;
use actuator_node::record;

pub use crate::run::{RunConfig, RunEnd, StartMode};
pub use receive::ReceiveCounters;
use receive::{Arrival, Event, POLL, receive_loop, since};

use actuator_node::actuator::{ActuatorCore, ActuatorCounters, AppliedOnArrival, TickOutput};
use actuator_node::command::{ActuatorState, Command};
use actuator_node::config::{ActuatorConfig, ApplyMode, ConfigError};
use actuator_node::plan::Plan;

/// Name of the tick trace in the output directory.
pub const TRACE_FILE: &str = "actuator-trace.csv";
/// Name of the command trace in the output directory.
pub const EVENTS_FILE: &str = "actuator-events.csv";
/// Name of the on-arrival trace in the output directory (`apply = "on-arrival"` only).
pub const ARRIVALS_FILE: &str = "actuator-arrivals.csv";
/// Name of the stats file in the output directory.
pub const STATS_FILE: &str = "actuator-stats.json";

/// Everything the actuator daemon needs, as plain values (the binary builds it from the
/// experiment file).
#[derive(Debug, Clone)]
pub struct ActuatorDaemonConfig {
    /// `[actuator]`.
    pub actuator: ActuatorConfig,
    /// The run: ids, key, listen address, period, duration, start, out directory and
    /// real-time settings.
    pub run: RunConfig,
    /// Where to send the actuator reports.
    pub controller: SocketAddr,
    /// Busy-wait before each tick deadline (0: sleep only).
    pub spin: TimeDelta,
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
            _ => EXIT_FAILURE,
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
    /// `ActuatorReport`s sent.
    pub sent: u64,
    /// Reports the codec refused to encode.
    pub encode_errors: u64,
    /// `send` failures.
    pub send_errors: u64,
}

/// The final JSON stats of a run (`actuator-stats.json`).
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
    /// Plan arrival to hand-over to the core.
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
    /// Start commands refused by the shell (another period).
    pub starts_refused: u64,
    /// What real-time scheduling the tick thread got.
    pub realtime: RealtimeReport,
}

/// A bound actuator daemon, ready to run.
#[derive(Debug)]
pub struct ActuatorDaemon {
    config: ActuatorDaemonConfig,
    local_addr: SocketAddr,
    sender: std::net::UdpSocket,
    receiver: ReceiveThread<Event, ReceiveCounters>,
    codec: Codec,
    time_base: TimeBase,
}

/// Plans accepted recently, by `computed_at`, with their arrival: to find the arrival of the
/// plan whose slot a tick applies. A plan applies within the buffer's reach, so the last few
/// hundred are plenty.
#[derive(Debug, Default)]
struct Arrivals(VecDeque<(u64, LocalTime)>);

impl Arrivals {
    const KEEP: usize = 256;

    fn note(&mut self, computed_at: u64, at: LocalTime) {
        if self.0.len() == Self::KEEP {
            self.0.pop_front();
        }
        self.0.push_back((computed_at, at));
    }

    fn of(&self, computed_at: u64) -> Option<LocalTime> {
        self.0
            .iter()
            .rev()
            .find(|(c, _)| *c == computed_at)
            .map(|(_, at)| *at)
    }
}

/// The tick thread's mutable state besides the core.
struct Run<'a, D> {
    daq: &'a mut D,
    core: ActuatorCore,
    stats: ActuatorStats,
    events_csv: TraceFile,
    /// `actuator-arrivals.csv`, with `apply = "on-arrival"` only.
    arrivals_csv: Option<TraceFile>,
    arrivals: Arrivals,
    rx_to_core: LatenessHistogram,
    immediate_write: LatenessHistogram,
    on_arrival_write: LatenessHistogram,
}

impl ActuatorDaemon {
    /// Checks the configuration, opens the socket and starts the receive thread. `time_base`
    /// maps this node's clock to reference time for the whole run (see the module docs).
    pub fn bind(
        config: ActuatorDaemonConfig,
        time_base: impl Into<TimeBase>,
    ) -> Result<Self, DaemonError> {
        let time_base = time_base.into();
        config.actuator.check()?;
        if config.run.period <= TimeDelta::ZERO {
            return Err(DaemonError::Period(config.run.period));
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
            "actuator-rx",
            1024,
            move |socket, events, stop| receive_loop(socket, codec, mapping, events, stop),
        )?;
        Ok(ActuatorDaemon {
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
    pub fn run<D: Daq>(mut self, mut daq: D) -> Result<ActuatorStats, DaemonError> {
        let span = tracing::error_span!("actuator-node", run_id = self.config.run.run_id, listen = %self.local_addr);
        let _entered = span.enter();
        let result = self.run_inner(&mut daq);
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
            fresh = stats.core.ticks_fresh,
            "Actuator run ended"
        );
        Ok(stats)
    }

    fn run_inner<D: Daq>(&mut self, daq: &mut D) -> Result<ActuatorStats, DaemonError> {
        let config = self.config.clone();
        let core = ActuatorCore::new(config.actuator.clone(), config.run.run_id)?;
        if daq.input_count() != config.actuator.inputs {
            return Err(DaemonError::Channels {
                daq: daq.input_count(),
                configured: config.actuator.inputs,
            });
        }
        std::fs::create_dir_all(&config.run.out_dir).map_err(io_error(format!(
            "creating {}",
            config.run.out_dir.display()
        )))?;
        let trace_path = config.run.out_dir.join(TRACE_FILE);
        let mut ticks_csv =
            TraceFile::create(&trace_path, &record::tick_header(config.actuator.inputs))
                .map_err(io_error(format!("creating {}", trace_path.display())))?;
        let events_path = config.run.out_dir.join(EVENTS_FILE);
        let events_csv =
            TraceFile::create(&events_path, &record::event_header(config.actuator.inputs))
                .map_err(io_error(format!("creating {}", events_path.display())))?;
        let arrivals_csv = match config.actuator.apply {
            ApplyMode::OnTick => None,
            ApplyMode::OnArrival => {
                let path = config.run.out_dir.join(ARRIVALS_FILE);
                Some(
                    TraceFile::create(&path, &record::arrival_header(config.actuator.inputs))
                        .map_err(io_error(format!("creating {}", path.display())))?,
                )
            }
        };

        let realtime = apply_realtime(&config.run.realtime);
        tracing::info!(%realtime, "Real-time set-up");
        let mut run = Run {
            daq,
            stats: ActuatorStats {
                node_id: config.run.node_id,
                run_id: config.run.run_id,
                epoch_ns: None,
                period_ns: config.run.period.as_nanos(),
                ended_by: RunEnd::StoppedBeforeStart,
                final_state: record::state_name(core.state()),
                ticker: TickerStats::default(),
                daq_write: LatenessSummary::default(),
                tick_to_write: LatenessSummary::default(),
                rx_to_core: LatenessSummary::default(),
                rx_to_write: LatenessSummary::default(),
                immediate_write: LatenessSummary::default(),
                on_arrival_write: LatenessSummary::default(),
                daq: DaqCounters::default(),
                daq_device: None,
                core: core.counters(),
                send: SendCounters::default(),
                receive: ReceiveCounters::default(),
                starts_refused: 0,
                realtime,
            },
            core,
            events_csv,
            arrivals_csv,
            arrivals: Arrivals::default(),
            rx_to_core: LatenessHistogram::new(),
            immediate_write: LatenessHistogram::new(),
            on_arrival_write: LatenessHistogram::new(),
        };

        // The plant starts from the safe input, whatever it held before this process.
        let safe = run.core.last_applied().to_vec();
        run.write_daq(&safe);

        let epoch = match config.run.start {
            StartMode::At(epoch) => {
                let start = Command::Start {
                    epoch,
                    period: config.run.period,
                };
                let at_local = now_local();
                let arrival = Arrival {
                    at_ref: self.time_base.handle().get().to_ref(at_local),
                    at_local,
                };
                run.command(start, arrival)?.then_some(epoch)
            }
            StartMode::WaitForStart => self.wait_for_start(&mut run)?,
        };
        let Some(epoch) = epoch else {
            return run.finish(ticks_csv);
        };
        run.stats.epoch_ns = Some(epoch.as_nanos());
        tracing::info!(epoch_ns = epoch.as_nanos(), "Starting");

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
        let mut packet = [0u8; ncs_protocol::BUFFER_LEN];
        run.stats.ended_by = RunEnd::Duration;

        'ticks: loop {
            // Wait for the tick, but look at the queue every few milliseconds meanwhile, so
            // that Stop and EmergencyStop act at once rather than at the next tick.
            let deadline = ticker
                .schedule()
                .deadline_local(ticker.schedule().plan(now_local()).k);
            while now_local() + IMMEDIATE_POLL < deadline {
                match self.receiver.queue().recv_timeout(Duration::from_nanos(
                    (deadline - now_local() - IMMEDIATE_POLL).as_nanos().max(0) as u64,
                )) {
                    Ok(event) => {
                        if run.on_event(event)? {
                            run.stats.ended_by = RunEnd::Stop;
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
            while let Ok(event) = self.receiver.queue().try_recv() {
                if run.on_event(event)? {
                    run.stats.ended_by = RunEnd::Stop;
                    break 'ticks;
                }
            }
            let now = mapping.to_ref(now_local());
            let out = run.core.handle_tick(tick.k, now);
            let write_started = now_local();
            let written = run.write_daq(&out.applied);
            let write_done = now_local();
            let (daq_write_ns, tick_to_write_ns, rx_to_write_ns) = if written {
                daq_write.record(write_done - write_started);
                tick_to_write.record(write_done - tick.deadline_local);
                let rx = out
                    .plan_computed_at
                    .and_then(|c| run.arrivals.of(c))
                    .map(|at| write_done - at);
                if let Some(rx) = rx {
                    rx_to_write.record(rx);
                }
                (
                    Some((write_done - write_started).as_nanos()),
                    Some((write_done - tick.deadline_local).as_nanos()),
                    rx.map(TimeDelta::as_nanos),
                )
            } else {
                (None, None, None)
            };
            self.send_report(&mut run, &out, &mapping, &mut packet);
            ticks_csv
                .write(&record::TickRow {
                    k: out.k,
                    deadline_ns: tick.deadline_ref.as_nanos(),
                    lateness_ns: tick.lateness.as_nanos(),
                    source: out.source,
                    state: out.state,
                    plan_computed_at: out.plan_computed_at,
                    tau_ca_ns: out.tau_ca.map(TimeDelta::as_nanos),
                    buffer_depth: out.buffer_depth,
                    steps_covered: out.steps_covered,
                    daq_write_ns,
                    tick_to_write_ns,
                    rx_to_write_ns,
                    applied: &out.applied,
                })
                .map_err(io_error("writing the trace"))?;
        }
        if run.stats.ended_by == RunEnd::Duration {
            // The run is over: take the plant to the safe input as a Stop would.
            let now = self.time_base.handle().get().to_ref(now_local());
            let arrival = Arrival {
                at_ref: now,
                at_local: now_local(),
            };
            run.command(Command::Stop, arrival)?;
        }
        run.stats.ticker = ticker.stats();
        run.stats.daq_write = daq_write.summary();
        run.stats.tick_to_write = tick_to_write.summary();
        run.stats.rx_to_write = rx_to_write.summary();
        run.finish(ticks_csv)
    }

    /// Waits for a `Start` with our period, handing everything else to the core meanwhile;
    /// `None` if `Stop` came first or the receive thread ended.
    fn wait_for_start<D: Daq>(
        &mut self,
        run: &mut Run<'_, D>,
    ) -> Result<Option<RefTime>, DaemonError> {
        loop {
            let event = match self.receiver.queue().recv_timeout(POLL) {
                Ok(event) => event,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => return Ok(None),
            };
            if let Event::Command {
                command: Command::Start { epoch, period },
                arrival,
            } = event
            {
                if period != self.config.run.period {
                    run.stats.starts_refused += 1;
                    tracing::warn!(?period, expected = ?self.config.run.period, "Start with another period refused");
                    continue;
                }
                if run.command(Command::Start { epoch, period }, arrival)? {
                    return Ok(Some(epoch));
                }
                continue;
            }
            if let Event::Command {
                command: Command::Stop,
                arrival,
            } = event
            {
                run.command(Command::Stop, arrival)?;
                return Ok(None);
            }
            run.on_event(event)?;
        }
    }

    fn send_report<D>(
        &mut self,
        run: &mut Run<'_, D>,
        out: &TickOutput,
        mapping: &ClockMapping,
        packet: &mut [u8],
    ) {
        let report = run.core.report(out);
        let now = mapping.to_ref(now_local());
        match self.codec.encode(&report.into(), now, packet) {
            Ok(bytes) => match self.sender.send_to(bytes, self.config.controller) {
                Ok(_) => run.stats.send.sent += 1,
                Err(error) => {
                    run.stats.send.send_errors += 1;
                    if worth_logging(run.stats.send.send_errors) {
                        tracing::warn!(
                            ?error,
                            count = run.stats.send.send_errors,
                            "Report send failed"
                        );
                    }
                }
            },
            Err(error) => {
                run.stats.send.encode_errors += 1;
                tracing::warn!(%error, k = out.k, "Could not encode report");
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
        write_daq(self.daq, &mut self.stats.daq, inputs)
    }

    /// Writes the input the core applied on a plan's arrival at once, and traces it.
    fn write_on_arrival(
        &mut self,
        plan: &Plan,
        applied: AppliedOnArrival,
        arrival: Arrival,
    ) -> Result<(), DaemonError> {
        let write_started = now_local();
        let written = write_daq(self.daq, &mut self.stats.daq, self.core.last_applied());
        let write_done = now_local();
        let (daq_write_ns, rx_to_write_ns) = if written {
            let rx_to_write = write_done - arrival.at_local;
            self.on_arrival_write.record(rx_to_write);
            (
                Some((write_done - write_started).as_nanos()),
                Some(rx_to_write.as_nanos()),
            )
        } else {
            (None, None)
        };
        if let Some(csv) = &mut self.arrivals_csv {
            csv.write(&record::ArrivalRow {
                arrived_at_ns: arrival.at_ref.as_nanos(),
                current_k: applied.current_step,
                computed_at: plan.computed_at,
                plan_step: applied.plan_step,
                tau_ca_ns: self.core.tau_ca().map(TimeDelta::as_nanos),
                daq_write_ns,
                rx_to_write_ns,
                applied: self.core.last_applied(),
            })
            .map_err(io_error("writing the on-arrival trace"))?;
        }
        Ok(())
    }

    /// Hands one received event to the core; `true` when it ends the run (Stop).
    fn on_event(&mut self, event: Event) -> Result<bool, DaemonError> {
        match event {
            Event::Plan {
                plan,
                run_id,
                sent_at,
                arrival,
            } => {
                self.rx_to_core.record(since(&arrival));
                match self
                    .core
                    .handle_plan(&plan, run_id, sent_at, arrival.at_ref)
                {
                    Ok(outcome) => {
                        self.arrivals.note(plan.computed_at, arrival.at_local);
                        if let Some(applied) = outcome.applied_now {
                            self.write_on_arrival(&plan, applied, arrival)?;
                        }
                    }
                    Err(error) => {
                        tracing::debug!(%error, "Plan refused");
                    }
                }
                Ok(false)
            }
            Event::Command { command, arrival } => {
                if let Command::Start { period, .. } = command
                    && period.as_nanos() != self.stats.period_ns
                {
                    self.stats.starts_refused += 1;
                    return Ok(false);
                }
                self.command(command, arrival)?;
                Ok(command == Command::Stop)
            }
        }
    }

    /// Applies a command; writes `apply_now` at once. Returns whether it was accepted.
    fn command(&mut self, command: Command, arrival: Arrival) -> Result<bool, DaemonError> {
        let outcome = self.core.handle_command(command, arrival.at_ref);
        let (accepted, state, applied_now, rx_to_write) = match outcome {
            Ok(outcome) => {
                let rx_to_write = match &outcome.apply_now {
                    Some(inputs) => {
                        let written = self.write_daq(inputs);
                        let elapsed = now_local() - arrival.at_local;
                        if written {
                            self.immediate_write.record(elapsed);
                            Some(elapsed.as_nanos())
                        } else {
                            None
                        }
                    }
                    None => None,
                };
                tracing::info!(
                    command = command.name(),
                    state = outcome.state.name(),
                    "Command"
                );
                (true, outcome.state, outcome.apply_now, rx_to_write)
            }
            Err(error) => {
                tracing::warn!(%error, command = command.name(), "Command refused");
                (false, self.core.state(), None, None)
            }
        };
        self.events_csv
            .write(&record::EventRow {
                received_at_ns: arrival.at_ref.as_nanos(),
                command: command.name(),
                accepted,
                state,
                rx_to_write_ns: rx_to_write,
                applied_now: applied_now.as_deref(),
            })
            .map_err(io_error("writing the event trace"))?;
        Ok(accepted)
    }

    fn finish(mut self, ticks_csv: TraceFile) -> Result<ActuatorStats, DaemonError> {
        ticks_csv.finish().map_err(io_error("writing the trace"))?;
        self.events_csv
            .finish()
            .map_err(io_error("writing the event trace"))?;
        if let Some(csv) = self.arrivals_csv {
            csv.finish()
                .map_err(io_error("writing the on-arrival trace"))?;
        }
        self.stats.core = self.core.counters();
        self.stats.daq_device = self.daq.diagnostics();
        self.stats.final_state = record::state_name(self.core.state());
        self.stats.rx_to_core = self.rx_to_core.summary();
        self.stats.immediate_write = self.immediate_write.summary();
        self.stats.on_arrival_write = self.on_arrival_write.summary();
        Ok(self.stats)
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
    use ncs_protocol::{ControlSequence, Message, RunControl};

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
            run: RunConfig {
                node_id: 4,
                run_id: 11,
                key: Some(Key::from_bytes(KEY)),
                listen: "127.0.0.1:0".parse().unwrap(),
                period: TimeDelta::from_millis(10),
                duration: Some(TimeDelta::from_millis(400)),
                start,
                out_dir: scratch.path().to_path_buf(),
                realtime: RealtimeRequest::default(),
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
        let bytes = codec.encode(&plan.into(), now_ref(), &mut out).unwrap();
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
                    .encode(&RunControl::EmergencyStop.into(), now_ref(), &mut out)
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
            .map(|l| l.split(',').nth(1).unwrap())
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
            let bytes = codec.encode(&message, now_ref(), &mut out).unwrap();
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
        let bytes = codec.encode(&plan.into(), now_ref(), &mut out).unwrap();
        socket.send_to(bytes, addr).unwrap();
        let stats = runner.join().unwrap().unwrap();

        assert_eq!(stats.core.applied_on_arrival, 1);
        assert_eq!(stats.on_arrival_write.count, 1);
        let arrivals = std::fs::read_to_string(out_dir.join(ARRIVALS_FILE)).unwrap();
        let rows: Vec<Vec<&str>> = arrivals.lines().map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), 2, "{arrivals}");
        assert_eq!(rows[0].join(","), format!("{},u0", record::ARRIVAL_HEADER));
        let arrived_at: i64 = rows[1][0].parse().unwrap();
        assert_eq!((rows[1][2], rows[1][7]), ("0", "7"), "computed_at, u0");
        // The DAQ saw: the start-up safe input, one write per tick before the arrival, then
        // the plan's input, written by the arrival and not by a tick.
        let ticks = std::fs::read_to_string(out_dir.join(TRACE_FILE)).unwrap();
        let ticks: Vec<(i64, String, String)> = ticks
            .lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (f[1].parse().unwrap(), f[3].to_owned(), f[12].to_owned())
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
