//! What the commands leave behind and print: a run directory is never overwritten without
//! `--force` and never keeps a previous run's files, and no command panics when its stdout is
//! a pipe whose reader has gone (`ncs report --json | head`).

// Test helpers outside #[test] functions: a failure should fail the test at once.
#![allow(clippy::unwrap_used)]

mod support;

use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::{Command, Output, Stdio};

use support::{repo, scratch_dir};

const NCS: &str = env!("CARGO_BIN_EXE_ncs");

/// `ncs sim` of the default experiment, shortened to 1 s, into `out`.
fn sim(out: &Path, extra: &[&str]) -> Output {
    Command::new(NCS)
        .arg("sim")
        .arg(repo().join("configs/default.toml"))
        .args(["--set", "run.duration=\"1s\"", "--out"])
        .arg(out)
        .args(extra)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

/// Runs `command` with its stdout a pipe whose reading end is already closed: every write
/// fails with `EPIPE`. Returns the exit status's code and signal and the stderr.
fn into_closed_pipe(command: &mut Command) -> (Option<i32>, Option<i32>, String) {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let output = command
        .stdin(Stdio::null())
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    (
        output.status.code(),
        output.status.signal(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

#[test]
fn a_run_directory_is_replaced_only_with_force_and_keeps_nothing_of_the_previous_run() {
    let scratch = scratch_dir("ncs-outputs-force-");
    let out = scratch.path().join("run");
    let first = sim(&out, &[]);
    assert!(first.status.success(), "{first:?}");
    assert!(out.join("run-figure.png").is_file());
    let summary = std::fs::read(out.join("summary.json")).unwrap();

    // Again without --force: refused, nothing touched.
    let again = sim(&out, &["--no-plots"]);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert_eq!(again.status.code(), Some(73), "{stderr}");
    assert!(
        stderr.contains("already holds a run") && stderr.contains("--force"),
        "{stderr}"
    );
    assert_eq!(std::fs::read(out.join("summary.json")).unwrap(), summary);
    assert!(out.join("run-figure.png").is_file());

    // With --force and --no-plots: the previous figure is gone with the rest of the old run.
    std::fs::write(out.join("notes-of-the-old-run.txt"), "old").unwrap();
    let forced = sim(&out, &["--no-plots", "--force"]);
    assert!(forced.status.success(), "{forced:?}");
    assert!(out.join("summary.json").is_file());
    for stale in [
        "run-figure.png",
        "run-figure.svg",
        "notes-of-the-old-run.txt",
    ] {
        assert!(
            !out.join(stale).exists(),
            "{stale} left from the previous run"
        );
    }

    // A directory that holds something else is never emptied, --force or not.
    let other = scratch.path().join("not-a-run");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("thesis.tex"), "keep me").unwrap();
    let refused = sim(&other, &["--force"]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(73), "{stderr}");
    assert!(stderr.contains("holds no run"), "{stderr}");
    assert!(other.join("thesis.tex").is_file());
}

#[test]
fn no_command_panics_on_a_closed_stdout() {
    let scratch = scratch_dir("ncs-outputs-pipe-");
    let run = scratch.path().join("run");
    let default = repo().join("configs/default.toml");
    let duration = ["--set", "run.duration=\"1s\""];

    let mut sim = Command::new(NCS);
    sim.arg("sim")
        .arg(&default)
        .args(duration)
        .arg("--out")
        .arg(&run);
    let mut report_json = Command::new(NCS);
    report_json
        .arg("report")
        .arg(&run)
        .args(["--json", "--no-plots"]);
    let mut report_text = Command::new(NCS);
    report_text.arg("report").arg(&run).arg("--no-plots");
    let mut validate = Command::new(NCS);
    validate.arg("validate").arg(&default);
    let mut resolve = Command::new(NCS);
    resolve.arg("resolve").arg(&default);
    let mut help = Command::new(NCS);
    help.arg("--help");
    let mut tc = Command::new(env!("CARGO_BIN_EXE_netem-relay"));
    tc.arg("tc").arg("--config").arg(&default);
    let mut sweep_list = Command::new(NCS);
    sweep_list
        .arg("sweep")
        .arg(repo().join("configs/thesis-fig4-10-sweep.toml"))
        .arg("--dry-run");
    let commands: [(&str, &mut Command); 8] = [
        ("ncs sim", &mut sim),
        ("ncs report --json", &mut report_json),
        ("ncs report", &mut report_text),
        ("ncs validate", &mut validate),
        ("ncs resolve", &mut resolve),
        ("ncs --help", &mut help),
        ("netem-relay tc", &mut tc),
        ("ncs sweep --dry-run", &mut sweep_list),
    ];
    for (name, command) in commands {
        let (code, signal, stderr) = into_closed_pipe(command);
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
        assert_eq!((code, signal), (Some(0), None), "{name}: {stderr}");
    }
    // The run was made although nothing of its summary could be printed.
    assert!(run.join("summary.json").is_file());
}
