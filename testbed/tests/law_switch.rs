//! Switching the controller's law during a run (`[[controller.switch]]`), end to end in
//! virtual time: `pid` -> `gpc-ncs` at 6 s -> `pid` at 12 s on the default scenario's
//! manipulator (two axes, the default ±10 mm quintic moves), with
//! `switch-rate-limit = 0.5` mA per step.
//!
//! Measured from the run directory: the input the actuator applied at every step and the plan
//! it came from (`actuator-trace.csv`: `u0`, `u1`, `source`, `plan_computed_at`). At each
//! switch, from the first step the incoming law's input is applied and for the five steps
//! after it, no step moves the applied input by more than the rate limit. The same schedule
//! without the limit moves it by more at the switch to `gpc-ncs` (so the bound is the
//! limiter's doing, and the test can fail); the switch back to `pid` stays within it on the
//! PID's bumpless take-over alone. The switches happened (the node's stats count two), and the
//! loop keeps tracking: the tracking error over the run stays near that of the same run under
//! `pid` alone.
//!
//! The network is a fixed 2 ms each way with no loss, so that the actuator applies each plan
//! at the step the node predicts (the limit is anchored where a plan takes effect, from the
//! newest `tau_ca`); with jitter the actuator also changes between two plans of one law,
//! which is not what is measured here. `gpc-ncs` moves the input by up to a few mA per step
//! of its own on this loop (quantised measurements, the quintic moves): the limit bounds the
//! hand-over, not the new law once its plan is reached.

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
/// Steps checked after the first step of the incoming law's input.
const AFTER: usize = 5;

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

/// The applied input per step, and the plan each came from.
struct Applied {
    u: Vec<[f64; 2]>,
    source: Vec<String>,
    computed_at: Vec<Option<f64>>,
}

impl Applied {
    fn read(dir: &Path) -> Applied {
        let trace = Csv::read(&dir.join("actuator-trace.csv"));
        let (u0, u1) = (trace.column("u0"), trace.column("u1"));
        Applied {
            u: u0
                .iter()
                .zip(&u1)
                .map(|(a, b)| [a.unwrap(), b.unwrap()])
                .collect(),
            source: trace.text("source"),
            computed_at: trace.column("plan_computed_at"),
        }
    }

    /// The first step at or after `switch` whose input is not the slot of a plan computed
    /// before it (the outgoing law's buffered plan).
    fn first_step_of_law_from(&self, switch: usize) -> usize {
        (switch..self.u.len())
            .find(|&k| {
                let older_slot = self.source[k] == "fresh-slot"
                    && self.computed_at[k].is_some_and(|c| (c as usize) < switch);
                !older_slot
            })
            .unwrap()
    }

    /// The largest move of the applied input from one step to the next over `steps`.
    fn largest_move(&self, steps: std::ops::RangeInclusive<usize>) -> (usize, f64) {
        let u = &self.u;
        steps
            .map(|k| {
                let moved = (0..2)
                    .map(|i| (u[k][i] - u[k - 1][i]).abs())
                    .fold(0.0, f64::max);
                (k, moved)
            })
            .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a })
    }

    /// The largest move over the hand-over of the switch at `switch`: the first step of the
    /// incoming law's input and the `AFTER` steps after it.
    fn hand_over_move(&self, switch: usize) -> (usize, f64) {
        let first = self.first_step_of_law_from(switch);
        self.largest_move(first..=first + AFTER)
    }
}

fn iae(summary: &RunSummary) -> f64 {
    summary.tracking.iter().map(|t| t.iae).sum()
}

fn node_counter(dir: &Path, name: &str) -> u64 {
    let text = std::fs::read_to_string(dir.join("controller-stats.json")).unwrap();
    // The stats file is flat JSON with kebab-case keys: find `"name": value`.
    let key = format!("\"{name}\":");
    let at = text
        .find(&key)
        .unwrap_or_else(|| panic!("no {name} in {text}"));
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
    let [alone, limited, unlimited] = ["alone", "limited", "unlimited"].map(|name| {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        d
    });
    let (_, alone) = run(&alone, "", &[]);
    let (limited_dir, limited) = run(
        &limited,
        SCHEDULE,
        &[format!("controller.switch-rate-limit=[{RATE}]")],
    );
    let (unlimited_dir, _) = run(&unlimited, SCHEDULE, &[]);
    assert_eq!(node_counter(&limited_dir, "law-switches"), 2);
    assert!(node_counter(&limited_dir, "values-rate-limited") > 0);
    assert_eq!(node_counter(&unlimited_dir, "values-rate-limited"), 0);

    let applied = Applied::read(&limited_dir);
    for switch in SWITCHES {
        let (at, moved) = applied.hand_over_move(switch);
        assert!(
            moved <= RATE * (1.0 + 1e-9),
            "switch at step {switch}: the applied input moved {moved} mA at step {at}, above the {RATE} mA limit"
        );
    }
    // Without the limit, gpc-ncs's first plans move the input faster than that.
    let (at, moved) = Applied::read(&unlimited_dir).hand_over_move(SWITCHES[0]);
    assert!(
        moved > RATE,
        "without a limit the switch to gpc-ncs moved the input only {moved} mA (step {at})"
    );
    // The loop keeps tracking: the two-axis IAE stays near the run that never switched.
    let (with, without) = (iae(&limited), iae(&alone));
    assert!(
        with < 1.25 * without,
        "IAE {with} mm s with the switches, {without} mm s under pid alone"
    );
}
