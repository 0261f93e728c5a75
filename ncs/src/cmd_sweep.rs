//! `ncs sweep FILE`: a grid of `--set`-style variations, several seeds each, run in parallel
//! on the virtual-time engine; one CSV row per run and a figure of a metric against a
//! parameter, one line per setting of the other grid keys.
//!
//! `FILE` is a sweep file (a `[sweep]` table naming the base experiment, see
//! `docs/reports.md`) or an experiment file; flags add to what the file says:
//!
//! ```text
//! ncs sweep configs/default.toml --grid network.downlink.juggle=0,5,10,15 \
//!     --grid controller.strategy=gpc-ncs,gpc-local --seeds 3 --baseline --x round-trip-ms.mean
//! ```
//!
//! Progress goes to stderr, one line per finished run. Exit codes: 0 when every run
//! succeeded, 78 (`EX_CONFIG`) when the sweep or a run's experiment is invalid (nothing has
//! run then), 70 (`EX_SOFTWARE`) when some runs failed (each named with its error, in the CSV
//! too), 73 (`EX_CANTCREAT`) when the output cannot be written.

use std::path::PathBuf;
use std::process::ExitCode;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use ncs_experiment::{EXIT_CONFIG, Experiment};
use ncs_testbed::engine;
use ncs_testbed::report::sweep::plan::BaselineSpec;
use ncs_testbed::report::sweep::{
    self, ExecuteOptions, GridAxis, Plan, SWEEP_CSV, SWEEP_FIGURE, Seeds,
};

/// Arguments of `ncs sweep`.
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// A sweep file (with a `[sweep]` table) or an experiment file (TOML).
    pub file: PathBuf,
    /// Directory for the sweep's runs, CSV and figure (default: `runs/sweep-<name>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// One grid axis: `KEY=V1,V2,...` (repeatable; values read as for `--set`).
    #[arg(long = "grid", value_name = "KEY=V1,V2,...")]
    pub grid: Vec<String>,
    /// Seeds per grid point: `run.seed`, `run.seed + 1`, ...
    #[arg(long)]
    pub seeds: Option<u64>,
    /// Override one key for every run (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Normalized IAE: also run each setting over a direct link (230 µs each way, nothing else).
    #[arg(long)]
    pub baseline: bool,
    /// Override for the baseline runs only, e.g. `controller.strategy=gpc-local`
    /// (repeatable; implies `--baseline`).
    #[arg(long = "baseline-set", value_name = "KEY=VALUE")]
    pub baseline_set: Vec<String>,
    /// X axis of the figure: a grid key or a metric (default: the first grid key).
    #[arg(long)]
    pub x: Option<String>,
    /// Y axis of the figure: a metric (default: `niae.0` with a baseline, else `iae.0`).
    #[arg(long)]
    pub metric: Option<String>,
    /// With `--x` a metric: the grid key that varies along each line (default: the first
    /// grid key); the other keys make one line per setting.
    #[arg(long, value_name = "KEY")]
    pub along: Option<String>,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Also draw every run's own figure.
    #[arg(long)]
    pub plots_per_run: bool,
    /// List the runs and exit without running them.
    #[arg(long)]
    pub dry_run: bool,
}

const EXIT_RUN: u8 = 70;
const EXIT_CANTCREAT: u8 = 73;

/// Run `ncs sweep`.
pub fn run(args: SweepArgs) -> ExitCode {
    let file = args.file.display().to_string();
    let mut plan = match Plan::load(&args.file) {
        Ok(plan) => plan,
        Err(e) => {
            eprintln!("ncs sweep: {e}");
            return ExitCode::from(crate::cmd_report::exit_code(&e));
        }
    };
    for text in &args.grid {
        match GridAxis::parse(text) {
            Ok(axis) => plan.spec.grid.push(axis),
            Err(e) => {
                eprintln!("ncs sweep {file}: {e}");
                return ExitCode::from(EXIT_CONFIG as u8);
            }
        }
    }
    if let Some(n) = args.seeds {
        plan.spec.seeds = Seeds::Count(n);
    }
    plan.spec.set.extend(args.overrides.iter().cloned());
    if args.baseline || !args.baseline_set.is_empty() {
        let spec = plan.spec.baseline.get_or_insert_with(BaselineSpec::default);
        spec.set.extend(args.baseline_set.iter().cloned());
    }
    if args.x.is_some() {
        plan.spec.plot.x = args.x.clone();
    }
    if args.metric.is_some() {
        plan.spec.plot.metric = args.metric.clone();
    }
    if args.along.is_some() {
        plan.spec.plot.along = args.along.clone();
    }
    let expansion = match plan.expand() {
        Ok(e) => e,
        Err(e) => {
            eprintln!("ncs sweep: {e}");
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    let name = expansion
        .runs
        .first()
        .map_or_else(|| "sweep".to_owned(), |r| r.experiment.run.name.clone());
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("sweep-{name}")));
    let points = plan.points().len();
    eprintln!(
        "ncs sweep {file}: {} runs ({points} points x {} seeds), {} baselines, into {}",
        expansion.runs.len(),
        expansion.runs.len() / points.max(1),
        expansion.baselines.len(),
        out.display()
    );
    if args.dry_run {
        for b in &expansion.baselines {
            println!("{} baseline (direct link, 230 us each way)", b.name);
        }
        for r in &expansion.runs {
            let baseline = r
                .baseline
                .map(|i| format!(" baseline {}", expansion.baselines[i].name))
                .unwrap_or_default();
            println!(
                "{} {} seed {}{baseline}",
                r.name,
                sweep::plan::describe(&r.params),
                r.seed
            );
        }
        return ExitCode::SUCCESS;
    }
    if let Err(e) = std::fs::create_dir_all(&out) {
        eprintln!("ncs sweep: cannot create {}: {e}", out.display());
        return ExitCode::from(EXIT_CANTCREAT);
    }
    let runner = |exp: &Experiment, dir: &std::path::Path| {
        engine::run(exp, dir).map(|_| ()).map_err(|e| e.to_string())
    };
    let options = ExecuteOptions {
        out: out.clone(),
        jobs: args.jobs.unwrap_or(0),
        plots_per_run: args.plots_per_run,
    };
    let bar = progress_bar(expansion.baselines.len() + expansion.runs.len());
    let outcomes = sweep::execute(&expansion, &options, &runner, &|progress| {
        show_progress(&bar, progress)
    });
    bar.finish_and_clear();

    let csv = out.join(SWEEP_CSV);
    if let Err(e) = sweep::write_csv(&csv, &expansion.keys, &outcomes) {
        eprintln!("ncs sweep: {e}");
        return ExitCode::from(EXIT_CANTCREAT);
    }
    println!("csv: {}", csv.display());
    let x = plan
        .spec
        .plot
        .x
        .clone()
        .or_else(|| expansion.keys.first().cloned())
        .unwrap_or_else(|| "round-trip-ms.mean".to_owned());
    let metric = plan.spec.plot.metric.clone().unwrap_or_else(|| {
        if plan.spec.baseline.is_some() {
            "niae.0".to_owned()
        } else {
            "iae.0".to_owned()
        }
    });
    let mut code = ExitCode::SUCCESS;
    let outputs: Vec<(String, String)> = outcomes
        .iter()
        .find_map(|o| o.result.as_ref().ok())
        .map(|s| {
            s.tracking
                .iter()
                .map(|t| (t.name.clone(), t.unit.clone()))
                .collect()
        })
        .unwrap_or_default();
    match sweep::lines(&outcomes, &x, &metric, plan.spec.plot.along.as_deref()) {
        Ok(lines) if lines.iter().any(|l| !l.points.is_empty()) => {
            let title = format!("sweep {name}: {} runs", outcomes.len());
            let (x_label, y_label) = (
                sweep::axis_label(&x, &outputs),
                sweep::axis_label(&metric, &outputs),
            );
            match sweep::plot(&out, SWEEP_FIGURE, &title, &lines, &x_label, &y_label) {
                Ok(files) => println!("figure: {}", files.join(", ")),
                Err(e) => {
                    eprintln!("ncs sweep: {e}");
                    code = ExitCode::from(EXIT_CANTCREAT);
                }
            }
        }
        Ok(_) => eprintln!("ncs sweep: no successful run to plot"),
        Err(e) => {
            eprintln!("ncs sweep: figure of {metric} against {x}: {e}");
            code = ExitCode::from(EXIT_CONFIG as u8);
        }
    }
    let failed: Vec<_> = outcomes.iter().filter(|o| o.result.is_err()).collect();
    if !failed.is_empty() {
        eprintln!(
            "ncs sweep: {} of {} runs failed:",
            failed.len(),
            outcomes.len()
        );
        for o in failed {
            if let Err(e) = &o.result {
                eprintln!(
                    "  {} ({}, seed {}): {e}",
                    o.spec.name,
                    sweep::plan::describe(&o.spec.params),
                    o.spec.seed
                );
            }
        }
        return ExitCode::from(EXIT_RUN);
    }
    code
}

/// A bar over the sweep's runs on a terminal; hidden (and every line printed plainly) when
/// stderr is a file or a pipe, so logs keep one line per run.
fn progress_bar(runs: usize) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(runs as u64), ProgressDrawTarget::stderr());
    if let Ok(style) =
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed} elapsed, ~{eta} left")
    {
        bar.set_style(style);
    }
    bar
}

fn show_progress(bar: &ProgressBar, progress: sweep::Progress<'_>) {
    if bar.is_hidden() {
        eprintln!("{}", progress.line());
    } else {
        bar.println(progress.line());
    }
    if let sweep::Progress::RunEnded { done, .. } = progress {
        bar.set_position(done as u64);
    }
}
