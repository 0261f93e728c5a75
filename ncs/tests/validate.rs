//! `ncs validate` run as a user would: exit codes and messages, and every shipped config.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

fn ncs() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ncs"))
}

/// `text` in a file of its own scratch directory, removed when the returned `TempDir` drops.
fn temp_file(name: &str, text: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::Builder::new()
        .prefix("ncs-validate-")
        .tempdir()
        .unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, text).unwrap();
    (dir, path)
}

#[test]
fn bad_file_exits_78_naming_file_and_key() {
    let (_dir, path) = temp_file("bad.toml", "[run]\nperiod = \"10 parsecs\"\n");
    let out = ncs().arg("validate").arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(78));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(&path.display().to_string()), "{stderr}");
    assert!(stderr.contains("key `run.period`"), "{stderr}");
}

#[test]
fn missing_file_exits_78() {
    let out = ncs()
        .args(["validate", "/nonexistent/x.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/x.toml"));
}

#[test]
fn good_file_exits_0() {
    let (_dir, path) = temp_file("good.toml", "[run]\nduration = \"1s\"\n");
    let out = ncs().arg("validate").arg(&path).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("ok (100 steps"));
}

#[test]
fn every_shipped_config_is_valid() {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut files: Vec<_> = std::fs::read_dir(&configs)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no configs under {}", configs.display());
    let out = ncs().arg("validate").args(&files).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn analyze_stability_writes_the_theorem_4_3_grid() {
    let (_dir, path) = temp_file(
        "stab.toml",
        "[stability]\nhorizons = [2, 15, 36]\nfractions = [0.25, 1.0]\nconstrained = false\n",
    );
    let out = ncs()
        .args(["analyze", "stability"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = String::from_utf8_lossy(&out.stdout);
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some(ncs_design::stability::STABILITY_CSV_HEADER)
    );
    // P0 = U∞ (fraction 1) is stable for every delay, as an independent
    // prototype computes too.
    let full: Vec<&str> = csv.lines().filter(|l| l.starts_with("thesis,1,")).collect();
    assert!(!full.is_empty(), "{csv}");
    assert!(
        full.iter().all(|l| l.split(',').nth(4) == Some("true")),
        "{csv}"
    );
    let (_bad_dir, bad) = temp_file("stab-bad.toml", "[stability]\nhorizons = [1]\n");
    let out = ncs()
        .args(["analyze", "stability"])
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
}

/// `ncs resolve` writes a config that stands alone: loaded from another directory (a run
/// directory, another host) it is valid and names the same gains and key, although the
/// original named them relative to its own directory.
#[test]
fn a_resolved_config_stands_alone_elsewhere() {
    let (dir, path) = temp_file(
        "keyed.toml",
        "[run]\nduration = \"1s\"\n[nodes]\nkey-file = \"k.hex\"\n",
    );
    let key_path = dir.path().join("k.hex");
    // `validate` loads the key as the daemons do: it must exist, private.
    std::fs::write(&key_path, "cd".repeat(32)).unwrap();
    std::fs::set_permissions(
        &key_path,
        std::os::unix::fs::PermissionsExt::from_mode(0o600),
    )
    .unwrap();
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    for file in [path.clone(), configs.join("hinf-example1-case1.toml")] {
        let out = ncs().arg("resolve").arg(&file).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{}: {stderr}", file.display());
        let resolved = String::from_utf8(out.stdout).unwrap();
        let (_elsewhere, copy) = temp_file("experiment.toml", &resolved);
        let out = ncs().arg("validate").arg(&copy).output().unwrap();
        assert!(
            out.status.success(),
            "{}: {}",
            file.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let doc: toml::Table = resolved.parse().unwrap();
        if file == path {
            let key = doc["nodes"]["key-file"].as_str().unwrap();
            assert_eq!(Path::new(key), std::path::absolute(&key_path).unwrap());
        } else {
            let gains = &doc["controller"]["hinf"]["gains"];
            assert!(gains.is_table(), "gains inline: {gains}");
        }
    }
    let out = ncs()
        .args(["resolve", "/nonexistent/x.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
}

#[test]
fn a_key_file_others_can_read_is_refused_as_the_daemons_refuse_it() {
    let (dir, path) = temp_file(
        "keyed.toml",
        "[run]\nduration = \"1s\"\n[nodes]\nkey-file = \"run.key\"\n",
    );
    let key = dir.path().join("run.key");
    std::fs::write(&key, "ab".repeat(32)).unwrap();
    for (mode, ok) in [(0o644, false), (0o600, true)] {
        std::fs::set_permissions(&key, std::os::unix::fs::PermissionsExt::from_mode(mode)).unwrap();
        let out = ncs().arg("validate").arg(&path).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.success(), ok, "mode {mode:o}: {stderr}");
        if !ok {
            assert_eq!(out.status.code(), Some(78));
            assert!(
                stderr.contains("nodes.key-file") && stderr.contains("chmod 600"),
                "{stderr}"
            );
        }
    }
}

#[test]
fn every_problem_of_a_file_is_listed_at_once() {
    let (_dir, path) = temp_file(
        "many.toml",
        "[run]\nseed = \"one\"\n[actuator]\nbuffer-capacity = \"big\"\n[controller]\nstrategee = 1\n",
    );
    let out = ncs().arg("validate").arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(78));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("3 problem(s)"), "{stderr}");
    for key in [
        "run.seed",
        "actuator.buffer-capacity",
        "controller.strategee",
    ] {
        assert!(stderr.contains(&format!("key `{key}`")), "{key}: {stderr}");
    }
}

#[test]
fn mpc_in_a_copy_of_the_default_is_refused_at_validation() {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let text = std::fs::read_to_string(configs.join("default.toml"))
        .unwrap()
        .replace("strategy = \"gpc-ncs\"", "strategy = \"mpc\"");
    let (_dir, path) = temp_file("mpc.toml", &text);
    let out = ncs().arg("validate").arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(78));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("controller.strategy") && stderr.contains("reads 4 values"),
        "{stderr}"
    );
}

#[test]
fn an_empty_file_is_refused() {
    let (_dir, path) = temp_file("empty.toml", "");
    let out = ncs().arg("validate").arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8_lossy(&out.stderr).contains("sets no key"));
}

#[test]
fn sweep_flags_are_checked_before_the_first_run_and_cite_no_line() {
    let (dir, path) = temp_file("base.toml", "[run]\nduration = \"1s\"\n");
    let out_dir = dir.path().join("out");
    let sweep = |extra: &[&str]| {
        let out = ncs()
            .arg("sweep")
            .arg(&path)
            .arg("--out")
            .arg(&out_dir)
            .args(extra)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(78), "{extra:?}");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let e = sweep(&["--seeds", "0"]);
    assert!(
        e.contains("seeds = 0") && e.contains("at least 1 seed"),
        "{e}"
    );
    let e = sweep(&["--grid", "controller.bogus=1,2"]);
    let shown = path.display().to_string();
    assert!(e.contains("controller.bogus"), "{e}");
    assert!(
        !e.contains(&format!("{shown}:1")),
        "cites a line of the file: {e}"
    );
    let e = sweep(&["--grid", "network.uplink.juggle=0,1", "--metric", "iea.0"]);
    assert!(e.contains("metric \"iea.0\": expected one of iae.0"), "{e}");
    let e = sweep(&["--grid", "network.uplink.juggle=0,1", "--metric", "niae.0"]);
    assert!(e.contains("niae needs a baseline"), "{e}");
    // Nothing ran.
    assert!(!out_dir.exists());
}

/// `ncs resolve --only-used` keeps what the file's strategy reads and leaves out the other
/// strategies' sections (saying which), and its output is still a valid experiment file.
#[test]
fn resolve_only_used_leaves_out_what_the_strategy_does_not_read() {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    for (file, kept, left_out) in [
        (
            "default.toml",
            "[controller.gpc]",
            ["[controller.mpc]", "[controller.pid]", "[controller.hinf]"],
        ),
        (
            "thesis-fig4-6-d3.toml",
            "[controller.mpc]",
            ["[controller.gpc]", "[controller.pid]", "[controller.servo]"],
        ),
    ] {
        let path = configs.join(file);
        let full = ncs().arg("resolve").arg(&path).output().unwrap();
        assert!(full.status.success(), "{file}");
        let full = String::from_utf8(full.stdout).unwrap();
        let out = ncs()
            .args(["resolve", "--only-used"])
            .arg(&path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{file}: {stderr}");
        let used = String::from_utf8(out.stdout).unwrap();
        assert!(used.contains(kept), "{file}: {kept} missing:\n{used}");
        for section in left_out {
            assert!(
                full.contains(section),
                "{file}: the full resolve lacks {section}"
            );
            assert!(!used.contains(section), "{file}: {section} kept:\n{used}");
        }
        assert!(used.contains("# not read by this run: "), "{used}");
        let (_dir, copy) = temp_file("used.toml", &used);
        let check = ncs().arg("validate").arg(&copy).output().unwrap();
        assert!(
            check.status.success(),
            "{file}: {}",
            String::from_utf8_lossy(&check.stderr)
        );
    }
}

/// `ncs schema --json` is a JSON Schema document; `--markdown` the committed reference.
#[test]
fn schema_prints_json_and_the_reference() {
    let out = ncs().args(["schema", "--json"]).output().unwrap();
    assert!(out.status.success());
    let schema: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        schema["$schema"],
        "https://json-schema.org/draft/2020-12/schema"
    );
    let out = ncs().args(["schema", "--markdown"]).output().unwrap();
    assert!(out.status.success());
    let committed = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/experiment-file.md"),
    )
    .unwrap();
    assert!(
        String::from_utf8(out.stdout).unwrap() == committed,
        "docs/experiment-file.md is stale: cargo run -p ncs --bin ncs -- schema --markdown > docs/experiment-file.md"
    );
    let bare = ncs().arg("schema").output().unwrap();
    assert_eq!(bare.status.code(), Some(64));
}
