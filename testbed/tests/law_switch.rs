//! Switching the controller's law during a run (`[[controller.switch]]`), end to end in
//! virtual time: `pid` -> `gpc-ncs` at 6 s -> `pid` at 12 s on the default scenario's
//! manipulator (two axes, the default ±10 mm quintic moves), with
//! `switch-rate-limit = 0.5` mA per step.
//!
//! Measured from the run directory: the input the actuator applied at every step
//! (`actuator-trace.csv`, `u0`, `u1`). At each switch, and for two seconds after it, no step
//! moves the applied input by more than the rate limit; the switches happened (the node's
//! stats count two); and the loop keeps tracking: the tracking error over the run stays near
//! that of the same run without switches.
//!
//! The network is a fixed 2 ms each way with no loss, so that the actuator applies each plan
//! at the step the node expects (the rate limit is anchored to the plan's first applied
//! step, from the newest `tau_ca`); with jitter the actuator may also change between two
//! plans of one law, which is not what is measured here.

// Test helpers outside #[test] functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::{Path, PathBuf};

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine::{self, RunSummary};

use support::Csv;

/// The hand-over rate limit (mA per step).
const RATE: f64 = 0.5;
/// The switch ticks (10 ms period): 6 s and 12 s.
const SWITCHES: [usize; 2] = [600, 1200];
/// Steps after a switch in which the applied input is checked.
const WINDOW: usize = 200;

fn default_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("configs")
        .join("default.toml")
}

/// Runs the default scenario under `pid` on the fixed network, with `schedule` appended to
/// the file and the overrides `extra`; returns the run directory and the summary.
fn run(dir: &Path, schedule: &str, extra: &[String]) -> (PathBuf, RunSummary) {
    let text = std::fs::read_to_string(default_config()).unwrap();
    let file = dir.join("experiment.toml");
    std::fs::write(&file, format!("{text}\n{schedule}")).unwrap();
    let sets = [
        "run.duration=\"18s\"",
        "controller.strategy=\"pid\"",
        "network.uplink.juggle=0",
        "network.downlink.juggle=0",
        "network.uplink.profile={delay={base=\"2ms\"}}",
        "network.downlink.profile={delay={base=\"2ms\"}}",
    ];
    let overrides: Vec<Override> = sets
        .iter()
        .copied()
        .chain(extra.iter().map(String::as_str))
        .map(|s| Override::parse(s).unwrap())
        .collect();
    let experiment = Experiment::load_with_overrides(&file, &overrides).unwrap();
    let out = dir.join("run");
    let summary = engine::run(&experiment, &out).unwrap();
    (out, summary)
}

/// The applied input per step: `u[k] = (u0, u1)`.
fn applied(dir: &Path) -> Vec<[f64; 2]> {
    let trace = Csv::read(&dir.join("actuator-trace.csv"));
    let (u0, u1) = (trace.column("u0"), trace.column("u1"));
    u0.iter()
        .zip(&u1)
        .map(|(a, b)| [a.unwrap(), b.unwrap()])
        .collect()
}

/// The largest move of the applied input from one step to the next over `steps`.
fn largest_move(u: &[[f64; 2]], steps: std::ops::Range<usize>) -> (usize, f64) {
    steps
        .map(|k| {
            let moved = (0..2)
                .map(|i| (u[k][i] - u[k - 1][i]).abs())
                .fold(0.0, f64::max);
            (k, moved)
        })
        .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a })
}

fn iae(summary: &RunSummary) -> f64 {
    summary.tracking.iter().map(|t| t.iae).sum()
}

fn node_counter(dir: &Path, name: &str) -> u64 {
    let text = std::fs::read_to_string(dir.join("controller-stats.json")).unwrap();
    // The stats file is flat JSON with kebab-case keys: find `"name": value`.
    let key = format!("\"{name}\":");
    let at = text.find(&key).unwrap_or_else(|| panic!("no {name} in {text}"));
    text[at + key.len()..]
        .trim_start()
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

const SCHEDULE: &str = r#"
[[controller.switch]]
at = "6s"
strategy = "gpc-ncs"

[[controller.switch]]
at = "12s"
strategy = "pid"
"#;

#[test]
fn pid_to_gpc_ncs_and_back_moves_the_applied_input_no_faster_than_the_rate_limit() {
    let dir = tempfile::Builder::new()
        .prefix("ncs-law-switch-")
        .tempdir()
        .unwrap();
    let base = dir.path().join("base");
    let switched = dir.path().join("switched");
    std::fs::create_dir_all(&base).unwrap();
    std::fs::create_dir_all(&switched).unwrap();
    let (_, base_summary) = run(&base, "", &[]);
    let (run_dir, summary) = run(
        &switched,
        SCHEDULE,
        &[format!("controller.switch-rate-limit=[{RATE}]")],
    );
    assert_eq!(node_counter(&run_dir, "law-switches"), 2);
    let u = applied(&run_dir);
    for &k in &SWITCHES {
        let (at, moved) = largest_move(&u, k..k + WINDOW);
        assert!(
            moved <= RATE * (1.0 + 1e-9),
            "switch at step {k}: the applied input moved {moved} mA at step {at}, above the {RATE} mA limit"
        );
    }
    // The loop keeps tracking: the two-axis IAE stays near the run that never switched.
    let (with, without) = (iae(&summary), iae(&base_summary));
    assert!(
        with < 1.25 * without,
        "IAE {with} with the switches, {without} without"
    );
}
