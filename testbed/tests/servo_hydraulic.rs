//! The thesis's Ch. 7 I-PD servo (`controller.strategy = "servo"`, the good gains 4.3, 0.077,
//! 2.2) on the physical `hydraulic` plant, end to end in virtual time: the 5 mm square wave of
//! period 10 s at the thesis's 200 Hz servo rate, over a fixed 0.5 ms network each way (the
//! thesis's servo runs on the control server itself, next to the plant).
//!
//! Measured from the plant's ground truth (`plant-trace.csv`, X axis) with the attribute
//! extractor of `ncs-supervisor`: every half-cycle after the first rises to 95 % within
//! 0.5–0.8 s, with less than 1 % overshoot and less than 0.5 % offset: what the same servo does
//! on the same plant in the supervisor's direct-loop replay (`docs/supervisor.md`: 0.67 s,
//! no overshoot, no offset). The Y axis tracks the same wave.

// Test helpers outside #[test] functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::{Path, PathBuf};

use ncs_experiment::{Experiment, Override};
use ncs_supervisor::attributes::extract;
use ncs_testbed::engine::{self, RunSummary};

use support::Csv;

/// The servo period (ns) and the square wave's half-period in servo periods.
const PERIOD_NS: i64 = 5_000_000;
const HALF: usize = 1_000;

fn default_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("configs")
        .join("default.toml")
}

fn run(dir: &Path) -> (PathBuf, RunSummary) {
    let sets = [
        "run.duration=\"30s\"",
        "run.period=\"5ms\"",
        "sensor.period=5ms",
        "plant.model={kind=\"hydraulic\"}",
        "controller.strategy=\"servo\"",
        "controller.reference={kind=\"square\", amplitude=5.0, period=\"10s\"}",
        "network.uplink.juggle=0",
        "network.downlink.juggle=0",
        "network.uplink.profile={delay={base=\"0.5ms\"}}",
        "network.downlink.profile={delay={base=\"0.5ms\"}}",
    ];
    let overrides: Vec<Override> = sets.iter().map(|s| Override::parse(s).unwrap()).collect();
    let experiment = Experiment::load_with_overrides(default_config(), &overrides).unwrap();
    let out = dir.join("run");
    let summary = engine::run(&experiment, &out).unwrap();
    (out, summary)
}

#[test]
fn the_thesis_servo_tracks_the_square_wave_on_the_hydraulic_axis() {
    let dir = tempfile::Builder::new()
        .prefix("ncs-servo-hydraulic-")
        .tempdir()
        .unwrap();
    let (out, summary) = run(dir.path());
    assert_eq!(summary.period_ns, PERIOD_NS);
    let trace = Csv::read(&out.join("plant-trace.csv"));
    let t = trace.column("t_ns");
    let y = trace.column("y_true0");
    // The true X position at each servo instant epoch + n h; the trace's rows end each 1 ms
    // plant step after the epoch, and at the epoch the piston rests at 0 mm.
    let mut x = vec![0.0];
    for (t, y) in t.iter().zip(&y) {
        let since = t.unwrap() as i64 - summary.epoch_ns;
        if since >= 0 && since % PERIOD_NS == 0 {
            let n = (since / PERIOD_NS) as usize;
            if n == x.len() {
                x.push(y.unwrap());
            }
        }
    }
    assert!(x.len() >= 6 * HALF - 1, "{} servo instants", x.len());
    // Half-cycles 1 to 4 (the first starts from rest at 0 mm; the last may be cut short).
    for j in 1..5 {
        let window = &x[j * HALF..(j + 1) * HALF];
        let target = if j % 2 == 0 { 5.0 } else { -5.0 };
        let a = extract(window, target, 0.005).unwrap();
        assert!(
            a.rise_time > 0.5 && a.rise_time < 0.8,
            "half-cycle {j}: {a:?}"
        );
        assert!(a.overshoot < 0.01, "half-cycle {j}: {a:?}");
        assert!(a.offset.abs() < 0.005, "half-cycle {j}: {a:?}");
    }
    // Both axes track: the RMS error is that of the square wave's transients, not a failure.
    for (axis, tracking) in summary.tracking.iter().enumerate() {
        assert!(tracking.rms < 2.5, "axis {axis}: {tracking:?}");
    }
}
