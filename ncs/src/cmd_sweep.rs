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
//! A sweep too big for one machine runs as shards, each on a machine of its own (a Slurm job
//! array, GNU parallel over ssh; `scripts/sweep-slurm.sh`, `scripts/sweep-parallel.sh`):
//!
//! ```text
//! ncs sweep configs/thesis-fig3-4.toml --shard 0/3 --out runs/fig3-4   # and 1/3, 2/3
//! ncs sweep --merge runs/fig3-4                                        # sweep.csv, figure
//! ```
//!
//! A shard writes its runs' directories and `sweep-shard-I-of-N.json`; `--merge` writes the CSV
//! and figure the whole sweep would have. A run whose directory holds a complete run of the
//! same resolved experiment by the same program is not run again (`--rerun` makes it again),
//! so a stopped sweep or shard, run again, goes on where it stopped.
//!
//! Progress goes to stderr, one line per finished run. Exit codes: 0 when every run
//! succeeded, 78 (`EX_CONFIG`) when the sweep or a run's experiment is invalid (nothing has
//! run then), 70 (`EX_SOFTWARE`) when some runs failed (each named with its error, in the CSV
//! too), 73 (`EX_CANTCREAT`) when the output cannot be written, 64 (`EX_USAGE`) on bad flags.
//! `--merge`: 66 (`EX_NOINPUT`) when partial results or runs are missing (each missing run
//! named), 65 (`EX_DATAERR`) when they are of different sweeps, versions or splits.

use std::path::PathBuf;
use std::process::ExitCode;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use ncs_experiment::{EXIT_CONFIG, Experiment};
use ncs_testbed::engine;
use ncs_testbed::report::sweep::plan::{BaselineSpec, describe};
use ncs_testbed::report::sweep::{
    self, ExecuteOptions, GridAxis, MergeError, Partial, Plan, RunRow, SWEEP_CSV, SWEEP_FIGURE,
    Seeds, Shard, SweepFigure,
};

/// Arguments of `ncs sweep`.
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// A sweep file (with a `[sweep]` table) or an experiment file (TOML).
    #[arg(required_unless_present = "merge")]
    pub file: Option<PathBuf>,
    /// Directory for the sweep's runs, CSV and figure (default: `runs/sweep-<name>`; with
    /// `--merge`, the directory of the partial results when they are all in one).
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
    /// Normalized IAE: also run each setting locally, with zero delay (a direct link of 230 µs
    /// each way, nothing else, the actuator ticking 0.5 ms after the controller).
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
    /// Run only shard I of N (I in 0..N): the runs with (rank of their grid point by a stable
    /// hash of its parameters + seed) mod N = I; writes their directories and
    /// `sweep-shard-I-of-N.json` for `--merge`.
    #[arg(long, value_name = "I/N", value_parser = parse_shard)]
    pub shard: Option<Shard>,
    /// Make every run again, also those complete from an earlier invocation.
    #[arg(long)]
    pub rerun: bool,
    /// Merge the shards' partial results (directories holding `sweep-shard-I-of-N.json`, or
    /// the files) into the sweep's CSV and figure.
    #[arg(
        long,
        value_name = "DIR",
        num_args = 1..,
        conflicts_with_all = [
            "file", "grid", "seeds", "overrides", "baseline", "baseline_set", "x", "metric",
            "along", "jobs", "plots_per_run", "dry_run", "shard", "rerun",
        ]
    )]
    pub merge: Vec<PathBuf>,
}

fn parse_shard(text: &str) -> Result<Shard, String> {
    text.parse::<Shard>().map_err(|e| e.to_string())
}

const EXIT_USAGE: u8 = 64;
const EXIT_DATAERR: u8 = 65;
const EXIT_NOINPUT: u8 = 66;
const EXIT_RUN: u8 = 70;
const EXIT_CANTCREAT: u8 = 73;

/// Run `ncs sweep`.
pub fn run(args: SweepArgs) -> ExitCode {
    if !args.merge.is_empty() {
        return merge(&args);
    }
    let Some(path) = &args.file else {
        eprintln!("ncs sweep: FILE is needed (or --merge DIR...)");
        return ExitCode::from(EXIT_USAGE);
    };
    let file = path.display().to_string();
    let mut plan = match Plan::load(path) {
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
    let figure = SweepFigure::of(
        &plan.spec.plot,
        &expansion.keys,
        plan.spec.baseline.is_some(),
    );
    if let Err(e) = check_figure(&expansion, &figure, plan.spec.baseline.is_some()) {
        eprintln!("ncs sweep {file}: {e}");
        return ExitCode::from(EXIT_CONFIG as u8);
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("sweep-{name}")));
    let points = plan.points().len();
    let sharded = args.shard.map(|shard| expansion.shard(shard));
    let selected = sharded.as_ref().unwrap_or(&expansion);
    let which = match args.shard {
        Some(shard) => format!(
            "shard {shard}: {} of {} runs ({points} points x {} seeds), {} of {} baselines",
            selected.runs.len(),
            expansion.runs.len(),
            expansion.runs.len() / points.max(1),
            selected.baselines.len(),
            expansion.baselines.len()
        ),
        None => format!(
            "{} runs ({points} points x {} seeds), {} baselines",
            expansion.runs.len(),
            expansion.runs.len() / points.max(1),
            expansion.baselines.len()
        ),
    };
    eprintln!("ncs sweep {file}: {which}, into {}", out.display());
    if args.dry_run {
        for b in &selected.baselines {
            ncs_shell::outln!(
                "{} baseline (local: direct link, actuator after controller)",
                b.name
            );
        }
        for r in &selected.runs {
            let baseline = r
                .baseline
                .map(|i| format!(" baseline {}", selected.baselines[i].name))
                .unwrap_or_default();
            ncs_shell::outln!(
                "{} {} seed {}{baseline}",
                r.name,
                describe(&r.params),
                r.seed
            );
        }
        return ExitCode::SUCCESS;
    }
    if let Err(e) = std::fs::create_dir_all(&out) {
        eprintln!("ncs sweep: cannot create {}: {e}", out.display());
        return ExitCode::from(EXIT_CANTCREAT);
    }
    let resume = if args.rerun {
        None
    } else {
        let program = sweep::this_program();
        if program.is_none() {
            eprintln!(
                "ncs sweep: cannot read this program's executable: every run is made again, \
                 also those complete from an earlier invocation"
            );
        }
        program
    };
    let runner = |exp: &Experiment, dir: &std::path::Path| {
        engine::run(exp, dir).map(|_| ()).map_err(|e| e.to_string())
    };
    let options = ExecuteOptions {
        out: out.clone(),
        jobs: args.jobs.unwrap_or(0),
        plots_per_run: args.plots_per_run,
        resume,
    };
    let bar = progress_bar(selected.baselines.len() + selected.runs.len());
    let outcomes = sweep::execute(selected, &options, &runner, &|progress| {
        show_progress(&bar, progress)
    });
    bar.finish_and_clear();
    let rows = sweep::rows(&outcomes);
    // The figure is titled after the sweep file; a shard keeps the title for the merge.
    let title = path
        .file_name()
        .map_or_else(|| name.clone(), |f| f.to_string_lossy().into_owned());
    let Some(shard) = args.shard else {
        return finish(&out, &title, &expansion.keys, &figure, &rows);
    };
    let written = Partial::new(&expansion, shard, &title, &figure, rows.clone())
        .and_then(|partial| sweep::write_partial(&out, &partial));
    match written {
        Ok(path) => ncs_shell::outln!(
            "partial results: {} (merge the shards with ncs sweep --merge DIR...)",
            path.display()
        ),
        Err(e) => {
            eprintln!("ncs sweep: {e}");
            return ExitCode::from(EXIT_CANTCREAT);
        }
    }
    if report_failures(&rows) {
        return ExitCode::from(EXIT_RUN);
    }
    ExitCode::SUCCESS
}

/// The figure's metric and axes, checked against what the runs will give before the first
/// one runs (the plant's outputs name the per-output metrics).
pub(crate) fn check_figure(
    expansion: &sweep::Expansion,
    figure: &SweepFigure,
    baseline: bool,
) -> Result<(), String> {
    let outputs = expansion
        .runs
        .first()
        .and_then(|r| r.experiment.plant_shape())
        .map_or(0, |(outputs, _)| outputs);
    figure.check(&expansion.keys, outputs, baseline)
}

/// `ncs sweep --merge DIR...`.
fn merge(args: &SweepArgs) -> ExitCode {
    let merged = match sweep::merge(&args.merge) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("ncs sweep --merge: {e}");
            let code = match e {
                MergeError::NoPartials { .. }
                | MergeError::Read { .. }
                | MergeError::Missing { .. } => EXIT_NOINPUT,
                _ => EXIT_DATAERR,
            };
            return ExitCode::from(code);
        }
    };
    let out = match &args.out {
        Some(out) => out.clone(),
        None => {
            let mut dirs: Vec<&std::path::Path> = merged
                .files
                .iter()
                .map(|f| f.parent().unwrap_or(std::path::Path::new(".")))
                .collect();
            dirs.sort();
            dirs.dedup();
            match dirs.as_slice() {
                [dir] => dir.to_path_buf(),
                _ => {
                    eprintln!(
                        "ncs sweep --merge: the partial results are in several directories: \
                         --out names the one for the merged sweep.csv and figure"
                    );
                    return ExitCode::from(EXIT_USAGE);
                }
            }
        }
    };
    eprintln!(
        "ncs sweep --merge: {} runs of sweep {} from {} shards, into {}",
        merged.rows.len(),
        merged.name,
        merged.shards,
        out.display()
    );
    if let Err(e) = std::fs::create_dir_all(&out) {
        eprintln!("ncs sweep: cannot create {}: {e}", out.display());
        return ExitCode::from(EXIT_CANTCREAT);
    }
    finish(
        &out,
        &merged.name,
        &merged.keys,
        &merged.figure,
        &merged.rows,
    )
}

/// Writes the CSV and the figure of a whole (or merged) sweep, titled after `title` (the
/// sweep file, or the sweep's name for a merge); lists failed runs.
fn finish(
    out: &std::path::Path,
    title: &str,
    keys: &[String],
    figure: &SweepFigure,
    rows: &[RunRow],
) -> ExitCode {
    let csv = out.join(SWEEP_CSV);
    if let Err(e) = sweep::write_csv_of_rows(&csv, keys, rows) {
        eprintln!("ncs sweep: {e}");
        return ExitCode::from(EXIT_CANTCREAT);
    }
    ncs_shell::outln!("csv: {}", csv.display());
    let (x, metric) = (&figure.x, &figure.metric);
    let mut code = ExitCode::SUCCESS;
    let outputs = sweep::results::outputs(rows);
    match sweep::lines_of_rows(rows, x, metric, figure.along.as_deref()) {
        Ok(lines) if lines.iter().any(|l| !l.points.is_empty()) => {
            let seeds = rows
                .iter()
                .map(|r| r.seed)
                .collect::<std::collections::BTreeSet<_>>();
            let title = format!(
                "{title}: {} runs, {} seed(s) per point",
                rows.len(),
                seeds.len()
            );
            let (x_label, y_label) = (
                sweep::axis_label(x, &outputs),
                sweep::axis_label(metric, &outputs),
            );
            let labels = (x_label.as_str(), y_label.as_str());
            match sweep::plot(out, SWEEP_FIGURE, &title, &lines, metric, labels) {
                Ok(files) => ncs_shell::outln!("figure: {}", files.join(", ")),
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
    if report_failures(rows) {
        return ExitCode::from(EXIT_RUN);
    }
    code
}

/// Lists the failed runs on stderr; true when there were any.
fn report_failures(rows: &[RunRow]) -> bool {
    let failed: Vec<_> = rows.iter().filter(|r| r.result.is_err()).collect();
    if failed.is_empty() {
        return false;
    }
    eprintln!("ncs sweep: {} of {} runs failed:", failed.len(), rows.len());
    for r in failed {
        if let Err(e) = &r.result {
            eprintln!(
                "  {} ({}, seed {}): {e}",
                r.name,
                describe(&r.params),
                r.seed
            );
        }
    }
    true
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
