//! The Ch. 4 MPC through every core in virtual time: `configs/thesis-fig4-6-d3.toml` (the
//! thesis's X-axis model from 5 mm, full state packets, plans through a 3-entry FIFO, zero
//! fallback) regulates, and does better than no control at all.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::Path;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine;
use support::out_dir;

fn fig4_6(sets: &[&str]) -> Experiment {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("configs")
        .join("thesis-fig4-6-d3.toml");
    let overrides: Vec<Override> = sets.iter().map(|s| Override::parse(s).unwrap()).collect();
    Experiment::load_with_overrides(path, &overrides).unwrap()
}

/// One column of a CSV trace, parsed (empty cells skipped).
fn column(dir: &Path, file: &str, name: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(dir.join(file)).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    // A labelled column (`y_true0:x-position[mm]`) goes by its name.
    let i = header
        .iter()
        .position(|h| h.split(':').next() == Some(name))
        .unwrap();
    lines
        .filter_map(|l| l.split(',').nth(i).and_then(|v| v.parse().ok()))
        .collect()
}

#[test]
fn mpc_regulates_from_5_mm_through_a_three_step_fifo() {
    let scratch = out_dir("ncs-mpc-loop-d3");
    let dir = scratch.path().to_path_buf();
    let summary = engine::run(&fig4_6(&["run.duration=3s"]), &dir).unwrap();
    assert_eq!(summary.controller_silent_ticks, 0);
    // Four outputs tracked against the constant zero reference: the full state.
    assert_eq!(summary.tracking.len(), 4);
    let y = column(&dir, "controller-trace.csv", "y0");
    assert_eq!(y[0], 5.0);
    let tail = y[y.len() - 50..].iter().fold(0.0f64, |a, v| a.max(v.abs()));
    assert!(tail < 0.05, "|y| up to {tail} mm in the last 0.5 s");
    // Every plan is the whole horizon, and the actuator applies each plan 3 + 1 steps late
    // (the FIFO, then the actuator's tick at k h before the plan of tick k leaves).
    let steps = column(&dir, "controller-trace.csv", "plan_steps");
    assert!(steps.iter().all(|s| *s == 15.0));
    let k = column(&dir, "actuator-trace.csv", "k");
    let computed = column(&dir, "actuator-trace.csv", "plan_computed_at");
    assert!(computed.len() > 250);
    let offset = k.len() - computed.len();
    assert!(computed.iter().zip(&k[offset..]).all(|(c, k)| k - c == 4.0));
    let u = column(&dir, "actuator-trace.csv", "u0");
    assert!(u.iter().all(|u| u.abs() <= 8.4 + 1e-9));
    drop(scratch);

    // A FIFO of 14 delays every plan by 15 = H steps: each arrives exhausted and the actuator
    // applies zero throughout, the model's free response. The controller must beat it.
    let open_scratch = out_dir("ncs-mpc-loop-open");
    let open = open_scratch.path().to_path_buf();
    let free = engine::run(
        &fig4_6(&[
            "run.duration=3s",
            "network.downlink.profile.step-fifo.depth=14",
        ]),
        &open,
    )
    .unwrap();
    assert!(
        column(&open, "actuator-trace.csv", "u0")
            .iter()
            .all(|u| *u == 0.0)
    );
    assert!(
        summary.tracking[0].iae < free.tracking[0].iae,
        "closed {} vs free {}",
        summary.tracking[0].iae,
        free.tracking[0].iae
    );
}
