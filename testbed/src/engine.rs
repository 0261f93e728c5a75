//! The discrete-event engine that drives the daemons' cores in virtual time.
//!
//! One experiment file describes a run for both engines. Here the run happens in
//! virtual time: an event queue keyed by (true reference time in ns, insertion sequence)
//! drives the very cores the daemons drive, through the same calls:
//!
//! - the plant: plant-sim's [`PlantNode`](plant_sim::PlantNode) (the daemon's plant core: the
//!   physics grid behind the virtual DAQ server), read and written through DAQ request and
//!   reply bytes, stepped on its 1 ms grid whenever it is read or written, so the physics runs
//!   in lock-step with reference time; its ground-truth rows go to `plant-trace.csv`;
//! - the sensor: [`SensorNode`](sensor_node::SensorNode) at its fast rate (1 kHz), reading the
//!   plant through a simulated DAQ round trip, sending the encoded `SensorSample` it returns
//!   once per period;
//! - the controller: [`ControllerNode`], datagrams in, encoded `ControlSequence` out, ticking
//!   at `epoch + k h + tick-offset`;
//! - the actuator: [`ActuatorNode`], datagrams in, plant writes and encoded `ActuatorReport`s
//!   out, ticking at `epoch + k h`; with `[actuator] apply = "on-arrival"` it also writes
//!   the plant when a plan it applies at once is delivered (the daemon's write on arrival, at
//!   the same DAQ round-trip midpoint as a tick's write), and writes `actuator-arrivals.csv`
//!   as the daemon does;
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
//! A caller may also advance a run in slices of virtual time ([`Simulation::run_until`]) and
//! take the controller's telemetry windows, made by the daemon's own windowing core, on the
//! way ([`Simulation::poll_telemetry`]): `ncs sim --serve` paces a run so against the wall
//! clock. Slicing and telemetry change nothing in the run directory.
//!
//! What the real shells do and this engine models as constants: a DAQ request/reply takes
//! [`DAQ_ROUND_TRIP`] (the plant is read, or written, at its midpoint; the packet leaves at its
//! end), and computing takes no time. The cores' `compute` columns stay empty: wall-clock
//! durations would break byte-identical repetition (`ncs sim` prints the run's speed instead).
//!
//! The run directory: `experiment.toml`, the daemons' files with the daemons'
//! columns (`plant-trace.csv`, `sensor-trace.csv`, `controller-trace.csv`,
//! `actuator-trace.csv`, `actuator-events.csv`, `*-stats.json`), and the testbed's own ground
//! truth: `network-trace.csv` (every packet's true send and delivery time) and
//! `testbed-stats.json` ([`RunSummary`]: tracking against the true outputs, per-direction
//! delay and loss, every node's clock-sync error).

mod actuator;
mod clocks;
mod controller;
mod network;
mod plant;
mod queue;
mod seeds;
mod sensor;
mod supervisor;
mod telemetry;
pub(crate) mod traces;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use actuator_node::Command;
use ncs_experiment::{Experiment, Role};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{ActuatorTelemetry, Key, Telemetry};
use ncs_runtime::process::{Outcome, RealtimeReport, RealtimeRequest};
use ncs_runtime::ticker::{LatenessHistogram, LatenessSummary, TickerStats};
use ncs_shell::trace_file::{IncompleteTrace, TraceFile};
use serde::Serialize;

pub use clocks::{ClockPath, ErrorStats, NodeClockReport, client_config};
pub use network::PathReport;
pub use supervisor::SupervisorReport;

use actuator::ActuatorShell;
use clocks::{ClockEvent, ClockSync};
use controller::ControllerShell;
use network::{Delivery, PacketKind, Path as NetPath};
use plant::PlantShell;
use queue::EventQueue;
use sensor::SensorShell;
use supervisor::SupervisorShell;
use traces::PacketRow;

/// A DAQ request and its reply (the shells talk to plant-sim over a local socket): the plant
/// is read or written at the midpoint, the packet that follows leaves at the end.
pub const DAQ_ROUND_TRIP: TimeDelta = TimeDelta::from_micros(40);
/// The physics step of the plant (as plant-sim's daemon).
pub const PHYSICS_STEP: TimeDelta = ncs_shell::plant::DEFAULT_PHYSICS_STEP;
/// The longest the clock synchronisation may take before the run is abandoned.
const SYNC_LIMIT_NS: i64 = 120_000_000_000;
/// The hop from the actuator to the co-located sensor (`[actuator] report-to = "sensor"`):
/// shared memory on the thesis's rig, a loopback datagram between the daemons.
pub const LOCAL_HOP: TimeDelta = TimeDelta::from_micros(50);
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
    /// The supervisor node and its link, when it ran (`supervision = "remote"`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub supervisor: Option<SupervisorReport>,
    /// `network-trace.csv`, if it could not be written to the end (a full disk); absent when
    /// it was.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub traces_incomplete: Vec<IncompleteTrace>,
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
    /// An actuator report handed to the co-located sensor (`[actuator] report-to =
    /// "sensor"`), past the network.
    SensorReceive {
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
    /// Controller to supervisor node.
    ToSupervisor,
    /// Supervisor node to controller.
    FromSupervisor,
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
    plant: PlantShell,
    /// True outputs at `epoch + k h`.
    truth: Vec<Option<Vec<f64>>>,
    sensor: SensorShell,
    controller: ControllerShell,
    actuator: ActuatorShell,
    supervisor: Option<SupervisorShell>,
    uplink: NetPath,
    downlink: NetPath,
    buf: Vec<u8>,
    /// The time of the last event handled.
    now: i64,
}

/// What a run needs besides the experiment.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// The simulated network of the clock-sync exchanges.
    pub clock_path: ClockPath,
    /// The pre-shared key of `[nodes] key-file` (the caller loads it, relative to the
    /// experiment file): every packet is then tagged and checked, as between the daemons.
    pub key: Option<Key>,
    /// The controller's and the actuator's live telemetry windows at this rate (windows per
    /// second, at most the tick rate), for [`Simulation::poll_telemetry`] and
    /// [`Simulation::poll_actuator_telemetry`]; none: no windows. They change nothing
    /// in the run directory.
    pub telemetry_rate_hz: Option<f64>,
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
    let mut simulation = Simulation::new(experiment, out_dir, options)?;
    simulation.run_to_end();
    simulation.finish()
}

/// A run that its caller advances in slices of virtual time ([`Simulation::run_until`]), for
/// a shell that paces it against a wall clock (`ncs sim --serve`) and takes the controller's
/// telemetry windows on the way ([`Simulation::poll_telemetry`]). The events are handled in
/// the same order however the run is sliced, so the run directory is the same byte for byte
/// as [`run_with`]'s.
pub struct Simulation {
    engine: Engine,
    experiment: Experiment,
    clock_path: ClockPath,
}

impl std::fmt::Debug for Simulation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulation")
            .field("run", &self.experiment.run.name)
            .field("epoch_ns", &self.engine.epoch)
            .field("end_ns", &self.engine.end)
            .field("now_ns", &self.engine.now)
            .finish_non_exhaustive()
    }
}

impl Simulation {
    /// Writes `experiment.toml` into `out_dir` (created if missing), synchronises the clocks
    /// and schedules the first ticks: the run is at its epoch's lead, nothing of the loop has
    /// happened yet.
    pub fn new(
        experiment: &Experiment,
        out_dir: &Path,
        options: &Options,
    ) -> Result<Simulation, EngineError> {
        let clock_path = options.clock_path;
        std::fs::create_dir_all(out_dir).map_err(io(format!("creating {}", out_dir.display())))?;
        let resolved = experiment.to_resolved_toml().map_err(|e| {
            EngineError::Config(format!("cannot write the resolved experiment: {e}"))
        })?;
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
        let engine = Engine::new(
            experiment,
            out_dir,
            clock_path,
            options.key.as_ref(),
            options.telemetry_rate_hz,
        )?;
        Ok(Simulation {
            engine,
            experiment: experiment.clone(),
            clock_path,
        })
    }

    /// The run's step 0 (true reference time, ns since the start of the simulation).
    pub fn epoch(&self) -> RefTime {
        RefTime::from_nanos(self.engine.epoch)
    }

    /// The end of the run: the epoch plus `[run] duration`.
    pub fn end(&self) -> RefTime {
        RefTime::from_nanos(self.engine.end)
    }

    /// How far the run has got: the time of the last event handled.
    pub fn now(&self) -> RefTime {
        RefTime::from_nanos(self.engine.now)
    }

    /// Handles every event up to and including `until` (and none past the end of the run);
    /// returns whether events remain.
    pub fn run_until(&mut self, until: RefTime) -> bool {
        self.engine.run_until(until.as_nanos())
    }

    /// Handles every remaining event.
    pub fn run_to_end(&mut self) {
        self.engine.run_until(i64::MAX);
    }

    /// Whether every event of the run has been handled.
    pub fn is_done(&self) -> bool {
        !self.engine.has_events()
    }

    /// The oldest controller telemetry window not taken yet (with
    /// [`Options::telemetry_rate_hz`]): the [`Telemetry`] message the controller daemon
    /// would have sent, its points stamped with the ticks' deadlines in the run's reference
    /// time.
    pub fn poll_telemetry(&mut self) -> Option<Telemetry> {
        self.engine.controller.telemetry.as_mut()?.poll()
    }

    /// The oldest actuator telemetry window not taken yet (with
    /// [`Options::telemetry_rate_hz`]): the [`ActuatorTelemetry`] message the actuator daemon
    /// would have sent.
    pub fn poll_actuator_telemetry(&mut self) -> Option<ActuatorTelemetry> {
        self.engine.actuator.telemetry.as_mut()?.poll()
    }

    /// Runs what remains, then ends the run as [`run_with`] does: the actuator's stop, the
    /// traces flushed, the stats and `testbed-stats.json` written.
    pub fn finish(mut self) -> Result<RunSummary, EngineError> {
        self.run_to_end();
        self.engine.finish(&self.experiment, self.clock_path)
    }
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
        telemetry_rate_hz: Option<f64>,
    ) -> Result<Self, EngineError> {
        let seed = exp.run.seed;
        let codec_config = |role: Role| exp.codec_config(role, key);
        let period = exp.run.period;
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

        let plant = PlantShell::new(exp, out_dir, codec_config(Role::Plant), epoch)?;
        let (outputs, inputs) = (plant.node.output_count(), plant.node.input_count());
        let sensor = SensorShell::new(exp, out_dir, codec_config(Role::Sensor), outputs, epoch)?;
        let controller = ControllerShell::new(
            exp,
            out_dir,
            codec_config(Role::Controller),
            epoch,
            telemetry_rate_hz,
        )?;
        let actuator = ActuatorShell::new(
            exp,
            out_dir,
            codec_config(Role::Actuator),
            inputs,
            epoch,
            telemetry_rate_hz,
        )?;

        let uplink = NetPath::new("uplink", &exp.network.uplink, seed, epoch)?;
        let downlink = NetPath::new("downlink", &exp.network.downlink, seed, epoch)?;
        let supervisor = SupervisorShell::new(exp, key, epoch)?;
        let mut truth = vec![None; steps as usize + 1];
        if let Some(first) = truth.first_mut() {
            *first = Some(plant.node.grid().plant().true_outputs().to_vec());
        }
        let mut engine = Engine {
            out_dir: out_dir.to_owned(),
            period_ns: period.as_nanos(),
            steps,
            epoch,
            end,
            queue,
            clocks,
            plant,
            truth,
            sensor,
            controller,
            actuator,
            supervisor,
            uplink,
            downlink,
            buf: vec![0; ncs_protocol::BUFFER_LEN],
            now,
        };
        engine.start_actuator(now, period)?;
        engine.schedule_first_ticks();
        Ok(engine)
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

    /// The last instant of phase 2: the end of the duration and one period for stragglers.
    fn limit(&self) -> i64 {
        self.end + self.period_ns
    }

    /// Phase 2, the run, up to `until` (and never past [`Engine::limit`]); returns whether
    /// events remain.
    fn run_until(&mut self, until: i64) -> bool {
        let limit = self.limit().min(until);
        while let Some(t) = self.queue.peek_time() {
            if t > limit {
                break;
            }
            let Some((t, event)) = self.queue.pop() else {
                break;
            };
            self.now = t;
            self.handle(t, event);
        }
        self.has_events()
    }

    /// Whether events of phase 2 remain.
    fn has_events(&self) -> bool {
        self.queue.peek_time().is_some_and(|t| t <= self.limit())
    }

    fn handle(&mut self, t: i64, event: Event) {
        match event {
            Event::Clock(e) => {
                let queue = &mut self.queue;
                self.clocks
                    .handle(t, e, &mut |at, e| queue.push(at, Event::Clock(e)));
            }
            Event::SensorTick { k_fast } => self.sensor_tick(t, k_fast),
            Event::SensorRead { k_fast, started } => self.sensor_read(t, k_fast, started),
            Event::ControllerTick { k } => self.controller_tick(t, k),
            Event::ActuatorTick { k } => self.actuator_tick(t, k),
            Event::ActuatorWrite { inputs } => self.actuator_write(t, &inputs),
            Event::Send { dir, kind, payload } => {
                if let Some(path) = self.path(dir) {
                    let polls = path.send(t, kind, payload);
                    self.queue_polls(dir, polls);
                }
            }
            Event::SensorReceive { payload } => self.sensor_receive(t, &payload),
            Event::LinkPoll { dir, stage } => {
                let Some(path) = self.path(dir) else { return };
                let (deliveries, polls) = path.poll(stage, t);
                self.queue_polls(dir, polls);
                for delivery in deliveries {
                    self.deliver(dir, delivery);
                }
            }
        }
    }

    fn path(&mut self, dir: Dir) -> Option<&mut NetPath> {
        match dir {
            Dir::Up => Some(&mut self.uplink),
            Dir::Down => Some(&mut self.downlink),
            Dir::ToSupervisor => self.supervisor.as_mut().map(|s| &mut s.to_supervisor),
            Dir::FromSupervisor => self.supervisor.as_mut().map(|s| &mut s.to_controller),
        }
    }

    fn queue_polls(&mut self, dir: Dir, polls: Vec<(usize, i64)>) {
        for (stage, at) in polls {
            self.queue.push(at, Event::LinkPoll { dir, stage });
        }
    }

    // --- deliveries ------------------------------------------------------------------------

    fn deliver(&mut self, dir: Dir, delivery: Delivery) {
        match dir {
            Dir::Up => self.controller_receive(&delivery),
            Dir::Down => self.actuator_receive(delivery),
            Dir::ToSupervisor => self.supervisor_receive(&delivery),
            Dir::FromSupervisor => self.supervisor_command_arrives(&delivery),
        }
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
        self.plant_advance(self.end);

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

        let clocks = self.clocks.report(self.end);
        // Each node's traces flushed, then its stats: a trace that could not be written to the
        // end is listed in them, as the daemon lists it.
        let Engine {
            plant,
            sensor,
            mut controller,
            actuator,
            supervisor,
            uplink,
            downlink,
            ..
        } = self;
        let supervisor = supervisor.map(SupervisorShell::finish);
        let plant_stats = plant.finish(realtime.clone());
        let stroke_limit_faults = plant_stats.plant.stroke_limit_faults;
        write_json(ncs_shell::plant::STATS_FILE, &plant_stats)?;
        let sensor_stats = sensor.finish(realtime.clone());
        write_json(
            ncs_shell::sensor::STATS_FILE,
            &with_clock(&sensor_stats, clocks.get("sensor")),
        )?;
        let controller_silent_ticks = controller.silent_running;
        let references = std::mem::take(&mut controller.references);
        let controller_stats = controller.finish(exp, self.epoch, realtime.clone());
        write_json(
            ncs_shell::controller::STATS_FILE,
            &with_clock(&controller_stats, clocks.get("controller")),
        )?;
        let actuator_stats = actuator.finish(realtime);
        let actuator_underruns = actuator_stats.core.underruns;
        write_json(
            ncs_shell::actuator::STATS_FILE,
            &with_clock(&actuator_stats, clocks.get("actuator")),
        )?;

        let mut net = TraceFile::create(&dir.join(NETWORK_TRACE_FILE), &traces::network_header())
            .map_err(io("creating network-trace.csv"))?;
        net.set_epoch(self.epoch);
        for (name, path) in [("uplink", &uplink), ("downlink", &downlink)] {
            for (id, record) in path.packets().iter().enumerate() {
                net.write(&PacketRow::new(name, id, record));
            }
        }
        let traces_incomplete = net.finish().err().into_iter().collect();

        let tracking = tracking(&self.truth, &references, self.period_ns, self.steps);
        let summary = RunSummary {
            engine: "virtual-time",
            name: exp.run.name.clone(),
            seed: exp.run.seed,
            run_id: exp.run.effective_run_id(),
            steps: self.steps,
            epoch_ns: self.epoch,
            period_ns: self.period_ns,
            events: self.queue.popped(),
            tracking,
            uplink: uplink.report(),
            downlink: downlink.report(),
            clocks,
            clock_path,
            actuator_underruns,
            controller_silent_ticks,
            stroke_limit_faults,
            supervisor,
            traces_incomplete,
        };
        write_json(TESTBED_STATS_FILE, &summary)?;
        Ok(summary)
    }
}

/// A node's ticker stats in virtual time: no overruns, no skipped ticks.
fn ticker_stats(histogram: &LatenessHistogram, ticks: u64) -> TickerStats {
    TickerStats {
        ticks,
        overruns: 0,
        skipped: 0,
        lateness: histogram.summary(),
        overdue_lateness: LatenessSummary::default(),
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
