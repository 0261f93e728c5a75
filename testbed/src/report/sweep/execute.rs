//! Running a sweep's runs in parallel.
//!
//! The engine is passed in as a function (`runner`: experiment and run directory in, the run
//! directory's traces out), so this module knows nothing about how a run is made: `ncs sweep`
//! hands it the virtual-time engine, a test hands it a small writer of synthetic traces.
//! Runs are independent and deterministic, so they are spread over threads (at most the
//! machine's cores, or `jobs`) by a shared counter, and the results are put back in plan
//! order: the CSV does not depend on which thread finished first.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use ncs_experiment::Experiment;

use super::plan::{Expansion, RunSpec, describe};
use crate::report::{ReportOptions, Summary, build_with, files};

/// Runs one experiment, writing its traces into the directory (which exists).
pub type Runner<'a> = &'a (dyn Fn(&Experiment, &Path) -> Result<(), String> + Sync);

/// How to run.
#[derive(Debug, Clone)]
pub struct ExecuteOptions {
    /// The sweep's output directory (one subdirectory per run).
    pub out: PathBuf,
    /// Worker threads (0: the machine's available parallelism).
    pub jobs: usize,
    /// Draw each run's figure too (slower; off by default for sweeps).
    pub plots_per_run: bool,
}

/// What became of one run.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// The run.
    pub spec: RunSpec,
    /// Its summary, or why it failed.
    pub result: Result<Summary, String>,
}

fn workers(jobs: usize, n: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let wanted = if jobs == 0 { cores } else { jobs };
    wanted.clamp(1, n.max(1))
}

/// Runs `f` on every item on up to `workers` threads; results in item order.
fn parallel<T: Sync, R: Send>(items: &[T], workers: usize, f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let r = f(item);
                    let mut guard = results.lock().unwrap_or_else(|e| e.into_inner());
                    guard[i] = Some(r);
                }
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .flatten()
        .collect()
}

fn run_one(
    experiment: &Experiment,
    dir: &Path,
    runner: Runner<'_>,
    report: &ReportOptions,
) -> Result<Summary, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    runner(experiment, dir)?;
    let resolved = dir.join(files::EXPERIMENT);
    if !resolved.exists() {
        let text = experiment
            .to_resolved_toml()
            .map_err(|e| format!("cannot write the resolved experiment: {e}"))?;
        std::fs::write(&resolved, text)
            .map_err(|e| format!("cannot write {}: {e}", resolved.display()))?;
    }
    build_with(dir, report).map_err(|e| format!("report: {e}"))
}

/// What [`execute`] reports while it runs: a line per finished run, then one for the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress<'a> {
    /// A run or a baseline ended; `done` of `total` have.
    RunEnded {
        /// Runs and baselines ended so far, this one included.
        done: usize,
        /// Runs and baselines in the sweep.
        total: usize,
        /// `[done/total] name (parameters) ok in … s, IAE …`, or why it failed.
        line: &'a str,
    },
    /// Every run ended: `sweep: N runs in … s`.
    Finished {
        /// The closing line.
        line: &'a str,
    },
}

impl Progress<'_> {
    /// The line to show.
    pub fn line(&self) -> &str {
        match self {
            Progress::RunEnded { line, .. } | Progress::Finished { line } => line,
        }
    }
}

/// Runs the baselines, then every run, reporting through `progress` as runs end.
pub fn execute(
    expansion: &Expansion,
    options: &ExecuteOptions,
    runner: Runner<'_>,
    progress: &(dyn Fn(Progress<'_>) + Sync),
) -> Vec<RunOutcome> {
    let total = expansion.baselines.len() + expansion.runs.len();
    let done = AtomicUsize::new(0);
    let started = Instant::now();
    let tick = |name: &str, what: &str, result: &Result<Summary, String>, t0: Instant| {
        let n = done.fetch_add(1, Ordering::Relaxed) + 1;
        let line = match result {
            Ok(s) => {
                let iae = s
                    .tracking
                    .first()
                    .map(|t| format!("IAE {:.4}", t.error.iae))
                    .unwrap_or_default();
                format!(
                    "[{n}/{total}] {name} ({what}) ok in {:.1} s, {iae}",
                    t0.elapsed().as_secs_f64()
                )
            }
            Err(e) => format!("[{n}/{total}] {name} ({what}) FAILED: {e}"),
        };
        progress(Progress::RunEnded {
            done: n,
            total,
            line: &line,
        });
    };
    let baseline_report = ReportOptions {
        baseline: None,
        skip_plots: true,
    };
    let baselines: Vec<Result<Summary, String>> = parallel(
        &expansion.baselines,
        workers(options.jobs, expansion.baselines.len()),
        |b| {
            let t0 = Instant::now();
            let r = run_one(
                &b.experiment,
                &options.out.join(&b.name),
                runner,
                &baseline_report,
            );
            tick(&b.name, "baseline", &r, t0);
            r
        },
    );
    let outcomes = parallel(
        &expansion.runs,
        workers(options.jobs, expansion.runs.len()),
        |spec| {
            let t0 = Instant::now();
            let result = match spec.baseline {
                Some(i) => match &baselines[i] {
                    Ok(_) => run_one(
                        &spec.experiment,
                        &options.out.join(&spec.name),
                        runner,
                        &ReportOptions {
                            baseline: Some(options.out.join(&expansion.baselines[i].name)),
                            skip_plots: !options.plots_per_run,
                        },
                    ),
                    Err(e) => Err(format!(
                        "its baseline {} failed: {e}",
                        expansion.baselines[i].name
                    )),
                },
                None => run_one(
                    &spec.experiment,
                    &options.out.join(&spec.name),
                    runner,
                    &ReportOptions {
                        baseline: None,
                        skip_plots: !options.plots_per_run,
                    },
                ),
            };
            tick(
                &spec.name,
                &format!("{}, seed {}", describe(&spec.params), spec.seed),
                &result,
                t0,
            );
            RunOutcome {
                spec: spec.clone(),
                result,
            }
        },
    );
    let line = format!(
        "sweep: {} runs in {:.1} s",
        total,
        started.elapsed().as_secs_f64()
    );
    progress(Progress::Finished { line: &line });
    outcomes
}
