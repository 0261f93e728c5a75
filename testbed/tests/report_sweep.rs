//! Sweeps: grid expansion from a sweep file and flags, parallel execution, the CSV and the
//! figure; once with a synthetic runner whose metrics are known exactly, once with the real
//! virtual-time engine. Shards: which run goes where, merging partial results, resuming.
// Test helpers outside #[test] functions: a failed write should fail the test at once.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use tempfile::TempDir;

use ncs_experiment::Experiment;
use ncs_testbed::report::sweep::{
    self, ExecuteOptions, GridAxis, MergeError, Partial, Plan, RunSpec, Seeds, Shard, SweepFigure,
};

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
            resume: None,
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

    // The figure's lines: one per strategy that succeeded, the median over the seeds, sorted
    // by x, with the seeds' range.
    let lines = sweep::lines(&outcomes, "network.downlink.juggle", "iae.0", None).unwrap();
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0].label, "strategy = gpc-ncs");
    assert_eq!(lines[0].ranges.len(), lines[0].points.len());
    for ((x, y), (rx, lo, hi)) in lines[0].points.iter().zip(&lines[0].ranges) {
        assert!(x == rx && lo <= y && y <= hi, "{:?}", lines[0]);
    }
    let xs: Vec<f64> = lines[0].points.iter().map(|p| p.0).collect();
    assert_eq!(xs, vec![0.0, 5.0, 20.0]);
    assert_eq!(lines[0].points[2].1, 9.0 * 2.0 * h);
    let files = sweep::plot(
        &out,
        "fig",
        "test sweep",
        &lines,
        "iae.0",
        ("network.downlink.juggle", "iae.0"),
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
            resume: None,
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

/// `(parameters, seed)` of a run, as text: what its shard depends on.
fn run_key(r: &RunSpec) -> String {
    format!("{} seed {}", sweep::plan::describe(&r.params), r.seed)
}

#[test]
fn every_run_is_in_one_shard_the_shards_are_balanced_and_a_seed_added_moves_no_run() {
    let scratch = fresh_dir("shards");
    let dir = scratch.path().to_path_buf();
    let mut plan = Plan::load(&sweep_file(&dir, SWEEP)).unwrap();
    let whole = plan.expand().unwrap();
    // The rule is part of the on-disk contract (shards made by one build are merged by
    // another): (rank of the point by its hash + seed) mod N, the same on every platform.
    assert_eq!(sweep::shards(&whole, 3), [2, 0, 0, 1, 1, 2, 1, 2]);
    for count in 1..=5 {
        let of = sweep::shards(&whole, count);
        let mut seen: Vec<String> = Vec::new();
        let mut sizes = Vec::new();
        for index in 0..count {
            let part = whole.shard(Shard { index, count });
            sizes.push(part.runs.len());
            for r in &part.runs {
                let i = whole.runs.iter().position(|w| w.name == r.name).unwrap();
                assert_eq!(of[i], index);
                seen.push(r.name.clone());
                // Baselines keep their names, and each run its own.
                let mine = r.baseline.map(|b| part.baselines[b].name.clone());
                let original = whole.runs[i]
                    .baseline
                    .map(|b| whole.baselines[b].name.clone());
                assert_eq!(mine, original, "{}", r.name);
            }
            // Only the baselines its runs need.
            assert!(part.baselines.iter().all(|b| {
                part.runs
                    .iter()
                    .any(|r| r.baseline.map(|i| &part.baselines[i].name) == Some(&b.name))
            }));
        }
        seen.sort();
        let mut all: Vec<String> = whole.runs.iter().map(|r| r.name.clone()).collect();
        all.sort();
        assert_eq!(seen, all, "{count} shards");
        // 8 runs: every shard within one run of 8 / N.
        let (min, max) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
        assert!(max - min <= 1, "{count} shards: {sizes:?}");
    }
    // Two seeds per point over two shards: one run of each point in each.
    for index in 0..2 {
        let part = whole.shard(Shard { index, count: 2 });
        let mut points: Vec<usize> = part.runs.iter().map(|r| r.point).collect();
        points.dedup();
        assert_eq!(points, vec![0, 1, 2, 3], "shard {index}");
    }

    let shards_of = |e: &sweep::Expansion, count: usize| -> Vec<(String, usize)> {
        e.runs
            .iter()
            .map(run_key)
            .zip(sweep::shards(e, count))
            .collect()
    };
    // More seeds, in a count or a list: the runs there before stay in their shards.
    for count in 2..=5 {
        let before = shards_of(&whole, count);
        for seeds in [
            Seeds::Count(3),
            Seeds::List(vec![7, 8, 40]),
            Seeds::Count(9),
        ] {
            plan.spec.seeds = seeds;
            let more = shards_of(&plan.expand().unwrap(), count);
            for run in &before {
                assert!(more.contains(run), "{count} shards: {run:?} moved");
            }
        }
    }
}

/// Runs `expansion` (a whole sweep or a shard) into `out` with the synthetic runner.
fn execute_into(expansion: &sweep::Expansion, out: &Path, resume: bool) -> Vec<sweep::RunOutcome> {
    sweep::execute(
        expansion,
        &ExecuteOptions {
            out: out.to_owned(),
            jobs: 2,
            plots_per_run: false,
            resume: resume.then(|| "test program".to_owned()),
        },
        &synthetic_runner,
        &|_| {},
    )
}

#[test]
fn shards_merge_into_the_whole_sweeps_csv_and_a_missing_one_is_named() {
    let scratch = fresh_dir("merge");
    let dir = scratch.path().to_path_buf();
    // The synthetic runner's baseline (juggle 0) has no error on output 0: its nIAE is
    // infinite or NaN, which the CSV prints and the merge must read back.
    let plan = Plan::load(&sweep_file(&dir, SWEEP)).unwrap();
    let whole = plan.expand().unwrap();
    let figure = SweepFigure::of(&plan.spec.plot, &whole.keys, true);
    let outcomes = execute_into(&whole, &dir.join("whole"), false);
    let csv = sweep::csv(&whole.keys, &outcomes);
    assert!(csv.contains(",inf,") && csv.contains(",NaN,"), "{csv}");

    let count = 3;
    let mut files = Vec::new();
    for index in 0..count {
        let shard = Shard { index, count };
        let out = dir.join(format!("host-{index}"));
        let part = whole.shard(shard);
        let rows = sweep::rows(&execute_into(&part, &out, false));
        let partial = Partial::new(&whole, shard, "sw", &figure, rows).unwrap();
        files.push(sweep::write_partial(&out, &partial).unwrap());
    }
    let dirs: Vec<PathBuf> = (0..count).map(|i| dir.join(format!("host-{i}"))).collect();
    let merged = sweep::merge(&dirs).unwrap();
    assert_eq!(merged.shards, 3);
    assert_eq!(merged.figure, figure);
    assert_eq!(sweep::csv_of_rows(&merged.keys, &merged.rows), csv);

    // Shard 1 missing: its runs are named.
    let without = [dirs[0].clone(), dirs[2].clone()];
    let missing: Vec<String> = whole
        .runs
        .iter()
        .zip(sweep::shards(&whole, count))
        .filter(|(_, s)| *s == 1)
        .map(|(r, _)| r.name.clone())
        .collect();
    assert!(!missing.is_empty());
    match sweep::merge(&without) {
        Err(MergeError::Missing {
            shards,
            runs,
            total,
        }) => {
            assert_eq!(shards, vec![Shard { index: 1, count: 3 }]);
            assert_eq!(runs, missing);
            assert_eq!(total, 8);
        }
        other => panic!("{other:?}"),
    }
    let message = sweep::merge(&without).unwrap_err().to_string();
    assert!(message.contains("shard 1/3 not among"), "{message}");
    assert!(message.contains(&missing.join(", ")), "{message}");

    // A shard of another sweep (one more override) is refused, and so is a directory
    // without partial results.
    let mut other_plan = plan.clone();
    other_plan.spec.set.push("run.seed=7".into());
    other_plan.spec.set.push("run.duration=60ms".into());
    let other = other_plan.expand().unwrap();
    let shard = Shard { index: 1, count: 3 };
    let odd = dir.join("odd");
    std::fs::create_dir_all(&odd).unwrap();
    let partial = Partial::new(&other, shard, "sw", &figure, Vec::new()).unwrap();
    sweep::write_partial(&odd, &partial).unwrap();
    let err = sweep::merge(&[dirs[0].clone(), odd, dirs[2].clone()]).unwrap_err();
    assert!(matches!(err, MergeError::DifferentSweeps { .. }), "{err}");
    let err = sweep::merge(&[dir.join("whole")]).unwrap_err();
    assert!(matches!(err, MergeError::NoPartials { .. }), "{err}");
}

#[test]
fn a_sweep_run_again_resumes_its_complete_runs() {
    let scratch = fresh_dir("resume");
    let dir = scratch.path().to_path_buf();
    // Without the baseline: its nIAE would be infinite, which summary.json cannot hold (it
    // writes null), so such a run is never taken as complete, and is always made again.
    let no_baseline = SWEEP.replace(
        "[sweep.baseline]\nset = [\"controller.strategy=gpc-local\"]\n",
        "",
    );
    assert_ne!(no_baseline, SWEEP);
    let plan = Plan::load(&sweep_file(&dir, &no_baseline)).unwrap();
    let whole = plan.expand().unwrap();
    let out = dir.join("out");
    let first = execute_into(&whole, &out, true);
    assert!(first.iter().all(|o| !o.resumed));
    let csv = sweep::csv(&whole.keys, &first);

    // The run of juggle 4 has finite metrics and is resumed; an incomplete run (its summary
    // cut) and one whose marker another program wrote are made again.
    let resumed = whole
        .runs
        .iter()
        .find(|r| r.point == 2)
        .unwrap()
        .name
        .clone();
    let cut = whole
        .runs
        .iter()
        .find(|r| r.point == 3)
        .unwrap()
        .name
        .clone();
    let summary = out.join(&cut).join("summary.json");
    let text = std::fs::read_to_string(&summary).unwrap();
    std::fs::write(&summary, &text[..text.len() / 2]).unwrap();
    let again = execute_into(&whole, &out, true);
    let by_name = |name: &str| again.iter().find(|o| o.spec.name == name).unwrap();
    assert!(by_name(&resumed).resumed);
    assert!(!by_name(&cut).resumed);
    assert_eq!(sweep::csv(&whole.keys, &again), csv);
    assert_eq!(std::fs::read_to_string(&summary).unwrap(), text);

    let rebuilt = sweep::execute(
        &whole,
        &ExecuteOptions {
            out: out.clone(),
            jobs: 2,
            plots_per_run: false,
            resume: Some("another program".into()),
        },
        &synthetic_runner,
        &|_| {},
    );
    assert!(rebuilt.iter().all(|o| !o.resumed));
    assert_eq!(sweep::csv(&whole.keys, &rebuilt), csv);
}

/// Shard sizes on the thesis's sweep files, under the rule of `sweep::shards` and under a hash
/// of each run alone (`blake3(point hash, seed) mod N`), printed for `docs/reports.md`:
/// `cargo test -p ncs-testbed --test report_sweep shard_sizes -- --nocapture`. The rule's
/// shards differ by at most the seeds per point; the per-run hash's by far more.
#[test]
fn shard_sizes_on_the_thesis_grids() {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    for (file, seeds) in [
        ("thesis-fig3-4.toml", None),
        ("thesis-fig3-4.toml", Some(10)),
        ("thesis-fig3-11.toml", None),
        ("thesis-fig4-12.toml", None),
    ] {
        let mut plan = Plan::load(&configs.join(file)).unwrap();
        if let Some(n) = seeds {
            plan.spec.seeds = Seeds::Count(n);
        }
        let whole = plan.expand().unwrap();
        let points = plan.points().len();
        let per_point = whole.runs.len() / points;
        println!(
            "{file}: {points} points x {per_point} seeds = {} runs",
            whole.runs.len()
        );
        for count in [3, 8, 16] {
            let sizes = |of: &[usize]| {
                let mut sizes = vec![0usize; count];
                for s in of {
                    sizes[*s] += 1;
                }
                sizes
            };
            let rule = sizes(&sweep::shards(&whole, count));
            let per_run: Vec<usize> = whole
                .runs
                .iter()
                .map(|r| {
                    let mut h = blake3::Hasher::new();
                    h.update(&sweep::shard::point_hash(&r.params));
                    h.update(&r.seed.to_le_bytes());
                    let mut first = [0u8; 8];
                    first.copy_from_slice(&h.finalize().as_bytes()[..8]);
                    (u64::from_le_bytes(first) % count as u64) as usize
                })
                .collect();
            let per_run = sizes(&per_run);
            let spread = |s: &[usize]| (*s.iter().min().unwrap(), *s.iter().max().unwrap());
            let (lo, hi) = spread(&rule);
            let (plo, phi) = spread(&per_run);
            println!(
                "  N = {count:2}: mean {:.1}; sweep::shards {lo}-{hi}; per-run hash {plo}-{phi}",
                whole.runs.len() as f64 / count as f64
            );
            assert!(hi - lo <= per_point, "{file} over {count}: {rule:?}");
        }
    }
}
