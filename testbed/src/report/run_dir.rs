//! Reading a run directory into the series a report needs.
//!
//! A run directory is written either by the real daemons (each into its own out dir, collected
//! into one) or by the virtual-time testbed; both write the same files with the same columns:
//!
//! | file | writer | what the report takes from it |
//! |---|---|---|
//! | `plant-trace.csv` | plant | **required**: true outputs `y_true*` and applied inputs `u_applied*` against reference time `t_ns`, stroke-limit faults |
//! | `plant-stats.json` | plant | epoch, signal names and units |
//! | `controller-trace.csv` | controller | the reference `r*` per tick, `tau_sc_ns`, `tau_ca_ns`, `compute_ns`, `lateness_ns` |
//! | `actuator-trace.csv` | actuator | `tau_ca_ns` as measured at the actuator, the input source per tick |
//! | `sensor-trace.csv` | sensor | packets sent, tick lateness |
//! | `*-stats.json` | every node | ticker counters and lateness, packet counters, compute time |
//! | `experiment.toml` | testbed, launch scripts | period, the reference when no trace carries it, run name, strategy |
//! | `network-trace.csv` | testbed | every packet's true send and delivery time: true one-way delays and losses |
//! | `testbed-stats.json` | testbed | every node's clock-sync error against its true clock |
//! | `relays/*/relay-stats.json` | netem-relay daemons | what each relay received, forwarded and dropped per flow |
//! | `processes.json` | launch scripts | how every process ended: a run where one died is marked failed ([`super::failure`]) |
//!
//! A node killed mid-run leaves its files as they were at its last flush: a trace that is
//! empty, has a header only, or ends in a line cut mid-write, and no (or a cut) stats file.
//! Such a file is *missing data for that node*, not a broken run: the whole rows are read
//! (a cut last line is dropped), an empty trace counts as absent, and each is listed in the
//! summary's `missing-data`, so the report of the other nodes is still made. Only the plant's
//! ground truth cannot be done without. A trace whose writes failed (a full disk) ends the
//! same way, and its node's stats say so (`traces-incomplete`: rows written, rows lost, the
//! error): it is listed in `missing-data` too.
//!
//! Evaluation never trusts what a node believes: the error is the plant's *true* output at
//! `epoch + k h` minus the reference `r(k)`. The reference comes from the controller's trace
//! (the values it tracked), or is recomputed from `[controller] reference` of
//! `experiment.toml` when there is no controller trace.

use std::collections::BTreeSet;
use std::path::Path;

use ncs_experiment::Experiment;

use actuator_node::record::TickRow as ActuatorRow;
use controller_node::record::TickRow as ControllerRow;
use ncs_shell::trace_file::IncompleteTrace;
use plant_sim::record::GroundTruthRow;
use sensor_node::record::SampleRow;
use serde::de::DeserializeOwned;

use super::csv::Rows;
use super::error::ReportError;
use super::stats::Stats;
use crate::engine::traces::PacketRow;

/// File names inside a run directory (the nodes' `TRACE_FILE`/`STATS_FILE` constants).
pub mod files {
    /// The plant's ground-truth trace (`ncs_shell::plant::TRACE_FILE`).
    pub const PLANT_TRACE: &str = "plant-trace.csv";
    /// The plant's stats (`ncs_shell::plant::STATS_FILE`).
    pub const PLANT_STATS: &str = "plant-stats.json";
    /// The controller's tick trace.
    pub const CONTROLLER_TRACE: &str = "controller-trace.csv";
    /// The controller's stats.
    pub const CONTROLLER_STATS: &str = "controller-stats.json";
    /// The sensor's per-step trace.
    pub const SENSOR_TRACE: &str = "sensor-trace.csv";
    /// The sensor's stats.
    pub const SENSOR_STATS: &str = "sensor-stats.json";
    /// The actuator's tick trace.
    pub const ACTUATOR_TRACE: &str = "actuator-trace.csv";
    /// The actuator's stats.
    pub const ACTUATOR_STATS: &str = "actuator-stats.json";
    /// The resolved experiment file.
    pub const EXPERIMENT: &str = "experiment.toml";
    /// The testbed's per-packet ground truth (true send and delivery times).
    pub const NETWORK_TRACE: &str = "network-trace.csv";
    /// The testbed's own stats (clock-sync error against the true clocks, path reports).
    pub const TESTBED_STATS: &str = "testbed-stats.json";
    /// Where the launch scripts collect the relays' out dirs (`relays/<name>/`).
    pub const RELAYS_DIR: &str = "relays";
    /// A relay's stats file inside its out dir.
    pub const RELAY_STATS: &str = "relay-stats.json";
    /// The summary the report writes.
    pub const SUMMARY: &str = "summary.json";
    /// Where a run's local (non-networked) baseline run lives, if recorded with it.
    pub const BASELINE_DIR: &str = "baseline";
    /// The launcher's record of how every process ended (`scripts/lib/launch.sh`).
    pub const PROCESSES: &str = "processes.json";
}

/// Name and unit of a plant signal.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Signal {
    pub(crate) name: String,
    pub(crate) unit: String,
}

/// A time series: seconds since the epoch, value.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Series {
    pub(crate) t_s: Vec<f64>,
    pub(crate) v: Vec<f64>,
}

impl Series {
    fn push(&mut self, t_s: f64, v: f64) {
        self.t_s.push(t_s);
        self.v.push(v);
    }
}

/// Where the reference of the evaluation came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ReferenceSource {
    ControllerTrace,
    ExperimentFile,
}

impl ReferenceSource {
    pub(crate) fn name(self) -> &'static str {
        match self {
            ReferenceSource::ControllerTrace => "controller-trace",
            ReferenceSource::ExperimentFile => "experiment-file",
        }
    }
}

/// Everything read from one run directory.
#[derive(Debug)]
pub(crate) struct RunData {
    pub(crate) experiment: Option<Experiment>,
    pub(crate) period_ns: i64,
    /// The run's epoch, reference ns.
    pub(crate) epoch_ns: i64,
    /// How the launcher saw every process end, when a launcher ran it.
    pub(crate) launcher: Option<super::launcher::LauncherRecord>,
    pub(crate) outputs: Vec<Signal>,
    pub(crate) inputs: Vec<Signal>,
    /// True outputs at the plant trace's resolution.
    pub(crate) y_true: Vec<Series>,
    /// Applied inputs at the plant trace's resolution.
    pub(crate) u_applied: Vec<Series>,
    /// The evaluated ticks.
    pub(crate) eval_k: Vec<u64>,
    /// Reference per output at the evaluated ticks.
    pub(crate) reference: Vec<Vec<f64>>,
    /// True output per output at the evaluated ticks.
    pub(crate) y_at_ticks: Vec<Vec<f64>>,
    pub(crate) reference_source: ReferenceSource,
    /// Stroke-limit contacts per axis (rows of the plant trace that name the axis).
    pub(crate) stroke_limit_rows: Vec<u64>,
    /// Contacts per axis (a run of consecutive rows counts once).
    pub(crate) stroke_limit_contacts: Vec<u64>,
    /// Delays in ms against tick time.
    pub(crate) tau_sc_ms: Series,
    pub(crate) tau_ca_ms: Series,
    pub(crate) round_trip_ms: Series,
    pub(crate) tau_ca_source: Option<&'static str>,
    pub(crate) controller_trace: Option<Rows<ControllerRow>>,
    pub(crate) sensor_trace: Option<Rows<SampleRow>>,
    pub(crate) actuator_trace: Option<Rows<ActuatorRow>>,
    pub(crate) plant_stats: Option<Stats>,
    pub(crate) controller_stats: Option<Stats>,
    pub(crate) sensor_stats: Option<Stats>,
    pub(crate) actuator_stats: Option<Stats>,
    pub(crate) network_trace: Option<Rows<PacketRow>>,
    pub(crate) testbed_stats: Option<Stats>,
    /// `(relay name, stats)` of every `relays/*/relay-stats.json`, by name.
    pub(crate) relay_stats: Vec<(String, Stats)>,
    /// Files found, in reading order.
    pub(crate) files_read: Vec<String>,
    /// Files that were there but empty or cut (a node that died mid-run).
    pub(crate) missing_data: Vec<MissingData>,
}

impl RunData {
    /// Number of outputs.
    pub(crate) fn p(&self) -> usize {
        self.outputs.len()
    }

    /// The period in seconds.
    pub(crate) fn period_s(&self) -> f64 {
        self.period_ns as f64 * 1e-9
    }

    /// Tick `k`'s time since the epoch, s.
    pub(crate) fn tick_s(&self, k: u64) -> f64 {
        k as f64 * self.period_s()
    }
}

/// Reads the run directory `dir`.
pub(crate) fn load(dir: &Path) -> Result<RunData, ReportError> {
    if !dir.is_dir() {
        return Err(ReportError::Missing {
            file: dir.to_owned(),
            needed_for: "the run directory itself",
        });
    }
    let mut files_read = Vec::new();
    let mut missing_data = Vec::new();
    let experiment_path = dir.join(files::EXPERIMENT);
    let experiment = if experiment_path.is_file() {
        Some(Experiment::load(&experiment_path)?)
    } else {
        None
    };
    if experiment.is_some() {
        files_read.push(files::EXPERIMENT.to_owned());
    }
    let mut traces = TraceReader {
        dir,
        files_read: &mut files_read,
        missing_data: &mut missing_data,
    };
    let plant = traces.read::<GroundTruthRow>(files::PLANT_TRACE)?;
    let controller_trace = traces.read::<ControllerRow>(files::CONTROLLER_TRACE)?;
    let sensor_trace = traces.read::<SampleRow>(files::SENSOR_TRACE)?;
    let actuator_trace = traces.read::<ActuatorRow>(files::ACTUATOR_TRACE)?;
    let network_trace = traces.read::<PacketRow>(files::NETWORK_TRACE)?;
    let mut stats = |name: &str| -> Result<Option<Stats>, ReportError> {
        let (stats, problem) = Stats::read_lenient(&dir.join(name))?;
        if stats.is_some() {
            files_read.push(name.to_owned());
        }
        if let Some(problem) = problem {
            missing_data.push(MissingData::new(name, problem, false));
        }
        Ok(stats)
    };
    let plant_stats = stats(files::PLANT_STATS)?;
    let controller_stats = stats(files::CONTROLLER_STATS)?;
    let sensor_stats = stats(files::SENSOR_STATS)?;
    let actuator_stats = stats(files::ACTUATOR_STATS)?;
    let testbed_stats = stats(files::TESTBED_STATS)?;
    let relay_stats = relays(dir, &mut missing_data)?;
    let launcher = match super::launcher::read_record(&dir.join(files::PROCESSES))? {
        super::launcher::Record::Absent => None,
        super::launcher::Record::Read(record) => Some(record),
        super::launcher::Record::Unreadable(error) => {
            missing_data.push(MissingData::new(
                files::PROCESSES,
                format!("not the launcher's record ({error}); whether a process died is not known"),
                false,
            ));
            None
        }
    };
    if launcher.is_some() {
        files_read.push(files::PROCESSES.to_owned());
    }
    for (name, _) in &relay_stats {
        files_read.push(format!(
            "{}/{name}/{}",
            files::RELAYS_DIR,
            files::RELAY_STATS
        ));
    }
    for (name, stats) in [
        (files::PLANT_STATS, &plant_stats),
        (files::CONTROLLER_STATS, &controller_stats),
        (files::SENSOR_STATS, &sensor_stats),
        (files::ACTUATOR_STATS, &actuator_stats),
        (files::TESTBED_STATS, &testbed_stats),
    ] {
        if let Some(stats) = stats {
            note_incomplete_traces(name, stats, &files_read, &mut missing_data);
        }
    }
    let plant_path = dir.join(files::PLANT_TRACE);
    let Some(plant) = plant else {
        return Err(
            match missing_data.iter().find(|m| m.file == files::PLANT_TRACE) {
                Some(m) => ReportError::NoData {
                    dir: dir.to_owned(),
                    message: format!(
                        "{}: {} (the ground truth, true outputs and applied inputs, is needed)",
                        files::PLANT_TRACE,
                        m.problem
                    ),
                },
                None => ReportError::Missing {
                    file: plant_path,
                    needed_for: "the ground truth: true outputs and applied inputs",
                },
            },
        );
    };

    let period_ns = period(
        dir,
        experiment.as_ref(),
        &[controller_stats.as_ref(), actuator_stats.as_ref()],
        controller_trace.as_ref(),
    )?;
    let epoch_ns = epoch(
        dir,
        &[
            plant_stats.as_ref(),
            testbed_stats.as_ref(),
            controller_stats.as_ref(),
            actuator_stats.as_ref(),
            sensor_stats.as_ref(),
        ],
        controller_trace.as_ref(),
        experiment.as_ref(),
        period_ns,
    )?;

    let (p, m) = plant
        .first()
        .map_or((0, 0), |row| (row.y_true.len(), row.u_applied.len()));
    if p == 0 {
        return Err(ReportError::malformed(
            plant.file(),
            1,
            "no `y_true0` column: not a plant ground-truth trace",
        ));
    }
    let (outputs, inputs) = signals(plant_stats.as_ref(), experiment.as_ref(), p, m);

    // Ground truth at full resolution.
    let t_ns: Vec<i64> = plant.iter().map(|row| row.t_ns).collect();
    let t_s: Vec<f64> = t_ns.iter().map(|t| (t - epoch_ns) as f64 * 1e-9).collect();
    let column = |values: fn(&GroundTruthRow) -> &[f64], i: usize| Series {
        t_s: t_s.clone(),
        v: plant
            .iter()
            .map(|row| values(row).get(i).copied().unwrap_or(f64::NAN))
            .collect(),
    };
    let y_true: Vec<Series> = (0..p).map(|i| column(|row| &row.y_true, i)).collect();
    let u_applied = (0..m).map(|j| column(|row| &row.u_applied, j)).collect();
    let (stroke_limit_rows, stroke_limit_contacts) = stroke_limits(&plant, p);

    // The reference per tick.
    let (ref_ticks, references, reference_source) = reference(
        dir,
        controller_trace.as_ref(),
        experiment.as_ref(),
        p,
        &t_ns,
        epoch_ns,
        period_ns,
    )?;

    // The truth at each tick: the plant row ending exactly at (or last before, within one
    // physics step) epoch + k h.
    let step_ns = physics_step(&t_ns, plant_stats.as_ref());
    let mut eval_k = Vec::new();
    let mut reference = vec![Vec::new(); p];
    let mut y_at_ticks = vec![Vec::new(); p];
    for (row, &k) in ref_ticks.iter().enumerate() {
        let tick_ns = epoch_ns + k as i64 * period_ns;
        let at = t_ns.partition_point(|&t| t <= tick_ns);
        if at == 0 || tick_ns - t_ns[at - 1] >= step_ns {
            continue;
        }
        eval_k.push(k);
        for i in 0..p {
            reference[i].push(references[i][row]);
            y_at_ticks[i].push(y_true[i].v[at - 1]);
        }
    }
    if eval_k.is_empty() {
        return Err(ReportError::NoData {
            dir: dir.to_owned(),
            message: format!(
                "no tick with both a reference and a plant row at epoch + k h (epoch {epoch_ns} ns, period {period_ns} ns, {} plant rows, {} reference ticks)",
                t_ns.len(),
                ref_ticks.len()
            ),
        });
    }

    let mut data = RunData {
        experiment,
        period_ns,
        epoch_ns,
        launcher,
        outputs,
        inputs,
        y_true,
        u_applied,
        eval_k,
        reference,
        y_at_ticks,
        reference_source,
        stroke_limit_rows,
        stroke_limit_contacts,
        tau_sc_ms: Series::default(),
        tau_ca_ms: Series::default(),
        round_trip_ms: Series::default(),
        tau_ca_source: None,
        controller_trace,
        sensor_trace,
        actuator_trace,
        plant_stats,
        controller_stats,
        sensor_stats,
        actuator_stats,
        network_trace,
        testbed_stats,
        relay_stats,
        files_read,
        missing_data,
    };
    delays(&mut data);
    Ok(data)
}

/// Reads the run directory's traces into their row types, noting each file read and each one
/// a node left damaged.
struct TraceReader<'a> {
    dir: &'a Path,
    files_read: &'a mut Vec<String>,
    missing_data: &'a mut Vec<MissingData>,
}

impl TraceReader<'_> {
    fn read<R: DeserializeOwned>(&mut self, name: &str) -> Result<Option<Rows<R>>, ReportError> {
        let (rows, damage) = Rows::read(&self.dir.join(name))?;
        if rows.is_some() {
            self.files_read.push(name.to_owned());
        }
        if let Some(damage) = damage {
            self.missing_data.push(MissingData::new(
                name,
                damage.describe(),
                damage.rows_used(),
            ));
        }
        Ok(rows)
    }
}

/// Adds to `missing` the traces the node of `stats` (the file `name`) could not write to the
/// end (its `traces-incomplete`: a full disk), merged with what the file itself shows (a cut
/// last line) when it is listed already.
fn note_incomplete_traces(
    name: &str,
    stats: &Stats,
    files_read: &[String],
    missing: &mut Vec<MissingData>,
) {
    let Some(entries) = stats.get(&["traces-incomplete"]).and_then(|v| v.as_array()) else {
        return;
    };
    for entry in entries {
        let Ok(trace) = serde_json::from_value::<IncompleteTrace>(entry.clone()) else {
            missing.push(MissingData::new(
                name,
                format!("a traces-incomplete entry not understood: {entry}"),
                true,
            ));
            continue;
        };
        let problem = format!(
            "incomplete: its node wrote {} rows, then could not write it ({}): {} rows lost",
            trace.rows_written, trace.error, trace.rows_lost
        );
        match missing.iter_mut().find(|m| m.file == trace.file) {
            Some(seen) => seen.problem = format!("{problem}; {}", seen.problem),
            None => missing.push(MissingData::new(
                &trace.file,
                problem,
                files_read.contains(&trace.file),
            )),
        }
    }
}

/// The relays' stats, sorted by relay name (an empty or cut one is noted in `missing`).
fn relays(dir: &Path, missing: &mut Vec<MissingData>) -> Result<Vec<(String, Stats)>, ReportError> {
    let root = dir.join(files::RELAYS_DIR);
    let entries = match std::fs::read_dir(&root) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(ReportError::Read { file: root, source }),
    };
    let mut out = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| ReportError::Read {
            file: root.clone(),
            source,
        })?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let (stats, problem) = Stats::read_lenient(&entry.path().join(files::RELAY_STATS))?;
        if let Some(problem) = problem {
            missing.push(MissingData::new(
                &format!("{}/{name}/{}", files::RELAYS_DIR, files::RELAY_STATS),
                problem,
                false,
            ));
        }
        if let Some(stats) = stats {
            out.push((name, stats));
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

fn period(
    dir: &Path,
    experiment: Option<&Experiment>,
    stats: &[Option<&Stats>],
    controller: Option<&Rows<ControllerRow>>,
) -> Result<i64, ReportError> {
    if let Some(exp) = experiment {
        return Ok(exp.run.period.as_nanos());
    }
    if let Some(p) = stats.iter().flatten().find_map(|s| s.i64(&["period-ns"]))
        && p > 0
    {
        return Ok(p);
    }
    if let Some((first, last)) = controller.and_then(|t| t.first().zip(t.iter().last()))
        && last.k != first.k
    {
        let ticks = i64::try_from(last.k).unwrap_or(i64::MAX) - i64::try_from(first.k).unwrap_or(0);
        let p = (last.deadline_ns - first.deadline_ns) / ticks;
        if p > 0 {
            return Ok(p);
        }
    }
    Err(ReportError::NoData {
        dir: dir.to_owned(),
        message: format!(
            "cannot tell the control period: no {}, no `period-ns` in the controller or actuator stats, no controller trace",
            files::EXPERIMENT
        ),
    })
}

fn epoch(
    dir: &Path,
    stats: &[Option<&Stats>],
    controller: Option<&Rows<ControllerRow>>,
    experiment: Option<&Experiment>,
    period_ns: i64,
) -> Result<i64, ReportError> {
    if let Some(e) = stats.iter().flatten().find_map(|s| s.i64(&["epoch-ns"])) {
        return Ok(e);
    }
    // The controller ticks at epoch + k h + offset.
    if let Some(first) = controller.and_then(Rows::first) {
        let offset_ns = experiment.map_or(0, |e| e.controller.tick_offset().as_nanos());
        let k = i64::try_from(first.k).unwrap_or(i64::MAX);
        return Ok(first.deadline_ns - k.saturating_mul(period_ns) - offset_ns);
    }
    Err(ReportError::NoData {
        dir: dir.to_owned(),
        message:
            "cannot tell the run's epoch: no `epoch-ns` in any stats file and no controller trace"
                .into(),
    })
}

fn signals(
    plant_stats: Option<&Stats>,
    experiment: Option<&Experiment>,
    p: usize,
    m: usize,
) -> (Vec<Signal>, Vec<Signal>) {
    let from_stats = |key: &str, n: usize| -> Option<Vec<Signal>> {
        let list = plant_stats?.get(&[key])?.as_array()?;
        let signals: Vec<Signal> = list
            .iter()
            .map(|s| Signal {
                name: s
                    .get("name")
                    .and_then(|v| v.as_str())
                    .unwrap_or("")
                    .to_owned(),
                unit: s
                    .get("unit")
                    .and_then(|v| v.as_str())
                    .unwrap_or("")
                    .to_owned(),
            })
            .collect();
        (signals.len() == n).then_some(signals)
    };
    let from_model = |outputs: bool, n: usize| -> Option<Vec<Signal>> {
        let exp = experiment?;
        let plant = plant_sim::SimulatedPlant::new(&exp.plant, exp.run.seed).ok()?;
        let list = if outputs {
            plant.model().output_signals()
        } else {
            plant.model().input_signals()
        };
        let signals: Vec<Signal> = list
            .iter()
            .map(|s| Signal {
                name: s.name.clone(),
                unit: s.unit.clone(),
            })
            .collect();
        (signals.len() == n).then_some(signals)
    };
    let generic = |prefix: &str, n: usize| {
        (0..n)
            .map(|i| Signal {
                name: format!("{prefix}{i}"),
                unit: String::new(),
            })
            .collect()
    };
    let outputs = from_stats("outputs", p)
        .or_else(|| from_model(true, p))
        .unwrap_or_else(|| generic("y", p));
    let inputs = from_stats("inputs", m)
        .or_else(|| from_model(false, m))
        .unwrap_or_else(|| generic("u", m));
    (outputs, inputs)
}

/// The physics step: from the stats, else the smallest spacing of the trace.
fn physics_step(t_ns: &[i64], plant_stats: Option<&Stats>) -> i64 {
    if let Some(step) = plant_stats.and_then(|s| s.i64(&["physics-step-ns"]))
        && step > 0
    {
        return step;
    }
    t_ns.windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0)
        .min()
        .unwrap_or(1)
}

fn stroke_limits(plant: &Rows<GroundTruthRow>, p: usize) -> (Vec<u64>, Vec<u64>) {
    let mut rows = vec![0u64; p];
    let mut contacts = vec![0u64; p];
    let mut previous = vec![false; p];
    for cell in plant.iter().map(|row| row.faults.as_str()) {
        let mut now = vec![false; p];
        for fault in cell.split(';') {
            let mut parts = fault.split(':');
            if parts.next() != Some("stroke-limit") {
                continue;
            }
            if let Some(axis) = parts.next().and_then(|a| a.parse::<usize>().ok())
                && axis < p
            {
                now[axis] = true;
            }
        }
        for i in 0..p {
            if now[i] {
                rows[i] += 1;
                if !previous[i] {
                    contacts[i] += 1;
                }
            }
        }
        previous = now;
    }
    (rows, contacts)
}

type ReferenceTicks = (Vec<u64>, Vec<Vec<f64>>, ReferenceSource);

fn reference(
    dir: &Path,
    controller: Option<&Rows<ControllerRow>>,
    experiment: Option<&Experiment>,
    p: usize,
    plant_t_ns: &[i64],
    epoch_ns: i64,
    period_ns: i64,
) -> Result<ReferenceTicks, ReportError> {
    if let Some(trace) = controller {
        let count = trace.first().map_or(0, |row| row.r.len());
        if count > 0 {
            if count != p {
                return Err(ReportError::malformed(
                    trace.file(),
                    1,
                    format!("{count} reference columns r*, the plant has {p} outputs"),
                ));
            }
            let mut ticks = Vec::new();
            let mut values = vec![Vec::new(); p];
            let mut seen = BTreeSet::new();
            for row in trace.iter() {
                // A tick without any reference is one where the controller was not running;
                // a tick with some outputs' references empty leaves those outputs untracked
                // (NaN; the hinf strategy tracks the angle, not the velocity); a repeated k
                // (a tick that did not advance) counts once.
                if row.r.iter().all(Option::is_none) || !seen.insert(row.k) {
                    continue;
                }
                ticks.push(row.k);
                for (i, values) in values.iter_mut().enumerate() {
                    values.push(row.r.get(i).copied().flatten().unwrap_or(f64::NAN));
                }
            }
            return Ok((ticks, values, ReferenceSource::ControllerTrace));
        }
    }
    let Some(exp) = experiment else {
        return Err(ReportError::Missing {
            file: dir.join(files::CONTROLLER_TRACE),
            needed_for: "the reference (or experiment.toml, to recompute it)",
        });
    };
    let refs = exp
        .controller
        .reference
        .build(p, exp.run.period)
        .map_err(|e| ReportError::malformed(&dir.join(files::EXPERIMENT), 1, e.to_string()))?;
    let last_ns = plant_t_ns.last().copied().unwrap_or(epoch_ns);
    let steps = exp
        .run
        .steps()
        .min(u64::try_from((last_ns - epoch_ns) / period_ns.max(1) + 1).unwrap_or(0));
    let ticks: Vec<u64> = (0..steps).collect();
    let values = refs
        .iter()
        .map(|r| ticks.iter().map(|&k| r.value(k as i64)).collect())
        .collect();
    Ok((ticks, values, ReferenceSource::ExperimentFile))
}

/// Per-tick delay series: `tau_sc` as the controller measured it at each tick (age of the
/// newest sample), `tau_ca` as the actuator measured it (newest plan's age on arrival; the
/// controller's newest report when there is no actuator trace), and the round trip as the
/// controller sees it: its `tau_sc` plus its newest `tau_ca` (the thesis's Fig. 3.3 (f)).
fn delays(data: &mut RunData) {
    let period_s = data.period_s();
    let ms = |ns: i64| ns as f64 * 1e-6;
    if let Some(trace) = &data.controller_trace {
        let mut controller_tau_ca = Series::default();
        for row in trace.iter() {
            let t = row.k as f64 * period_s;
            if let Some(sc) = row.tau_sc_ns {
                data.tau_sc_ms.push(t, ms(sc));
            }
            if let Some(ca) = row.tau_ca_ns {
                controller_tau_ca.push(t, ms(ca));
            }
            if let (Some(sc), Some(ca)) = (row.tau_sc_ns, row.tau_ca_ns) {
                data.round_trip_ms.push(t, ms(sc.saturating_add(ca)));
            }
        }
        if !controller_tau_ca.v.is_empty() {
            data.tau_ca_ms = controller_tau_ca;
            data.tau_ca_source = Some("controller-trace");
        }
    }
    if let Some(trace) = &data.actuator_trace {
        let mut series = Series::default();
        for row in trace.iter() {
            if let Some(ca) = row.tau_ca_ns {
                series.push(row.k as f64 * period_s, ms(ca));
            }
        }
        if !series.v.is_empty() {
            data.tau_ca_ms = series;
            data.tau_ca_source = Some("actuator-trace");
        }
    }
}

/// A node's file that was there but held less than the node meant to write: empty or cut (the
/// node died), or cut short by a write that failed (its stats' `traces-incomplete`).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct MissingData {
    /// The node (`plant`, `sensor`, `controller`, `actuator`, `relay`, `testbed`).
    pub node: String,
    /// The file, relative to the run directory.
    pub file: String,
    /// What was wrong with it, and what the report did.
    pub problem: String,
    /// Whether its whole rows were used (a cut last line) or the file was treated as absent.
    pub rows_used: bool,
}

impl MissingData {
    pub(crate) fn new(file: &str, problem: impl Into<String>, rows_used: bool) -> MissingData {
        let node = if file.starts_with("relays/") {
            "relay"
        } else {
            [
                "plant",
                "sensor",
                "controller",
                "actuator",
                "testbed",
                "network",
            ]
            .into_iter()
            .find(|n| file.starts_with(&format!("{n}-")))
            .unwrap_or("unknown")
        };
        MissingData {
            node: if node == "network" { "testbed" } else { node }.to_owned(),
            file: file.to_owned(),
            problem: problem.into(),
            rows_used,
        }
    }
}
