//! The acceptance targets of `docs/reproduction.md` (AT-1 … AT-8, one per experiment of thesis
//! §3.3) that this testbed reproduces, in reduced form (short runs, fixed seeds), so that a
//! change that breaks them fails CI. `docs/reproduction.md` has the full runs, the targets that
//! do not reproduce, and why. Each test runs a file of `configs/` with `--set`-style overrides, as
//! `ncs sim` does.

// Test helpers outside #[test] functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::Path;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine::{self, RunSummary};
use ncs_testbed::report::sweep::plan::local_offsets_us;
use tempfile::TempDir;

fn load(file: &str, sets: &[String]) -> Experiment {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(file);
    let overrides: Vec<Override> = sets.iter().map(|s| Override::parse(s).unwrap()).collect();
    Experiment::load_with_overrides(path, &overrides).unwrap()
}

/// A fresh run directory, removed when the returned `TempDir` drops (also when a test fails).
fn dir(name: &str) -> TempDir {
    tempfile::Builder::new()
        .prefix(&format!("ncs-at-{name}-"))
        .tempdir()
        .unwrap()
}

fn sets(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| (*s).to_owned()).collect()
}

/// Runs `file` with `sets` (and the seed); returns the summary and the run directory, which
/// lives as long as the `TempDir`.
fn run(name: &str, file: &str, mut extra: Vec<String>, seed: u64) -> (RunSummary, TempDir) {
    extra.push(format!("run.seed={seed}"));
    let out = dir(name);
    let summary = engine::run(&load(file, &extra), out.path()).unwrap();
    (summary, out)
}

/// `ncs sim --baseline`'s network: a direct link, 230 µs each way.
fn direct_link() -> Vec<String> {
    let mut s = Vec::new();
    for d in ["uplink", "downlink"] {
        s.push(format!("network.{d}.juggle=0"));
        s.push(format!("network.{d}.profile={{}}"));
        s.push(format!("network.{d}.profile.delay={{base=\"230us\"}}"));
    }
    s
}

/// `ncs sim --baseline`'s local run: the direct link, the controller and the actuator at the
/// tick offsets that leave no whole step of delay (thesis §3.3.1's local GPC, the nIAE
/// denominator).
fn local() -> Vec<String> {
    let mut s = direct_link();
    let (controller, actuator) = local_offsets_us(500);
    s.push(format!("controller.tick-offset={controller}us"));
    s.push(format!("actuator.tick-offset={actuator}us"));
    s
}

fn juggle(j: u32) -> Vec<String> {
    vec![
        format!("network.uplink.juggle={j}"),
        format!("network.downlink.juggle={j}"),
    ]
}

fn column(dir: &Path, file: &str, name: &str) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join(file)).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    // A labelled column (`y_true0:x-position[mm]`) goes by its name.
    let i = header
        .iter()
        .position(|h| h.split(':').next() == Some(name))
        .unwrap();
    lines
        .map(|l| l.split(',').nth(i).unwrap_or("").to_owned())
        .collect()
}

#[test]
fn at8_sensor_packets_keep_their_size_and_plans_grow_16_bytes_per_step() {
    // thesis: S->C packets of fixed size; C->A packets of 46 B + 16 B per extra step, the
    // steps following the measured tau_ca (n = Hu + 1). Our envelope differs (a sequence
    // number, a run id, varint step indices), so the base sizes differ; the per-step cost is
    // the thesis's: two f64 inputs.
    let (_, out) = run("at8", "thesis-fig3-3.toml", sets(&["run.duration=8s"]), 21);
    let kinds = column(out.path(), "network-trace.csv", "kind");
    let lens: Vec<usize> = column(out.path(), "network-trace.csv", "len")
        .iter()
        .map(|l| l.parse().unwrap())
        .collect();
    let sample_lens: Vec<usize> = kinds
        .iter()
        .zip(&lens)
        .filter(|(k, _)| *k == "sensor-sample")
        .map(|(_, l)| *l)
        .collect();
    // Every sample relays the actuator's report (the thesis's path) once the first plan has
    // arrived, a few ticks in: from then on the size is fixed but for one byte of varint
    // growth each of k and of the relayed step once they pass 127.
    let steady = &sample_lens[10..];
    let (lo, hi) = (*steady.iter().min().unwrap(), *steady.iter().max().unwrap());
    assert!(hi - lo <= 2, "sensor packets of {lo} to {hi} bytes");
    let plan_lens: Vec<usize> = kinds
        .iter()
        .zip(&lens)
        .filter(|(k, _)| *k == "control-sequence")
        .map(|(_, l)| *l)
        .collect();
    let steps: Vec<usize> = column(out.path(), "controller-trace.csv", "plan_steps")
        .iter()
        .map(|s| s.parse().unwrap())
        .collect();
    let hu: Vec<usize> = column(out.path(), "controller-trace.csv", "hu")
        .iter()
        .map(|s| s.parse().unwrap())
        .collect();
    // Every tick sent its plan, in order (the downlink's ids are the send order).
    assert_eq!(plan_lens.len(), steps.len());
    let mut base: BTreeMap<usize, usize> = BTreeMap::new();
    for ((len, n), hu) in plan_lens.iter().zip(&steps).zip(&hu) {
        assert_eq!(*n, hu + 1, "n = Hu + 1");
        *base.entry(len - 16 * n).or_default() += 1;
    }
    let bases: Vec<usize> = base.keys().copied().collect();
    assert!(
        bases.len() <= 2 && bases.last().unwrap() - bases[0] <= 1,
        "size - 16 n: {base:?}"
    );
    // The horizon followed the delay: several plan lengths were sent.
    let distinct: std::collections::BTreeSet<usize> = steps.iter().copied().collect();
    assert!(distinct.len() >= 3, "{distinct:?}");
}

#[test]
fn at7_every_underrun_is_counted_and_older_plans_never_overwrite_newer() {
    // J = 15 and 12.5 % loss each way, reordering included.
    let (summary, out) = run(
        "at7",
        "thesis-at7-mixed.toml",
        sets(&["run.duration=8s"]),
        22,
    );
    let sources = column(out.path(), "actuator-trace.csv", "source");
    let holds = sources.iter().filter(|s| *s == "hold").count() as u64;
    assert_eq!(summary.actuator_underruns, holds);
    assert!(summary.uplink.reordered > 0 && summary.uplink.lost > 0);
    // Bounded: within the stroke, no end-stop contact.
    assert!(largest_output(out.path()) < 25.0);
    assert_eq!(summary.stroke_limit_faults, 0);
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.path().join("actuator-stats.json")).unwrap(),
    )
    .unwrap();
    let slots = &stats["core"]["slots"];
    // Older plans arrived after newer ones and were refused slot by slot; none conflicted.
    assert!(slots["kept-newer"].as_u64().unwrap() > 0, "{slots}");
    assert_eq!(slots["conflicting"].as_u64(), Some(0));
    // The slot applied at each tick comes from a plan at least as new as the one before,
    // unless the newest plan did not reach that far.
    let computed: Vec<Option<u64>> = column(out.path(), "actuator-trace.csv", "plan_computed_at")
        .iter()
        .map(|s| s.parse().ok())
        .collect();
    let mut newest = 0;
    let mut backwards = 0;
    for c in computed.iter().flatten() {
        if *c < newest {
            backwards += 1;
        }
        newest = newest.max(*c);
    }
    assert!(
        backwards * 20 < computed.len(),
        "{backwards} of {}",
        computed.len()
    );
}

/// IAE of the X axis.
fn iae_x(s: &RunSummary) -> f64 {
    s.tracking[0].iae
}

/// Largest |true output| of any axis over the run (`plant-trace.csv`).
fn largest_output(dir: &Path) -> f64 {
    let mut largest: f64 = 0.0;
    for axis in ["y_true0", "y_true1"] {
        for v in column(dir, "plant-trace.csv", axis) {
            let v: f64 = v.parse().unwrap();
            assert!(v.is_finite());
            largest = largest.max(v.abs());
        }
    }
    largest
}

#[test]
fn at2_gpc_ncs_tracks_near_the_local_loop_and_stays_bounded_to_80_ms() {
    // AT-2a/b reduced, one seed: nIAE <= 2 at J = 0, 5 and 15 (measured mean round trips of
    // about 8, 18 and 39 ms), <= 3 at J = 20 (50 ms), and bounded at J = 35 (82 ms, with
    // excursions beyond 100 ms). Not J = 10 of this seed: 2.54 (docs/reproduction.md).
    let seed = 22;
    let (base, _b) = run("at2-base", "thesis-fig3-3.toml", local(), seed);
    for (j, bound) in [(0, 2.0), (5, 2.0), (15, 2.0), (20, 3.0)] {
        let (s, _out) = run(&format!("at2-j{j}"), "thesis-fig3-3.toml", juggle(j), seed);
        let niae = iae_x(&s) / iae_x(&base);
        assert!(niae <= bound, "J = {j}: nIAE {niae}");
        assert!(s.tracking[0].max_abs < 2.0, "J = {j}: {:?}", s.tracking[0]);
        assert_eq!(s.stroke_limit_faults, 0, "J = {j}");
    }
    let (s, out) = run("at2-j35", "thesis-fig3-3.toml", juggle(35), seed);
    assert!(largest_output(out.path()) < 25.0);
    assert_eq!(s.stroke_limit_faults, 0);
}

#[test]
fn at4_loss_of_12_5_percent_at_least_doubles_the_error() {
    // AT-4's one criterion that holds here: nIAE(12.5 %) >= 2 nIAE(0). (The others do not:
    // uplink loss hurts far more than in the thesis; see docs/reproduction.md.)
    let seed = 21;
    let loss = |p: &str| {
        sets(&[
            &format!("network.uplink.profile.loss.probability={p}"),
            &format!("network.downlink.profile.loss.probability={p}"),
        ])
    };
    let (none, _a) = run("at4-0", "thesis-fig3-8.toml", loss("0%"), seed);
    let (heavy, _b) = run("at4-12", "thesis-fig3-8.toml", loss("12.5%"), seed);
    assert!(
        iae_x(&heavy) >= 2.0 * iae_x(&none),
        "{} vs {}",
        iae_x(&heavy),
        iae_x(&none)
    );
    assert!(heavy.uplink.loss_fraction > 0.1 && heavy.downlink.loss_fraction > 0.1);
}

#[test]
fn at5_on_a_fast_network_a_higher_weight_tracks_better() {
    // AT-5's first half: at J = 0, nIAE falls as Q rises (0.05, 0.1, 0.25).
    let seed = 22;
    let mut iae = Vec::new();
    for q in ["0.05", "0.1", "0.25"] {
        let mut s = juggle(0);
        s.push(format!("controller.gpc.gpc.q=[{q}]"));
        let (summary, _out) = run(&format!("at5-q{q}"), "thesis-fig3-9.toml", s, seed);
        iae.push(iae_x(&summary));
    }
    assert!(iae[0] > iae[1] && iae[1] > iae[2], "{iae:?}");
}

#[test]
fn at6_error_grows_with_delay_and_with_speed() {
    // AT-6 reduced: 20 mm moves in 6, 2 and 1 s (6.25, 18.75 and 37.5 mm/s) over the direct
    // link and with J = 1 and 4 (mean round trips of about 1, 12 and 16 ms): at 6.25 and
    // 18.75 mm/s the raw IAE grows with the delay, and at each delay it is larger at 37.5 than
    // at 6.25 mm/s. (Between 6.25 and 18.75 mm/s at J = 4 the difference is within the
    // seeds' spread.)
    let seed = 22;
    let mut iae: BTreeMap<(u32, usize), f64> = BTreeMap::new();
    for t in [6u32, 2, 1] {
        let reference = format!(
            "controller.reference={{kind=\"alternating\", amplitude=10.0, first=\"500ms\", duration=\"{}s\", dwell=\"1s\", moves=2}}",
            t
        );
        for (d, network) in [direct_link(), juggle(1), juggle(4)]
            .into_iter()
            .enumerate()
        {
            let mut s = network;
            s.push(reference.clone());
            let (summary, _out) = run(&format!("at6-t{t}-d{d}"), "thesis-fig3-3.toml", s, seed);
            iae.insert((t, d), iae_x(&summary));
        }
    }
    for t in [6, 2] {
        assert!(
            iae[&(t, 0)] < iae[&(t, 1)] && iae[&(t, 1)] < iae[&(t, 2)],
            "T = {t}: {iae:?}"
        );
    }
    for d in 0..3 {
        assert!(iae[&(1, d)] > iae[&(6, d)], "delay {d}: {iae:?}");
    }
}

#[test]
fn at2c_the_naive_remote_gpc_degrades_with_one_step_and_fails_where_gpc_ncs_tracks() {
    // AT-2c reduced (8 s, one seed): the naive remote GPC of thesis §3.3.1 (`gpc-local`: newest
    // sample, no estimator, fixed Hu, one input per plan, held by the actuator) against the
    // local gpc-ncs (zero delay). Worse than local with one step each way (J = 1: true one way
    // 2.2 ms, after the sample instant and after the actuator's tick), nIAE >= 10 at a round
    // trip above 20 ms (J = 10) and at J = 15 gpc-ncs at least 10x better. Full runs: docs/reproduction.md (Fig. 3.4).
    let seed = 22;
    let short = |mut s: Vec<String>, strategy: &str| {
        s.push("run.duration=8s".to_owned());
        s.push(format!("controller.strategy=\"{strategy}\""));
        s
    };
    let (base, _b) = run(
        "at2c-base",
        "thesis-fig3-3.toml",
        short(local(), "gpc-ncs"),
        seed,
    );
    let (one_step, _o) = run(
        "at2c-naive-j1",
        "thesis-fig3-3.toml",
        short(juggle(1), "gpc-local"),
        seed,
    );
    // It drives the plant (a latched-safe actuator would leave the whole 10 mm move as error).
    assert!(
        one_step.tracking[0].max_abs < 5.0,
        "{:?}",
        one_step.tracking[0]
    );
    // AT-2c's first criterion (nIAE >= 2 with one step each way) does not hold against the
    // local loop of thesis §3.3.1's definition (1.38 for this seed; docs/reproduction.md): only
    // that the naive remote loop is worse than the local one is checked here.
    let niae_one_step = iae_x(&one_step) / iae_x(&base);
    assert!(niae_one_step > 1.0, "J = 1: nIAE {niae_one_step}");
    let (slow, _s) = run(
        "at2c-naive-j10",
        "thesis-fig3-3.toml",
        short(juggle(10), "gpc-local"),
        seed,
    );
    // True mean round trip (ns), without the wait for the controller's tick.
    let round_trip_ms = (slow.uplink.delay.mean() + slow.downlink.delay.mean()) / 1e6;
    assert!(
        round_trip_ms >= 20.0,
        "J = 10: round trip {round_trip_ms} ms"
    );
    let niae_slow = iae_x(&slow) / iae_x(&base);
    assert!(niae_slow >= 10.0, "J = 10: nIAE {niae_slow}");
    let (naive, _n) = run(
        "at2c-naive-j15",
        "thesis-fig3-3.toml",
        short(juggle(15), "gpc-local"),
        seed,
    );
    let (ncs, _c) = run(
        "at2c-ncs-j15",
        "thesis-fig3-3.toml",
        short(juggle(15), "gpc-ncs"),
        seed,
    );
    assert!(
        iae_x(&naive) >= 10.0 * iae_x(&ncs),
        "J = 15: naive {} against gpc-ncs {}",
        iae_x(&naive),
        iae_x(&ncs)
    );
}

#[test]
fn the_local_baseline_has_no_step_of_delay() {
    // thesis §3.3.1 normalizes by a local (non-networked) GPC: zero delay both ways, so the
    // horizon is the local one, Hu = alpha + beta = 4, and every sample is in by its tick.
    let (_, out) = run(
        "local",
        "thesis-fig3-3.toml",
        {
            let mut s = local();
            s.push("run.duration=3s".into());
            s
        },
        21,
    );
    let after_start = |name: &str| -> Vec<String> {
        column(out.path(), "controller-trace.csv", name)
            .into_iter()
            .skip(20)
            .collect()
    };
    let hu = after_start("hu");
    assert!(hu.iter().all(|h| h == "4"), "Hu {hu:?}");
    let tau_sc = after_start("tau_sc_steps");
    assert!(tau_sc.iter().all(|t| t == "0"), "tau_sc {tau_sc:?}");
    let source = column(out.path(), "actuator-trace.csv", "plan_computed_at");
    let k = column(out.path(), "actuator-trace.csv", "k");
    // The input applied at tick k is the plan computed at k.
    for (c, k) in source.iter().zip(&k).skip(20) {
        assert_eq!(c, k, "tick {k} applied the plan of {c}");
    }
}

#[test]
fn the_thesis_configs_relay_the_actuator_report_through_the_sensor() {
    // thesis §3.1.4: tau_ca is passed to the co-located sensor and returned in the sensor
    // packets; no report of its own crosses the uplink.
    let (_, out) = run(
        "relay",
        "thesis-fig3-8.toml",
        sets(&["run.duration=3s"]),
        21,
    );
    let kinds = column(out.path(), "network-trace.csv", "kind");
    assert!(kinds.iter().any(|k| k == "sensor-sample"));
    assert!(
        !kinds.iter().any(|k| k == "actuator-report"),
        "a report crossed the uplink"
    );
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.path().join("sensor-stats.json")).unwrap(),
    )
    .unwrap();
    let relayed = stats["reports-relayed"].as_u64().unwrap();
    assert!(relayed > 250, "{relayed} reports relayed in 300 samples");
    // The controller learns tau_ca from them.
    let tau_ca = column(out.path(), "controller-trace.csv", "tau_ca_ns");
    assert!(tau_ca.iter().skip(20).all(|t| !t.is_empty()));
}
