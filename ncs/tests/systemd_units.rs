//! The systemd unit templates of `deploy/systemd/` against the binaries they start.
//!
//! Every flag a unit's `ExecStart` passes must be one the binary takes (checked against its
//! `--help`); the node template's shell line, with systemd's `%i`, `%%` and `$$` replaced as
//! systemd replaces them, must create a fresh output directory and hand the daemon its
//! settings (run here with an experiment file that does not exist: the daemon must exit 78
//! naming it, after the directory was made); and where `systemd-analyze` is installed, both
//! units must verify with the built binaries in place of `/usr/local/bin`.

use std::path::{Path, PathBuf};
use std::process::Command;

const NODE_BINARIES: [&str; 4] = [
    "plant-sim",
    "sensor-node",
    "controller-node",
    "actuator-node",
];

fn units_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/systemd")
}

fn unit(name: &str) -> String {
    let path = units_dir().join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

fn exec_start(unit: &str) -> String {
    let lines: Vec<&str> = unit
        .lines()
        .filter_map(|l| l.strip_prefix("ExecStart="))
        .collect();
    assert_eq!(lines.len(), 1, "one ExecStart per unit: {lines:?}");
    lines[0].to_string()
}

/// The `--long-flags` of a command line.
fn flags(line: &str) -> Vec<String> {
    line.split(|c: char| c.is_whitespace() || c == '"' || c == '\'')
        .filter(|w| w.starts_with("--") && w.len() > 2)
        .map(|w| w.trim_end_matches('=').to_string())
        .collect()
}

fn binary(name: &str) -> PathBuf {
    let path = match name {
        "plant-sim" => env!("CARGO_BIN_EXE_plant-sim"),
        "sensor-node" => env!("CARGO_BIN_EXE_sensor-node"),
        "controller-node" => env!("CARGO_BIN_EXE_controller-node"),
        "actuator-node" => env!("CARGO_BIN_EXE_actuator-node"),
        "clocksync" => env!("CARGO_BIN_EXE_clocksync"),
        other => panic!("no binary {other}"),
    };
    PathBuf::from(path)
}

fn help(bin: &Path, args: &[&str]) -> String {
    let out = Command::new(bin)
        .args(args)
        .arg("--help")
        .output()
        .unwrap_or_else(|e| panic!("running {} --help: {e}", bin.display()));
    assert!(out.status.success(), "{} --help failed", bin.display());
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// systemd's replacements in a template instance's command line: `%i` (the instance), `%%`
/// (a `%`) and `$$` (a `$`). The unit uses no other specifier and no `${VAR}` of systemd's own.
fn expand(line: &str, instance: &str) -> String {
    line.replace("%%", "\u{0}")
        .replace("%i", instance)
        .replace('\u{0}', "%")
        .replace("$$", "$")
}

#[test]
fn every_flag_the_units_pass_is_one_the_binary_takes() {
    let node = exec_start(&unit("ncs-node@.service"));
    let node_flags = flags(&node);
    assert!(
        node_flags.len() >= 3,
        "the node unit passes --config, --out and --clock-server: {node_flags:?}"
    );
    for name in NODE_BINARIES {
        let text = help(&binary(name), &[]);
        for flag in &node_flags {
            assert!(
                text.contains(flag.as_str()),
                "{name} has no {flag}:\n{text}"
            );
        }
    }
    let clock = exec_start(&unit("ncs-clocksync.service"));
    assert!(
        clock.starts_with("/usr/local/bin/clocksync serve "),
        "{clock}"
    );
    let text = help(&binary("clocksync"), &["serve"]);
    for flag in flags(&clock) {
        assert!(
            text.contains(flag.as_str()),
            "clocksync serve has no {flag}:\n{text}"
        );
    }
}

#[test]
fn the_node_line_makes_a_fresh_output_directory_and_passes_the_settings() {
    let line = exec_start(&unit("ncs-node@.service"));
    let state = tempfile::tempdir().expect("temporary directory");
    let bin_dir = binary("sensor-node")
        .parent()
        .expect("the binaries' directory")
        .to_path_buf();
    let expanded =
        expand(&line, "sensor-node").replace("/usr/local/bin", &bin_dir.to_string_lossy());
    let words = expanded
        .strip_prefix("/bin/sh -c '")
        .and_then(|rest| rest.strip_suffix('\''))
        .unwrap_or_else(|| panic!("the node unit runs one sh -c '...' line: {expanded}"));
    let missing = state.path().join("no-such-experiment.toml");
    let out = Command::new("/bin/sh")
        .arg("-c")
        .arg(words)
        .env("STATE_DIRECTORY", state.path())
        .env("NCS_EXPERIMENT", &missing)
        .env("NCS_CLOCK_SERVER", "127.0.0.1:9")
        .output()
        .expect("running the unit's line");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(78),
        "exit status, stderr:\n{stderr}"
    );
    assert!(
        stderr.contains("no-such-experiment.toml"),
        "the error names the experiment file:\n{stderr}"
    );
    let runs: Vec<_> = std::fs::read_dir(state.path().join("runs"))
        .expect("runs/ made under STATE_DIRECTORY")
        .map(|e| {
            e.expect("a directory entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(runs.len(), 1, "one output directory: {runs:?}");
    let name = &runs[0];
    assert!(
        name.ends_with("Z-sensor-node") && name.len() == "20261224T180000Z-sensor-node".len(),
        "named after the start time and the binary: {name}"
    );
}

#[test]
fn the_units_verify_where_systemd_is_installed() {
    let available = Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !available {
        eprintln!("systemd-analyze is not installed: the units' verification is skipped");
        return;
    }
    let dir = tempfile::tempdir().expect("temporary directory");
    let bin_dir = binary("sensor-node")
        .parent()
        .expect("the binaries' directory")
        .to_string_lossy()
        .into_owned();
    let mut files = Vec::new();
    let clock = unit("ncs-clocksync.service").replace("/usr/local/bin", &bin_dir);
    files.push(dir.path().join("ncs-clocksync.service"));
    std::fs::write(&files[0], clock).expect("writing the unit");
    let node = unit("ncs-node@.service").replace("/usr/local/bin", &bin_dir);
    for name in NODE_BINARIES {
        let path = dir.path().join(format!("ncs-node@{name}.service"));
        std::fs::write(&path, &node).expect("writing the unit");
        files.push(path);
    }
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .args(&files)
        .output()
        .expect("running systemd-analyze");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "systemd-analyze verify:\n{stderr}");
    assert!(
        stderr.trim().is_empty(),
        "systemd-analyze verify warns:\n{stderr}"
    );
}
