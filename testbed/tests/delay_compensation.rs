//! `gpc-ncs` with delay compensation (`[controller.gpc.compensation]`) against the plain
//! `gpc-ncs` on the thesis's plant at a long round trip (J = 35 each way, about 86 ms): on the
//! same seeds the compensated law tracks with a fraction of the plain law's IAE (the sweeps
//! and their numbers are in docs/reproduction.md, "Beyond the thesis: the tolerated network").

// Test helpers outside #[test] functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine::{self, RunSummary};

fn run(seed: u64, compensated: bool) -> RunSummary {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/thesis-fig3-3.toml");
    let sets = [
        "run.duration=DURATION".replace("DURATION", DURATION),
        "network.uplink.juggle=35".to_owned(),
        "network.downlink.juggle=35".to_owned(),
        format!("controller.gpc.compensation.enabled={compensated}"),
        format!("run.seed={seed}"),
    ];
    let overrides: Vec<Override> = sets.iter().map(|s| Override::parse(s).unwrap()).collect();
    let experiment = Experiment::load_with_overrides(path, &overrides).unwrap();
    let out = tempfile::Builder::new()
        .prefix("ncs-delay-compensation-")
        .tempdir()
        .unwrap();
    engine::run(&experiment, out.path()).unwrap()
}

const DURATION: &str = "8s";

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

#[test]
fn compensation_beats_plain_gpc_ncs_at_an_86_ms_round_trip_on_the_same_seeds() {
    let mut ratios = Vec::new();
    for seed in [21, 22, 23, 24, 25] {
        let plain = run(seed, false);
        let compensated = run(seed, true);
        assert_eq!(compensated.stroke_limit_faults, 0, "seed {seed}");
        ratios.push(compensated.tracking[0].iae / plain.tracking[0].iae);
    }
    let ratio = median(ratios.clone());
    assert!(ratio < RATIO_BOUND, "IAE ratios {ratios:?}, median {ratio}");
}

const RATIO_BOUND: f64 = 0.5;
