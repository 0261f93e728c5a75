//! The supervisor as its own node in virtual time (`configs/thesis-ch7-remote-*.toml`): the
//! run is deterministic, the supervisor's decisions arrive over its lossy link, and the
//! servo's tracking stays within a band of the local supervision's on the same seed.

// Test helpers outside test functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine::{self, RunSummary};

/// 40 s: eight steps of the square wave, the first detuning (37.5 s) included.
const DURATION: &str = "run.duration=\"40s\"";

fn load(config: &str, extra: &[&str]) -> Experiment {
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(format!("{config}.toml"));
    let mut overrides = vec![Override::parse(DURATION).unwrap()];
    overrides.extend(extra.iter().map(|o| Override::parse(o).unwrap()));
    Experiment::load_with_overrides(file, &overrides).unwrap()
}

fn scratch(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("ncs-supervisor-remote-{name}-"))
        .tempdir()
        .unwrap()
}

fn hash(path: &Path) -> blake3::Hash {
    blake3::hash(&std::fs::read(path).unwrap())
}

#[test]
fn a_remote_run_is_deterministic_and_its_decisions_arrive() {
    let exp = load("thesis-ch7-remote-mrafc", &[]);
    let (a, b) = (scratch("a"), scratch("b"));
    let first = engine::run(&exp, a.path()).unwrap();
    engine::run(&exp, b.path()).unwrap();
    for file in [
        engine::TESTBED_STATS_FILE,
        ncs_shell::controller::TRACE_FILE,
        ncs_shell::actuator::TRACE_FILE,
    ] {
        assert_eq!(
            hash(&a.path().join(file)),
            hash(&b.path().join(file)),
            "{file} differs between two runs of the same seed"
        );
    }
    let s = first.supervisor.expect("the supervisor node ran");
    // 200 Hz for 40 s, a servo state every second tick (eight ticks in each) and the
    // acknowledgements: about 3 % lost on the default network, yet every tick arrives.
    assert!(s.to_supervisor.sent >= 3_995, "{}", s.to_supervisor.sent);
    assert!(s.core.reports >= 7_990, "{:?}", s.core);
    assert_eq!(s.core.missing_ticks, 0, "{:?}", s.core);
    assert!(
        s.to_supervisor.loss_fraction > 0.01 && s.to_supervisor.loss_fraction < 0.06,
        "{}",
        s.to_supervisor.loss_fraction
    );
    // Eight steps measured per channel (the window that ends at 40 s is not closed).
    assert_eq!(s.core.steps, 14, "{:?}", s.core);
    // A step is left unevaluated only when a decision had to be sent again.
    assert!(s.core.steps_skipped <= s.core.resends, "{:?}", s.core);
    assert!(s.gains_applied >= 3, "{:?}", s.core);
    assert_eq!(s.refused, 0, "{:?}", s.core);
    // Every gain set the controller applied was acknowledged to the supervisor, or its
    // acknowledgement lost and the set confirmed from the ticks.
    assert!(
        s.core.acked + s.core.confirmed >= s.gains_applied,
        "{:?}",
        s.core
    );
    // The local supervision of the same file decides nothing in a remote run.
    let local = load("thesis-ch7-mrafc", &[]);
    assert!(
        engine::run(&local, scratch("local").path())
            .unwrap()
            .supervisor
            .is_none()
    );
}

/// 50 s: the steps after the first detuning, where control mode 3's selector acts.
const LONGER: &str = "run.duration=\"50s\"";

fn ise_x(s: &RunSummary) -> f64 {
    s.tracking[0].ise
}

#[test]
fn twenty_percent_loss_on_the_supervisors_link_leaves_the_servo_tracking_in_its_band() {
    for mode in ["auto", "mrafc"] {
        let dir = scratch(mode);
        let local = engine::run(
            &load(&format!("thesis-ch7-{mode}"), &[LONGER]),
            &dir.path().join("l"),
        )
        .unwrap();
        let lossy = engine::run(
            &load(
                &format!("thesis-ch7-remote-{mode}"),
                &[LONGER, "network.supervisor.loss=\"20%\""],
            ),
            &dir.path().join("r"),
        )
        .unwrap();
        let s = lossy.supervisor.as_ref().expect("the supervisor node ran");
        assert!(
            s.to_supervisor.loss_fraction > 0.17 && s.to_supervisor.loss_fraction < 0.23,
            "{mode}: {}",
            s.to_supervisor.loss_fraction
        );
        assert!(
            s.core.decisions > 0 && s.applied > 0 && s.core.steps == 18,
            "{mode}: {:?}, {} applied",
            s.core,
            s.applied
        );
        assert!(
            s.core.steps_skipped <= s.core.resends,
            "{mode}: {:?}",
            s.core
        );
        let ratio = ise_x(&lossy) / ise_x(&local);
        assert!(
            (BAND.0..BAND.1).contains(&ratio),
            "{mode}: ISE x remote with 20 % loss / local = {ratio}"
        );
    }
}

/// The ratio of the X axis's ISE, remote with 20 % loss each way over local, seed 0, 50 s
/// (measured 1.0 for auto and 0.89 for mrafc). Over four seeds of the full 120 s the ratio was
/// 1.01 to 1.06 for auto and 1.01 to 2.0 for mrafc (docs/supervisor.md): this guards the
/// one seed, it does not bound every seed.
const BAND: (f64, f64) = (0.8, 1.25);
