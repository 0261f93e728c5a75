//! Run reports: `summary.json` and plots from a run directory, for runs of the virtual-time
//! testbed and of the real daemons alike.
//!
//! Evaluation never depends on what the nodes believe: tracking error is the plant's true
//! output (its ground-truth trace) minus the reference, at every tick `epoch + k h`. Delays,
//! losses and real-time figures come from the nodes' own traces and stats, each labelled with
//! where it was measured. See [`run_dir`] for the files read, [`Summary`] for what is written.
//!
//! ```no_run
//! let summary = ncs_testbed::report::build(std::path::Path::new("runs/default-1"))?;
//! println!("{}", ncs_testbed::report::text(&summary));
//! # Ok::<(), ncs_testbed::report::ReportError>(())
//! ```

mod csv;
mod error;
mod failure;
mod launcher;
mod metrics;
mod packets;
pub mod plot;
mod run_dir;
mod run_figure;
mod stats;
mod summary;
mod supervision_figure;
pub mod sweep;
mod text;

use std::path::{Path, PathBuf};

pub use error::ReportError;
pub use failure::{FailedProcess, IN_FLIGHT_TICKS, RunFailure};
pub use metrics::{Distribution, ErrorIntegrals};
pub use run_dir::files;
pub use run_figure::RUN_FIGURE;
pub use summary::{
    ClockSync, Delays, Direction, Faults, MissingData, NodeTiming, OutputTracking, Packets,
    RelayPath, RunInfo, SUMMARY_VERSION, Summary, TrueOneWay,
};
pub use supervision_figure::SUPERVISION_FIGURE;
pub use text::text;

/// What [`build_with`] does besides the summary.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReportOptions {
    /// The run directory of the local (non-networked) baseline for the normalized IAE. When
    /// `None`, `<run>/baseline/` is used if it exists.
    pub baseline: Option<PathBuf>,
    /// Skip the plots (sweeps plot their own figure; a run's plots cost about as much as
    /// the run itself).
    pub skip_plots: bool,
}

/// Builds `summary.json` and the plots of `run_dir` (baseline from `<run>/baseline/` if it
/// exists). Returns the summary written.
pub fn build(run_dir: &Path) -> Result<Summary, ReportError> {
    build_with(run_dir, &ReportOptions::default())
}

/// [`build`] with options.
pub fn build_with(run_dir: &Path, options: &ReportOptions) -> Result<Summary, ReportError> {
    let data = run_dir::load(run_dir)?;
    let baseline_dir = match &options.baseline {
        Some(dir) => Some(dir.clone()),
        None => Some(run_dir.join(files::BASELINE_DIR)).filter(|d| d.is_dir()),
    };
    let (base_data, baseline) = match &baseline_dir {
        Some(dir) => {
            let base = run_dir::load(dir)?;
            let tracking = summary::summarize(&base, None)?.tracking;
            (Some(base), Some(tracking))
        }
        None => (None, None),
    };
    let mut summary = summary::summarize(&data, baseline_dir.as_deref().zip(baseline.as_deref()))?;
    if !options.skip_plots {
        let title = figure_title(&summary, run_dir);
        summary.plots =
            run_figure::run_figure(&data, base_data.as_ref(), &title).write(run_dir, RUN_FIGURE)?;
        if let Some(figure) = supervision_figure::supervision_figure(&data, &title) {
            summary
                .plots
                .extend(figure.write(run_dir, supervision_figure::SUPERVISION_FIGURE)?);
        }
    }
    let path = run_dir.join(files::SUMMARY);
    let json = serde_json::to_string_pretty(&summary).map_err(|e| ReportError::write(&path, e))?;
    std::fs::write(&path, json + "\n").map_err(|e| ReportError::write(&path, e))?;
    Ok(summary)
}

/// The tracking error at every evaluated tick of a run directory (the plant's true output at
/// `epoch + k h` minus the reference `r(k)`, as [`build`] evaluates it), for comparisons over
/// chosen ticks: the engines' agreement test leaves out the ticks a scheduling stall of the
/// real daemons disturbed, in both engines alike.
#[derive(Debug, Clone, PartialEq)]
pub struct TickErrors {
    /// The control period, s.
    pub period_s: f64,
    /// The evaluated ticks, ascending.
    pub k: Vec<u64>,
    /// Per output, the error at each tick of `k`.
    pub errors: Vec<Vec<f64>>,
}

impl TickErrors {
    /// IAE summed over the outputs, over the ticks `keep` accepts: `Σ_i Σ_k |e_i(k)| h`.
    pub fn iae_where(&self, keep: impl Fn(u64) -> bool) -> f64 {
        self.errors
            .iter()
            .map(|e| {
                let kept: Vec<f64> = self
                    .k
                    .iter()
                    .zip(e)
                    .filter(|(k, _)| keep(**k))
                    .map(|(_, e)| *e)
                    .collect();
                ErrorIntegrals::of(&kept, self.period_s).iae
            })
            .sum()
    }
}

/// The [`TickErrors`] of `run_dir`.
pub fn tick_errors(run_dir: &Path) -> Result<TickErrors, ReportError> {
    let data = run_dir::load(run_dir)?;
    let errors = data
        .y_at_ticks
        .iter()
        .zip(&data.reference)
        .map(|(y, r)| y.iter().zip(r).map(|(y, r)| y - r).collect())
        .collect();
    Ok(TickErrors {
        period_s: data.period_s(),
        k: data.eval_k.clone(),
        errors,
    })
}

/// Reads a `summary.json` written by [`build`].
pub fn read_summary(path: &Path) -> Result<Summary, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|source| ReportError::Read {
        file: path.to_owned(),
        source,
    })?;
    serde_json::from_str(&text)
        .map_err(|e| ReportError::malformed(path, e.line(), format!("not a summary: {e}")))
}

fn figure_title(summary: &Summary, run_dir: &Path) -> String {
    let name = summary.run.name.clone().unwrap_or_else(|| {
        run_dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    });
    let mut title = name;
    if let Some(s) = &summary.run.strategy {
        title.push_str(&format!(" — {s}"));
    }
    if let Some(seed) = summary.run.seed {
        title.push_str(&format!(", seed {seed}"));
    }
    if let Some(t) = worst_output(summary) {
        title.push_str(&format!(
            "   (worst output {}: max |e| {:.3} {}, IAE {:.3} {}·s)",
            t.name, t.error.max_abs_error, t.unit, t.error.iae, t.unit
        ));
    }
    title
}

/// The output with the largest max |error| (the first of equals); NaN counts as the worst.
fn worst_output(summary: &Summary) -> Option<&OutputTracking> {
    let key = |t: &OutputTracking| {
        let e = t.error.max_abs_error;
        if e.is_nan() { f64::INFINITY } else { e }
    };
    summary
        .tracking
        .iter()
        .reduce(|worst, t| if key(t) > key(worst) { t } else { worst })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ncs_experiment::{Experiment, Override};

    /// A real run directory: `configs/faults.toml` for 1.5 s in virtual time, removed when
    /// the returned `TempDir` drops.
    fn testbed_run(name: &str) -> tempfile::TempDir {
        let dir = tempfile::Builder::new()
            .prefix(&format!("report-killed-{name}-"))
            .tempdir()
            .unwrap();
        let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/faults.toml");
        let overrides = [Override::parse("run.duration=1500ms").unwrap()];
        let exp = Experiment::load_with_overrides(config, &overrides).unwrap();
        crate::engine::run(&exp, dir.path()).unwrap();
        dir
    }

    /// Cuts `file` in the middle of its last line, as a writer killed mid-`write(2)` leaves it.
    fn cut_last_line(file: &Path) {
        let text = std::fs::read_to_string(file).unwrap();
        let body = text.trim_end_matches('\n');
        let last_start = body.rfind('\n').unwrap() + 1;
        let cut = last_start + (body.len() - last_start) / 2;
        std::fs::write(file, &text[..cut]).unwrap();
    }

    #[test]
    fn the_figure_is_titled_with_the_worst_output() {
        let run = testbed_run("title");
        let options = ReportOptions {
            baseline: None,
            skip_plots: true,
        };
        let mut summary = build_with(run.path(), &options).unwrap();
        assert!(summary.tracking.len() >= 2, "{:?}", summary.tracking);
        summary.tracking[0].error.max_abs_error = 0.870;
        summary.tracking[1].error.max_abs_error = 10.7;
        let title = figure_title(&summary, run.path());
        let second = &summary.tracking[1];
        assert!(
            title.contains(&format!(
                "worst output {}: max |e| 10.700 {}",
                second.name, second.unit
            )),
            "{title}"
        );
        summary.tracking[0].error.max_abs_error = 11.0;
        let title = figure_title(&summary, run.path());
        assert!(title.contains("max |e| 11.000"), "{title}");
    }

    #[test]
    fn empty_and_cut_traces_are_missing_data_and_the_report_is_made_from_the_rest() {
        let run = testbed_run("traces");
        let dir = run.path().to_path_buf();
        let whole = build_with(
            &dir,
            &ReportOptions {
                baseline: None,
                skip_plots: true,
            },
        )
        .unwrap();
        assert!(whole.missing_data.is_empty(), "{:?}", whole.missing_data);
        let ticks = tick_errors(&dir).unwrap();
        let iae: f64 = whole.tracking.iter().map(|t| t.error.iae).sum();
        assert!((ticks.iae_where(|_| true) - iae).abs() <= 1e-9 * iae.max(1.0));
        let first_half = ticks.iae_where(|k| k < 75);
        assert!(
            first_half > 0.0 && first_half < iae,
            "{first_half} of {iae}"
        );
        let actuator_ticks = whole.faults.actuator_sources.values().sum::<u64>();

        // A sensor killed before its first flush, an actuator killed mid-write.
        std::fs::write(dir.join(files::SENSOR_TRACE), "").unwrap();
        cut_last_line(&dir.join(files::ACTUATOR_TRACE));
        let options = ReportOptions {
            baseline: None,
            skip_plots: true,
        };
        let s = build_with(&dir, &options).unwrap();
        let by_node = |node: &str| s.missing_data.iter().find(|m| m.node == node).cloned();
        let sensor = by_node("sensor").unwrap();
        assert_eq!(sensor.file, files::SENSOR_TRACE);
        assert!(
            !sensor.rows_used && sensor.problem.starts_with("empty"),
            "{sensor:?}"
        );
        let actuator = by_node("actuator").unwrap();
        assert!(
            actuator.rows_used && actuator.problem.contains("cut mid-write"),
            "{actuator:?}"
        );
        // The actuator's whole rows are all there, the cut one is not.
        assert_eq!(
            s.faults.actuator_sources.values().sum::<u64>(),
            actuator_ticks - 1
        );
        // The rest of the report is the same run's.
        assert_eq!(s.tracking, whole.tracking);
        assert_eq!(s.delays.tau_sc_ms, whole.delays.tau_sc_ms);
        let printed = text(&s);
        assert!(printed.contains("MISSING DATA sensor"), "{printed}");
        assert!(printed.contains("MISSING DATA actuator"), "{printed}");
        // On disk too.
        let written = read_summary(&dir.join(files::SUMMARY)).unwrap();
        assert_eq!(written.missing_data, s.missing_data);

        // The controller killed before its first flush: the reference comes from the
        // experiment file instead, and tracking is still evaluated.
        std::fs::write(dir.join(files::CONTROLLER_TRACE), "k,now_ns\n").unwrap();
        let s = build_with(&dir, &options).unwrap();
        assert_eq!(s.run.reference_source, "experiment-file");
        assert!(s.tracking.iter().all(|t| t.error.iae.is_finite()));
        let controller = s
            .missing_data
            .iter()
            .find(|m| m.node == "controller")
            .unwrap();
        assert!(
            controller
                .problem
                .starts_with("a header and no complete row"),
            "{controller:?}"
        );

        // Without the plant's ground truth there is nothing to evaluate: an error that says why.
        std::fs::write(dir.join(files::PLANT_TRACE), "k,t_ns,y_tr").unwrap();
        let e = build_with(&dir, &options).unwrap_err().to_string();
        assert!(e.contains("plant-trace.csv: empty"), "{e}");
    }

    /// Keeps the rows of `file` (a trace with a `k` column) with `k` below `below`, as a node
    /// killed at that tick leaves it.
    fn cut_at_tick(file: &Path, below: u64) {
        let trace = std::fs::read_to_string(file).unwrap();
        let mut lines = trace.lines();
        let header = lines.next().unwrap();
        let k_col = header.split(',').position(|c| c == "k").unwrap();
        let kept: Vec<&str> = lines
            .filter(|l| l.split(',').nth(k_col).unwrap().parse::<u64>().unwrap() < below)
            .collect();
        std::fs::write(file, format!("{header}\n{}\n", kept.join("\n"))).unwrap();
    }

    fn launcher_record(dir: &Path, same_clock: bool, dead: &str, seen_gone_ns: i64) {
        std::fs::write(
            dir.join(files::PROCESSES),
            format!(
                r#"{{"version": 1, "launcher": "run-local", "monotonic-is-reference-time": {same_clock},
                    "failed": true, "failure": "{dead} exited with code 137",
                    "processes": [
                      {{"name": "plant", "pid": 10, "ended": "stopped", "exit-code": 0}},
                      {{"name": "{dead}", "pid": 11, "ended": "died", "exit-code": 137,
                       "signal": "SIGKILL", "ended-at-monotonic-ns": {seen_gone_ns}}}]}}"#
            ),
        )
        .unwrap();
    }

    #[test]
    fn a_run_in_which_a_node_died_is_failed_and_the_losses_its_death_made_up_are_not_counted() {
        let run = testbed_run("failure");
        let dir = run.path().to_path_buf();
        let options = ReportOptions {
            baseline: None,
            skip_plots: true,
        };
        let whole = build_with(&dir, &options).unwrap();
        assert!(whole.failure.is_none());
        // The actuator killed at about 1 s: its trace ends at k 99 and it left no stats. Without
        // the launcher's record the report cannot know: the controller's plans after the death
        // count as lost.
        cut_at_tick(&dir.join(files::ACTUATOR_TRACE), 100);
        std::fs::remove_file(dir.join(files::ACTUATOR_STATS)).unwrap();
        let unknowing = build_with(&dir, &options).unwrap();
        let ca = unknowing.packets.controller_to_actuator.clone().unwrap();
        assert!(ca.loss_percent > 25.0, "{ca:?}");

        // With it (the launcher on another clock: its time is not on the traces' time line).
        launcher_record(&dir, false, "actuator", 5);
        let s = build_with(&dir, &options).unwrap();
        let failure = s.failure.clone().unwrap();
        assert_eq!(
            failure.reason.as_deref(),
            Some("actuator exited with code 137")
        );
        assert_eq!(failure.processes.len(), 1, "{failure:?}");
        let dead = &failure.processes[0];
        assert_eq!(
            (dead.name.as_str(), dead.exit_code, dead.signal.as_deref()),
            ("actuator", Some(137), Some("SIGKILL"))
        );
        assert_eq!(dead.seen_gone_at_s, None);
        let ends = dead.trace_ends_at_s.unwrap();
        assert!((0.98..1.0).contains(&ends), "{ends}");
        assert_eq!(failure.all_alive_until_s, Some(ends));
        // The plans to the dead actuator: over ticks 0-89 only, from the step numbers.
        assert_eq!(failure.losses_until_tick, Some(89));
        let ca = s.packets.controller_to_actuator.clone().unwrap();
        assert_eq!(ca.source, "sequence-gaps");
        assert!((85..=90).contains(&ca.sent), "{ca:?}");
        assert!(ca.loss_percent < 10.0, "{ca:?}");
        // Its reports (the sender died) and the samples (nobody on their way died): counters.
        assert_eq!(
            s.packets.sensor_to_controller,
            whole.packets.sensor_to_controller
        );
        assert!(s.packets.actuator_to_controller.is_none());
        // Tracking is still the whole run's.
        assert_eq!(s.tracking, whole.tracking);
        let printed = text(&s);
        assert!(
            printed.contains("FAILED: actuator died (killed by SIGKILL; its trace ends at 0.99 s)"),
            "{printed}"
        );
        assert!(
            printed.contains("controller-to-actuator counted over ticks 0-89"),
            "{printed}"
        );
        let written = read_summary(&dir.join(files::SUMMARY)).unwrap();
        assert_eq!(written.failure, s.failure);

        // With the launcher's clock as reference time the earlier of its time and the trace's
        // end counts: 5 ns of CLOCK_MONOTONIC, long before the epoch: no tick had every
        // process alive, so nothing is counted for the direction the death touched.
        launcher_record(&dir, true, "actuator", 5);
        let s = build_with(&dir, &options).unwrap();
        let failure = s.failure.unwrap();
        assert!(failure.processes[0].seen_gone_at_s.unwrap() < 0.0);
        assert_eq!(failure.losses_until_tick, None);
        assert!(failure.losses.contains("none"), "{}", failure.losses);
        assert!(s.packets.controller_to_actuator.is_none());

        // A sensor that died: the direction from it keeps its counters (the controller's count
        // is exact, nothing was sent after the death); nothing is restricted.
        launcher_record(&dir, false, "sensor", 5);
        let s = build_with(&dir, &options).unwrap();
        let failure = s.failure.unwrap();
        assert_eq!(failure.losses_until_tick, None);
        assert!(
            failure.losses.contains("from the counters"),
            "{}",
            failure.losses
        );
        assert_eq!(s.packets, unknowing.packets);

        // A record that says nothing failed changes nothing; a malformed one is noted.
        std::fs::write(
            dir.join(files::PROCESSES),
            r#"{"failed": false, "processes": []}"#,
        )
        .unwrap();
        assert!(build_with(&dir, &options).unwrap().failure.is_none());
        std::fs::write(dir.join(files::PROCESSES), "{").unwrap();
        let s = build_with(&dir, &options).unwrap();
        assert!(s.failure.is_none());
        assert!(
            s.missing_data.iter().any(|m| m.file == files::PROCESSES),
            "{:?}",
            s.missing_data
        );
    }

    #[test]
    fn a_trace_on_a_full_disk_is_missing_data_named_by_its_nodes_stats() {
        // Every write to /dev/full fails with ENOSPC, as on a full disk.
        let full = Path::new("/dev/full");
        if !full.exists() {
            eprintln!("no /dev/full: skipped");
            return;
        }
        let dir = tempfile::Builder::new()
            .prefix("report-full-disk-")
            .tempdir()
            .unwrap();
        let trace = dir.path().join(files::SENSOR_TRACE);
        std::os::unix::fs::symlink(full, &trace).unwrap();
        let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/faults.toml");
        let overrides = [Override::parse("run.duration=1500ms").unwrap()];
        let exp = Experiment::load_with_overrides(config, &overrides).unwrap();
        // The run goes on to its end.
        crate::engine::run(&exp, dir.path()).unwrap();
        let stats = std::fs::read_to_string(dir.path().join(files::SENSOR_STATS)).unwrap();
        let stats: serde_json::Value = serde_json::from_str(&stats).unwrap();
        let listed = &stats["traces-incomplete"][0];
        assert_eq!(listed["file"], files::SENSOR_TRACE, "{stats}");
        assert_eq!(listed["rows-written"], 0);
        assert_eq!(listed["rows-lost"], 150, "one row per control step");
        // What a full disk leaves: nothing (reading /dev/full would never end).
        std::fs::remove_file(&trace).unwrap();
        std::fs::write(&trace, "").unwrap();
        let options = ReportOptions {
            baseline: None,
            skip_plots: true,
        };
        let s = build_with(dir.path(), &options).unwrap();
        let sensor = s
            .missing_data
            .iter()
            .find(|m| m.file == files::SENSOR_TRACE)
            .unwrap();
        assert_eq!(sensor.node, "sensor");
        assert!(
            sensor
                .problem
                .starts_with("incomplete: its node wrote 0 rows, then could not write it (")
                && sensor.problem.contains("os error 28")
                && sensor.problem.contains("150 rows lost; empty"),
            "{sensor:?}"
        );
        assert_eq!(s.missing_data.len(), 1, "{:?}", s.missing_data);
        assert!(text(&s).contains("MISSING DATA sensor     sensor-trace.csv: incomplete"));
    }

    #[test]
    fn clock_uncertainty_now_and_initial_from_a_daemons_stats() {
        let run = testbed_run("clock");
        let dir = run.path().to_path_buf();
        // As a daemon run: no testbed ground truth, the node's own snapshot at the end of the
        // run with its first one (before the Start) inside.
        std::fs::remove_file(dir.join(files::TESTBED_STATS)).unwrap();
        std::fs::write(
            dir.join(files::CONTROLLER_STATS),
            r#"{"clock-sync": {"source": "clocksync", "uncertainty-ns": 640.0,
                "statistical-uncertainty-ns": 40.0, "statistical-uncertainty-now-ns": 55.0,
                "estimates": 12, "since-estimate-ms": 300.0,
                "meets-required-uncertainty": true,
                "initial": {"uncertainty-ns": 1500.0, "estimates": 1}}}"#,
        )
        .unwrap();
        std::fs::write(
            dir.join(files::SENSOR_STATS),
            r#"{"clock-sync": {"source": "clocksync", "uncertainty-ns": 900.0, "estimates": 3}}"#,
        )
        .unwrap();
        std::fs::write(
            dir.join(files::ACTUATOR_STATS),
            r#"{"clock-sync": {"source": "reference", "uncertainty-ns": 0.0}}"#,
        )
        .unwrap();
        let options = ReportOptions {
            baseline: None,
            skip_plots: true,
        };
        let s = build_with(&dir, &options).unwrap();
        let reference = s.clock_sync.iter().find(|c| c.node == "actuator").unwrap();
        assert_eq!(
            (reference.uncertainty_us, reference.initial_uncertainty_us),
            (Some(0.0), Some(0.0))
        );
        let clock = |node: &str| s.clock_sync.iter().find(|c| c.node == node).unwrap();
        let c = clock("controller");
        assert_eq!(c.source, "uncertainty-bound");
        assert_eq!(c.uncertainty_us, Some(0.64));
        assert_eq!(c.initial_uncertainty_us, Some(1.5));
        assert_eq!(c.statistical_uncertainty_now_us, Some(0.055));
        assert_eq!(c.estimates, Some(12));
        assert_eq!(c.latest_estimate_age_ms, Some(300.0));
        let sensor = clock("sensor");
        assert_eq!(
            (sensor.uncertainty_us, sensor.initial_uncertainty_us),
            (Some(0.9), None)
        );
        let printed = text(&s);
        let line = printed
            .lines()
            .find(|l| l.contains("clock controller"))
            .unwrap();
        assert!(
            line.contains("bound now ±0.64 us") && line.contains("initial ±1.50 us"),
            "{line}"
        );
        assert!(line.contains("12 estimate(s), latest 0.3 s old"), "{line}");
        let line = printed
            .lines()
            .find(|l| l.contains("clock sensor"))
            .unwrap();
        assert!(line.contains("initial not recorded"), "{line}");
    }
}
