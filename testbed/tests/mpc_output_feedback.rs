//! `mpc` with output feedback (`[controller.mpc] feedback = "output"`) on the thesis's
//! two-output plant, against plain `gpc-ncs` on the same seeds at a long round trip (J = 35
//! each way, about 86 ms): with the same nominal model, estimator and weights, the MPC's
//! longer horizon and input bounds keep tracking where plain gpc-ncs runs the model open loop
//! over the delay (the sweeps and their numbers are in docs/reproduction.md, "mpc with output
//! feedback"). Without the option `mpc` refuses this plant at validation.

// Test helpers outside #[test] functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine::{self, RunSummary};
use support::{config_path, out_dir};

/// The settings of the sweeps: gpc-ncs's weights, the full current range, no state bounds.
const MPC: [&str; 7] = [
    "controller.strategy=\"mpc\"",
    "controller.mpc.feedback=\"output\"",
    "controller.mpc.q=[0.1]",
    "controller.mpc.r=[0.2]",
    "controller.mpc.u-min=[-1.0]",
    "controller.mpc.u-max=[1.0]",
    "controller.mpc.state-bounds=[]",
];

fn experiment(seed: u64, sets: &[&str]) -> Result<Experiment, String> {
    let path = config_path("thesis-fig3-3.toml");
    let mut all: Vec<String> = [
        "run.duration=8s",
        "network.uplink.juggle=35",
        "network.downlink.juggle=35",
    ]
    .iter()
    .chain(sets)
    .map(|s| (*s).to_owned())
    .collect();
    all.push(format!("run.seed={seed}"));
    let overrides: Vec<Override> = all.iter().map(|s| Override::parse(s).unwrap()).collect();
    Experiment::load_with_overrides(path, &overrides).map_err(|e| e.to_string())
}

/// An 8 s run of `thesis-fig3-3.toml` at J = 35 each way with `sets`.
fn run(seed: u64, sets: &[&str]) -> RunSummary {
    let experiment = experiment(seed, sets).unwrap();
    let out = out_dir("ncs-mpc-output-feedback");
    engine::run(&experiment, out.path()).unwrap()
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// The largest median IAE ratio (mpc / plain gpc-ncs) accepted. On the 15 s runs of the sweep
/// the ratio of the medians is 0.20 (8.6 against 42 mm·s).
const RATIO_BOUND: f64 = 0.5;

#[test]
fn mpc_on_the_outputs_beats_plain_gpc_ncs_at_an_86_ms_round_trip_on_the_same_seeds() {
    let mut ratios = Vec::new();
    for seed in [21, 22, 23] {
        let plain = run(seed, &[]).tracking[0].iae;
        let mpc = run(seed, &MPC);
        assert_eq!(mpc.stroke_limit_faults, 0, "seed {seed}");
        ratios.push(mpc.tracking[0].iae / plain);
    }
    eprintln!("IAE ratios mpc / plain gpc-ncs: {ratios:?}");
    let m = median(ratios.clone());
    assert!(m < RATIO_BOUND, "ratios {ratios:?}, median {m}");
}

#[test]
fn without_output_feedback_mpc_refuses_the_two_output_plant() {
    let e = experiment(21, &MPC[..1]).unwrap_err();
    assert!(e.contains("controller.strategy"), "{e}");
}
