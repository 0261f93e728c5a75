//! The adaptation of MRFC's output scaling gain in virtual time on the Ch. 7 case study
//! (`configs/thesis-ch7-mrfc-adaptive.toml`, seed 0, the X axis): started at half the thesis's
//! gain, the adapted run must track the reference model clearly better than the same start
//! held fixed, and a start at the thesis's gain must be left alone (docs/supervisor.md has the
//! ten-seed medians).

// Test helpers outside test functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine;
use ncs_testbed::report::{self, ReportOptions};

/// `(Σ(y_m − y)², Σ(Δu)²)` of the X axis for `config` with the overrides `sets`.
fn run(config: &str, sets: &[&str], dir: &Path, name: &str) -> (f64, f64) {
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(config);
    let overrides: Vec<Override> = sets.iter().map(|s| Override::parse(s).unwrap()).collect();
    let experiment = Experiment::load_with_overrides(file, &overrides).unwrap();
    let out = dir.join(name);
    engine::run(&experiment, &out).unwrap();
    let options = ReportOptions {
        skip_plots: true,
        ..Default::default()
    };
    let summary = report::build_with(&out, &options).unwrap();
    let x = &summary.tracking[0];
    (x.model_error_energy.unwrap(), x.control_energy.unwrap())
}

#[test]
fn adapting_a_halved_scaling_gain_tracks_the_model_better_than_holding_it() {
    let dir = tempfile::Builder::new()
        .prefix("ncs-thesis-ch7-adapt-")
        .tempdir()
        .unwrap();
    let held = run(
        "thesis-ch7-mrfc.toml",
        &["controller.servo.mrfc.output-gain=6.0"],
        dir.path(),
        "held",
    );
    let adapted = run("thesis-ch7-mrfc-adaptive.toml", &[], dir.path(), "adapted");
    // `ncs sim`, seed 0: 7,801 mm² held against 1,490 mm² adapted; over ten seeds the held
    // runs span 7,785 to 8,116 and the adapted 1,301 to 1,640, so a factor of two is far
    // inside the effect and far outside what the noise moves.
    assert!(
        adapted.0 < 0.5 * held.0,
        "held {held:?}, adapted {adapted:?}"
    );
    // At the thesis's gain the responses are within the dead zone: the same run as fixed.
    let thesis = run("thesis-ch7-mrfc.toml", &[], dir.path(), "thesis");
    let thesis_adapted = run(
        "thesis-ch7-mrfc-adaptive.toml",
        &["controller.servo.mrfc.output-gain=12.0"],
        dir.path(),
        "thesis-adapted",
    );
    assert!(
        (thesis_adapted.0 - thesis.0).abs() <= 0.05 * thesis.0,
        "fixed {thesis:?}, adapted {thesis_adapted:?}"
    );
}
