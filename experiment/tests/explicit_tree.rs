//! `[controller.mpc] explicit-tree`: the loader reads the tree next to the experiment file,
//! the `mpc` strategy takes it, and a tree for another design or a bad file is refused at load
//! time, naming the key.

#![allow(clippy::unwrap_used)]

use ncs_control::mpc::MpcConfig;
use ncs_control::mpc::explicit::ParametricQp;
use ncs_design::explicit::{ExplorationSettings, build};
use ncs_experiment::Experiment;

fn fig4_6_with(mpc_lines: &str) -> String {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/thesis-fig4-6-d3.toml"
    );
    let text = std::fs::read_to_string(path).unwrap();
    text.replace(
        "[controller.mpc]\n",
        &format!("[controller.mpc]\n{mpc_lines}\n"),
    )
}

fn tree_for(horizon: usize) -> String {
    let cfg = MpcConfig {
        horizon,
        state_bounds: vec![],
        ..MpcConfig::default()
    };
    let (model, design) = cfg.design().unwrap();
    let qp = ParametricQp::new(&model, &design).unwrap();
    let (tree, _) = build(&qp, &ExplorationSettings::default(), 8).unwrap();
    tree.to_text()
}

#[test]
fn the_tree_file_is_read_relative_to_the_experiment_and_checked_against_the_design() {
    let scratch = tempfile::Builder::new()
        .prefix("ncs-explicit-tree-")
        .tempdir()
        .unwrap();
    let dir = scratch.path();
    std::fs::write(dir.join("h4.tree"), tree_for(4)).unwrap();
    let experiment_file = dir.join("exp.toml");

    let good = fig4_6_with("horizon = 4\nstate-bounds = []\nexplicit-tree = \"h4.tree\"");
    let exp = Experiment::from_toml_str(&good, &experiment_file).unwrap();
    assert!(exp.controller.mpc.explicit.is_some());
    assert_eq!(
        exp.controller.mpc.explicit_tree.as_deref(),
        Some(dir.join("h4.tree").as_path())
    );

    // The same tree for a horizon-5 design: refused (fingerprint).
    let other = fig4_6_with("horizon = 5\nstate-bounds = []\nexplicit-tree = \"h4.tree\"");
    let error = Experiment::from_toml_str(&other, &experiment_file)
        .unwrap_err()
        .to_string();
    assert!(error.contains("another design"), "{error}");

    // A file that is not a tree: refused, naming the key.
    std::fs::write(dir.join("junk.tree"), "not a tree\n").unwrap();
    let junk = fig4_6_with("horizon = 4\nstate-bounds = []\nexplicit-tree = \"junk.tree\"");
    let error = Experiment::from_toml_str(&junk, &experiment_file)
        .unwrap_err()
        .to_string();
    assert!(error.contains("controller.mpc.explicit-tree"), "{error}");
}
