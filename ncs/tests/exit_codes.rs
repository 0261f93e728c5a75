//! Every binary ends with the sysexits code of `docs/exit-codes.md`, the same kind of error
//! giving the same code in each: a bad flag 64, a bad experiment file 78, an address in use
//! 69, an out directory that cannot be created 73; and a daemon told to end with a parent that
//! has already gone ends at once.
//!
//! Each case runs a binary on loopback for at most a few seconds (a bounded wait, then kill),
//! in a scratch directory removed at the end.
// Test helpers outside #[test] functions: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::UdpSocket;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

const EX_USAGE: i32 = 64;
const EX_NOINPUT: i32 = 66;
const EX_UNAVAILABLE: i32 = 69;
const EX_CANTCREAT: i32 = 73;
const EX_CONFIG: i32 = 78;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_owned()
}

/// A child killed when dropped (a case that did not end in time fails, and leaves nothing).
struct Bounded(Child);

impl Drop for Bounded {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs `command` (stdin closed, output captured) for at most 20 s.
fn run(command: &mut Command) -> Output {
    let child = command
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut child = Bounded(child);
    let deadline = Instant::now() + Duration::from_secs(20);
    while child.0.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "{command:?} did not end in 20 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    let Bounded(inner) = &mut child;
    let status = inner.wait().unwrap();
    let mut stdout = Vec::new();
    let mut stderr = Vec::new();
    use std::io::Read as _;
    if let Some(mut out) = inner.stdout.take() {
        out.read_to_end(&mut stdout).unwrap();
    }
    if let Some(mut err) = inner.stderr.take() {
        err.read_to_end(&mut stderr).unwrap();
    }
    Output {
        status,
        stdout,
        stderr,
    }
}

fn assert_code(output: &Output, code: i32, what: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(
        (output.status.code(), output.status.signal()),
        (Some(code), None),
        "{what}: {stderr}"
    );
}

fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("ncs-exit-codes-")
        .tempdir()
        .unwrap()
}

const DAEMONS: [&str; 6] = [
    env!("CARGO_BIN_EXE_plant-sim"),
    env!("CARGO_BIN_EXE_sensor-node"),
    env!("CARGO_BIN_EXE_controller-node"),
    env!("CARGO_BIN_EXE_actuator-node"),
    env!("CARGO_BIN_EXE_netem-relay"),
    env!("CARGO_BIN_EXE_netprobe"),
];

#[test]
fn a_bad_flag_is_64_everywhere() {
    for bin in DAEMONS
        .iter()
        .chain(&[env!("CARGO_BIN_EXE_ncs"), env!("CARGO_BIN_EXE_clocksync")])
    {
        assert_code(&run(Command::new(bin).arg("--no-such-flag")), EX_USAGE, bin);
    }
    // A command flag's value that cannot work, past clap, is a usage error too.
    let smoke = repo().join("configs/smoke.toml");
    let cases: [(&str, Vec<&str>); 3] = [
        (
            env!("CARGO_BIN_EXE_ncs"),
            vec![
                "start",
                "--config",
                smoke.to_str().unwrap(),
                "--to",
                "127.0.0.1:9",
                "--repeat",
                "0",
            ],
        ),
        (
            env!("CARGO_BIN_EXE_clocksync"),
            vec!["probe", "--server", "127.0.0.1:9", "--interval", "0s"],
        ),
        (
            env!("CARGO_BIN_EXE_netprobe"),
            vec!["probe", "--target", "127.0.0.1:9", "--size", "8"],
        ),
    ];
    for (bin, args) in cases {
        assert_code(
            &run(Command::new(bin).args(&args)),
            EX_USAGE,
            &args.join(" "),
        );
    }
    // So is a launcher's NCS_EXIT_WITH_PARENT that is not a pid.
    assert_code(
        &run(Command::new(DAEMONS[0])
            .arg("--version")
            .env("NCS_EXIT_WITH_PARENT", "the launcher")),
        EX_USAGE,
        "NCS_EXIT_WITH_PARENT",
    );
}

#[test]
fn a_missing_experiment_file_is_78_and_missing_run_data_66() {
    let dir = scratch();
    let missing = dir.path().join("missing.toml");
    let out = dir.path().join("out");
    for bin in &DAEMONS[..4] {
        let output = run(Command::new(bin)
            .arg("--config")
            .arg(&missing)
            .arg("--out")
            .arg(&out));
        assert_code(&output, EX_CONFIG, bin);
    }
    let relay = run(Command::new(DAEMONS[4]).arg("--config").arg(&missing));
    assert_code(&relay, EX_CONFIG, "netem-relay");
    let ncs = env!("CARGO_BIN_EXE_ncs");
    assert_code(
        &run(Command::new(ncs).arg("validate").arg(&missing)),
        EX_CONFIG,
        "ncs validate",
    );
    assert_code(
        &run(Command::new(ncs).arg("sim").arg(&missing)),
        EX_CONFIG,
        "ncs sim",
    );
    // A run directory is input data, not configuration.
    assert_code(
        &run(Command::new(ncs)
            .arg("report")
            .arg(dir.path().join("no-run"))),
        EX_NOINPUT,
        "ncs report",
    );
    // The launchers say the same of a missing experiment file.
    let launcher = run(Command::new("bash")
        .arg(repo().join("scripts/run-local.sh"))
        .arg(&missing)
        .env("NCS_BIN_DIR", Path::new(ncs).parent().unwrap()));
    assert_code(&launcher, EX_CONFIG, "run-local.sh");
}

#[test]
fn an_address_in_use_is_69() {
    let dir = scratch();
    let busy = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = busy.local_addr().unwrap().to_string();
    let smoke = repo().join("configs/smoke.toml");
    let out = dir.path().join("out");
    let plant = run(Command::new(DAEMONS[0])
        .arg("--config")
        .arg(&smoke)
        .arg("--out")
        .arg(&out)
        .args(["--daq", &addr]));
    assert_code(&plant, EX_UNAVAILABLE, "plant-sim");
    let relay = run(Command::new(DAEMONS[4]).args(["--listen", &addr, "--forward", "127.0.0.1:9"]));
    assert_code(&relay, EX_UNAVAILABLE, "netem-relay");
    let clock =
        run(Command::new(env!("CARGO_BIN_EXE_clocksync")).args(["serve", "--listen", &addr]));
    assert_code(&clock, EX_UNAVAILABLE, "clocksync serve");
    let reflect = run(Command::new(DAEMONS[5]).args(["reflect", "--listen", &addr]));
    assert_code(&reflect, EX_UNAVAILABLE, "netprobe reflect");
}

#[test]
fn an_out_directory_that_cannot_be_made_is_73_and_the_relay_says_so_at_start() {
    let dir = scratch();
    // A directory under a regular file cannot be created, whoever runs the test.
    let file = dir.path().join("a-file");
    std::fs::write(&file, "").unwrap();
    let out = file.join("out");
    // The relay: at start, before it binds or announces anything (it used to find out at the
    // end of the run, after every datagram of it had been relayed).
    let started = Instant::now();
    let relay = run(Command::new(DAEMONS[4])
        .args(["--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9"])
        .arg("--out")
        .arg(&out));
    assert_code(&relay, EX_CANTCREAT, "netem-relay --out");
    assert!(relay.stdout.is_empty(), "announced before checking --out");
    let stderr = String::from_utf8_lossy(&relay.stderr);
    assert!(
        stderr.contains("--out") && stderr.contains("a-file"),
        "{stderr}"
    );
    assert!(started.elapsed() < Duration::from_secs(10));
    // plant-sim, started at once (`--epoch-ns`), creates its out directory first thing.
    let smoke = repo().join("configs/smoke.toml");
    let plant = run(Command::new(DAEMONS[0])
        .arg("--config")
        .arg(&smoke)
        .arg("--out")
        .arg(&out)
        .args(["--daq", "127.0.0.1:0", "--epoch-ns", "0"]));
    assert_code(&plant, EX_CANTCREAT, "plant-sim --out");
}

#[test]
fn a_daemon_whose_parent_has_already_gone_ends_at_once() {
    // NCS_EXIT_WITH_PARENT names a process that is not the daemon's parent (pid 1 is nobody's
    // launcher here): the parent it was started for is gone, so it sends itself SIGTERM before
    // doing anything, as the kernel would have on the parent's death.
    let dir = scratch();
    let smoke = repo().join("configs/smoke.toml");
    let started = Instant::now();
    let output = run(Command::new(DAEMONS[0])
        .arg("--config")
        .arg(&smoke)
        .arg("--out")
        .arg(dir.path().join("out"))
        .args(["--daq", "127.0.0.1:0"])
        .env("NCS_EXIT_WITH_PARENT", "1"));
    let status: ExitStatus = output.status;
    assert_eq!(status.signal(), Some(15), "{status:?}");
    assert!(output.stdout.is_empty(), "it announced itself");
    assert!(started.elapsed() < Duration::from_secs(10));
    // With its real parent named it runs (and is stopped here by the bounded wait's kill:
    // `--version` is enough to show the check passes).
    let parent = std::process::id().to_string();
    let output = run(Command::new(DAEMONS[0])
        .arg("--version")
        .env("NCS_EXIT_WITH_PARENT", &parent));
    assert_code(&output, 0, "plant-sim --version with its parent named");
}
