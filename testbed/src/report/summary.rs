//! `summary.json`: the figures of one run, computed from its traces and stats.
//!
//! Every section is optional except tracking, because a run directory may hold only some
//! nodes' files (a daemon that died, a testbed run without a sensor trace): a figure that
//! cannot be computed is `null`, never a made-up zero. Each delay, lateness and loss figure
//! says where it came from (`source`), because the same name measured at another node or from
//! counters instead of sequence gaps is a different number.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::ReportError;
use super::metrics::{Distribution, ErrorIntegrals};
use super::packets::packets;
pub use super::packets::{Direction, Packets};
use super::run_dir::RunData;
use super::stats::Stats;

/// Version of the summary's layout, bumped when a field changes meaning.
pub const SUMMARY_VERSION: u32 = 1;

/// The summary of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct Summary {
    /// [`SUMMARY_VERSION`].
    pub version: u32,
    /// What run this is.
    pub run: RunInfo,
    /// Tracking error per output, against the plant's true output.
    pub tracking: Vec<OutputTracking>,
    /// The baseline the normalized IAE is relative to, when there is one.
    pub baseline: Option<String>,
    /// Delays per direction, in ms.
    pub delays: Delays,
    /// Packets and losses per direction.
    pub packets: Packets,
    /// What each relay did, per flow and path (daemon runs through netem-relay).
    pub relays: Vec<RelayPath>,
    /// Real-time figures per node (daemon runs; testbed runs have no ticker).
    pub nodes: Vec<NodeTiming>,
    /// Clock-synchronisation error per node, where the run knows it.
    pub clock_sync: Vec<ClockSync>,
    /// Faults: plant end stops, actuator fallbacks.
    pub faults: Faults,
    /// Files of the run directory that were there but empty or cut mid-write (a node killed
    /// before it could flush), or that their node could not write to the end (a full disk:
    /// the node's stats list them in `traces-incomplete`): that node's figures are missing or
    /// cover only part of the run.
    #[serde(default)]
    pub missing_data: Vec<MissingData>,
    /// Present when the run failed: a process died or overran (the launcher's
    /// `processes.json`); `packets` then counts the directions a death touched only while
    /// every process was alive.
    #[serde(default)]
    pub failure: Option<RunFailure>,
    /// The servo's safety layer, when the controller ran one (`[controller.servo.safety]`).
    #[serde(default)]
    pub safety: Option<SafetySummary>,
    /// Plot files written next to the summary.
    pub plots: Vec<String>,
}

pub use super::failure::RunFailure;
pub use super::run_dir::MissingData;

/// Identification of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct RunInfo {
    /// `[run] name`, when the experiment file is there.
    pub name: Option<String>,
    /// The controller's strategy.
    pub strategy: Option<String>,
    /// `[run] seed`.
    pub seed: Option<u64>,
    /// Control period, ms.
    pub period_ms: f64,
    /// First and last evaluated tick.
    pub first_tick: u64,
    /// Last evaluated tick.
    pub last_tick: u64,
    /// Where the reference came from: `controller-trace` or `experiment-file`.
    pub reference_source: String,
    /// Files read from the run directory.
    pub files: Vec<String>,
    /// Whether the run's packets were authenticated (`[nodes] key-file` set), when the
    /// experiment file is there.
    #[serde(default)]
    pub authenticated: Option<bool>,
}

/// Tracking figures of one output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct OutputTracking {
    /// Output index.
    pub output: usize,
    /// Signal name (e.g. `x-position`).
    pub name: String,
    /// Signal unit (e.g. `mm`); IAE is in unit·s, ISE in unit²·s.
    pub unit: String,
    /// IAE, ISE, max and RMS error.
    #[serde(flatten)]
    pub error: ErrorIntegrals,
    /// IAE divided by the baseline run's IAE of the same output.
    pub normalized_iae: Option<f64>,
    /// `Σ (Δu)²` of the controller's input of the same index over the evaluated ticks (thesis
    /// Table 7.8's control energy; input units²), from the controller trace's `u` (the change
    /// between consecutive ticks that sent one); `null` without it.
    #[serde(default)]
    pub control_energy: Option<f64>,
    /// `Σ (y_m − y)²` over the evaluated ticks, the servo's reference model against the
    /// measured output (thesis Table 7.8's tracking error; unit²), from the controller trace's
    /// `ym` and `y`; `null` for a law without a reference model.
    #[serde(default)]
    pub model_error_energy: Option<f64>,
    /// Seconds the servo's supervision spent in each mode over the evaluated ticks, from the
    /// controller trace's `mode`; `null` for a law without supervision.
    #[serde(default)]
    pub time_in_mode: Option<TimeInMode>,
}

/// Seconds in each supervisory mode of the servo (thesis Ch. 7).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct TimeInMode {
    /// ALL-OFF: the servo alone.
    pub all_off: f64,
    /// MRFC in front of the servo.
    pub mrfc: f64,
    /// MRAFC retuning the servo.
    pub mrafc: f64,
}

/// The servo's safety layer over the run (the controller trace's last row).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct SafetySummary {
    /// Gain changes and mode switches refused.
    pub refused: u64,
    /// Fallbacks to the baseline gains.
    pub fallbacks: u64,
    /// Whether a fallback was latched at the end.
    pub latched_at_end: bool,
}

/// Delay distributions in ms.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct Delays {
    /// Sensor to controller: age of the newest sample at each controller tick.
    pub tau_sc_ms: Option<Distribution>,
    /// Controller to actuator: age of the newest plan on arrival, per actuator tick.
    pub tau_ca_ms: Option<Distribution>,
    /// Where `tau_ca` was measured: `actuator-trace` or `controller-trace`.
    pub tau_ca_source: Option<String>,
    /// The controller's round trip: its `tau_sc` plus its newest `tau_ca`, per tick.
    pub round_trip_ms: Option<Distribution>,
    /// True per-packet one-way delays and deliveries by packet kind (testbed runs).
    pub true_one_way: Vec<TrueOneWay>,
}

/// One path of one relay's flow (`relays/<relay>/relay-stats.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct RelayPath {
    /// The relay (its directory name, e.g. `downlink-a`).
    pub relay: String,
    /// The flow (e.g. `downlink`).
    pub flow: String,
    /// `forward-path` or `reverse-path`.
    pub path: String,
    /// Datagrams received from outside.
    pub received: u64,
    /// Datagrams delivered to the destination.
    pub delivered: u64,
    /// Crossings forwarded by the impairment engine.
    pub forwarded: u64,
    /// Crossings dropped by the impairment engine (all causes).
    pub dropped: u64,
    /// Copies added by duplication.
    pub duplicated: u64,
    /// Packets observed out of order on output.
    pub reordered: u64,
    /// Mean delay added per crossing, ms.
    pub mean_delay_ms: Option<f64>,
}

/// Real-time figures of one node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct NodeTiming {
    /// `plant`, `sensor`, `controller` or `actuator`.
    pub node: String,
    /// Ticks run.
    pub ticks: Option<u64>,
    /// Deadline misses: ticks planned after their deadline had passed (the ticker's
    /// overruns); from a trace, ticks at least one period late.
    pub deadline_misses: Option<u64>,
    /// Ticks skipped.
    pub skipped: Option<u64>,
    /// Wake-up lateness, µs (percentiles of the ticker's histogram: within 1.6 %).
    pub lateness_us: Option<Distribution>,
    /// `stats`, `trace`, or `virtual-time` (a testbed run: its tickers are exact, so lateness
    /// is zero by construction, not measured).
    pub source: String,
    /// Compute time per tick, µs (controller).
    pub compute_us: Option<Distribution>,
    /// Packets the node sent.
    pub packets_sent: Option<u64>,
    /// Clock-sync uncertainty bound, µs, if the node reports one.
    pub clock_uncertainty_us: Option<f64>,
}

/// Clock-synchronisation figures of one node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct ClockSync {
    /// Node.
    pub node: String,
    /// `ground-truth` (testbed: estimate minus the true clock at every tick of the node) or
    /// `uncertainty-bound` (the node's own reported bound; the truth is not known).
    pub source: String,
    /// Ticks compared (ground truth).
    pub samples: Option<u64>,
    /// Mean error, µs (ground truth).
    pub mean_error_us: Option<f64>,
    /// RMS error, µs (ground truth).
    pub rms_error_us: Option<f64>,
    /// Largest absolute error, µs (ground truth).
    pub max_abs_error_us: Option<f64>,
    /// The uncertainty bound *now*: of the latest estimate at the end of the run (the
    /// periodic or continuous resync keeps replacing it), grown by its rate bound with the
    /// estimate's age where the node reports that (`uncertainty-now-ns`), µs.
    pub uncertainty_us: Option<f64>,
    /// The latest estimate's bound at its anchor, µs (equal to the bound now for a fresh
    /// estimate).
    #[serde(default)]
    pub uncertainty_at_estimate_us: Option<f64>,
    /// The statistical (2σ) uncertainty of the latest estimate at its anchor, µs, where the
    /// node reports one.
    pub statistical_uncertainty_us: Option<f64>,
    /// The same extrapolated to the end of the run (it grows with the distance from the
    /// anchor, because the rate is uncertain too), µs.
    #[serde(default)]
    pub statistical_uncertainty_now_us: Option<f64>,
    /// The bound of the node's first estimate, before the run started, µs (daemons that
    /// record their initial snapshot as `clock-sync.initial`).
    #[serde(default)]
    pub initial_uncertainty_us: Option<f64>,
    /// Estimates made over the run (the first one included).
    #[serde(default)]
    pub estimates: Option<u64>,
    /// Age of the latest estimate at the end of the run, ms.
    #[serde(default)]
    pub latest_estimate_age_ms: Option<f64>,
    /// Whether the bound met `[clock] max-uncertainty`, where the node says.
    pub meets_required: Option<bool>,
}

/// True one-way delays of one packet kind (testbed ground truth: `network-trace.csv`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct TrueOneWay {
    /// `sensor-sample`, `control-sequence` or `actuator-report`.
    pub kind: String,
    /// `uplink` or `downlink`.
    pub direction: String,
    /// Packets sent into the network.
    pub sent: u64,
    /// Packets delivered.
    pub delivered: u64,
    /// Packets never delivered (lost, or still in flight when the run ended).
    pub undelivered: u64,
    /// `undelivered / sent`, percent.
    pub undelivered_percent: f64,
    /// Delay from send to first delivery, ms.
    pub delay_ms: Option<Distribution>,
}

/// Fault counts.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct Faults {
    /// End-stop contacts per axis (a contact lasting several plant steps counts once).
    pub stroke_limit_contacts: Vec<u64>,
    /// Plant steps in contact per axis.
    pub stroke_limit_steps: Vec<u64>,
    /// Actuator ticks per input source (`fresh-slot`, `hold`, `fallback`, `safe`).
    pub actuator_sources: BTreeMap<String, u64>,
    /// Running actuator ticks that found their slot empty.
    pub actuator_underruns: Option<u64>,
    /// Inputs the actuator applied when their plan arrived (`[actuator] apply =
    /// "on-arrival"`); `None` for a tick-driven actuator. Its ticks then mostly hold (the
    /// one-input plans' slots are past), which `actuator_sources` shows.
    #[serde(default)]
    pub actuator_applied_on_arrival: Option<u64>,
    /// From the arrival of such a plan to the end of its DAQ write, µs (the daemon's
    /// `on-arrival-write`; in the testbed its fixed DAQ round trip).
    #[serde(default)]
    pub on_arrival_write_us: Option<Distribution>,
}

/// Computes the summary of `data`; `baseline`, when given, is the baseline run's tracking.
pub(crate) fn summarize(
    data: &RunData,
    baseline: Option<(&Path, &[OutputTracking])>,
) -> Result<Summary, ReportError> {
    let period_s = data.period_s();
    let mut tracking = Vec::new();
    for i in 0..data.p() {
        // A NaN reference marks a tick at which the output is not tracked (e.g. the hinf
        // strategy's velocity); an output never tracked has no tracking figures.
        let errors: Vec<f64> = data.y_at_ticks[i]
            .iter()
            .zip(&data.reference[i])
            .filter(|(_, r)| !r.is_nan())
            .map(|(y, r)| y - r)
            .collect();
        if errors.is_empty() && !data.reference[i].is_empty() {
            continue;
        }
        let error = ErrorIntegrals::of(&errors, period_s);
        let normalized_iae = baseline
            .and_then(|(_, b)| b.iter().find(|t| t.output == i))
            .map(|b| error.iae / b.error.iae);
        let energies = supervision_energies(data, i);
        tracking.push(OutputTracking {
            output: i,
            name: data.outputs[i].name.clone(),
            unit: data.outputs[i].unit.clone(),
            error,
            normalized_iae,
            control_energy: energies.control,
            model_error_energy: energies.model_error,
            time_in_mode: energies.time_in_mode,
        });
    }
    let strategy = data
        .experiment
        .as_ref()
        .map(|e| e.controller.strategy.to_string())
        .or_else(|| {
            data.controller_stats
                .as_ref()
                .and_then(|s| s.str(&["strategy"]).map(str::to_owned))
        });
    let run = RunInfo {
        name: data.experiment.as_ref().map(|e| e.run.name.clone()),
        strategy,
        seed: data.experiment.as_ref().map(|e| e.run.seed),
        period_ms: data.period_ns as f64 * 1e-6,
        first_tick: data.eval_k.first().copied().unwrap_or(0),
        last_tick: data.eval_k.last().copied().unwrap_or(0),
        reference_source: data.reference_source.name().to_owned(),
        files: data.files_read.clone(),
        authenticated: data.experiment.as_ref().map(|e| e.nodes.key_file.is_some()),
    };
    let delays = Delays {
        tau_sc_ms: Distribution::of(data.tau_sc_ms.v.iter().copied()),
        tau_ca_ms: Distribution::of(data.tau_ca_ms.v.iter().copied()),
        tau_ca_source: data.tau_ca_source.map(str::to_owned),
        round_trip_ms: Distribution::of(data.round_trip_ms.v.iter().copied()),
        true_one_way: true_one_way(data),
    };
    // A failed run: the losses a death made up are counted while every process was alive.
    let (failure, failed_run_packets) = super::failure::assess(data)?;
    Ok(Summary {
        version: SUMMARY_VERSION,
        run,
        tracking,
        baseline: baseline.map(|(dir, _)| dir.display().to_string()),
        delays,
        packets: failed_run_packets.unwrap_or_else(|| packets(data)),
        relays: relays(data),
        nodes: nodes(data),
        clock_sync: clock_sync(data),
        faults: faults(data),
        missing_data: data.missing_data.clone(),
        failure,
        safety: safety(data),
        plots: Vec::new(),
    })
}

/// Thesis Table 7.8's two energies and the time per mode of output `i`.
#[derive(Default)]
struct Energies {
    control: Option<f64>,
    model_error: Option<f64>,
    time_in_mode: Option<TimeInMode>,
}

/// The controller trace's rows within the evaluated ticks.
fn evaluated_rows(data: &RunData) -> impl Iterator<Item = &controller_node::record::TickRow> + '_ {
    let first = data.eval_k.first().copied().unwrap_or(0);
    let last = data.eval_k.last().copied().unwrap_or(0);
    data.controller_trace
        .iter()
        .flat_map(|t| t.iter())
        .filter(move |row| (first..=last).contains(&row.k))
}

fn supervision_energies(data: &RunData, i: usize) -> Energies {
    if data.controller_trace.is_none() || data.eval_k.is_empty() {
        return Energies::default();
    }
    let period_s = data.period_s();
    let cell = |v: &[Option<f64>]| v.get(i).copied().flatten();
    let (mut control, mut sent, mut previous) = (0.0, false, None::<f64>);
    let (mut model_error, mut modelled) = (0.0, false);
    let (mut modes, mut moded) = (TimeInMode::default(), false);
    for row in evaluated_rows(data) {
        if let Some(u) = cell(&row.u) {
            if let Some(p) = previous {
                control += (u - p).powi(2);
            }
            previous = Some(u);
            sent = true;
        }
        if let (Some(ym), Some(y)) = (cell(&row.ym), cell(&row.y)) {
            model_error += (ym - y).powi(2);
            modelled = true;
        }
        if let Some(mode) = cell(&row.mode) {
            moded = true;
            match mode.round() as i64 {
                0 => modes.all_off += period_s,
                1 => modes.mrfc += period_s,
                _ => modes.mrafc += period_s,
            }
        }
    }
    Energies {
        control: sent.then_some(control),
        model_error: modelled.then_some(model_error),
        time_in_mode: moded.then_some(modes),
    }
}

fn safety(data: &RunData) -> Option<SafetySummary> {
    let last = data
        .controller_trace
        .as_ref()?
        .iter()
        .rev()
        .find(|row| row.safety_refused.is_some())?;
    // Only a servo with a safety layer can refuse or fall back; without one both stay 0.
    let with_layer = data
        .experiment
        .as_ref()
        .is_none_or(|e| e.controller.servo.safety.is_some());
    with_layer.then(|| SafetySummary {
        refused: last.safety_refused.unwrap_or(0),
        fallbacks: last.safety_fallbacks.unwrap_or(0),
        latched_at_end: last.safety_latched == Some(1),
    })
}

fn relays(data: &RunData) -> Vec<RelayPath> {
    let mut out = Vec::new();
    for (relay, stats) in &data.relay_stats {
        let Some(flows) = stats.get(&["flows"]).and_then(|f| f.as_array()) else {
            continue;
        };
        for flow in flows {
            let name = flow.get("name").and_then(|n| n.as_str()).unwrap_or("");
            for path in ["forward-path", "reverse-path"] {
                let Some(p) = flow.get(path) else { continue };
                let n = |keys: &[&str]| {
                    keys.iter()
                        .try_fold(p, |v, k| v.get(k))
                        .and_then(|v| v.as_u64())
                        .unwrap_or(0)
                };
                let engine_arrivals = n(&["engine", "arrivals"]);
                if n(&["received"]) == 0 && engine_arrivals == 0 {
                    continue;
                }
                let dropped = p
                    .get("engine")
                    .and_then(|e| e.get("dropped"))
                    .and_then(|d| d.as_object())
                    .map_or(0, |d| d.values().filter_map(|v| v.as_u64()).sum());
                out.push(RelayPath {
                    relay: relay.clone(),
                    flow: name.to_owned(),
                    path: path.to_owned(),
                    received: n(&["received"]),
                    delivered: n(&["delivered"]),
                    forwarded: n(&["engine", "forwarded"]),
                    dropped,
                    duplicated: n(&["engine", "duplicated"]),
                    reordered: n(&["engine", "reordered-on-output"]),
                    mean_delay_ms: p
                        .get("engine")
                        .and_then(|e| e.get("delay"))
                        .and_then(|d| d.get("mean-ns"))
                        .and_then(|v| v.as_f64())
                        .map(|ns| ns * 1e-6),
                });
            }
        }
    }
    out
}

/// A `LatenessSummary` (ns) from a stats file as a distribution in µs.
fn lateness_summary(stats: &Stats, path: &[&str]) -> Option<Distribution> {
    let field = |name: &str| {
        let mut p = path.to_vec();
        p.push(name);
        stats.f64(&p)
    };
    let count = field("count")? as usize;
    if count == 0 {
        return None;
    }
    Some(
        Distribution {
            count,
            mean: field("mean-ns")?,
            min: field("min-ns")?,
            p50: field("p50-ns")?,
            p99: field("p99-ns")?,
            max: field("max-ns")?,
        }
        .scaled(1e-3),
    )
}

fn clock_uncertainty_us(stats: &Stats) -> Option<f64> {
    [
        &["clock-sync", "uncertainty-now-ns"][..],
        &["clock-sync", "uncertainty-ns"][..],
        &["clock", "uncertainty-ns"][..],
        &["time-base", "uncertainty-ns"][..],
    ]
    .iter()
    .find_map(|p| stats.f64(p))
    .map(|ns| ns * 1e-3)
}

fn nodes(data: &RunData) -> Vec<NodeTiming> {
    let period_ns = data.period_ns;
    let mut out = Vec::new();
    // A traced node's wake-up lateness per tick, from its trace.
    let nodes = [
        ("plant", data.plant_stats.as_ref(), None),
        (
            "sensor",
            data.sensor_stats.as_ref(),
            data.sensor_trace
                .as_ref()
                .map(|t| t.iter().map(|row| row.lateness_ns).collect::<Vec<_>>()),
        ),
        (
            "controller",
            data.controller_stats.as_ref(),
            data.controller_trace
                .as_ref()
                .map(|t| t.iter().map(|row| row.lateness_ns).collect::<Vec<_>>()),
        ),
        (
            "actuator",
            data.actuator_stats.as_ref(),
            data.actuator_trace
                .as_ref()
                .map(|t| t.iter().map(|row| row.lateness_ns).collect::<Vec<_>>()),
        ),
    ];
    for (node, stats, trace_lateness) in nodes {
        let compute_us = if node == "controller" {
            data.controller_trace
                .as_ref()
                .and_then(|t| {
                    Distribution::of(
                        t.iter()
                            .filter_map(|row| row.compute_ns)
                            .map(|ns| ns as f64),
                    )
                })
                .map(|d| d.scaled(1e-3))
                .or_else(|| stats.and_then(|s| lateness_summary(s, &["compute"])))
        } else {
            None
        };
        let timing = match (stats, trace_lateness) {
            (Some(s), _) if s.get(&["ticker"]).is_some() => Some(NodeTiming {
                node: node.to_owned(),
                ticks: s.u64(&["ticker", "ticks"]),
                deadline_misses: s.u64(&["ticker", "overruns"]),
                skipped: s.u64(&["ticker", "skipped"]),
                lateness_us: lateness_summary(s, &["ticker", "lateness"]),
                source: "stats".into(),
                compute_us,
                packets_sent: s.u64(&["send", "sent"]),
                clock_uncertainty_us: clock_uncertainty_us(s),
            }),
            (_, Some(present)) => Some(NodeTiming {
                node: node.to_owned(),
                ticks: Some(present.len() as u64),
                deadline_misses: Some(present.iter().filter(|l| **l >= period_ns).count() as u64),
                skipped: None,
                lateness_us: Distribution::of(present.iter().map(|ns| *ns as f64))
                    .map(|d| d.scaled(1e-3)),
                source: "trace".into(),
                compute_us,
                packets_sent: stats.and_then(|s| s.u64(&["send", "sent"])),
                clock_uncertainty_us: stats.and_then(clock_uncertainty_us),
            }),
            (Some(s), _) => Some(NodeTiming {
                node: node.to_owned(),
                ticks: None,
                deadline_misses: None,
                skipped: None,
                lateness_us: None,
                source: "stats".into(),
                compute_us,
                packets_sent: s.u64(&["send", "sent"]),
                clock_uncertainty_us: clock_uncertainty_us(s),
            }),
            _ => None,
        };
        out.extend(timing);
    }
    if data.testbed_stats.is_some() {
        for n in &mut out {
            n.source = "virtual-time".into();
        }
    }
    out
}

fn clock_sync(data: &RunData) -> Vec<ClockSync> {
    let mut out = Vec::new();
    // The testbed knows every node's true clock.
    if let Some(clocks) = data
        .testbed_stats
        .as_ref()
        .and_then(|s| s.get(&["clocks"]))
        .and_then(|c| c.as_object())
    {
        for (node, report) in clocks {
            let field = |path: &[&str]| {
                path.iter()
                    .try_fold(report, |v, k| v.get(k))
                    .and_then(|v| v.as_f64())
            };
            out.push(ClockSync {
                node: node.clone(),
                source: "ground-truth".into(),
                samples: field(&["error-at-ticks", "count"]).map(|c| c as u64),
                mean_error_us: field(&["error-at-ticks", "mean-ns"]).map(|ns| ns * 1e-3),
                rms_error_us: field(&["error-at-ticks", "rms-ns"]).map(|ns| ns * 1e-3),
                max_abs_error_us: field(&["error-at-ticks", "max-abs-ns"]).map(|ns| ns * 1e-3),
                uncertainty_us: field(&["uncertainty-now-ns"])
                    .or_else(|| field(&["uncertainty-ns"]))
                    .map(|ns| ns * 1e-3),
                uncertainty_at_estimate_us: field(&["uncertainty-ns"]).map(|ns| ns * 1e-3),
                statistical_uncertainty_us: field(&["statistical-uncertainty-ns"])
                    .map(|ns| ns * 1e-3),
                statistical_uncertainty_now_us: None,
                initial_uncertainty_us: field(&["initial-uncertainty-ns"]).map(|ns| ns * 1e-3),
                estimates: report.get("estimates").and_then(|v| v.as_u64()),
                latest_estimate_age_ms: None,
                meets_required: report
                    .get("meets-required-uncertainty")
                    .and_then(|v| v.as_bool()),
            });
        }
        return out;
    }
    for (node, stats) in [
        ("sensor", &data.sensor_stats),
        ("controller", &data.controller_stats),
        ("actuator", &data.actuator_stats),
        ("plant", &data.plant_stats),
    ] {
        let Some(stats) = stats.as_ref() else {
            continue;
        };
        let Some(us) = clock_uncertainty_us(stats) else {
            continue;
        };
        let sync = |key: &str| stats.f64(&["clock-sync", key]);
        out.push(ClockSync {
            node: node.to_owned(),
            source: "uncertainty-bound".into(),
            samples: None,
            mean_error_us: None,
            rms_error_us: None,
            max_abs_error_us: None,
            uncertainty_us: Some(us),
            uncertainty_at_estimate_us: sync("uncertainty-ns").map(|ns| ns * 1e-3),
            statistical_uncertainty_us: sync("statistical-uncertainty-ns").map(|ns| ns * 1e-3),
            statistical_uncertainty_now_us: sync("statistical-uncertainty-now-ns")
                .map(|ns| ns * 1e-3),
            // The reference node's clock is reference time from the start: its bound is
            // zero throughout, with or without an initial snapshot.
            initial_uncertainty_us: stats
                .f64(&["clock-sync", "initial", "uncertainty-ns"])
                .map(|ns| ns * 1e-3)
                .or_else(|| {
                    (stats.str(&["clock-sync", "source"]) == Some("reference")).then_some(us)
                }),
            estimates: stats.u64(&["clock-sync", "estimates"]),
            latest_estimate_age_ms: sync("since-estimate-ms"),
            meets_required: stats
                .get(&["clock-sync", "meets-required-uncertainty"])
                .and_then(|v| v.as_bool()),
        });
    }
    out
}

fn true_one_way(data: &RunData) -> Vec<TrueOneWay> {
    let Some(t) = &data.network_trace else {
        return Vec::new();
    };
    let mut out: Vec<(TrueOneWay, Vec<f64>)> = Vec::new();
    for row in t.iter() {
        let entry = match out.iter_mut().position(|(w, _)| w.kind == row.kind) {
            Some(i) => &mut out[i],
            None => {
                out.push((
                    TrueOneWay {
                        kind: row.kind.to_string(),
                        direction: row.direction.to_string(),
                        sent: 0,
                        delivered: 0,
                        undelivered: 0,
                        undelivered_percent: 0.0,
                        delay_ms: None,
                    },
                    Vec::new(),
                ));
                let last = out.len() - 1;
                &mut out[last]
            }
        };
        entry.0.sent += 1;
        match row.delivered_ns {
            Some(d) => {
                entry.0.delivered += 1;
                entry.1.push((d - row.sent_ns) as f64 * 1e-6);
            }
            None => entry.0.undelivered += 1,
        }
    }
    out.into_iter()
        .map(|(mut w, delays)| {
            w.undelivered_percent = 100.0 * w.undelivered as f64 / w.sent.max(1) as f64;
            w.delay_ms = Distribution::of(delays);
            w
        })
        .collect()
}

fn faults(data: &RunData) -> Faults {
    let mut actuator_sources = BTreeMap::new();
    for row in data.actuator_trace.iter().flat_map(|t| t.iter()) {
        *actuator_sources.entry(row.source.to_string()).or_insert(0) += 1;
    }
    Faults {
        stroke_limit_contacts: data.stroke_limit_contacts.clone(),
        stroke_limit_steps: data.stroke_limit_rows.clone(),
        actuator_sources,
        actuator_underruns: data
            .actuator_stats
            .as_ref()
            .and_then(|s| s.u64(&["core", "underruns"])),
        actuator_applied_on_arrival: data
            .actuator_stats
            .as_ref()
            .and_then(|s| s.u64(&["core", "applied-on-arrival"]))
            .filter(|&n| n > 0),
        on_arrival_write_us: data
            .actuator_stats
            .as_ref()
            .and_then(|s| lateness_summary(s, &["on-arrival-write"])),
    }
}
