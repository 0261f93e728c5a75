//! A run driven in slices of virtual time ([`engine::Simulation`]), as `ncs sim --serve` paces
//! it, with the controller's telemetry windows taken on the way: the same run directory byte
//! for byte as a run in one go, and windows that are the controller's own ticks.

// Test helpers outside #[test] functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::Path;

use ncs_experiment::{Experiment, Override};
use ncs_protocol::Telemetry;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_testbed::engine;
use support::{config_path, files, out_dir};

fn load(name: &str, sets: &[&str]) -> Experiment {
    let overrides: Vec<Override> = sets.iter().map(|s| Override::parse(s).unwrap()).collect();
    Experiment::load_with_overrides(config_path(name), &overrides).unwrap()
}

/// The controller trace's `y` columns by tick: `k -> y`.
fn measured_by_tick(dir: &Path, outputs: usize) -> std::collections::BTreeMap<u64, Vec<f64>> {
    let text = std::fs::read_to_string(dir.join(ncs_shell::controller::TRACE_FILE)).unwrap();
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    // A column is named `NAME` or `NAME:signal[unit]`.
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h.split(':').next() == Some(name))
            .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
    };
    let k = col("k");
    let ys: Vec<usize> = (0..outputs).map(|i| col(&format!("y{i}"))).collect();
    lines
        .filter_map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            let y: Option<Vec<f64>> = ys.iter().map(|&c| f[c].parse().ok()).collect();
            Some((f[k].parse().ok()?, y?))
        })
        .collect()
}

#[test]
fn a_run_in_slices_with_telemetry_writes_the_run_directory_of_a_run_in_one_go() {
    // The smoke run: a juggling, lossy network (random draws), two outputs, 10 ms period.
    let exp = load("smoke.toml", &["run.duration=\"2s\""]);
    let (scratch_whole, scratch_sliced) = (
        out_dir("ncs-engine-slices-whole"),
        out_dir("ncs-engine-slices-sliced"),
    );
    let (whole, sliced) = (scratch_whole.path(), scratch_sliced.path());
    let summary_whole = engine::run(&exp, whole).unwrap();

    let options = engine::Options {
        telemetry_rate_hz: Some(50.0),
        ..engine::Options::default()
    };
    let mut simulation = engine::Simulation::new(&exp, sliced, &options).unwrap();
    let epoch = simulation.epoch();
    assert_eq!(
        simulation.end() - epoch,
        TimeDelta::from_millis(2000),
        "the end is the epoch plus the duration"
    );
    // Uneven slices, 7 and 13 ms of virtual time in turn, from before the epoch.
    let mut until = epoch - TimeDelta::from_millis(50);
    let mut windows: Vec<Telemetry> = Vec::new();
    let mut slices = 0;
    while simulation.run_until(until) {
        assert!(simulation.now() <= until);
        while let Some(w) = simulation.poll_telemetry() {
            let last = w.points.last().unwrap().at;
            assert!(
                last <= until,
                "a window from the future: {last:?} > {until:?}"
            );
            windows.push(w);
        }
        if until > epoch + TimeDelta::from_millis(100) && until < simulation.end() {
            // The windows are out as soon as their last tick has run: 2 ticks of 10 ms each
            // (and the tick offset of 0.5 ms).
            let newest = windows.last().unwrap().points.last().unwrap().at;
            assert!(
                until - newest <= TimeDelta::from_millis(21),
                "at {until:?} the newest window ends at {newest:?}"
            );
        }
        until += TimeDelta::from_millis(if slices % 2 == 0 { 7 } else { 13 });
        slices += 1;
    }
    assert!(simulation.is_done());
    windows.extend(std::iter::from_fn(|| simulation.poll_telemetry()));
    let summary_sliced = simulation.finish().unwrap();
    assert!(slices > 150, "{slices} slices");
    assert_eq!(summary_whole.events, summary_sliced.events);

    let (a, b) = (files(whole), files(sliced));
    assert_eq!(
        a.iter().map(|f| &f.0).collect::<Vec<_>>(),
        b.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(
            x == y,
            "{name} differs between a run in slices and one in one go"
        );
    }

    // 200 ticks at 100 Hz in windows of two ticks (50 Hz): 100 windows, each ending on its
    // second tick, its points the controller's own ticks with their deadlines.
    assert_eq!(windows.len(), 100);
    let trace = measured_by_tick(whole, 2);
    let period = TimeDelta::from_millis(10);
    let offset = TimeDelta::from_micros(500);
    let mut previous: Option<RefTime> = None;
    let mut moved = false;
    for (w, window) in windows.iter().enumerate() {
        assert_eq!(window.epoch, epoch);
        assert_eq!(window.law, "gpc-ncs");
        assert_eq!(window.points.last().unwrap().k, 2 * w as u64 + 1);
        for point in &window.points {
            assert_eq!(
                point.at,
                epoch + TimeDelta::from_nanos(point.k as i64 * period.as_nanos()) + offset,
                "the tick's deadline"
            );
            assert!(
                previous.is_none_or(|p| point.at > p),
                "time stamps increase"
            );
            previous = Some(point.at);
            if let Some(y) = trace.get(&point.k)
                && !point.y.is_empty()
            {
                assert_eq!(&point.y, y, "tick {}: the trace's measurement", point.k);
            }
            assert_eq!(point.r.len(), 2);
        }
        moved |= window.points.iter().any(|p| p.y != windows[0].points[0].y);
    }
    assert!(moved, "the measurements never changed");
    assert!(
        windows.iter().filter(|w| !w.points[0].y.is_empty()).count() > 90,
        "most windows carry a measurement"
    );
}

#[test]
fn without_telemetry_there_are_no_windows_and_a_bad_rate_is_refused() {
    let exp = load("smoke.toml", &["run.duration=\"200ms\""]);
    let scratch = out_dir("ncs-engine-slices-none");
    let mut simulation =
        engine::Simulation::new(&exp, scratch.path(), &engine::Options::default()).unwrap();
    simulation.run_to_end();
    assert!(simulation.is_done());
    assert!(simulation.poll_telemetry().is_none());
    simulation.finish().unwrap();

    let scratch = out_dir("ncs-engine-slices-bad-rate");
    let options = engine::Options {
        telemetry_rate_hz: Some(0.0),
        ..engine::Options::default()
    };
    let error = engine::Simulation::new(&exp, scratch.path(), &options).unwrap_err();
    assert!(matches!(error, engine::EngineError::Config(_)), "{error}");
    assert!(error.to_string().contains("telemetry"), "{error}");
}
