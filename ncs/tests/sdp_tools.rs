//! The SDP tools as a user meets them: `ncs design hinf` and the constrained modes of `ncs
//! analyze stability` need the `sdp` feature; a build without it says so and exits 69, after
//! checking the file as usual; a build with it designs.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::{Command, Output};

fn ncs() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ncs"))
}

#[cfg(not(feature = "sdp"))]
fn config(name: &str) -> PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(name)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A `[stability]` grid small enough to solve in a second, with the constrained mode on.
fn constrained_grid() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::Builder::new()
        .prefix("ncs-sdp-tools-")
        .tempdir()
        .unwrap();
    let path = dir.path().join("stab.toml");
    std::fs::write(
        &path,
        "[stability]\nhorizons = [2, 5]\nfractions = [1.0]\nthesis = false\ncorrected = false\n",
    )
    .unwrap();
    (dir, path)
}

#[test]
fn a_bad_design_file_is_a_config_error_in_every_build() {
    let dir = tempfile::Builder::new()
        .prefix("ncs-sdp-tools-")
        .tempdir()
        .unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[hinf.plant]\na = [[1.0]]\n").unwrap();
    let out = ncs().args(["design", "hinf"]).arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(78), "{}", stderr(&out));
}

#[cfg(not(feature = "sdp"))]
#[test]
fn without_the_feature_design_hinf_exits_69_saying_what_to_install() {
    let scratch = tempfile::Builder::new()
        .prefix("ncs-sdp-tools-")
        .tempdir()
        .unwrap();
    let out = ncs()
        .args(["design", "hinf"])
        .arg(config("hinf-dc-motor-bw0.toml"))
        .arg("--out")
        .arg(scratch.path().join("out"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(69), "{}", stderr(&out));
    let text = stderr(&out);
    assert_eq!(text.lines().count(), 1, "one line: {text}");
    assert!(text.contains("libopenblas-dev"), "{text}");
    assert!(text.contains("--features sdp"), "{text}");
    assert!(!scratch.path().join("out").exists(), "nothing written");
}

#[cfg(not(feature = "sdp"))]
#[test]
fn without_the_feature_the_constrained_stability_modes_exit_69() {
    let (_dir, path) = constrained_grid();
    let out = ncs()
        .args(["analyze", "stability"])
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(69), "{}", stderr(&out));
    let text = stderr(&out);
    assert_eq!(text.lines().count(), 1, "one line: {text}");
    assert!(text.contains("--features sdp"), "{text}");
    assert!(out.stdout.is_empty(), "no CSV");
}

#[cfg(feature = "sdp")]
#[test]
fn with_the_feature_the_constrained_stability_modes_certify_bounds() {
    let (_dir, path) = constrained_grid();
    let out = ncs()
        .args(["analyze", "stability"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let csv = String::from_utf8_lossy(&out.stdout);
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert!(!rows.is_empty(), "{csv}");
    assert!(
        rows.iter()
            .all(|r| r.starts_with("constrained,") && r.contains(",certified,")),
        "{csv}"
    );
}
