//! The built `clocksync` binary end to end on loopback.
//!
//! Bounds are generous on purpose: this VM stalls for 50–100 ms at times and other builds run
//! alongside; the accuracy this machine actually reaches is measured by
//! `scripts/clocksync-accuracy.sh` and published in `docs/clocksync.md`, not asserted here.

// Test helpers outside `#[test]` functions: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::UdpSocket;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_clocksync");

/// Kills the child when dropped, so that a failing assertion never leaks a server.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A loopback port that was free a moment ago.
fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Run `args` to completion, killing it after `limit`. Returns the output and the run time.
fn run_bounded(args: &[&str], limit: Duration) -> (Output, Duration) {
    let start = Instant::now();
    let mut child = Killed(
        Command::new(BIN)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    loop {
        if child.0.try_wait().unwrap().is_some() {
            break;
        }
        assert!(
            start.elapsed() < limit,
            "`clocksync {}` still running after {limit:?}",
            args.join(" ")
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let elapsed = start.elapsed();
    // The process has exited: collect its pipes.
    let Killed(inner) = &mut child;
    let output = Output {
        status: inner.wait().unwrap(),
        stdout: read_all(inner.stdout.take()),
        stderr: read_all(inner.stderr.take()),
    };
    (output, elapsed)
}

fn read_all(pipe: Option<impl std::io::Read>) -> Vec<u8> {
    let mut buf = Vec::new();
    if let Some(mut p) = pipe {
        p.read_to_end(&mut buf).unwrap();
    }
    buf
}

fn field(json: &serde_json::Value, key: &str) -> f64 {
    json.get(key)
        .and_then(serde_json::Value::as_f64)
        .unwrap_or_else(|| panic!("missing numeric field {key} in {json}"))
}

/// Remove ANSI colour sequences (`ESC [ ... m`) from a log line.
fn strip_ansi(line: &str) -> String {
    let mut out = String::new();
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// Start `clocksync serve` on a kernel-chosen loopback port and wait until it logs that it
/// listens (no free-port race, no fixed head start). Returns the child and its address.
fn start_server() -> (Killed, String) {
    let mut child = Command::new(BIN)
        .args(["serve", "--listen", "127.0.0.1:0"])
        .env("RUST_LOG", "clocksync=info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let server = Killed(child);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        // Keep draining after the address is found, so the server never blocks on a full pipe.
        for line in std::io::BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            let line = strip_ansi(&line);
            if line.contains("Listening")
                && let Some(rest) = line.split("address=").nth(1)
            {
                let address: String = rest
                    .chars()
                    .take_while(|c| c.is_ascii_digit() || *c == '.' || *c == ':')
                    .collect();
                let _ = tx.send(address);
            }
        }
    });
    let address = rx
        .recv_timeout(Duration::from_secs(10))
        .expect("server did not report its address within 10 s");
    (server, address)
}

#[test]
fn serve_and_probe_agree_with_the_truth() {
    let (_server, listen) = start_server();
    let (output, _) = run_bounded(
        &[
            "probe",
            "--server",
            &listen,
            "--sim-offset-ns",
            "5000000",
            "--sim-drift-ppm",
            "100",
            "--json",
        ],
        Duration::from_secs(20),
    );
    assert!(
        output.status.success(),
        "probe failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    for key in [
        "rate",
        "offset_ns",
        "at_local_ns",
        "uncertainty_ns",
        "rtt_min_ns",
        "rtt_median_ns",
        "samples_used",
        "samples_rejected",
        "true_rate",
        "true_offset_ns",
    ] {
        field(&json, key);
    }
    let rx = json["rx_timestamps"].as_str().unwrap();
    assert!(rx == "kernel" || rx == "user", "rx_timestamps = {rx}");
    assert_eq!(
        field(&json, "samples_used") + field(&json, "samples_rejected"),
        {
            let c = &json["counters"];
            c["replies_accepted"].as_f64().unwrap()
        }
    );

    // The truth: offset about −5 ms (the client's clock is 5 ms ahead), rate 1/(1 + 100 ppm).
    let offset_error = field(&json, "offset_ns") - field(&json, "true_offset_ns");
    let rate_error_ppm = (field(&json, "rate") - field(&json, "true_rate")) * 1e6;
    assert!(
        offset_error.abs() < 200_000.0,
        "offset error {offset_error} ns: {json}"
    );
    assert!(
        rate_error_ppm.abs() < 20.0,
        "rate error {rate_error_ppm} ppm: {json}"
    );
    // −5 ms, minus 100 ppm of the time from the probe's start to the anchor (< 1 s).
    let true_offset = field(&json, "true_offset_ns");
    assert!(
        true_offset < -5_000_000.0 && true_offset > -5_100_000.0,
        "{true_offset}"
    );
    assert!((field(&json, "offset_error_ns") - offset_error).abs() < 1.0);
    // The reported uncertainty is a bound (half the mean round trip used): it must hold.
    assert!(
        offset_error.abs() <= field(&json, "uncertainty_ns"),
        "error {offset_error} ns outside the bound: {json}"
    );
    assert!(field(&json, "rtt_min_ns") > 0.0);
    assert!(field(&json, "rtt_median_ns") >= field(&json, "rtt_min_ns"));

    // The user-space fallback is reported as such.
    let (output, _) = run_bounded(
        &[
            "probe",
            "--server",
            &listen,
            "--json",
            "--user-rx-timestamps",
        ],
        Duration::from_secs(20),
    );
    assert!(output.status.success());
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(json["rx_timestamps"], "user");
    assert_eq!(json["rx_kernel_stamps"], 0);
    assert!(json.get("true_rate").is_none(), "no truth without --sim-*");
}

#[test]
fn probe_without_a_server_fails_fast_and_clearly() {
    let port = free_port();
    let server = format!("127.0.0.1:{port}");
    let (output, elapsed) = run_bounded(
        &["probe", "--server", &server, "--json"],
        Duration::from_secs(10),
    );
    assert!(!output.status.success());
    assert_eq!(output.status.code(), Some(69), "sysexits EX_UNAVAILABLE");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("not answering"), "stderr: {stderr}");
    assert!(output.stdout.is_empty());
    assert!(elapsed < Duration::from_secs(5), "took {elapsed:?}");
}

#[test]
fn demo_prints_estimate_and_truth() {
    let (output, _) = run_bounded(&["demo"], Duration::from_secs(20));
    assert!(
        output.status.success(),
        "demo failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    for line in ["offset", "rate", "truth", "error"] {
        assert!(stdout.contains(line), "no `{line}` in:\n{stdout}");
    }
}

#[test]
fn help_documents_the_sign_conventions() {
    let (output, _) = run_bounded(&["probe", "--help"], Duration::from_secs(10));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("positive when the reference clock is ahead"));
    assert!(stdout.contains("--sim-drift-ppm"));
}

#[test]
fn a_server_whose_key_cannot_be_used_says_so_before_it_listens() {
    let scratch = tempfile::Builder::new()
        .prefix("ncs-clocksync-key-")
        .tempdir()
        .unwrap();
    let key = scratch.path().join("run.key");
    std::fs::write(&key, "ab".repeat(32)).unwrap();
    std::fs::set_permissions(&key, std::os::unix::fs::PermissionsExt::from_mode(0o644)).unwrap();
    let listen = format!("127.0.0.1:{}", free_port());
    let key = key.to_str().unwrap();
    for args in [
        ["serve", "--listen", listen.as_str(), "--key-file", key],
        [
            "serve",
            "--listen",
            listen.as_str(),
            "--key-file",
            "/nonexistent.key",
        ],
    ] {
        let mut command = args.to_vec();
        command.extend(["--log", "info"]);
        let (output, _) = run_bounded(&command, Duration::from_secs(10));
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(78), "{stderr}");
        assert!(!stderr.contains("Listening"), "{stderr}");
        assert!(stderr.contains("key"), "{stderr}");
    }
    // Bad flags are a usage error, as for every daemon.
    let (output, _) = run_bounded(&["serve", "--bogus"], Duration::from_secs(10));
    assert_eq!(output.status.code(), Some(64));
}
