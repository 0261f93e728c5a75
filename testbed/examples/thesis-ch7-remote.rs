//! The Ch. 7 case study with the supervision local (in the servo law) and remote (the
//! supervisor node over `[network.supervisor]`), seed by seed, in virtual time.
//!
//! ```text
//! cargo run -p ncs-testbed --example thesis-ch7-remote -- [--seeds N] [--out DIR]
//! ```
//!
//! For control modes 3 (`auto`) and 2 (`mrafc`), three runs per seed `0 .. N-1` (default 10):
//! `configs/thesis-ch7-{mode}.toml` (local), `configs/thesis-ch7-remote-{mode}.toml` (the
//! default network each way) and the same with `network.supervisor.loss = "20%"` each way.
//! Printed as Markdown, per mode and variant, the median and range over the seeds of the X
//! axis's: ISE of `r − y` on the true output (mm² s), `Σ (y_m − y)²` and `Σ (Δu)²` (thesis
//! Table 7.8's error and energy), the gain changes put in force (ticks at which the X servo's
//! gains changed, the two scheduled detunings left out, changes within 3 s of each other
//! counted once: at most one per step), and for the remote runs the supervisor's steps measured, steps skipped for a
//! gap, resends and commands refused, summed over the seeds. Run directories go to
//! DIR (default: a temporary directory, removed at the end).

#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine;
use ncs_testbed::report::{self, ReportOptions};

/// The scheduled detunings of the case study (37.5 s and 82.5 s at 200 Hz).
const SCHEDULED: [u64; 2] = [7_500, 16_500];
/// Gain changes closer than this many ticks (3 s) are one change: MRAFC changes the gains at
/// most once per 5 s step, and a remote set's three parameters arrive one by one and may be
/// sent again.
const COALESCE: u64 = 600;

#[derive(Debug, Default, Clone, Copy)]
struct Row {
    ise: f64,
    model_error: f64,
    energy: f64,
    gain_changes: f64,
    steps: u64,
    skipped: u64,
    resends: u64,
    refused: u64,
    lost_to: f64,
    lost_from: f64,
}

fn gain_changes(dir: &Path) -> Result<f64, String> {
    let path = dir.join(ncs_shell::controller::TRACE_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<&str> = lines.next().ok_or("empty trace")?.split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or(format!("no column {name}"))
    };
    let (k, kp, ki, kd) = (col("k")?, col("kp0")?, col("ki0")?, col("kd0")?);
    let mut previous: Option<[String; 3]> = None;
    let mut last_change: Option<u64> = None;
    let mut changes = 0u64;
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let (Some(tick), Some(a), Some(b), Some(c)) = (f.get(k), f.get(kp), f.get(ki), f.get(kd))
        else {
            continue;
        };
        let Ok(tick) = tick.parse::<u64>() else {
            continue;
        };
        if a.is_empty() {
            continue;
        }
        let now = [a.to_string(), b.to_string(), c.to_string()];
        if let Some(p) = &previous
            && *p != now
            && !SCHEDULED.contains(&tick)
        {
            if last_change.is_none_or(|l| tick > l + COALESCE) {
                changes += 1;
            }
            last_change = Some(tick);
        }
        previous = Some(now);
    }
    Ok(changes as f64)
}

fn run(config: &str, seed: u64, lossy: bool, out: &Path) -> Result<Row, String> {
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(format!("{config}.toml"));
    let mut overrides =
        vec![Override::parse(&format!("run.seed={seed}")).map_err(|e| e.to_string())?];
    if lossy {
        overrides
            .push(Override::parse("network.supervisor.loss=\"20%\"").map_err(|e| e.to_string())?);
    }
    let exp = Experiment::load_with_overrides(&file, &overrides).map_err(|e| e.to_string())?;
    let dir = out.join(format!(
        "{config}{}-seed{seed}",
        if lossy { "-loss20" } else { "" }
    ));
    let stats = engine::run(&exp, &dir).map_err(|e| e.to_string())?;
    let options = ReportOptions {
        skip_plots: true,
        ..Default::default()
    };
    let summary = report::build_with(&dir, &options).map_err(|e| e.to_string())?;
    let x = summary.tracking.first().ok_or("no tracking")?;
    let mut row = Row {
        ise: x.error.ise,
        model_error: x.model_error_energy.unwrap_or(f64::NAN),
        energy: x.control_energy.unwrap_or(f64::NAN),
        gain_changes: gain_changes(&dir)?,
        ..Row::default()
    };
    if let Some(s) = stats.supervisor {
        row.steps = s.core.steps;
        row.skipped = s.core.steps_skipped;
        row.resends = s.core.resends;
        row.refused = s.refused;
        row.lost_to = s.to_supervisor.loss_fraction;
        row.lost_from = s.to_controller.loss_fraction;
    }
    Ok(row)
}

fn median_range(mut v: Vec<f64>) -> String {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return "-".into();
    }
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    let fmt = |x: f64| {
        if x.abs() >= 1000.0 {
            format!("{x:.0}")
        } else {
            format!("{x:.3}")
        }
    };
    format!("{} [{} – {}]", fmt(median), fmt(v[0]), fmt(v[n - 1]))
}

fn main() -> ExitCode {
    let mut seeds = 10u64;
    let mut out: Option<PathBuf> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match (a.as_str(), args.next()) {
            ("--seeds", Some(n)) => match n.parse() {
                Ok(n) => seeds = n,
                Err(_) => {
                    eprintln!("--seeds {n}: expected a count");
                    return ExitCode::from(2);
                }
            },
            ("--out", Some(d)) => out = Some(PathBuf::from(d)),
            (other, _) => {
                eprintln!("unknown argument {other}: expected --seeds N or --out DIR");
                return ExitCode::from(2);
            }
        }
    }
    let temp = match tempfile::Builder::new().prefix("ncs-ch7-remote-").tempdir() {
        Ok(t) => t,
        Err(e) => {
            eprintln!("cannot create a scratch directory: {e}");
            return ExitCode::FAILURE;
        }
    };
    let out = out.unwrap_or_else(|| temp.path().to_owned());
    println!(
        "| mode | supervision | ISE x (mm² s) | Σ(y_m − y)² x | Σ(Δu)² x | gain changes x | steps | skipped | resends | refused |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for mode in ["auto", "mrafc"] {
        let variants = [
            ("local", format!("thesis-ch7-{mode}"), false),
            (
                "remote, default network",
                format!("thesis-ch7-remote-{mode}"),
                false,
            ),
            (
                "remote, 20 % loss each way",
                format!("thesis-ch7-remote-{mode}"),
                true,
            ),
        ];
        for (label, config, lossy) in variants {
            let mut rows = Vec::new();
            for seed in 0..seeds {
                match run(&config, seed, lossy, &out) {
                    Ok(r) => {
                        eprintln!("{config} lossy={lossy} seed {seed}: {r:?}");
                        rows.push(r);
                    }
                    Err(e) => {
                        eprintln!("{config} seed {seed}: {e}");
                        return ExitCode::FAILURE;
                    }
                }
            }
            let col = |f: fn(&Row) -> f64| median_range(rows.iter().map(f).collect());
            let sum = |f: fn(&Row) -> u64| rows.iter().map(f).sum::<u64>();
            let remote = label != "local";
            let counted = |n: u64| if remote { n.to_string() } else { "-".into() };
            println!(
                "| {mode} | {label} | {} | {} | {} | {} | {} | {} | {} | {} |",
                col(|r| r.ise),
                col(|r| r.model_error),
                col(|r| r.energy),
                col(|r| r.gain_changes),
                counted(sum(|r| r.steps)),
                counted(sum(|r| r.skipped)),
                counted(sum(|r| r.resends)),
                counted(sum(|r| r.refused)),
            );
        }
    }
    ExitCode::SUCCESS
}
