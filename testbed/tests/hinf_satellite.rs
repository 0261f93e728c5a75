//! The paper's Example 3 as a simulation test (V12 in docs/hinf.md): our
//! Theorem 1 cannot certify the printed satellite gain in double precision (docs/hinf.md), so
//! the claim `γ = 0.0721` is checked where it can be, in the sampled-data loop. The testbed
//! runs `configs/hinf-example3-satellite.toml` (the `hinf` strategy, the printed gain, random
//! delays in (5, 15) ms, no dropouts, the paper's on-arrival actuator) with `r = sin Ωt` at several Ω, and the achieved
//! `‖e‖₂ / ‖r‖₂` (e = θ2 − y_r at the ticks, as the run report computes it) must stay below the
//! paper's γ. An independent prototype's simulation gives 0.050–0.053 for Ω ∈ [0.1, 8].

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::Path;

use ncs_experiment::Experiment;
use ncs_testbed::{engine, report};
use support::out_dir;

const PAPER_GAMMA: f64 = 0.0721;

fn run_at(omega: f64, dir: &Path) -> f64 {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("configs")
        .join("hinf-example3-satellite.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let period_s = 2.0 * std::f64::consts::PI / omega;
    let text = text.replace(
        "period = \"6.283185307s\"",
        &format!("period = \"{period_s:?}s\""),
    );
    let experiment = Experiment::from_toml_str(&text, &path).unwrap();
    let summary = engine::run(&experiment, dir).unwrap();
    assert_eq!(summary.controller_silent_ticks, 0);
    let ticks = report::tick_errors(dir).unwrap();
    // Output 1 (θ2) is the tracked one; the others have no reference (NaN).
    assert!(ticks.errors[0].iter().all(|e| e.is_nan()));
    let h = ticks.period_s;
    let (mut e2, mut r2) = (0.0, 0.0);
    for (&k, &e) in ticks.k.iter().zip(&ticks.errors[1]) {
        assert!(e.is_finite(), "k = {k}: {e}");
        let r = (omega * k as f64 * h).sin();
        e2 += e * e * h;
        r2 += r * r * h;
    }
    (e2 / r2).sqrt()
}

#[test]
fn the_printed_satellite_gain_tracks_within_the_papers_gamma() {
    let omegas = [0.5, 1.0, 3.0, 8.0];
    let ratios: Vec<f64> = std::thread::scope(|scope| {
        let handles: Vec<_> = omegas
            .iter()
            .map(|&omega| {
                scope.spawn(move || {
                    let dir = out_dir(&format!("ncs-hinf-satellite-{omega}"));
                    run_at(omega, dir.path())
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (omega, ratio) in omegas.iter().zip(&ratios) {
        println!("Omega = {omega} rad/s: ||e||2 / ||r||2 = {ratio:.4} (paper gamma {PAPER_GAMMA})");
        assert!(
            ratio.is_finite() && *ratio < PAPER_GAMMA,
            "Omega = {omega}: {ratio}"
        );
    }
    // The loop really tracks: the error is neither zero (a broken measurement) nor the
    // reference itself (no control).
    assert!(ratios.iter().all(|r| *r > 0.01), "{ratios:?}");
}
