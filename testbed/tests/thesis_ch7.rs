//! Thesis Table 7.8's orderings from the four configs of the Ch. 7 case study in virtual time
//! (`configs/thesis-ch7-{pid,mrafc,mrfc,auto}.toml`, seed 0, the X axis): control energy PID
//! < MRAFC < auto < MRFC and model error MRFC < auto < MRAFC < PID, and each run's time per
//! mode (docs/supervisor.md has the ten-seed medians).

// Test helpers outside test functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use ncs_experiment::Experiment;
use ncs_testbed::engine;
use ncs_testbed::report::{self, ReportOptions, Summary};

fn run(name: &str, dir: &Path) -> Summary {
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(format!("thesis-ch7-{name}.toml"));
    let experiment = Experiment::load_with_overrides(file, &[]).unwrap();
    let out = dir.join(name);
    engine::run(&experiment, &out).unwrap();
    let options = ReportOptions {
        skip_plots: true,
        ..Default::default()
    };
    report::build_with(&out, &options).unwrap()
}

#[test]
fn the_four_runs_keep_the_thesis_orderings() {
    let dir = tempfile::Builder::new()
        .prefix("ncs-thesis-ch7-")
        .tempdir()
        .unwrap();
    let names = ["pid", "mrafc", "mrfc", "auto"];
    let x: Vec<(f64, f64, [f64; 3])> = names
        .iter()
        .map(|name| {
            let s = run(name, dir.path());
            let t = &s.tracking[0];
            let m = t.time_in_mode.unwrap();
            (
                t.control_energy.unwrap(),
                t.model_error_energy.unwrap(),
                [m.all_off, m.mrfc, m.mrafc],
            )
        })
        .collect();
    let [pid, mrafc, mrfc, auto] = [&x[0], &x[1], &x[2], &x[3]];
    assert!(
        pid.0 < mrafc.0 && mrafc.0 < auto.0 && auto.0 < mrfc.0,
        "energy {x:?}"
    );
    assert!(
        mrfc.1 < auto.1 && auto.1 < mrafc.1 && mrafc.1 < pid.1,
        "error {x:?}"
    );
    // The fixed modes spend the whole run in theirs; auto switches.
    let whole = pid.2.iter().sum::<f64>();
    assert!(whole > 119.9, "{x:?}");
    assert_eq!(pid.2[0], whole);
    assert_eq!(mrfc.2[1], whole);
    assert_eq!(mrafc.2[2], whole);
    assert!(auto.2.iter().all(|&t| t > 0.0), "{x:?}");
}
