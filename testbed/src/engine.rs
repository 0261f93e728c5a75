//! The discrete-event engine that drives the daemons' cores in virtual time.
//!
//! One experiment file describes a run for both engines (DESIGN §2). Here the run happens in
//! virtual time: an event queue keyed by (true reference time in ns, insertion sequence)
//! drives the very cores the daemons drive, through the same calls:
//!
//! - the plant: plant-sim's [`GridPlant`] (the daemon's plant behind the virtual DAQ), stepped
//!   on its 1 ms grid whenever it is read or written, so the physics runs in lock-step with
//!   reference time; its ground-truth rows go to `plant-trace.csv`;
//! - the sensor: [`SensorCore`] at its fast rate (1 kHz), reading the plant through a
//!   simulated DAQ round trip, sending an encoded `SensorSample` once per period;
//! - the controller: [`ControllerNode`], datagrams in, encoded `ControlSequence` out, ticking
//!   at `epoch + k h + tick-offset`;
//! - the actuator: [`ActuatorCore`] behind its own [`Codec`], ticking at `epoch + k h`,
//!   writing the plant and sending an encoded `ActuatorReport`; with `[actuator] apply =
//!   "on-arrival"` it also writes the plant when a plan it applies at once is delivered (the
//!   daemon's write on arrival, at the same DAQ round-trip midpoint as a tick's write), and
//!   writes `actuator-arrivals.csv` as the daemon does;
//! - the network: netem-relay's [`Impairment`](netem_relay::Impairment) engines, uplink
//!   (sensor samples and actuator reports) and downlink (control sequences), each crossed
//!   `1 + juggle` times ([`network`]);
//! - the time base: every node has a simulated clock with the offset and drift of
//!   `[clock.simulated]` and ticks when *its clocksync estimate* of reference time reaches the
//!   deadline ([`clocks`]). The run's epoch is set once every node has an estimate.
//!
//! Determinism: nothing reads a wall clock, a global RNG or iterates a hash map; every random
//! stream is seeded from the run seed and the consumer's name ([`seeds`]). The same file and
//! seed give byte-identical run directories; another seed changes only the random draws.
//!
//! What the real shells do and this engine models as constants: a DAQ request/reply takes
//! [`DAQ_ROUND_TRIP`] (the plant is read, or written, at its midpoint; the packet leaves at its
//! end), and computing takes no time. The cores' `compute` columns stay empty: wall-clock
//! durations would break byte-identical repetition (`ncs sim` prints the run's speed instead).
//!
//! The run directory (DESIGN §6): `experiment.toml`, the daemons' files with the daemons'
//! columns (`plant-trace.csv`, `sensor-trace.csv`, `controller-trace.csv`,
//! `actuator-trace.csv`, `actuator-events.csv`, `*-stats.json`), and the testbed's own ground
//! truth: `network-trace.csv` (every packet's true send and delivery time) and
//! `testbed-stats.json` ([`RunSummary`]: tracking against the true outputs, per-direction
//! delay and loss, every node's clock-sync error).

mod clocks;
mod network;
mod queue;
mod seeds;
mod traces;

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

use actuator_node::{ActuatorCore, AppliedOnArrival, ApplyMode, Command, Plan};
use controller_node::record::{ShellTiming, TraceLine};
use controller_node::{ControllerNode, TickOutcome};
use ncs_daq::{DaqPlant, ServerCounters};
use ncs_experiment::{Experiment, Role};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{Codec, CodecConfig, Key, Message, SensorSample};
use ncs_runtime::process::{Outcome, RealtimeReport, RealtimeRequest};
use ncs_runtime::ticker::{LatenessHistogram, LatenessSummary, TickerStats};
use ncs_shell::actuator::{
    ActuatorStats, DaqCounters as ActuatorDaq, ReceiveCounters as ActuatorReceive,
    RunEnd as ActuatorEnd, SendCounters as ActuatorSend,
};
use ncs_shell::controller::{
    ControllerStats, ReceiveCounters as ControllerReceive, RunEnd as ControllerEnd,
    SendCounters as ControllerSend,
};
use ncs_shell::plant::{GridPlant, PlantStats, RunEnd as PlantEnd, SignalInfo, StrokeLimitRecord};
use ncs_shell::sensor::{
    DaqCounters as SensorDaq, ReceiveCounters as SensorReceive, RunEnd as SensorEnd,
    SendCounters as SensorSend, SensorStats,
};
use ncs_shell::trace_file::TraceFile;
use plant_sim::SimulatedPlant;
use sensor_node::SensorCore;
use serde::Serialize;

pub use clocks::{ClockPath, ErrorStats, NodeClockReport, client_config};
pub use network::PathReport;

use actuator_node::record::{ArrivalRow, EventRow, TickRow};
use clocks::{ClockEvent, ClockSync};
use network::{Delivery, PacketKind, Path as NetPath};
use plant_sim::record::GroundTruthRow;
use queue::EventQueue;
use sensor_node::record::SampleRow;
use traces::PacketRow;

/// A DAQ request and its reply (the shells talk to plant-sim over a local socket): the plant
/// is read or written at the midpoint, the packet that follows leaves at the end.
pub const DAQ_ROUND_TRIP: TimeDelta = TimeDelta::from_micros(40);
/// The physics step of the plant (as plant-sim's daemon).
pub const PHYSICS_STEP: TimeDelta = ncs_shell::plant::DEFAULT_PHYSICS_STEP;
/// The longest the clock synchronisation may take before the run is abandoned.
const SYNC_LIMIT_NS: i64 = 120_000_000_000;
/// Time between the last clock estimate and the epoch (the supervisor's `Start` lead).
const START_LEAD_NS: i64 = 100_000_000;

/// Names of the files the engine writes besides the daemons'.
pub const NETWORK_TRACE_FILE: &str = "network-trace.csv";
/// The testbed's summary of the run.
pub const TESTBED_STATS_FILE: &str = "testbed-stats.json";
/// The resolved experiment.
pub const EXPERIMENT_FILE: &str = "experiment.toml";

/// Why a run could not be made. Problems during a run (bad packets, refused plans, lost
/// packets) are counted in the traces and stats, not errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EngineError {
    /// A component refused its configuration.
    #[error("{0}")]
    Config(String),
    /// The clock synchronisation could not be set up or did not converge.
    #[error("{0}")]
    Clock(String),
    /// A network path could not be built.
    #[error("{0}")]
    Network(String),
    /// A file of the run directory could not be written.
    #[error("{what}: {source}")]
    Io {
        /// What was being written.
        what: String,
        /// Why it failed.
        #[source]
        source: std::io::Error,
    },
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> EngineError {
    let what = what.into();
    move |source| EngineError::Io { what, source }
}

/// Tracking of one output against the reference, on the true plant output at each tick
/// instant `epoch + k h` (the thesis's IAE: `Σ |y(k) − r(k)| h`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct Tracking {
    /// Integral of the absolute error (unit of the output × s).
    pub iae: f64,
    /// Integral of the squared error.
    pub ise: f64,
    /// Largest absolute error.
    pub max_abs: f64,
    /// Root mean square error.
    pub rms: f64,
    /// Ticks evaluated.
    pub samples: u64,
}

/// What a run did, written as `testbed-stats.json` and printed by `ncs sim`.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct RunSummary {
    /// Which engine wrote the directory.
    pub engine: &'static str,
    /// `[run] name`.
    pub name: String,
    /// The seed of every random draw.
    pub seed: u64,
    /// The run id in every packet.
    pub run_id: u32,
    /// Control steps.
    pub steps: u64,
    /// The epoch (reference time, ns since the start of the simulation; before it the clocks
    /// were synchronised).
    pub epoch_ns: i64,
    /// The control period (ns).
    pub period_ns: i64,
    /// Events handled.
    pub events: u64,
    /// Tracking per output, on the true outputs.
    pub tracking: Vec<Tracking>,
    /// Plant side to controller.
    pub uplink: PathReport,
    /// Controller to actuator.
    pub downlink: PathReport,
    /// Each node's clock and its synchronisation.
    pub clocks: BTreeMap<String, NodeClockReport>,
    /// The clock-sync path model.
    pub clock_path: ClockPath,
    /// Actuator ticks whose slot was empty.
    pub actuator_underruns: u64,
    /// Controller ticks that sent nothing while running.
    pub controller_silent_ticks: u64,
    /// End-stop contacts of the plant.
    pub stroke_limit_faults: u64,
}

/// The events of the run.
#[derive(Debug)]
enum Event {
    Clock(ClockEvent),
    SensorTick {
        k_fast: u64,
    },
    SensorRead {
        k_fast: u64,
        started: i64,
    },
    ControllerTick {
        k: u64,
    },
    ActuatorTick {
        k: u64,
    },
    ActuatorWrite {
        inputs: Vec<f64>,
    },
    Send {
        dir: Dir,
        kind: PacketKind,
        payload: Vec<u8>,
    },
    LinkPoll {
        dir: Dir,
        stage: usize,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dir {
    Up,
    Down,
}

/// The sensor node's shell state.
struct SensorShell {
    core: SensorCore,
    codec: Codec,
    fast_period_ns: i64,
    samples_per_period: u64,
    end_k_fast: u64,
    trace: TraceFile,
    daq: SensorDaq,
    send: SensorSend,
    ticker: LatenessHistogram,
    ticks: u64,
    daq_read: LatenessHistogram,
    read_to_send: LatenessHistogram,
}

/// The controller node's shell state.
struct ControllerShell {
    node: ControllerNode,
    offset_ns: i64,
    trace: TraceFile,
    ticker: LatenessHistogram,
    tick_to_send: LatenessHistogram,
    send: ControllerSend,
    datagrams: u64,
    silent_running: u64,
    /// `r(k)` of each tick, for the tracking summary.
    references: Vec<Vec<f64>>,
}

/// The actuator node's shell state.
struct ActuatorShell {
    core: ActuatorCore,
    codec: Codec,
    ticks_csv: TraceFile,
    events_csv: TraceFile,
    /// `actuator-arrivals.csv`, with `apply = "on-arrival"` only (as the daemon).
    arrivals_csv: Option<TraceFile>,
    receive: ActuatorReceive,
    send: ActuatorSend,
    daq: ActuatorDaq,
    ticker: LatenessHistogram,
    tick_to_write: LatenessHistogram,
    rx_to_write: LatenessHistogram,
    daq_write: LatenessHistogram,
    on_arrival_write: LatenessHistogram,
    arrivals: VecDeque<(u64, i64)>,
    /// Its tick offset after `epoch + k h` (`[actuator] tick-offset-us`: the plan computed
    /// from sample k is applied from tick k when it arrives before the offset, the thesis's
    /// Ch. 4 timing; zero keeps the actuator on the sample grid, like the daemon's default).
    offset_ns: i64,
}

/// The whole simulated loop.
struct Engine {
    out_dir: PathBuf,
    period_ns: i64,
    steps: u64,
    epoch: i64,
    end: i64,
    queue: EventQueue<Event>,
    clocks: ClockSync,
    plant: GridPlant,
    plant_csv: TraceFile,
    plant_rows: u64,
    plant_reads: u64,
    plant_writes: u64,
    stroke_limits: Vec<StrokeLimitRecord>,
    stroke_limits_not_listed: u64,
    /// True outputs at `epoch + k h`.
    truth: Vec<Option<Vec<f64>>>,
    sensor: SensorShell,
    controller: ControllerShell,
    actuator: ActuatorShell,
    uplink: NetPath,
    downlink: NetPath,
    buf: Vec<u8>,
}

/// What a run needs besides the experiment.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// The simulated network of the clock-sync exchanges.
    pub clock_path: ClockPath,
    /// The pre-shared key of `[nodes] key-file` (the caller loads it, relative to the
    /// experiment file): every packet is then tagged and checked, as between the daemons.
    pub key: Option<Key>,
}

/// Runs `experiment` in virtual time and writes its run directory into `out_dir` (created if
/// missing). Returns the summary also written as `testbed-stats.json`.
pub fn run(experiment: &Experiment, out_dir: &Path) -> Result<RunSummary, EngineError> {
    run_with(experiment, out_dir, &Options::default())
}

/// [`run`] with [`Options`].
pub fn run_with(
    experiment: &Experiment,
    out_dir: &Path,
    options: &Options,
) -> Result<RunSummary, EngineError> {
    let clock_path = options.clock_path;
    std::fs::create_dir_all(out_dir).map_err(io(format!("creating {}", out_dir.display())))?;
    let resolved = experiment
        .to_resolved_toml()
        .map_err(|e| EngineError::Config(format!("cannot write the resolved experiment: {e}")))?;
    let path = out_dir.join(EXPERIMENT_FILE);
    std::fs::write(&path, resolved).map_err(io(format!("writing {}", path.display())))?;
    if experiment
        .clock
        .simulated
        .get(&Role::Plant)
        .is_some_and(|c| c.offset != TimeDelta::ZERO || c.drift_ppm != 0.0)
    {
        // The plant is the physics: it lives in true time here.
        tracing::warn!("clock.simulated.plant is ignored by the virtual-time testbed");
    }
    let mut engine = Engine::new(
        experiment,
        out_dir,
        clock_path,
        options.key.as_ref(),
        experiment.actuator.tick_offset(),
    )?;
    engine.run()?;
    engine.finish(experiment, clock_path)
}

fn config_error(what: &str) -> impl FnOnce(String) -> EngineError + '_ {
    move |e| EngineError::Config(format!("{what}: {e}"))
}

impl Engine {
    fn new(
        exp: &Experiment,
        out_dir: &Path,
        clock_path: ClockPath,
        key: Option<&Key>,
        actuator_offset: TimeDelta,
    ) -> Result<Self, EngineError> {
        let seed = exp.run.seed;
        let codec_config = |role: Role| {
            let config = CodecConfig::new(exp.nodes.node(role).id, exp.run.effective_run_id());
            match key {
                Some(key) => config.with_key(key.clone()),
                None => config,
            }
        };
        let run_id = exp.run.effective_run_id();
        let period = exp.run.period;
        let period_ns = period.as_nanos();
        if actuator_offset < TimeDelta::ZERO || actuator_offset.as_nanos() >= period_ns {
            return Err(EngineError::Config(format!(
                "actuator tick offset {actuator_offset:?}: must be in [0, the period)"
            )));
        }
        let steps = exp.run.steps();
        let mut queue = EventQueue::new();

        // Phase 1: the clocks. Every node but the reference synchronises from t = 0; the
        // run's epoch follows the last first estimate (a supervisor's Start).
        let mut clocks = ClockSync::new(&exp.clock, clock_path, seed)?;
        clocks.start(0, &mut |at, e| queue.push(at, Event::Clock(e)))?;
        let mut now = 0;
        while !clocks.all_synced() {
            let Some((t, event)) = queue.pop() else {
                return Err(EngineError::Clock(
                    "clock synchronisation stopped without an estimate".into(),
                ));
            };
            if t > SYNC_LIMIT_NS {
                return Err(EngineError::Clock(format!(
                    "clock synchronisation did not converge within {} s (see [clock])",
                    SYNC_LIMIT_NS / 1_000_000_000
                )));
            }
            now = t;
            if let Event::Clock(e) = event {
                clocks.handle(t, e, &mut |at, e| queue.push(at, Event::Clock(e)));
            }
        }
        let grid = 100_000_000;
        let epoch = (now + START_LEAD_NS).div_euclid(grid) * grid + grid;
        let end = epoch + exp.run.duration.as_nanos();

        let file = |name: &str| out_dir.join(name);
        let create = |name: &str, header: &str| {
            TraceFile::create(&file(name), header).map_err(io(format!("creating {name}")))
        };

        // The plant, as plant-sim's daemon builds it.
        let simulated = SimulatedPlant::new(&exp.plant, seed)
            .map_err(|e| config_error("plant")(e.to_string()))?;
        let mut plant = GridPlant::new(simulated, PHYSICS_STEP)
            .map_err(|e| config_error("plant")(e.to_string()))?;
        let (outputs, inputs) = (plant.output_count(), plant.input_count());
        let _ = plant.start(RefTime::from_nanos(epoch));
        plant.end_after(exp.run.duration);
        let plant_csv = create(
            ncs_shell::plant::TRACE_FILE,
            &plant_sim::record::header(outputs, inputs),
        )?;

        // The sensor.
        let core =
            SensorCore::new(&exp.sensor).map_err(|e| config_error("sensor")(e.to_string()))?;
        if core.output_count() < exp.sensor.channels || exp.sensor.channels != outputs {
            return Err(EngineError::Config(format!(
                "sensor: [sensor] channels = {}, the plant has {outputs} outputs",
                exp.sensor.channels
            )));
        }
        let samples_per_period = core.samples_per_period();
        if samples_per_period == 0 || period_ns % samples_per_period as i64 != 0 {
            return Err(EngineError::Config(format!(
                "sensor: the period is not divisible into {samples_per_period} fast samples"
            )));
        }
        let sensor_trace = create(
            ncs_shell::sensor::TRACE_FILE,
            &sensor_node::record::header(core.output_count()),
        )?;
        let sensor = SensorShell {
            codec: Codec::new(codec_config(Role::Sensor)),
            fast_period_ns: period_ns / samples_per_period as i64,
            samples_per_period,
            end_k_fast: steps * samples_per_period,
            core,
            trace: sensor_trace,
            daq: SensorDaq::default(),
            send: SensorSend::default(),
            ticker: LatenessHistogram::new(),
            ticks: 0,
            daq_read: LatenessHistogram::new(),
            read_to_send: LatenessHistogram::new(),
        };

        // The controller.
        let mut node = ControllerNode::new(&exp.controller, codec_config(Role::Controller), period)
            .map_err(|e| config_error("controller")(e.to_string()))?;
        node.start(RefTime::from_nanos(epoch))
            .map_err(|e| config_error("controller")(e.to_string()))?;
        let trace_path = file(ncs_shell::controller::TRACE_FILE);
        let trace = TraceFile::create(
            &trace_path,
            &controller_node::record::trace_header(node.outputs(), node.inputs()),
        )
        .map_err(io("creating controller-trace.csv"))?;
        let controller = ControllerShell {
            offset_ns: exp.controller.tick_offset().as_nanos(),
            node,
            trace,
            ticker: LatenessHistogram::new(),
            tick_to_send: LatenessHistogram::new(),
            send: ControllerSend::default(),
            datagrams: 0,
            silent_running: 0,
            references: Vec::with_capacity(steps as usize),
        };

        // The actuator.
        let core = ActuatorCore::new(exp.actuator.clone(), run_id)
            .map_err(|e| config_error("actuator")(e.to_string()))?;
        if exp.actuator.inputs != inputs {
            return Err(EngineError::Config(format!(
                "actuator: [actuator] inputs = {}, the plant has {inputs} inputs",
                exp.actuator.inputs
            )));
        }
        let (tick_header, event_header) = (
            actuator_node::record::tick_header(inputs),
            actuator_node::record::event_header(inputs),
        );
        let arrivals_csv = match exp.actuator.apply {
            ApplyMode::OnTick => None,
            ApplyMode::OnArrival => Some(create(
                ncs_shell::actuator::ARRIVALS_FILE,
                &actuator_node::record::arrival_header(inputs),
            )?),
        };
        let actuator = ActuatorShell {
            core,
            codec: Codec::new(codec_config(Role::Actuator)),
            ticks_csv: create(ncs_shell::actuator::TRACE_FILE, &tick_header)?,
            events_csv: create(ncs_shell::actuator::EVENTS_FILE, &event_header)?,
            arrivals_csv,
            receive: ActuatorReceive::default(),
            send: ActuatorSend::default(),
            daq: ActuatorDaq::default(),
            ticker: LatenessHistogram::new(),
            tick_to_write: LatenessHistogram::new(),
            rx_to_write: LatenessHistogram::new(),
            daq_write: LatenessHistogram::new(),
            on_arrival_write: LatenessHistogram::new(),
            arrivals: VecDeque::new(),
            offset_ns: actuator_offset.as_nanos(),
        };

        let uplink = NetPath::new("uplink", &exp.network.uplink, seed, epoch)?;
        let downlink = NetPath::new("downlink", &exp.network.downlink, seed, epoch)?;
        let mut truth = vec![None; steps as usize + 1];
        if let Some(first) = truth.first_mut() {
            *first = Some(plant.plant().true_outputs().to_vec());
        }
        let mut engine = Engine {
            out_dir: out_dir.to_owned(),
            period_ns,
            steps,
            epoch,
            end,
            queue,
            clocks,
            plant,
            plant_csv,
            plant_rows: 0,
            plant_reads: 0,
            plant_writes: 0,
            stroke_limits: Vec::new(),
            stroke_limits_not_listed: 0,
            truth,
            sensor,
            controller,
            actuator,
            uplink,
            downlink,
            buf: vec![0; ncs_protocol::BUFFER_LEN],
        };
        engine.start_actuator(now, period)?;
        engine.schedule_first_ticks();
        Ok(engine)
    }

    /// The supervisor's `Start` reaches the actuator when the clocks are in.
    fn start_actuator(&mut self, now: i64, period: TimeDelta) -> Result<(), EngineError> {
        let at = self.clocks.to_ref(Role::Actuator, now);
        let command = Command::Start {
            epoch: RefTime::from_nanos(self.epoch),
            period,
        };
        self.actuator_command(command, now, at)
            .map(|_| ())
            .map_err(|e| EngineError::Config(format!("actuator refused Start: {e}")))
    }

    fn actuator_command(&mut self, command: Command, t: i64, at: RefTime) -> Result<bool, String> {
        let outcome = self.actuator.core.handle_command(command, at);
        let (accepted, state, apply_now) = match outcome {
            Ok(outcome) => (true, outcome.state, outcome.apply_now),
            Err(error) => {
                tracing::warn!(%error, command = command.name(), "Command refused");
                (false, self.actuator.core.state(), None)
            }
        };
        if let Some(inputs) = &apply_now {
            self.plant_write(t, inputs);
        }
        self.actuator
            .events_csv
            .write(&EventRow {
                received_at_ns: at.as_nanos(),
                command: command.name(),
                accepted,
                state,
                rx_to_write_ns: None,
                applied_now: apply_now.as_deref(),
            })
            .map_err(|e| format!("writing actuator-events.csv: {e}"))?;
        Ok(accepted)
    }

    fn schedule_first_ticks(&mut self) {
        if self.steps == 0 {
            return;
        }
        self.schedule_sensor(0);
        self.schedule_controller(0);
        self.schedule_actuator(0);
    }

    fn deadline(&self, k: u64, period_ns: i64, offset_ns: i64) -> RefTime {
        RefTime::from_nanos(self.epoch + (k as i64) * period_ns + offset_ns)
    }

    fn schedule_sensor(&mut self, k_fast: u64) {
        if k_fast >= self.sensor.end_k_fast {
            return;
        }
        let deadline = self.deadline(k_fast, self.sensor.fast_period_ns, 0);
        let at = self.clocks.true_time_of(Role::Sensor, deadline);
        self.queue.push(at, Event::SensorTick { k_fast });
    }

    fn schedule_controller(&mut self, k: u64) {
        if k >= self.steps {
            return;
        }
        let deadline = self.deadline(k, self.period_ns, self.controller.offset_ns);
        let at = self.clocks.true_time_of(Role::Controller, deadline);
        self.queue.push(at, Event::ControllerTick { k });
    }

    fn schedule_actuator(&mut self, k: u64) {
        if k >= self.steps {
            return;
        }
        let deadline = self.deadline(k, self.period_ns, self.actuator.offset_ns);
        let at = self.clocks.true_time_of(Role::Actuator, deadline);
        self.queue.push(at, Event::ActuatorTick { k });
    }

    /// Phase 2: the run, until the end of the duration (and one period for stragglers).
    fn run(&mut self) -> Result<(), EngineError> {
        let limit = self.end + self.period_ns;
        while let Some(t) = self.queue.peek_time() {
            if t > limit {
                break;
            }
            let Some((t, event)) = self.queue.pop() else {
                break;
            };
            self.handle(t, event)?;
        }
        Ok(())
    }

    fn handle(&mut self, t: i64, event: Event) -> Result<(), EngineError> {
        match event {
            Event::Clock(e) => {
                let queue = &mut self.queue;
                self.clocks
                    .handle(t, e, &mut |at, e| queue.push(at, Event::Clock(e)));
            }
            Event::SensorTick { k_fast } => self.sensor_tick(t, k_fast),
            Event::SensorRead { k_fast, started } => self.sensor_read(t, k_fast, started)?,
            Event::ControllerTick { k } => self.controller_tick(t, k)?,
            Event::ActuatorTick { k } => self.actuator_tick(t, k)?,
            Event::ActuatorWrite { inputs } => {
                self.plant_write(t, &inputs);
                self.actuator.daq.writes += 1;
                self.actuator.daq_write.record(DAQ_ROUND_TRIP);
            }
            Event::Send { dir, kind, payload } => {
                let polls = self.path(dir).send(t, kind, payload);
                self.queue_polls(dir, polls);
            }
            Event::LinkPoll { dir, stage } => {
                let (deliveries, polls) = self.path(dir).poll(stage, t);
                self.queue_polls(dir, polls);
                for delivery in deliveries {
                    self.deliver(dir, delivery)?;
                }
            }
        }
        Ok(())
    }

    fn path(&mut self, dir: Dir) -> &mut NetPath {
        match dir {
            Dir::Up => &mut self.uplink,
            Dir::Down => &mut self.downlink,
        }
    }

    fn queue_polls(&mut self, dir: Dir, polls: Vec<(usize, i64)>) {
        for (stage, at) in polls {
            self.queue.push(at, Event::LinkPoll { dir, stage });
        }
    }

    // --- the plant -------------------------------------------------------------------------

    fn plant_write(&mut self, t: i64, inputs: &[f64]) {
        self.plant.write_inputs(RefTime::from_nanos(t), inputs);
        self.plant_writes += 1;
        self.drain_plant();
    }

    fn drain_plant(&mut self) {
        let epoch = RefTime::from_nanos(self.epoch);
        let step_ns = PHYSICS_STEP.as_nanos();
        let epoch_ns = self.epoch;
        for record in self.plant.drain_records() {
            // An I/O error here would lose rows silently; the trace is checked at the end
            // (`finish` flushes and reports).
            if self
                .plant_csv
                .write(&GroundTruthRow {
                    record: &record,
                    epoch,
                    step_ns,
                })
                .is_ok()
            {
                self.plant_rows += 1;
            }
            let end = record.end.as_nanos();
            if end % self.period_ns == 0
                && let Some(slot) = self.truth.get_mut((end / self.period_ns) as usize)
            {
                *slot = Some(record.true_outputs.clone());
            }
            for fault in &record.faults {
                if let Some(limit) = StrokeLimitRecord::from_fault(fault, epoch_ns) {
                    if self.stroke_limits.len() < ncs_shell::plant::MAX_LISTED_FAULTS {
                        self.stroke_limits.push(limit);
                    } else {
                        self.stroke_limits_not_listed += 1;
                    }
                }
            }
        }
    }

    // --- the sensor ------------------------------------------------------------------------

    fn sensor_tick(&mut self, t: i64, k_fast: u64) {
        let deadline = self.deadline(k_fast, self.sensor.fast_period_ns, 0);
        let lateness = self.clocks.to_ref(Role::Sensor, t) - deadline;
        self.sensor.ticker.record(lateness);
        self.sensor.ticks += 1;
        if k_fast.is_multiple_of(self.sensor.samples_per_period) {
            self.clocks.record_error(Role::Sensor, t);
        }
        let half = DAQ_ROUND_TRIP.as_nanos() / 2;
        self.queue
            .push(t + half, Event::SensorRead { k_fast, started: t });
        self.schedule_sensor(k_fast + 1);
    }

    fn sensor_read(&mut self, t: i64, k_fast: u64, started: i64) -> Result<(), EngineError> {
        let mut raw = vec![0.0; self.plant.output_count()];
        self.plant.read_outputs(RefTime::from_nanos(t), &mut raw);
        self.plant_reads += 1;
        self.drain_plant();
        self.sensor.daq.reads += 1;
        self.sensor.daq_read.record(DAQ_ROUND_TRIP);
        let plant_time = self.plant.plant_time().map(RefTime::as_nanos);
        let sampled_at = self.clocks.to_ref(Role::Sensor, t);
        let sample = match self.sensor.core.handle_sample(sampled_at, k_fast, &raw) {
            Ok(Some(sample)) => sample,
            Ok(None) => return Ok(()),
            Err(error) => {
                tracing::warn!(%error, "Frame refused by the core");
                return Ok(());
            }
        };
        let sent = started + DAQ_ROUND_TRIP.as_nanos();
        let send_at = self.clocks.to_ref(Role::Sensor, sent);
        let deadline = self.deadline(k_fast, self.sensor.fast_period_ns, 0);
        let message = Message::SensorSample(SensorSample {
            k: sample.k,
            sampled_at: sample.sampled_at,
            outputs: sample.outputs.clone(),
        });
        let (sent_at_ns, read_to_send_ns) =
            match self.sensor.codec.encode(&message, send_at, &mut self.buf) {
                Ok(bytes) => {
                    let payload = bytes.to_vec();
                    self.queue.push(
                        sent,
                        Event::Send {
                            dir: Dir::Up,
                            kind: PacketKind::SensorSample,
                            payload,
                        },
                    );
                    self.sensor.send.sent += 1;
                    self.sensor.read_to_send.record(DAQ_ROUND_TRIP);
                    (Some(send_at.as_nanos()), Some(DAQ_ROUND_TRIP.as_nanos()))
                }
                Err(error) => {
                    self.sensor.send.encode_errors += 1;
                    tracing::warn!(%error, k = sample.k, "Could not encode sample");
                    (None, None)
                }
            };
        let lateness = self.clocks.to_ref(Role::Sensor, started) - deadline;
        self.sensor
            .trace
            .write(&SampleRow {
                k: sample.k,
                k_fast,
                sampled_at_ns: sample.sampled_at.as_nanos(),
                plant_time_ns: plant_time,
                lateness_ns: lateness.as_nanos(),
                daq_read_ns: DAQ_ROUND_TRIP.as_nanos(),
                sent_at_ns,
                read_to_send_ns,
                outputs: &sample.outputs,
            })
            .map_err(io("writing sensor-trace.csv"))
    }

    // --- the controller --------------------------------------------------------------------

    fn controller_tick(&mut self, t: i64, k: u64) -> Result<(), EngineError> {
        let deadline = self.deadline(k, self.period_ns, self.controller.offset_ns);
        let now = self.clocks.to_ref(Role::Controller, t);
        self.clocks.record_error(Role::Controller, t);
        let lateness = now - deadline;
        self.controller.ticker.record(lateness);
        let outcome = self.controller.node.handle_tick(k, now, &mut self.buf);
        let tick_to_send = match outcome {
            TickOutcome::Send { len, .. } => {
                let payload = self.buf[..len].to_vec();
                self.queue.push(
                    t,
                    Event::Send {
                        dir: Dir::Down,
                        kind: PacketKind::ControlSequence,
                        payload,
                    },
                );
                self.controller.send.sent += 1;
                self.controller.tick_to_send.record(lateness);
                Some(lateness)
            }
            TickOutcome::Silent(_) => {
                self.controller.silent_running += 1;
                None
            }
        };
        let record = self.controller.node.record();
        self.controller.references.push(record.reference.clone());
        self.controller
            .trace
            .write(&TraceLine {
                record,
                shell: &ShellTiming {
                    deadline_ns: deadline.as_nanos(),
                    lateness,
                    tick_to_send,
                },
            })
            .map_err(io("writing controller-trace.csv"))?;
        self.schedule_controller(k + 1);
        Ok(())
    }

    // --- the actuator ----------------------------------------------------------------------

    fn actuator_tick(&mut self, t: i64, k: u64) -> Result<(), EngineError> {
        let deadline = self.deadline(k, self.period_ns, self.actuator.offset_ns);
        let now = self.clocks.to_ref(Role::Actuator, t);
        self.clocks.record_error(Role::Actuator, t);
        let lateness = now - deadline;
        self.actuator.ticker.record(lateness);
        let out = self.actuator.core.handle_tick(k, now);
        let half = DAQ_ROUND_TRIP.as_nanos() / 2;
        self.queue.push(
            t + half,
            Event::ActuatorWrite {
                inputs: out.applied.clone(),
            },
        );
        let write_done = t + DAQ_ROUND_TRIP.as_nanos();
        let tick_to_write = TimeDelta::from_nanos(write_done - t) + lateness;
        self.actuator.tick_to_write.record(tick_to_write);
        let rx_to_write = out.plan_computed_at.and_then(|c| {
            self.actuator
                .arrivals
                .iter()
                .rev()
                .find(|(computed_at, _)| *computed_at == c)
                .map(|(_, at)| TimeDelta::from_nanos(write_done - at))
        });
        if let Some(rx) = rx_to_write {
            self.actuator.rx_to_write.record(rx);
        }
        // The report, as the daemon sends it after the write.
        let report = self.actuator.core.report(&out);
        let stamp = self.clocks.to_ref(Role::Actuator, write_done);
        match self
            .actuator
            .codec
            .encode(&Message::ActuatorReport(report), stamp, &mut self.buf)
        {
            Ok(bytes) => {
                let payload = bytes.to_vec();
                self.queue.push(
                    write_done,
                    Event::Send {
                        dir: Dir::Up,
                        kind: PacketKind::ActuatorReport,
                        payload,
                    },
                );
                self.actuator.send.sent += 1;
            }
            Err(error) => {
                self.actuator.send.encode_errors += 1;
                tracing::warn!(%error, k = out.k, "Could not encode report");
            }
        }
        self.actuator
            .ticks_csv
            .write(&TickRow {
                k: out.k,
                deadline_ns: deadline.as_nanos(),
                lateness_ns: lateness.as_nanos(),
                source: out.source,
                state: out.state,
                plan_computed_at: out.plan_computed_at,
                tau_ca_ns: out.tau_ca.map(TimeDelta::as_nanos),
                buffer_depth: out.buffer_depth,
                steps_covered: out.steps_covered,
                daq_write_ns: Some(DAQ_ROUND_TRIP.as_nanos()),
                tick_to_write_ns: Some(tick_to_write.as_nanos()),
                rx_to_write_ns: rx_to_write.map(TimeDelta::as_nanos),
                applied: &out.applied,
            })
            .map_err(io("writing actuator-trace.csv"))?;
        self.schedule_actuator(k + 1);
        Ok(())
    }

    // --- deliveries ------------------------------------------------------------------------

    fn deliver(&mut self, dir: Dir, delivery: Delivery) -> Result<(), EngineError> {
        match dir {
            Dir::Up => {
                let now = self.clocks.to_ref(Role::Controller, delivery.at);
                self.controller.datagrams += 1;
                // Refusals are counted by the node.
                let _ = self.controller.node.handle_datagram(now, &delivery.payload);
                Ok(())
            }
            Dir::Down => self.actuator_receive(delivery),
        }
    }

    /// The actuator's receive path (actuator-node's `daemon::receive` and `on_event`).
    fn actuator_receive(&mut self, delivery: Delivery) -> Result<(), EngineError> {
        let now = self.clocks.to_ref(Role::Actuator, delivery.at);
        let received = match self.actuator.codec.decode(&delivery.payload, now) {
            Ok(received) => received,
            Err(error) => {
                tracing::debug!(%error, id = delivery.id, "Dropped packet");
                return Ok(());
            }
        };
        let Message::ControlSequence(sequence) = received.message else {
            self.actuator.receive.unexpected_kind += 1;
            return Ok(());
        };
        let plan = Plan {
            computed_at: sequence.computed_at,
            first_step: sequence.first_step,
            m: usize::from(sequence.inputs_per_step),
            inputs: sequence.inputs,
        };
        match self.actuator.core.handle_plan(
            &plan,
            received.header.run_id,
            received.header.timestamp,
            now,
        ) {
            Ok(outcome) => {
                let arrivals = &mut self.actuator.arrivals;
                if arrivals.len() == 256 {
                    arrivals.pop_front();
                }
                arrivals.push_back((plan.computed_at, delivery.at));
                if let Some(applied) = outcome.applied_now {
                    self.actuator_write_on_arrival(&plan, applied, delivery.at, now)?;
                }
            }
            Err(error) => tracing::debug!(%error, "Plan refused"),
        }
        Ok(())
    }

    /// The daemon's write of an input applied on arrival (`apply = "on-arrival"`): at the
    /// midpoint of a DAQ round trip after the delivery, as a tick's write, and a row of
    /// `actuator-arrivals.csv`.
    fn actuator_write_on_arrival(
        &mut self,
        plan: &Plan,
        applied: AppliedOnArrival,
        t: i64,
        arrived_at: RefTime,
    ) -> Result<(), EngineError> {
        self.queue.push(
            t + DAQ_ROUND_TRIP.as_nanos() / 2,
            Event::ActuatorWrite {
                inputs: self.actuator.core.last_applied().to_vec(),
            },
        );
        self.actuator.on_arrival_write.record(DAQ_ROUND_TRIP);
        if let Some(csv) = &mut self.actuator.arrivals_csv {
            csv.write(&ArrivalRow {
                arrived_at_ns: arrived_at.as_nanos(),
                current_k: applied.current_step,
                computed_at: plan.computed_at,
                plan_step: applied.plan_step,
                tau_ca_ns: self.actuator.core.tau_ca().map(TimeDelta::as_nanos),
                daq_write_ns: Some(DAQ_ROUND_TRIP.as_nanos()),
                rx_to_write_ns: Some(DAQ_ROUND_TRIP.as_nanos()),
                applied: self.actuator.core.last_applied(),
            })
            .map_err(io("writing actuator-arrivals.csv"))?;
        }
        Ok(())
    }

    // --- the end ---------------------------------------------------------------------------

    fn finish(
        mut self,
        exp: &Experiment,
        clock_path: ClockPath,
    ) -> Result<RunSummary, EngineError> {
        // The run is over: the actuator takes the plant to the safe input, as on Stop; the
        // physics runs to exactly epoch + duration.
        let at = self.clocks.to_ref(Role::Actuator, self.end);
        self.actuator_command(Command::Stop, self.end, at)
            .map_err(|e| EngineError::Io {
                what: e,
                source: std::io::Error::other("actuator events"),
            })?;
        self.plant.advance(RefTime::from_nanos(self.end));
        self.drain_plant();

        let dir = self.out_dir.clone();
        let write_json = |name: &str, value: &dyn erased::Json| -> Result<(), EngineError> {
            let text = value
                .to_json()
                .map_err(|e| EngineError::Config(format!("serialising {name}: {e}")))?;
            let path = dir.join(name);
            std::fs::write(&path, text).map_err(io(format!("writing {}", path.display())))
        };

        let realtime = RealtimeReport {
            request: RealtimeRequest::default(),
            fifo: Outcome::NotRequested,
            lock_memory: Outcome::NotRequested,
            cpu_affinity: Outcome::NotRequested,
        };
        let run_id = exp.run.effective_run_id();
        let ticker = |hist: &LatenessHistogram, ticks: u64| TickerStats {
            ticks,
            overruns: 0,
            skipped: 0,
            lateness: hist.summary(),
            overdue_lateness: LatenessSummary::default(),
        };

        // Plant.
        let model = self.plant.plant().model();
        let plant_stats = PlantStats {
            node_id: exp.nodes.node(Role::Plant).id,
            run_id,
            epoch_ns: Some(self.epoch),
            physics_step_ns: PHYSICS_STEP.as_nanos(),
            ended_by: PlantEnd::Duration,
            plant_time_ns: self.plant.plant().elapsed().as_nanos(),
            trace_rows: self.plant_rows,
            outputs: model
                .output_signals()
                .iter()
                .map(SignalInfo::from)
                .collect(),
            inputs: model.input_signals().iter().map(SignalInfo::from).collect(),
            final_true_outputs: self.plant.plant().true_outputs().to_vec(),
            plant: self.plant.plant().counters(),
            step_errors: self.plant.step_errors().0,
            stroke_limits: self.stroke_limits.clone(),
            stroke_limits_not_listed: self.stroke_limits_not_listed,
            daq: ServerCounters {
                reads: self.plant_reads,
                writes: self.plant_writes,
                ..ServerCounters::default()
            },
            service_time: LatenessSummary::default(),
            handling_time: LatenessSummary::default(),
            physics_lag: LatenessSummary::default(),
            run_control: Default::default(),
            socket: Default::default(),
            rx_timestamps: "virtual".to_owned(),
            realtime: realtime.clone(),
        };
        let stroke_limit_faults = plant_stats.plant.stroke_limit_faults;
        write_json(ncs_shell::plant::STATS_FILE, &plant_stats)?;

        // Sensor.
        let sensor = &self.sensor;
        let sensor_stats = SensorStats {
            node_id: exp.nodes.node(Role::Sensor).id,
            run_id,
            epoch_ns: Some(self.epoch),
            sample_period_ns: sensor.fast_period_ns,
            ended_by: SensorEnd::Duration,
            ticker: ticker(&sensor.ticker, sensor.ticks),
            daq_read: sensor.daq_read.summary(),
            read_to_send: sensor.read_to_send.summary(),
            daq: sensor.daq,
            // The plant is simulated in-process: no DAQ device to describe.
            daq_device: None,
            core: sensor.core.counters(),
            send: sensor.send,
            receive: SensorReceive::default(),
            starts_refused: 0,
            commands_ignored: 0,
            realtime: realtime.clone(),
        };
        let clocks = self.clocks.report(self.end);
        write_json(
            ncs_shell::sensor::STATS_FILE,
            &with_clock(&sensor_stats, clocks.get("sensor")),
        )?;

        // Controller.
        let controller = &self.controller;
        let controller_stats = ControllerStats {
            node_id: exp.nodes.node(Role::Controller).id,
            run_id,
            strategy: controller.node.strategy(),
            epoch_ns: Some(self.epoch),
            period_ns: self.period_ns,
            tick_offset_ns: controller.offset_ns,
            ended_by: ControllerEnd::Duration,
            ticker: ticker(&controller.ticker, controller.node.counters().ticks),
            compute: LatenessSummary::default(),
            tick_to_send: controller.tick_to_send.summary(),
            send: controller.send,
            node: controller.node.snapshot(),
            receive: ControllerReceive {
                datagrams: controller.datagrams,
                ..ControllerReceive::default()
            },
            realtime: realtime.clone(),
        };
        write_json(
            ncs_shell::controller::STATS_FILE,
            &with_clock(&controller_stats, clocks.get("controller")),
        )?;

        // Actuator.
        let actuator = &mut self.actuator;
        actuator.receive.decode = *actuator.codec.counters();
        let counters = actuator.core.counters();
        let actuator_stats = ActuatorStats {
            node_id: exp.nodes.node(Role::Actuator).id,
            run_id,
            epoch_ns: Some(self.epoch),
            period_ns: self.period_ns,
            ended_by: ActuatorEnd::Duration,
            final_state: actuator_node::record::state_name(actuator.core.state()),
            ticker: ticker(&actuator.ticker, counters.ticks),
            daq_write: actuator.daq_write.summary(),
            tick_to_write: actuator.tick_to_write.summary(),
            rx_to_core: LatenessSummary::default(),
            rx_to_write: actuator.rx_to_write.summary(),
            immediate_write: LatenessSummary::default(),
            on_arrival_write: actuator.on_arrival_write.summary(),
            daq: actuator.daq,
            daq_device: None,
            core: counters,
            send: actuator.send,
            receive: actuator.receive,
            starts_refused: 0,
            realtime,
        };
        write_json(
            ncs_shell::actuator::STATS_FILE,
            &with_clock(&actuator_stats, clocks.get("actuator")),
        )?;

        // The traces: flush.
        let Engine {
            plant_csv,
            sensor,
            controller,
            actuator,
            uplink,
            downlink,
            ..
        } = self;
        plant_csv.finish().map_err(io("writing plant-trace.csv"))?;
        sensor
            .trace
            .finish()
            .map_err(io("writing sensor-trace.csv"))?;
        controller
            .trace
            .finish()
            .map_err(io("writing controller-trace.csv"))?;
        actuator
            .ticks_csv
            .finish()
            .map_err(io("writing actuator-trace.csv"))?;
        actuator
            .events_csv
            .finish()
            .map_err(io("writing actuator-events.csv"))?;
        if let Some(csv) = actuator.arrivals_csv {
            csv.finish().map_err(io("writing actuator-arrivals.csv"))?;
        }

        let mut net = TraceFile::create(&dir.join(NETWORK_TRACE_FILE), traces::NETWORK_HEADER)
            .map_err(io("creating network-trace.csv"))?;
        for (name, path) in [("uplink", &uplink), ("downlink", &downlink)] {
            for (id, record) in path.packets().iter().enumerate() {
                net.write(&PacketRow {
                    direction: name,
                    id,
                    record,
                })
                .map_err(io("writing network-trace.csv"))?;
            }
        }
        net.finish().map_err(io("writing network-trace.csv"))?;

        let tracking = tracking(
            &self.truth,
            &controller.references,
            self.period_ns,
            self.steps,
        );
        let summary = RunSummary {
            engine: "virtual-time",
            name: exp.run.name.clone(),
            seed: exp.run.seed,
            run_id,
            steps: self.steps,
            epoch_ns: self.epoch,
            period_ns: self.period_ns,
            events: self.queue.popped(),
            tracking,
            uplink: uplink.report(),
            downlink: downlink.report(),
            clocks,
            clock_path,
            actuator_underruns: actuator.core.counters().underruns,
            controller_silent_ticks: controller.silent_running,
            stroke_limit_faults,
        };
        write_json(TESTBED_STATS_FILE, &summary)?;
        Ok(summary)
    }
}

/// Tracking of every output on the true outputs at the tick instants.
fn tracking(
    truth: &[Option<Vec<f64>>],
    references: &[Vec<f64>],
    period_ns: i64,
    steps: u64,
) -> Vec<Tracking> {
    let outputs = references.first().map_or(0, Vec::len);
    let h = period_ns as f64 * 1e-9;
    let mut out = vec![Tracking::default(); outputs];
    for k in 0..steps as usize {
        let (Some(Some(y)), Some(r)) = (truth.get(k), references.get(k)) else {
            continue;
        };
        for (i, t) in out.iter_mut().enumerate() {
            let (Some(y), Some(r)) = (y.get(i), r.get(i)) else {
                continue;
            };
            if !r.is_finite() || !y.is_finite() {
                continue;
            }
            let e = (y - r).abs();
            t.iae += e * h;
            t.ise += e * e * h;
            t.max_abs = t.max_abs.max(e);
            t.rms += e * e;
            t.samples += 1;
        }
    }
    for t in &mut out {
        t.rms = if t.samples > 0 {
            (t.rms / t.samples as f64).sqrt()
        } else {
            0.0
        };
    }
    out
}

/// A node's stats with its clock synchronisation added as `clock-sync` (the key the real
/// daemons' clocksync service reports under; here with the true error, which only the
/// testbed knows).
fn with_clock(stats: &impl Serialize, clock: Option<&NodeClockReport>) -> serde_json::Value {
    let mut value = serde_json::to_value(stats).unwrap_or(serde_json::Value::Null);
    if let (Some(map), Some(clock)) = (value.as_object_mut(), clock)
        && let Ok(clock) = serde_json::to_value(clock)
    {
        map.insert("clock-sync".to_owned(), clock);
    }
    value
}

/// JSON serialisation behind a trait object, so one closure writes every stats type.
mod erased {
    pub(super) trait Json {
        fn to_json(&self) -> Result<Vec<u8>, serde_json::Error>;
    }
    impl<T: serde::Serialize> Json for T {
        fn to_json(&self) -> Result<Vec<u8>, serde_json::Error> {
            serde_json::to_vec_pretty(self)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fig4_6(depth: usize) -> Experiment {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join("configs")
            .join("thesis-fig4-6-d0.toml");
        let overrides = [
            ncs_experiment::Override::parse("run.duration=\"1s\"").unwrap(),
            ncs_experiment::Override::parse(&format!(
                "network.downlink.profile.step-fifo.depth={depth}"
            ))
            .unwrap(),
        ];
        Experiment::load_with_overrides(path, &overrides).unwrap()
    }

    /// `k − plan_computed_at` on every actuator tick that applied a plan.
    fn applied_delays(dir: &Path) -> Vec<i64> {
        let text = std::fs::read_to_string(dir.join(ncs_shell::actuator::TRACE_FILE)).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let (k, kc) = (col("k"), col("plan_computed_at"));
        lines
            .filter_map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                Some(f[k].parse::<i64>().ok()? - f[kc].parse::<i64>().ok()?)
            })
            .collect()
    }

    #[test]
    fn an_actuator_tick_offset_removes_the_engines_step_of_delay() {
        // On the sample grid (the default) a FIFO of d entries gives d + 1 steps; with the
        // actuator ticking 2 ms into the period, after the plan of its step has arrived, it
        // gives d, the thesis's Ch. 4 labels.
        for (offset_ms, depth, want) in [(0, 0, 1), (2, 0, 0), (0, 3, 4), (2, 3, 3)] {
            let dir = tempfile::Builder::new()
                .prefix(&format!("ncs-engine-actuator-offset-{offset_ms}-{depth}-"))
                .tempdir()
                .unwrap();
            let mut exp = fig4_6(depth);
            exp.actuator.tick_offset_us = offset_ms * 1000;
            run_with(&exp, dir.path(), &Options::default()).unwrap();
            let delays = applied_delays(dir.path());
            assert!(delays.len() > 80, "{} ticks applied a plan", delays.len());
            assert!(
                delays.iter().all(|d| *d == want),
                "offset {offset_ms} ms, depth {depth}: {delays:?}"
            );
        }
        let mut bad = fig4_6(0);
        bad.actuator.tick_offset_us = 10_000;
        let dir = tempfile::Builder::new()
            .prefix("ncs-engine-bad-")
            .tempdir()
            .unwrap();
        assert!(matches!(
            run_with(&bad, dir.path(), &Options::default()),
            Err(EngineError::Config(_))
        ));
    }
}
