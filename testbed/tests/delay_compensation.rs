//! `gpc-ncs` with online identification (`[controller.gpc.rls]`), with and without delay
//! compensation (`[controller.gpc.compensation]`), against the plain `gpc-ncs` on the thesis's
//! plant at a long round trip (J = 35 each way, about 86 ms): on the same seeds both track
//! with a small fraction of the plain law's IAE, which runs the nominal model open loop over
//! the delay (the sweeps and their numbers are in docs/reproduction.md, "Beyond the thesis:
//! the tolerated network").

// Test helpers outside #[test] functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine::{self, RunSummary};

/// An 8 s run of `thesis-fig3-3.toml` at J = 35 each way with `sets`.
fn run(seed: u64, sets: &[&str]) -> RunSummary {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/thesis-fig3-3.toml");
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
    let experiment = Experiment::load_with_overrides(path, &overrides).unwrap();
    let out = tempfile::Builder::new()
        .prefix("ncs-delay-compensation-")
        .tempdir()
        .unwrap();
    engine::run(&experiment, out.path()).unwrap()
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// The largest median IAE ratio (identified / plain) accepted. Measured on these seeds and
/// 8 s runs: rls 0.116, 0.146, 0.060, 0.269, 0.064 (median 0.116); rls + compensation 0.220,
/// 0.278, 0.212, 0.338, 0.156 (median 0.220). Plain gpc-ncs has IAE 5.2 to 34.8 mm·s there.
const RATIO_BOUND: f64 = 0.35;

#[test]
fn identification_beats_plain_gpc_ncs_at_an_86_ms_round_trip_on_the_same_seeds() {
    let (mut rls, mut compensated) = (Vec::new(), Vec::new());
    for seed in [21, 22, 23, 24, 25] {
        let plain = run(seed, &[]).tracking[0].iae;
        let identified = run(seed, &["controller.gpc.rls.enabled=true"]);
        let both = run(
            seed,
            &[
                "controller.gpc.rls.enabled=true",
                "controller.gpc.compensation.enabled=true",
            ],
        );
        assert_eq!(identified.stroke_limit_faults, 0, "seed {seed}");
        assert_eq!(both.stroke_limit_faults, 0, "seed {seed}");
        rls.push(identified.tracking[0].iae / plain);
        compensated.push(both.tracking[0].iae / plain);
    }
    eprintln!("IAE ratios to plain gpc-ncs: rls {rls:?}, rls + compensation {compensated:?}");
    let (rls_median, compensated_median) = (median(rls.clone()), median(compensated.clone()));
    assert!(
        rls_median < RATIO_BOUND,
        "rls: ratios {rls:?}, median {rls_median}"
    );
    assert!(
        compensated_median < RATIO_BOUND,
        "rls + compensation: ratios {compensated:?}, median {compensated_median}"
    );
}
