//! The servo's safety layer (`[controller.servo.safety]`) and its control modes end to end in
//! virtual time, on `configs/thesis-ch7-pid.toml` (the `hydraulic` plant at 200 Hz):
//!
//! * the thesis's oscillatory gain set (0.1, 0.08, 30.0), scheduled at 1 s, is refused by the
//!   closed-loop check on both axes: the gains stay the good ones, the refusals are in the
//!   controller trace and in `summary.json`;
//! * with the closed-loop check off the same change goes through, the oscillation leaves the
//!   envelope (`|y_m − y|` above 2 mm) and the layer falls back to the baseline, which tracks
//!   again;
//! * the summary's Table 7.8 energies and time per mode are those of the controller trace.

// Test helpers outside #[test] functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::{Path, PathBuf};

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine;
use ncs_testbed::report::{self, ReportOptions};

use support::Csv;

fn config(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("configs")
        .join(name)
}

fn run(dir: &Path, config_file: &str, sets: &[&str]) -> (PathBuf, report::Summary) {
    let overrides: Vec<Override> = sets.iter().map(|s| Override::parse(s).unwrap()).collect();
    let experiment = Experiment::load_with_overrides(config(config_file), &overrides).unwrap();
    let out = dir.join("run");
    engine::run(&experiment, &out).unwrap();
    let options = ReportOptions {
        skip_plots: true,
        ..Default::default()
    };
    let summary = report::build_with(&out, &options).unwrap();
    (out, summary)
}

const OSCILLATORY_AT_1S: &str = "controller.servo.schedule=[{at=\"1s\", kp=0.1, ki=0.08, kd=30.0}]";

#[test]
fn an_unstable_gain_set_is_refused() {
    let dir = tempfile::Builder::new()
        .prefix("ncs-servo-safety-refused-")
        .tempdir()
        .unwrap();
    let (out, summary) = run(
        dir.path(),
        "thesis-ch7-pid.toml",
        &[
            "run.duration=\"3s\"",
            OSCILLATORY_AT_1S,
            "controller.servo.safety={}",
        ],
    );
    let safety = summary.safety.expect("a safety summary");
    assert_eq!((safety.refused, safety.fallbacks), (2, 0), "{safety:?}");
    let trace = Csv::read(&out.join("controller-trace.csv"));
    let kp = trace.column("kp0");
    let refused = trace.column("safety_refused");
    let k = trace.column("k");
    for ((k, kp), refused) in k.iter().zip(&kp).zip(&refused) {
        let (Some(k), Some(kp), Some(refused)) = (k, kp, refused) else {
            continue;
        };
        assert_eq!(*kp, 4.3, "tick {k}");
        // 1 s is tick 200: both channels refused there.
        assert_eq!(*refused, if *k < 200.0 { 0.0 } else { 2.0 }, "tick {k}");
    }
}

#[test]
fn leaving_the_envelope_falls_back_to_the_baseline() {
    let dir = tempfile::Builder::new()
        .prefix("ncs-servo-safety-fallback-")
        .tempdir()
        .unwrap();
    let (out, summary) = run(
        dir.path(),
        "thesis-ch7-pid.toml",
        &[
            "run.duration=\"12s\"",
            OSCILLATORY_AT_1S,
            "controller.servo.safety={stability=false, error-limit=2.0, latch=\"2s\"}",
        ],
    );
    let safety = summary.safety.expect("a safety summary");
    assert!(safety.fallbacks >= 1, "{safety:?}");
    assert_eq!(safety.refused, 0, "{safety:?}");
    assert!(safety.latched_at_end, "nobody re-armed it");
    let trace = Csv::read(&out.join("controller-trace.csv"));
    let (k, kp, ym, y) = (
        trace.column("k"),
        trace.column("kp0"),
        trace.column("ym0"),
        trace.column("y0"),
    );
    let rows: Vec<(f64, f64, f64, f64)> = (0..k.len())
        .filter_map(|i| Some((k[i]?, kp[i]?, ym[i]?, y[i]?)))
        .collect();
    // The oscillatory gains from 1 s, then back to the good gains at the fallback.
    let accepted = rows
        .iter()
        .find(|r| r.1 == 0.1)
        .expect("the change accepted")
        .0;
    assert_eq!(accepted, 200.0);
    let fell_back = rows
        .iter()
        .find(|r| r.0 > accepted && r.1 == 4.3)
        .expect("a fallback")
        .0;
    // At the tick it fell back the model error had left the 2 mm envelope (the row holds the
    // tick's y_m and y, and the gains the servo ran the tick with).
    let at = rows.iter().find(|r| r.0 == fell_back).unwrap();
    assert!((at.2 - at.3).abs() > 2.0, "{at:?}");
    // From the next square-wave step on (the 10 s period's steps at 5 s and 10 s), the
    // baseline tracks the model within 1.5 mm again.
    let next_step = if fell_back < 1000.0 { 1000.0 } else { 2000.0 };
    let worst = rows
        .iter()
        .filter(|r| r.0 >= next_step + 200.0 && r.0 < next_step + 1000.0)
        .map(|r| (r.2 - r.3).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1.5, "fell back at {fell_back}, then {worst}");
}

#[test]
fn the_summary_has_table_7_8s_energies_and_the_time_per_mode() {
    let dir = tempfile::Builder::new()
        .prefix("ncs-servo-energies-")
        .tempdir()
        .unwrap();
    let (out, summary) = run(dir.path(), "thesis-ch7-mrfc.toml", &["run.duration=\"6s\""]);
    assert!(summary.safety.is_none());
    let x = &summary.tracking[0];
    let modes = x.time_in_mode.unwrap();
    let seconds = (summary.run.last_tick - summary.run.first_tick + 1) as f64 * 0.005;
    assert!(
        (modes.mrfc - seconds).abs() < 1e-6,
        "{modes:?} of {seconds}"
    );
    assert_eq!((modes.all_off, modes.mrafc), (0.0, 0.0));
    // By hand from the trace over the evaluated ticks.
    let trace = Csv::read(&out.join("controller-trace.csv"));
    let (k, u, ym, y) = (
        trace.column("k"),
        trace.column("u0"),
        trace.column("ym0"),
        trace.column("y0"),
    );
    let (first, last) = (summary.run.first_tick as f64, summary.run.last_tick as f64);
    let (mut du2, mut e2, mut previous) = (0.0, 0.0, None::<f64>);
    for i in 0..k.len() {
        let Some(k) = k[i] else { continue };
        if k < first || k > last {
            continue;
        }
        if let Some(u) = u[i] {
            if let Some(p) = previous {
                du2 += (u - p) * (u - p);
            }
            previous = Some(u);
        }
        if let (Some(ym), Some(y)) = (ym[i], y[i]) {
            e2 += (ym - y) * (ym - y);
        }
    }
    let energy = x.control_energy.unwrap();
    let model = x.model_error_energy.unwrap();
    assert!((energy - du2).abs() <= 1e-9 * du2, "{energy} {du2}");
    assert!((model - e2).abs() <= 1e-9 * e2.max(1e-12), "{model} {e2}");
    assert!(energy > 0.0 && model > 0.0);
}
