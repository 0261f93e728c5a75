//! The virtual-time engine end to end: determinism, seeds, tracking on an ideal network, the
//! run directory, the thesis's R1 regression through every core, and speed.

// Test helpers outside #[test] functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::Path;
use std::time::Instant;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine;
use support::{config_path, files, out_dir};

/// `configs/default.toml` with overrides.
fn default_with(sets: &[&str]) -> Experiment {
    let overrides: Vec<Override> = sets.iter().map(|s| Override::parse(s).unwrap()).collect();
    Experiment::load_with_overrides(config_path("default.toml"), &overrides).unwrap()
}

/// The ideal network: no delay, loss or juggling (the default profile).
const IDEAL: [&str; 4] = [
    "network.uplink.juggle=0",
    "network.downlink.juggle=0",
    "network.uplink.profile={}",
    "network.downlink.profile={}",
];

#[test]
fn the_same_seed_gives_byte_identical_run_directories() {
    let exp = default_with(&["run.duration=3s"]);
    let (scratch_a, scratch_b) = (out_dir("ncs-engine-same-a"), out_dir("ncs-engine-same-b"));
    let (a, b) = (
        scratch_a.path().to_path_buf(),
        scratch_b.path().to_path_buf(),
    );
    let sa = engine::run(&exp, &a).unwrap();
    let sb = engine::run(&exp, &b).unwrap();
    assert_eq!(sa.events, sb.events);
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(
        fa.iter().map(|f| &f.0).collect::<Vec<_>>(),
        fb.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    for ((name, x), (_, y)) in fa.iter().zip(&fb) {
        assert!(x == y, "{name} differs between two runs of the same seed");
    }
    // The default network lost and reordered packets: the comparison covered random draws.
    assert!(
        sa.uplink.lost > 0 && sa.uplink.reordered > 0,
        "{:?}",
        sa.uplink
    );
}

#[test]
fn another_seed_changes_the_random_draws_only() {
    let (scratch_a, scratch_b) = (out_dir("ncs-engine-seed-1"), out_dir("ncs-engine-seed-2"));
    let (a, b) = (
        scratch_a.path().to_path_buf(),
        scratch_b.path().to_path_buf(),
    );
    let s1 = engine::run(&default_with(&["run.duration=3s", "run.seed=1"]), &a).unwrap();
    let s2 = engine::run(&default_with(&["run.duration=3s", "run.seed=2"]), &b).unwrap();
    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).unwrap();
    assert_ne!(read(&a, "network-trace.csv"), read(&b, "network-trace.csv"));
    assert_ne!(read(&a, "plant-trace.csv"), read(&b, "plant-trace.csv"));
    // What is not random stays: the schedule of ticks and the number of packets sent.
    assert_eq!(s1.steps, s2.steps);
    assert_eq!(s1.uplink.sent, s2.uplink.sent);
    assert_eq!(s1.downlink.sent, s2.downlink.sent);
    let column = |d: &Path, f: &str, name: &str| -> Vec<String> {
        let text = read(d, f);
        let c = text
            .lines()
            .next()
            .and_then(|h| h.split(',').position(|n| n == name))
            .unwrap();
        text.lines()
            .map(|l| l.split(',').nth(c).unwrap_or("").to_owned())
            .collect()
    };
    // Controller ticks keep their deadlines whatever the seed.
    assert_eq!(
        column(&a, "controller-trace.csv", "deadline_ns"),
        column(&b, "controller-trace.csv", "deadline_ns")
    );
}

#[test]
fn gpc_ncs_tracks_closely_on_an_ideal_network_and_writes_every_file() {
    let mut sets = vec!["run.duration=6s"];
    sets.extend(IDEAL);
    let scratch = out_dir("ncs-engine-ideal");
    let dir = scratch.path().to_path_buf();
    let summary = engine::run(&default_with(&sets), &dir).unwrap();
    assert_eq!(summary.tracking.len(), 2);
    for (axis, t) in summary.tracking.iter().enumerate() {
        assert_eq!(t.samples, 600);
        // ±10 mm moves: the local loop follows within a millimetre.
        assert!(t.max_abs < 1.0, "axis {axis}: {t:?}");
        assert!(t.iae < 2.0, "axis {axis}: {t:?}");
    }
    assert_eq!((summary.uplink.lost, summary.downlink.lost), (0, 0));
    // Only tick 0 finds its slot empty: the first plan is computed half a millisecond after
    // the actuator's tick 0 (the controller's tick offset) and serves from tick 1 on.
    assert_eq!(summary.actuator_underruns, 1);
    for name in [
        "experiment.toml",
        "plant-trace.csv",
        "plant-stats.json",
        "sensor-trace.csv",
        "sensor-stats.json",
        "controller-trace.csv",
        "controller-stats.json",
        "actuator-trace.csv",
        "actuator-events.csv",
        "actuator-stats.json",
        "network-trace.csv",
        "testbed-stats.json",
    ] {
        let path = dir.join(name);
        let len = std::fs::metadata(&path)
            .unwrap_or_else(|e| panic!("{name}: {e}"))
            .len();
        assert!(len > 0, "{name} is empty");
    }
    let rows = |f: &str| {
        std::fs::read_to_string(dir.join(f))
            .unwrap()
            .lines()
            .count()
            - 1
    };
    assert_eq!(rows("controller-trace.csv"), 600);
    assert_eq!(rows("actuator-trace.csv"), 600);
    assert_eq!(rows("sensor-trace.csv"), 600);
    assert_eq!(rows("plant-trace.csv"), 6000);
    // Start and the final Stop.
    assert_eq!(rows("actuator-events.csv"), 2);
    // The resolved experiment reads back as the same experiment.
    let back = Experiment::load(dir.join("experiment.toml")).unwrap();
    assert_eq!(back, default_with(&sets));
}

#[test]
fn the_thesis_r1_regression_comes_out_of_the_whole_loop() {
    // R1 (control/tests/regression.rs): nominal plant, no quantisation, no filter, constant delays
    // of two steps each way (11 crossings of 1.09 ms: 12 ms, so a sample taken at k reaches the
    // controller's tick k + 2 and a plan sent at k the actuator's tick k + 2), 1200 ticks. The
    // clocks keep the default file's errors (5 ms/100 ppm, -2 ms/-40 ppm): synchronised, they
    // change no tick. (A sensor estimate 20 µs ahead would read the ARX plant's previous sample and
    // break this.)
    let scratch = out_dir("ncs-engine-r1");
    let dir = scratch.path().to_path_buf();
    let exp = default_with(&[
        "run.duration=12s",
        "plant.model.variant=nominal",
        "plant.measurement.quantisation=[]",
        "network.uplink.juggle=10",
        "network.downlink.juggle=10",
        "network.uplink.profile.delay.jitter=0ms",
        "network.downlink.profile.delay.jitter=0ms",
        "network.uplink.profile.loss.probability=0%",
        "network.downlink.profile.loss.probability=0%",
    ]);
    let summary = engine::run(&exp, &dir).unwrap();
    let close = |got: f64, want: f64, what: &str| {
        assert!(
            (got - want).abs() <= 2e-6,
            "{what}: got {got:.7}, want {want}"
        );
    };
    close(summary.tracking[0].iae, 4.597076, "IAE_x");
    close(summary.tracking[1].iae, 2.260017, "IAE_y");
    close(summary.tracking[0].max_abs, 1.254130, "max |e_x|");
    close(summary.tracking[1].max_abs, 0.616678, "max |e_y|");
    // R1's samples of the true outputs at k = 100, 150 and 260 (plant-trace.csv, t = epoch + k h).
    let trace = std::fs::read_to_string(dir.join("plant-trace.csv")).unwrap();
    for (k, want) in [
        (100, [0.656489, 0.837755]),
        (150, [4.374690, 4.693926]),
        (260, [10.028406, 10.003617]),
    ] {
        let t = (summary.epoch_ns + k * 10_000_000).to_string();
        let row = trace
            .lines()
            .find(|l| l.split(',').nth(2) == Some(t.as_str()))
            .unwrap();
        // t_s, k, t_ns, then the outputs.
        let y: Vec<f64> = row
            .split(',')
            .skip(3)
            .take(2)
            .map(|v| v.parse().unwrap())
            .collect();
        for axis in 0..2 {
            assert!((y[axis] - want[axis]).abs() <= 1e-6, "k = {k}: {y:?}");
        }
    }
}

#[test]
fn clock_errors_are_learnt_by_the_time_base() {
    // The default file gives the controller 5 ms and 100 ppm, the sensor -2 ms and -40 ppm;
    // each ticks through its estimate, which the run compares with the truth.
    let scratch = out_dir("ncs-engine-clocks");
    let dir = scratch.path().to_path_buf();
    let summary = engine::run(&default_with(&["run.duration=2s"]), &dir).unwrap();
    for role in ["controller", "sensor"] {
        let clock = &summary.clocks[role];
        assert!(
            !clock.reference && clock.estimates >= 1,
            "{role}: {clock:?}"
        );
        assert!(clock.error_at_ticks.count > 0);
        // Milliseconds of offset reduced to well under a millisecond.
        assert!(
            clock.error_at_ticks.max_abs_ns < 200_000,
            "{role}: {clock:?}"
        );
    }
    assert!(summary.clocks["actuator"].reference);
    assert_eq!(summary.clocks["actuator"].error_at_ticks.max_abs_ns, 0);
}

#[test]
fn a_short_run_is_much_faster_than_real_time() {
    // Not a benchmark (`ncs sim` prints the speed): a guard against an engine that sleeps or
    // spins. Two simulated seconds in debug take a fraction of a second; the bound leaves
    // room for a VM that stalls.
    let scratch = out_dir("ncs-engine-fast");
    let dir = scratch.path().to_path_buf();
    let started = Instant::now();
    engine::run(&default_with(&["run.duration=2s"]), &dir).unwrap();
    let elapsed = started.elapsed();
    assert!(elapsed.as_secs_f64() < 20.0, "{elapsed:?}");
}

#[test]
fn errors_name_what_is_wrong() {
    // A sensor that reads fewer channels than the plant has is refused when the file is
    // checked, before any engine starts, naming the key and the plant's count.
    let overrides = [Override::parse("sensor.channels=1").unwrap()];
    let err = Experiment::load_with_overrides(config_path("default.toml"), &overrides)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("key `sensor.channels`: expected the plant's number of outputs (2), found 1"),
        "{err}"
    );
}

#[test]
fn with_a_key_every_packet_is_tagged_and_accepted() {
    let exp = default_with(&["run.duration=1s"]);
    let (scratch_plain, scratch_tagged) =
        (out_dir("ncs-engine-plain"), out_dir("ncs-engine-tagged"));
    let (plain, tagged) = (
        scratch_plain.path().to_path_buf(),
        scratch_tagged.path().to_path_buf(),
    );
    engine::run(&exp, &plain).unwrap();
    let options = engine::Options {
        key: Some(ncs_protocol::Key::from_bytes([7; 32])),
        ..engine::Options::default()
    };
    let summary = engine::run_with(&exp, &tagged, &options).unwrap();
    let first_len = |dir: &Path| -> usize {
        let trace = std::fs::read_to_string(dir.join("network-trace.csv")).unwrap();
        trace
            .lines()
            .nth(1)
            .unwrap()
            .split(',')
            .nth(4)
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(first_len(&tagged) > first_len(&plain));
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tagged.join("controller-stats.json")).unwrap(),
    )
    .unwrap();
    let decode = &stats["node"]["decode"];
    assert_eq!(decode["accepted"].as_u64(), Some(summary.uplink.delivered));
    assert_eq!(decode["bad_tag"].as_u64(), Some(0));
}
