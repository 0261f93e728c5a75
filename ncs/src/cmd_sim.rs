//! `ncs sim`: one run of an experiment file in virtual time.
//!
//! Loads the file with the `--set` overrides (and `--seed`, which is `--set run.seed=N`), runs
//! it on the testbed's discrete-event engine, writes the run directory (resolved config,
//! per-node traces and stats in the daemons' formats, the testbed's ground truth), builds
//! `summary.json` and the plots with the report module, and prints a short summary. With
//! `--baseline` the same file is first run locally into `<run>/baseline/`, the zero-delay run
//! the normalized IAE is relative to (thesis §3.3.1): over a direct link (230 µs each way, no
//! loss, no juggling), with the actuator ticking after the controller so that no whole step
//! of delay remains (`ncs_testbed::report::sweep::plan::local_offsets_us`).
//!
//! With `--serve ADDR` the run is paced at real time (or `--speed X` times faster) and the web
//! service's pages show it live ([`serve`]); the run directory is the same.
//!
//! Exit codes (`docs/exit-codes.md`): 0 on success, 78 (`EX_CONFIG`) when the file is invalid
//! or a component refuses its configuration (or `--db` has no user), 73 (`EX_CANTCREAT`) when
//! the run directory cannot be written, its report's codes when the report fails (as `ncs
//! report`), 69 (`EX_UNAVAILABLE`) when the web service of `--serve` cannot be started, 70
//! (`EX_SOFTWARE`) when the run itself fails otherwise; every error names the run and why.

mod serve;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use ncs_experiment::{EXIT_CONFIG, Experiment, NetworkSection, Override};
use ncs_testbed::engine::{self, RunSummary};
use ncs_testbed::report::sweep::plan::local_offsets_us;
use ncs_testbed::report::{self, ReportOptions};

/// sysexits `EX_SOFTWARE`: the run failed.
const EXIT_RUN: u8 = 70;

/// The exit code of a failed run: configuration refused 78, the run directory not written 73,
/// anything else 70.
fn run_exit_code(e: &engine::EngineError) -> u8 {
    match e {
        engine::EngineError::Config(_) => EXIT_CONFIG as u8,
        engine::EngineError::Io { .. } => ncs_shell::exit_code::EXIT_CANTCREAT,
        _ => EXIT_RUN,
    }
}

/// Arguments of `ncs sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Experiment file (TOML).
    pub file: PathBuf,
    /// Run directory to write (default: `runs/<name>-<seed>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seed of every random draw (overrides `run.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override one key of the file, e.g. `--set network.downlink.juggle=15` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Also run the local baseline (the same file with zero delay: a direct link of 230 µs each
    /// way, no loss, no juggling, the actuator ticking 0.5 ms after the controller) into
    /// `<run>/baseline/`, so that the summary has the normalized IAE.
    #[arg(long)]
    pub baseline: bool,
    /// Skip the plots (faster; `ncs report DIR` draws them later).
    #[arg(long)]
    pub no_plots: bool,
    /// Replace the run directory when it already holds a run (everything in it is removed
    /// first, so that no file of the previous run is left beside the new ones).
    #[arg(long)]
    pub force: bool,
    /// Pace the run at real time and serve the web service's pages for it on ADDR (login,
    /// status, the live charts on /ws): `ncs-web serve` is started for the run (`NCS_WEB`,
    /// else the `ncs-web` next to this program, else on the PATH) and gets the controller's
    /// telemetry over loopback UDP. Commands from the page are refused. After the run the
    /// pages stay until Ctrl-C; the run directory is the same as without --serve.
    #[arg(long, value_name = "ADDR")]
    pub serve: Option<SocketAddr>,
    /// With --serve: virtual seconds per wall-clock second (1: real time).
    #[arg(long, value_name = "X", requires = "serve", default_value_t = 1.0)]
    pub speed: f64,
    /// With --serve: the web service's user database (default: `NCS_WEB_DB`, else
    /// `<run root>/web.sqlite`, the run root being `NCS_RUN_ROOT` or `runs/`); make one with
    /// `ncs-web user add NAME --level 2 --password-file FILE [--db PATH]`.
    #[arg(long, value_name = "PATH", requires = "serve")]
    pub db: Option<PathBuf>,
}

/// Run `ncs sim`.
pub fn run(args: SimArgs) -> ExitCode {
    let file = args.file.display().to_string();
    let serve = match serve_request(&args) {
        Ok(serve) => serve,
        Err(message) => {
            eprintln!("ncs sim {file}: {message}");
            return ExitCode::from(ncs_shell::exit_code::EXIT_USAGE);
        }
    };
    let mut overrides = Vec::with_capacity(args.overrides.len() + 1);
    for text in &args.overrides {
        match Override::parse(text) {
            Ok(o) => overrides.push(o),
            Err(e) => {
                eprintln!("ncs sim {file}: --set {text}: {e}");
                return ExitCode::from(EXIT_CONFIG as u8);
            }
        }
    }
    if let Some(seed) = args.seed {
        match Override::parse(&format!("run.seed={seed}")) {
            Ok(o) => overrides.push(o),
            Err(e) => {
                eprintln!("ncs sim {file}: --seed {seed}: {e}");
                return ExitCode::from(EXIT_CONFIG as u8);
            }
        }
    }
    let experiment = match Experiment::load_with_overrides(&args.file, &overrides) {
        Ok(exp) => exp,
        Err(e) => {
            eprintln!("ncs sim: {e}");
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!("{}-{}", experiment.run.name, experiment.run.seed))
    });
    let run_name = format!("{} (seed {})", experiment.run.name, experiment.run.seed);
    if let Err(message) = prepare_run_dir(&out, args.force) {
        eprintln!("ncs sim {file}: {message}");
        return ExitCode::from(ncs_shell::exit_code::EXIT_CANTCREAT);
    }
    let options = match experiment.load_key(&args.file) {
        Ok(key) => engine::Options {
            key,
            ..engine::Options::default()
        },
        Err(e) => {
            eprintln!("ncs sim {file}: {e}");
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };

    if args.baseline {
        let mut local = experiment.clone();
        local.network = match direct_link() {
            Ok(network) => network,
            Err(e) => {
                eprintln!("ncs sim: baseline network: {e}");
                return ExitCode::from(EXIT_RUN);
            }
        };
        let (controller, actuator) = local_offsets_us(local.controller.tick_offset_us);
        local.controller.tick_offset_us = controller;
        local.actuator.tick_offset_us = actuator;
        let dir = out.join(report::files::BASELINE_DIR);
        if let Err(e) = engine::run_with(&local, &dir, &options) {
            eprintln!(
                "ncs sim: baseline of run {run_name} into {}: {e}",
                dir.display()
            );
            return ExitCode::from(run_exit_code(&e));
        }
        if let Err(e) = report::build_with(
            &dir,
            &ReportOptions {
                baseline: None,
                skip_plots: true,
            },
        ) {
            eprintln!("ncs sim: report of the baseline of run {run_name}: {e}");
            return ExitCode::from(crate::cmd_report::exit_code(&e));
        }
    }

    let started = Instant::now();
    let (summary, served) = match &serve {
        Some(request) => match serve::run(&experiment, &out, &options, request) {
            Ok((summary, served)) => (summary, Some(served)),
            Err(e) => {
                eprintln!("ncs sim: run {run_name}: {}", e.message);
                return ExitCode::from(e.code);
            }
        },
        None => match engine::run_with(&experiment, &out, &options) {
            Ok(summary) => (summary, None),
            Err(e) => {
                eprintln!("ncs sim: run {run_name} into {}: {e}", out.display());
                return ExitCode::from(run_exit_code(&e));
            }
        },
    };
    let elapsed = started.elapsed().as_secs_f64();
    let report_options = ReportOptions {
        baseline: None,
        skip_plots: args.no_plots,
    };
    let report_started = Instant::now();
    let report = match report::build_with(&out, &report_options) {
        Ok(report) => report,
        Err(e) => {
            eprintln!(
                "ncs sim: report of run {run_name} in {}: {e}",
                out.display()
            );
            return ExitCode::from(crate::cmd_report::exit_code(&e));
        }
    };
    let report_elapsed = report_started.elapsed().as_secs_f64();
    ncs_shell::out!("{}", report::text(&report));
    ncs_shell::out!("{}", engine_lines(&summary, elapsed, report_elapsed, &out));
    if let Some(served) = served
        && let Err(message) = served.serve_until_interrupted()
    {
        eprintln!("ncs sim: run {run_name}: {message}");
        return ExitCode::from(EXIT_RUN);
    }
    ExitCode::SUCCESS
}

/// `--serve`, `--speed` and `--db` checked.
fn serve_request(args: &SimArgs) -> Result<Option<serve::ServeRequest>, String> {
    let Some(listen) = args.serve else {
        return Ok(None);
    };
    if !(args.speed.is_finite() && args.speed > 0.0) {
        return Err(format!(
            "--speed {}: expected virtual seconds per wall-clock second, more than 0",
            args.speed
        ));
    }
    let db = args
        .db
        .clone()
        .unwrap_or_else(ncs_shell::run_root::default_web_store);
    Ok(Some(serve::ServeRequest {
        listen,
        speed: args.speed,
        db,
    }))
}

/// Files whose presence makes a directory a run directory that `--force` may empty.
const RUN_DIR_MARKERS: [&str; 3] = [
    report::files::EXPERIMENT,
    report::files::SUMMARY,
    report::files::PLANT_TRACE,
];

/// Makes `out` ready for a new run: absent or empty is fine; a run directory is refused
/// unless `force`, and with it emptied (removed and made again), so that nothing of the
/// previous run (a figure a `--no-plots` rerun would not redraw, a baseline) stays behind.
/// A non-empty directory that is not a run directory is never removed.
fn prepare_run_dir(out: &Path, force: bool) -> Result<(), String> {
    let shown = out.display();
    let mut entries = match std::fs::read_dir(out) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) if out.exists() && !out.is_dir() => {
            return Err(format!("run directory {shown} is not a directory ({e})"));
        }
        Err(e) => return Err(format!("run directory {shown}: {e}")),
    };
    if entries.next().is_none() {
        return Ok(());
    }
    let is_run_dir = RUN_DIR_MARKERS.iter().any(|f| out.join(f).exists());
    if !is_run_dir {
        return Err(format!(
            "run directory {shown} exists, is not empty and holds no run ({}): not touched; \
             give --out another directory",
            RUN_DIR_MARKERS.join(", ")
        ));
    }
    if !force {
        return Err(format!(
            "run directory {shown} already holds a run; --force replaces it, --out names \
             another directory"
        ));
    }
    std::fs::remove_dir_all(out)
        .and_then(|()| std::fs::create_dir_all(out))
        .map_err(|e| format!("--force: cannot empty run directory {shown}: {e}"))
}

/// The baseline's network: a direct link, 230 µs each way and nothing else (the thesis's
/// directly connected nodes: 0.459 ms mean delay, thesis §2.3, Fig. 2.4(a), taken as the round
/// trip). Not zero: with
/// zero delay a plan would arrive at the instant it is stamped, and the sign of the
/// controller's clock error (µs) would decide whether `tau_ca` rounds to 0 or 1 step, and with
/// it the horizon of the baseline.
fn direct_link() -> Result<NetworkSection, String> {
    let path = "[profile.delay]\nbase = \"230us\"\n";
    let link: ncs_experiment::PathConfig = toml::from_str(path).map_err(|e| e.to_string())?;
    Ok(NetworkSection {
        uplink: link.clone(),
        supervisor: link.clone(),
        downlink: link,
        relay: Default::default(),
    })
}

/// What only the testbed knows: the true network delays and the clocks' true error, and
/// the speed of the run.
fn engine_lines(s: &RunSummary, elapsed_s: f64, report_s: f64, out: &Path) -> String {
    use std::fmt::Write;
    let mut text = String::new();
    for (name, path) in [("uplink", &s.uplink), ("downlink", &s.downlink)] {
        let d = &path.delay;
        let ms = |ns: f64| ns / 1e6;
        let _ = writeln!(
            text,
            "  {name:<11} true one-way delay mean {:.2} sd {:.2} p99 {:.2} max {:.2} ms; {} sent, {} lost ({:.2} %), {} reordered ({} crossings)",
            ms(d.mean()),
            ms(d.std_dev()),
            ms(d.quantile(0.99).unwrap_or(0.0)),
            ms(d.max().unwrap_or(0) as f64),
            path.sent,
            path.lost,
            100.0 * path.loss_fraction,
            path.reordered,
            path.crossings,
        );
    }
    for (role, clock) in &s.clocks {
        if clock.reference {
            continue;
        }
        let e = &clock.error_at_ticks;
        let _ = writeln!(
            text,
            "  clock {role:<10} offset {:.3} ms drift {} ppm: true error at ticks mean {:.2} rms {:.2} max {:.2} us",
            clock.offset_ns as f64 / 1e6,
            clock.drift_ppm,
            e.mean_ns / 1e3,
            e.rms_ns / 1e3,
            e.max_abs_ns as f64 / 1e3,
        );
    }
    let simulated_s = (s.steps as f64) * (s.period_ns as f64) * 1e-9;
    let _ = writeln!(
        text,
        "  {} events; {simulated_s:.1} s simulated in {elapsed_s:.3} s ({:.0}x real time), report {report_s:.3} s",
        s.events,
        if elapsed_s > 0.0 {
            simulated_s / elapsed_s
        } else {
            f64::INFINITY
        },
    );
    let _ = writeln!(text, "  run directory {}", out.display());
    text
}
