//! Sweeps: grid expansion from a sweep file and flags, parallel execution, the CSV and the
//! figure; once with a synthetic runner whose metrics are known exactly, once with the real
//! virtual-time engine.
// Test helpers outside #[test] functions: a failed write should fail the test at once.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use tempfile::TempDir;

use ncs_experiment::Experiment;
use ncs_testbed::report::sweep::{self, ExecuteOptions, GridAxis, Plan, Seeds};

/// A fresh directory, removed when the returned `TempDir` drops (also when the test fails),
/// unless `NCS_KEEP_TEST_DIRS` is set (to look at the sweep's runs, CSV and figure).
fn fresh_dir(name: &str) -> TempDir {
    let mut dir = tempfile::Builder::new()
        .prefix(&format!("ncs-sweep-{name}-"))
        .tempdir()
        .unwrap();
    if std::env::var_os("NCS_KEEP_TEST_DIRS").is_some() {
        dir.disable_cleanup(true);
        eprintln!("NCS_KEEP_TEST_DIRS: keeping {}", dir.path().display());
    }
    dir
}

const BASE: &str = "[run]\nname = \"sw\"\nduration = \"100ms\"\nseed = 7\n";

/// Writes the sweep file and its base experiment; returns the sweep file.
fn sweep_file(dir: &Path, sweep: &str) -> PathBuf {
    std::fs::write(dir.join("base.toml"), BASE).unwrap();
    let path = dir.join("sweep.toml");
    std::fs::write(&path, sweep).unwrap();
    path
}

const SWEEP: &str = r#"
[sweep]
experiment = "base.toml"
seeds = 2
set = ["run.duration=50ms"]

[[sweep.grid]]
key = "network.uplink.juggle+network.downlink.juggle"
values = [0, 4]

[[sweep.grid]]
key = "controller.strategy"
values = ["gpc-ncs", "gpc-local"]

[sweep.baseline]
set = ["controller.strategy=gpc-local"]
"#;

#[test]
fn the_grid_expands_to_every_point_and_seed() {
    let scratch = fresh_dir("expand");
    let dir = scratch.path().to_path_buf();
    let plan = Plan::load(&sweep_file(&dir, SWEEP)).unwrap();
    assert_eq!(plan.points().len(), 4);
    let e = plan.expand().unwrap();
    assert_eq!(e.runs.len(), 8);
    assert_eq!(
        e.keys,
        vec![
            "network.uplink.juggle+network.downlink.juggle",
            "controller.strategy"
        ]
    );
    // Points in grid order (last axis fastest), seeds innermost from run.seed.
    let names: Vec<&str> = e.runs.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "p000-s7", "p000-s8", "p001-s7", "p001-s8", "p002-s7", "p002-s8", "p003-s7", "p003-s8"
        ]
    );
    let r = &e.runs[5];
    assert_eq!(r.point, 2);
    assert_eq!(r.experiment.run.seed, 8);
    assert_eq!(r.experiment.network.uplink.juggle, 4);
    assert_eq!(r.experiment.network.downlink.juggle, 4);
    assert_eq!(r.experiment.controller.strategy.as_str(), "gpc-ncs");
    assert_eq!(
        r.experiment.run.steps(),
        5,
        "the fixed set applies to every run"
    );
    // One baseline per seed: the strategy is overridden and the network replaced, so points
    // differ no more.
    assert_eq!(e.baselines.len(), 2);
    for b in &e.baselines {
        assert_eq!(b.experiment.network.uplink.juggle, 0);
        assert_eq!(b.experiment.controller.strategy.as_str(), "gpc-local");
    }
    assert_eq!(e.runs[0].baseline, e.runs[6].baseline);
}

#[test]
fn flags_extend_an_experiment_file_and_bad_values_name_the_run() {
    let scratch = fresh_dir("flags");
    let dir = scratch.path().to_path_buf();
    std::fs::write(dir.join("base.toml"), BASE).unwrap();
    let mut plan = Plan::load(&dir.join("base.toml")).unwrap();
    plan.spec
        .grid
        .push(GridAxis::parse("network.downlink.juggle=1,2,3").unwrap());
    plan.spec.seeds = Seeds::List(vec![21, 22]);
    let e = plan.expand().unwrap();
    assert_eq!(e.runs.len(), 6);
    assert!(e.baselines.is_empty());
    assert_eq!(e.runs[3].experiment.run.seed, 22);
    assert_eq!(e.runs[3].experiment.network.downlink.juggle, 2);

    plan.spec
        .grid
        .push(GridAxis::parse("controller.strategy=gpc-ncs,no-such-strategy").unwrap());
    let err = plan.expand().unwrap_err().to_string();
    assert!(
        err.contains(
            "run p001-s21 (network.downlink.juggle=1, controller.strategy=no-such-strategy)"
        ),
        "{err}"
    );
}

/// Writes a run directory whose output 0 misses a zero reference by `juggle / 10` mm at
/// every tick k = 1..n-1 (tick 0 has no plant row), and output 1 by 1 mm.
fn synthetic_runner(exp: &Experiment, dir: &Path) -> Result<(), String> {
    let period_ns = exp.run.period.as_nanos();
    let n = exp.run.steps() as i64;
    let e0 = f64::from(exp.network.downlink.juggle) / 10.0;
    let plant_header = plant_sim::record::header(2, 2);
    let mut plant = vec![plant_header];
    for k in 1..n {
        plant.push(format!("{k},{},{e0},1,{e0},1,0,0,0,0,", k * period_ns));
    }
    std::fs::write(dir.join("plant-trace.csv"), plant.join("\n") + "\n")
        .map_err(|e| e.to_string())?;
    std::fs::write(
        dir.join("plant-stats.json"),
        format!(r#"{{"epoch-ns": 0, "physics-step-ns": {period_ns}}}"#),
    )
    .map_err(|e| e.to_string())?;
    if exp.controller.strategy.as_str() == "pid" {
        return Err("this runner refuses pid".into());
    }
    Ok(())
}

#[test]
fn a_sweep_runs_in_parallel_and_tabulates_exactly() {
    let scratch = fresh_dir("execute");
    let dir = scratch.path().to_path_buf();
    std::fs::write(dir.join("base.toml"), BASE).unwrap();
    let mut plan = Plan::load(&dir.join("base.toml")).unwrap();
    plan.spec
        .grid
        .push(GridAxis::parse("network.downlink.juggle=0,5,20").unwrap());
    plan.spec
        .grid
        .push(GridAxis::parse("controller.strategy=gpc-ncs,pid").unwrap());
    plan.spec.seeds = Seeds::Count(2);
    let expansion = plan.expand().unwrap();
    let out = dir.join("out");
    let reported = std::sync::Mutex::new(Vec::new());
    let outcomes = sweep::execute(
        &expansion,
        &ExecuteOptions {
            out: out.clone(),
            jobs: 3,
            plots_per_run: false,
        },
        &synthetic_runner,
        &|progress| {
            let entry = match progress {
                sweep::Progress::RunEnded { done, total, .. } => Some((done, total)),
                sweep::Progress::Finished { .. } => None,
            };
            reported.lock().unwrap().push(entry);
        },
    );
    // One report per run, counting up to the total, then the closing one.
    let mut reported = reported.into_inner().unwrap();
    assert_eq!(reported.pop(), Some(None), "the closing report comes last");
    let mut done: Vec<usize> = reported
        .iter()
        .map(|r| {
            let (done, total) = r.expect("a run's report");
            assert_eq!(total, 12);
            done
        })
        .collect();
    done.sort_unstable();
    assert_eq!(done, (1..=12).collect::<Vec<_>>());
    assert_eq!(outcomes.len(), 12);
    let h = 0.01;
    for o in &outcomes {
        let juggle = o.spec.experiment.network.downlink.juggle;
        match (&o.result, o.spec.experiment.controller.strategy.as_str()) {
            (Ok(s), "gpc-ncs") => {
                // 9 evaluated ticks (k = 1..9) of |e| = juggle / 10.
                assert_eq!(s.tracking[0].error.samples, 9);
                assert_eq!(
                    s.tracking[0].error.iae,
                    9.0 * (f64::from(juggle) / 10.0) * h
                );
                assert_eq!(s.tracking[1].error.max_abs_error, 1.0);
            }
            (Err(e), "pid") => assert!(e.contains("this runner refuses pid"), "{e}"),
            (r, strategy) => panic!("{} {strategy}: {r:?}", o.spec.name),
        }
    }

    let csv = sweep::csv(&expansion.keys, &outcomes);
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 13);
    let header: Vec<&str> = rows[0].split(',').collect();
    assert_eq!(
        &header[..6],
        &[
            "run",
            "point",
            "seed",
            "network.downlink.juggle",
            "controller.strategy",
            "status"
        ]
    );
    assert_eq!(header.last(), Some(&"error"));
    let iae = header.iter().position(|c| *c == "iae.0").unwrap();
    // p002 is juggle 5, gpc-ncs; seeds 7 and 8.
    let p002: Vec<&str> = rows[5].split(',').collect();
    assert_eq!(&p002[..6], &["p002-s7", "2", "7", "5", "gpc-ncs", "ok"]);
    assert_eq!(p002[iae].parse::<f64>().unwrap(), 9.0 * 0.5 * h);
    let failed: Vec<&str> = rows[3].split(',').collect();
    assert_eq!(&failed[..6], &["p001-s7", "1", "7", "0", "pid", "failed"]);
    assert!(rows[3].ends_with("this runner refuses pid"), "{}", rows[3]);

    // The figure's lines: one per strategy that succeeded, seeds averaged, sorted by x.
    let lines = sweep::lines(&outcomes, "network.downlink.juggle", "iae.0", None).unwrap();
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0].label, "controller.strategy=gpc-ncs");
    let xs: Vec<f64> = lines[0].points.iter().map(|p| p.0).collect();
    assert_eq!(xs, vec![0.0, 5.0, 20.0]);
    assert_eq!(lines[0].points[2].1, 9.0 * 2.0 * h);
    let files = sweep::plot(
        &out,
        "fig",
        "test sweep",
        &lines,
        "network.downlink.juggle",
        "iae.0",
    )
    .unwrap();
    for f in files {
        assert!(
            std::fs::metadata(out.join(&f)).unwrap().len() > 10_000,
            "{f}"
        );
    }
    assert!(sweep::lines(&outcomes, "no-such-key", "iae.0", None).is_err());
    // With a metric on x, the first grid key moves along the line: still one line per
    // strategy, x the measured value.
    let by_metric = sweep::lines(&outcomes, "max-abs-error.0", "iae.0", None).unwrap();
    assert_eq!(by_metric.len(), 1);
    let xs: Vec<f64> = by_metric[0].points.iter().map(|p| p.0).collect();
    assert_eq!(xs, vec![0.0, 0.5, 2.0]);
}

#[test]
fn a_sweep_on_the_engine_has_normalized_iae() {
    let scratch = fresh_dir("engine");
    let dir = scratch.path().to_path_buf();
    let file = sweep_file(
        &dir,
        r#"
[sweep]
experiment = "base.toml"
set = [
    "run.duration=2s",
    "network.uplink.profile.delay.base=1ms",
    "network.downlink.profile.delay.base=1ms",
]

[[sweep.grid]]
key = "network.uplink.juggle+network.downlink.juggle"
values = [0, 15]

[sweep.baseline]
"#,
    );
    let plan = Plan::load(&file).unwrap();
    let expansion = plan.expand().unwrap();
    assert_eq!((expansion.runs.len(), expansion.baselines.len()), (2, 1));
    let runner = |exp: &Experiment, dir: &Path| {
        ncs_testbed::engine::run(exp, dir)
            .map(|_| ())
            .map_err(|e| e.to_string())
    };
    let outcomes = sweep::execute(
        &expansion,
        &ExecuteOptions {
            out: dir.join("out"),
            jobs: 0,
            plots_per_run: false,
        },
        &runner,
        &|_| {},
    );
    for o in &outcomes {
        let s = o.result.as_ref().unwrap();
        let n = s.tracking[0].normalized_iae.unwrap();
        assert!(n.is_finite() && n > 0.0, "{}: nIAE {n}", o.spec.name);
        assert!(s.delays.round_trip_ms.is_some());
    }
    // Juggling 15 times each way takes longer than the direct link.
    let rt = |i: usize| {
        outcomes[i]
            .result
            .as_ref()
            .unwrap()
            .delays
            .round_trip_ms
            .unwrap()
            .mean
    };
    assert!(rt(1) > rt(0) + 10.0, "{} vs {}", rt(1), rt(0));
    let csv = sweep::csv(&expansion.keys, &outcomes);
    assert!(csv.lines().nth(1).unwrap().contains(",0,ok,"), "{csv}");
    assert!(csv.lines().next().unwrap().contains(",niae.0,"), "{csv}");
}
