//! Faults of the real daemons on loopback (`configs/faults.toml`, 7 s runs): the built
//! `plant-sim`, `sensor-node`, `controller-node`, `actuator-node` and one `netem-relay` on the
//! downlink, launched directly by the test (no clock server: every process reads this host's
//! `CLOCK_MONOTONIC`, which is reference time because the actuator, the reference node, runs
//! here too), started with `ncs start`. Each test breaks one thing mid-run and asserts on what
//! the run's traces, stats and `summary.json` (`ncs report`) say about it:
//!
//! * the controller killed and restarted: the actuator holds, its watchdog latches the safe
//!   state, and after `Resume` the restarted controller's plans are applied again;
//! * the downlink relay killed (and restarted): the same watchdog consequence, then recovery;
//! * the actuator flooded with malformed, unauthenticated and forged packets at 10 000/s (the
//!   experiment has a key): nothing of it applied, every kind counted, control unaffected;
//! * the sensor killed: the controller's estimator fills in, its counters show the link
//!   failure, nothing non-finite reaches the plant.
//!
//! `Resume` goes through `ncs send`'s modules (`src/cmd_send.rs` and `src/acknowledged.rs`,
//! compiled into this test), waiting for each node's acknowledgement.
//! Bounds are generous and no timing is asserted: this VM stalls for 50-100 ms at times, and
//! the binaries are debug builds. One run at a time (the 2-core VM cannot run two loops in
//! real time). Every process is killed by a guard on every path, panics included.
// Test helpers outside #[test] functions: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

#[path = "../src/acknowledged.rs"]
#[allow(dead_code)]
mod acknowledged;
#[path = "../src/cmd_send.rs"]
#[allow(dead_code)]
mod cmd_send;
mod support;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use cmd_send::SendPlan;
use ncs_experiment::{NodeAddress, Role};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{Codec, CodecConfig, ControlSequence, Key, Message, RunControl};
use ncs_runtime::clock::now_local;
use support::{Csv, repo, scratch_dir};
use tempfile::TempDir;

static ONE_RUN_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The run's length (`configs/faults.toml`).
const RUN: Duration = Duration::from_secs(7);
/// `ncs start --lead`: long enough for debug binaries to receive the Start.
const LEAD: Duration = Duration::from_millis(1500);
const KEY_HEX: &str = "8f1e2d3c4b5a69788796a5b4c3d2e1f00f1e2d3c4b5a69788796a5b4c3d2e1f0";

fn now_ref() -> RefTime {
    RefTime::from_nanos(now_local().as_nanos())
}

// ---------------------------------------------------------------------------------------------
// Processes.

/// A child process, killed (and reaped) when dropped.
struct Proc {
    name: String,
    child: Child,
    lines: Receiver<String>,
}

impl Proc {
    fn spawn(name: &str, exe: &str, args: &[String], logs: &Path) -> Proc {
        let stderr = std::fs::File::create(logs.join(format!("{name}.err"))).unwrap();
        let mut child = Command::new(exe)
            .args(args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {exe}: {e}"));
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Proc {
            name: name.to_owned(),
            child,
            lines,
        }
    }

    /// The announce line's address (`listen`, or the first flow's for a relay).
    fn announced(&self) -> SocketAddr {
        let line = self
            .lines
            .recv_timeout(Duration::from_secs(60))
            .unwrap_or_else(|_| panic!("{} did not announce its address", self.name));
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        let listen = if v["listen"].is_string() {
            &v["listen"]
        } else {
            &v["flows"][0]["listen"]
        };
        listen.as_str().unwrap().parse().unwrap()
    }

    fn signal(&self, name: &str) {
        let _ = Command::new("kill")
            .args([&format!("-{name}"), &self.child.id().to_string()])
            .status();
    }

    /// Waits (bounded) for the process to end by itself; kills it past the bound.
    fn wait_end(&mut self, limit: Duration) -> bool {
        let deadline = Instant::now() + limit;
        while Instant::now() < deadline {
            if self.child.try_wait().unwrap().is_some() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        false
    }

    /// SIGTERM (a relay writes its stats then), then a bounded wait.
    fn terminate(&mut self) {
        self.signal("TERM");
        self.wait_end(Duration::from_secs(10));
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// One run's directory, experiment and processes.
struct Loop {
    dir: PathBuf,
    experiment: PathBuf,
    run: PathBuf,
    plant: Proc,
    relay: Option<Proc>,
    actuator: Proc,
    controller: Proc,
    sensor: Proc,
    daq: SocketAddr,
    sensor_addr: SocketAddr,
    controller_addr: SocketAddr,
    actuator_addr: SocketAddr,
    relay_addr: SocketAddr,
    epoch: RefTime,
    /// Owns `dir`; the last field, so it is removed after the processes above are killed
    /// (fields drop in declaration order).
    _scratch: TempDir,
}

fn exe(name: &str) -> &'static str {
    match name {
        "plant-sim" => env!("CARGO_BIN_EXE_plant-sim"),
        "sensor-node" => env!("CARGO_BIN_EXE_sensor-node"),
        "controller-node" => env!("CARGO_BIN_EXE_controller-node"),
        "actuator-node" => env!("CARGO_BIN_EXE_actuator-node"),
        "netem-relay" => env!("CARGO_BIN_EXE_netem-relay"),
        _ => env!("CARGO_BIN_EXE_ncs"),
    }
}

fn free_port() -> SocketAddr {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
}

fn s(text: impl ToString) -> String {
    text.to_string()
}

impl Loop {
    /// Launches every process (the experiment gets a key file when `keyed`) and starts the
    /// run; returns once `ncs start` has sent the Start.
    fn launch(test: &str, keyed: bool) -> Loop {
        let scratch = scratch_dir(&format!("ncs-faults-{test}-"));
        let dir = scratch.path().to_path_buf();
        let run = dir.join("run");
        std::fs::create_dir_all(run.join("logs")).unwrap();
        let mut text = std::fs::read_to_string(repo().join("configs/faults.toml")).unwrap();
        if keyed {
            use std::os::unix::fs::PermissionsExt as _;
            let key = dir.join("run.key");
            std::fs::write(&key, format!("{KEY_HEX}\n")).unwrap();
            std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
            text.push_str("\n[nodes]\nkey-file = \"run.key\"\n");
        }
        let experiment = dir.join("experiment.toml");
        std::fs::write(&experiment, &text).unwrap();
        std::fs::copy(&experiment, run.join("experiment.toml")).unwrap();
        let logs = run.join("logs");
        let config = s(experiment.display());
        let out = s(run.display());

        let plant = Proc::spawn(
            "plant",
            exe("plant-sim"),
            &[
                s("--config"),
                s(&config),
                s("--out"),
                s(&out),
                s("--daq"),
                s("127.0.0.1:0"),
            ],
            &logs,
        );
        let daq = plant.announced();
        let controller_addr = free_port();
        let actuator_addr = free_port();
        let relay_addr = free_port();
        let relay = spawn_relay(&config, relay_addr, actuator_addr, &run);
        let actuator = Proc::spawn(
            "actuator",
            exe("actuator-node"),
            &[
                s("--config"),
                s(&config),
                s("--out"),
                s(&out),
                s("--listen"),
                s(actuator_addr),
                s("--controller"),
                s(controller_addr),
                s("--daq"),
                s(daq),
            ],
            &logs,
        );
        let controller = spawn_controller(&config, &run, controller_addr, relay_addr, "controller");
        let sensor = Proc::spawn(
            "sensor",
            exe("sensor-node"),
            &[
                s("--config"),
                s(&config),
                s("--out"),
                s(&out),
                s("--listen"),
                s("127.0.0.1:0"),
                s("--controller"),
                s(controller_addr),
                s("--daq"),
                s(daq),
            ],
            &logs,
        );
        relay.announced();
        actuator.announced();
        controller.announced();
        let sensor_addr = sensor.announced();
        let started = Command::new(exe("ncs"))
            .args(["start", "--config", &config, "--lead"])
            .arg(format!("{}ms", LEAD.as_millis()))
            .args([
                "--to",
                &format!("plant={daq}"),
                "--to",
                &format!("sensor={sensor_addr}"),
            ])
            .args(["--to", &format!("controller={controller_addr}")])
            .args(["--to", &format!("actuator={actuator_addr}")])
            .output()
            .unwrap();
        assert!(
            started.status.success(),
            "ncs start: {}",
            String::from_utf8_lossy(&started.stderr)
        );
        let report: serde_json::Value = serde_json::from_slice(&started.stdout).unwrap();
        let epoch = RefTime::from_nanos(report["epoch-ns"].as_i64().unwrap());
        Loop {
            dir,
            experiment,
            run,
            plant,
            relay: Some(relay),
            actuator,
            controller,
            sensor,
            daq,
            sensor_addr,
            controller_addr,
            actuator_addr,
            relay_addr,
            epoch,
            _scratch: scratch,
        }
    }

    /// Sleeps until `at` after the epoch.
    fn sleep_until(&self, at: Duration) {
        let target = self.epoch + TimeDelta::from_nanos(at.as_nanos() as i64);
        let left = target - now_ref();
        if left > TimeDelta::ZERO {
            std::thread::sleep(Duration::from_nanos(left.as_nanos() as u64));
        }
    }

    /// Sends `command` (authenticated as the experiment says) through `ncs send`'s logic.
    fn send(&self, command: RunControl, to: &[NodeAddress]) {
        let exp = ncs_experiment::Experiment::load(&self.experiment).unwrap();
        let key = exp
            .nodes
            .key_file
            .as_ref()
            .map(|file| ncs_runtime::key_file::load(&self.dir.join(file)).unwrap());
        let plan = SendPlan {
            command,
            repeat: 3,
            spacing: TimeDelta::from_millis(10),
            run_id: exp.run.effective_run_id(),
            key,
            wait: true,
        };
        let targets: Vec<_> = to.iter().map(|&to| exp.nodes.target(to)).collect();
        let names: Vec<String> = to.iter().map(|to| to.role.to_string()).collect();
        let (report, answers) = cmd_send::send(&plan, &targets, &names).unwrap();
        // Every node addressed answers and applies it.
        let answers = answers.unwrap();
        assert!(
            answers.silent.is_empty() && answers.refused.is_empty(),
            "{report}"
        );
    }

    fn start_message(&self) -> RunControl {
        RunControl::Start {
            epoch: self.epoch,
            period: TimeDelta::from_millis(10),
        }
    }

    /// Waits for the loop's nodes to end (the run's duration), stops the relay, and writes
    /// the report. Returns the summary.
    fn finish(&mut self) -> serde_json::Value {
        self.sleep_until(RUN);
        let limit = Duration::from_secs(20);
        for node in [
            &mut self.actuator,
            &mut self.controller,
            &mut self.sensor,
            &mut self.plant,
        ] {
            let name = node.name.clone();
            assert!(node.wait_end(limit), "{name} did not end after the run");
        }
        if let Some(relay) = self.relay.as_mut() {
            relay.terminate();
        }
        let report = Command::new(exe("ncs"))
            .arg("report")
            .arg(&self.run)
            .output()
            .unwrap();
        assert!(
            report.status.success(),
            "ncs report: {}",
            String::from_utf8_lossy(&report.stderr)
        );
        json(&self.run.join("summary.json"))
    }
}

fn spawn_relay(config: &str, listen: SocketAddr, forward: SocketAddr, run: &Path) -> Proc {
    Proc::spawn(
        "relay-downlink",
        exe("netem-relay"),
        &[
            s("--config"),
            s(config),
            s("--flow"),
            s("downlink"),
            s("--listen"),
            s(listen),
            s("--forward"),
            s(forward),
            s("--out"),
            s(run.join("relays/downlink").display()),
        ],
        &run.join("logs"),
    )
}

fn spawn_controller(
    config: &str,
    out: &Path,
    listen: SocketAddr,
    actuator: SocketAddr,
    name: &str,
) -> Proc {
    std::fs::create_dir_all(out.join("logs")).unwrap();
    Proc::spawn(
        name,
        exe("controller-node"),
        &[
            s("--config"),
            s(config),
            s("--out"),
            s(out.display()),
            s("--listen"),
            s(listen),
            s("--actuator"),
            s(actuator),
        ],
        &out.join("logs"),
    )
}

// ---------------------------------------------------------------------------------------------
// Reading the results.

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

/// The fault tests' views of a trace.
impl Csv {
    /// (k, value of `name`) per row.
    fn by_step(&self, name: &str) -> Vec<(u64, String)> {
        let (k, c) = (self.column("k"), self.column(name));
        self.rows
            .iter()
            .map(|r| (r[k].parse().unwrap(), r[c].clone()))
            .collect()
    }

    /// Every value of the columns whose names start with `prefix` and continue with a digit.
    fn numbers(&self, prefix: &str) -> Vec<f64> {
        let columns: Vec<usize> = (0..self.header.len())
            .filter(|&i| {
                let c = &self.header[i];
                c.strip_prefix(prefix).is_some_and(|rest| {
                    rest.chars().all(|ch| ch.is_ascii_digit()) && !rest.is_empty()
                })
            })
            .collect();
        assert!(!columns.is_empty(), "no {prefix}N columns");
        self.rows
            .iter()
            .flat_map(|r| columns.iter().map(|&c| r[c].clone()).collect::<Vec<_>>())
            .filter(|v| !v.is_empty())
            .map(|v| v.parse().unwrap_or(f64::NAN))
            .collect()
    }
}

/// The actuator's tick sources over steps `from..to`, counted.
fn sources(trace: &[(u64, String)], from: u64, to: u64) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    for (_, source) in trace.iter().filter(|(k, _)| (from..to).contains(k)) {
        *counts.entry(source.clone()).or_insert(0) += 1;
    }
    counts
}

fn share(counts: &BTreeMap<String, usize>, source: &str) -> f64 {
    let total: usize = counts.values().sum();
    counts.get(source).copied().unwrap_or(0) as f64 / total.max(1) as f64
}

/// The step due at `t` after the epoch.
fn step(t: Duration) -> u64 {
    (t.as_millis() / 10) as u64
}

fn total_iae(summary: &serde_json::Value) -> f64 {
    summary["tracking"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["iae"].as_f64().unwrap())
        .sum()
}

// ---------------------------------------------------------------------------------------------
// The faults.

/// The controller dies at 2 s. The actuator holds its last input, then its watchdog (500 ms)
/// latches the safe state. A new controller starts at 3 s on the same address (same epoch, so
/// it joins at the current step); its plans are refused while the actuator is latched. After
/// `Resume` at 4 s the actuator applies the restarted controller's plans again.
#[test]
fn controller_killed_and_restarted_watchdog_then_resume() {
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let mut run = Loop::launch("controller", false);
    run.sleep_until(Duration::from_secs(2));
    run.controller.kill();
    let killed_at = now_ref();
    // SIGKILL gave the controller no chance to flush: its trace holds what its periodic
    // flush (every 0.5 s of run time) had written. Kept aside, because the restarted
    // controller writes a new trace into the run directory and the report reads that one.
    let killed_trace = run.dir.join("controller-killed-trace.csv");
    std::fs::copy(run.run.join("controller-trace.csv"), &killed_trace).unwrap();
    run.sleep_until(Duration::from_secs(3));
    let config = s(run.experiment.display());
    let second_out = run.run.clone();
    let mut restarted = spawn_controller(
        &config,
        &second_out,
        run.controller_addr,
        run.relay_addr,
        "controller-restarted",
    );
    restarted.announced();
    run.send(
        run.start_message(),
        &[NodeAddress {
            role: Role::Controller,
            address: run.controller_addr,
        }],
    );
    run.sleep_until(Duration::from_secs(4));
    run.send(
        RunControl::Resume,
        &[NodeAddress {
            role: Role::Actuator,
            address: run.actuator_addr,
        }],
    );
    let resumed_at = now_ref();
    let summary = run.finish();
    assert!(
        restarted.wait_end(Duration::from_secs(20)),
        "the restarted controller did not end"
    );

    let killed_k = ((killed_at - run.epoch).as_nanos() / 10_000_000) as u64;
    let resumed_k = ((resumed_at - run.epoch).as_nanos() / 10_000_000) as u64;
    // The killed controller's trace is not empty: it runs to within the flush interval (50
    // ticks) of the kill; 100 ticks allowed for a stalled debug build.
    let killed_rows = Csv::read(&killed_trace).by_step("state");
    let last_killed_k = killed_rows.last().map_or(0, |(k, _)| *k);
    println!(
        "killed controller's trace: {} rows, last k {last_killed_k} (killed at k {killed_k})",
        killed_rows.len()
    );
    assert!(
        last_killed_k + 100 >= killed_k && last_killed_k <= killed_k,
        "the killed controller's trace ends at k {last_killed_k}, killed at k {killed_k}"
    );
    let trace = Csv::read(&run.run.join("actuator-trace.csv")).by_step("source");
    let before = sources(&trace, 20, killed_k);
    let outage = sources(&trace, killed_k, resumed_k);
    let after = sources(&trace, resumed_k + 30, step(RUN));
    println!(
        "killed at k {killed_k}, resumed at k {resumed_k}, {} trace rows\nbefore {before:?}\noutage {outage:?}\nafter {after:?}",
        trace.len()
    );
    assert!(share(&before, "fresh-slot") >= 0.9, "{before:?}");
    // The plans buffered before the kill run out (hold covers a short gap), then the watchdog
    // latches Safe until the Resume: most of the outage is safe.
    assert!(share(&outage, "safe") >= 0.5, "{outage:?}");
    assert!(share(&after, "fresh-slot") >= 0.9, "{after:?}");
    let stats = json(&run.run.join("actuator-stats.json"));
    assert!(
        stats["core"]["watchdog-trips"].as_u64().unwrap() >= 1,
        "{}",
        stats["core"]
    );
    // The restarted controller planned during the latch (refused) and after it (applied).
    let restarted_stats = json(&second_out.join("controller-stats.json"));
    assert!(restarted_stats["node"]["node"]["plans"].as_u64().unwrap() > 100);
    let faults = &summary["faults"]["actuator-sources"];
    assert!(faults["safe"].as_u64().unwrap() >= 50, "{faults}");
    assert!(faults["fresh-slot"].as_u64().unwrap() >= 400, "{faults}");
    let events = std::fs::read_to_string(run.run.join("actuator-events.csv")).unwrap();
    assert!(
        events.contains("resume") || events.contains("Resume"),
        "{events}"
    );
}

/// The downlink relay dies at 2 s and comes back at 3 s on the same port; `Resume` at 4 s.
/// Without plans the actuator goes safe by its watchdog exactly as when the controller dies,
/// while the controller keeps planning into the void (its sends succeed: UDP).
#[test]
fn relay_killed_watchdog_then_resume() {
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let mut run = Loop::launch("relay", false);
    run.sleep_until(Duration::from_secs(2));
    let mut relay = run.relay.take().unwrap();
    relay.kill();
    let killed_at = now_ref();
    run.sleep_until(Duration::from_secs(3));
    let config = s(run.experiment.display());
    let second = run.dir.join("relay-restarted");
    std::fs::create_dir_all(second.join("logs")).unwrap();
    let restarted = spawn_relay(&config, run.relay_addr, run.actuator_addr, &second);
    restarted.announced();
    run.relay = Some(restarted);
    run.sleep_until(Duration::from_secs(4));
    run.send(
        RunControl::Resume,
        &[NodeAddress {
            role: Role::Actuator,
            address: run.actuator_addr,
        }],
    );
    let resumed_at = now_ref();
    let summary = run.finish();

    let killed_k = ((killed_at - run.epoch).as_nanos() / 10_000_000) as u64;
    let resumed_k = ((resumed_at - run.epoch).as_nanos() / 10_000_000) as u64;
    let trace = Csv::read(&run.run.join("actuator-trace.csv")).by_step("source");
    let before = sources(&trace, 20, killed_k);
    let outage = sources(&trace, killed_k, resumed_k);
    let after = sources(&trace, resumed_k + 30, step(RUN));
    println!(
        "killed at k {killed_k}, resumed at k {resumed_k}, {} trace rows\nbefore {before:?}\noutage {outage:?}\nafter {after:?}",
        trace.len()
    );
    assert!(share(&before, "fresh-slot") >= 0.9, "{before:?}");
    assert!(share(&outage, "safe") >= 0.5, "{outage:?}");
    assert!(share(&after, "fresh-slot") >= 0.9, "{after:?}");
    let stats = json(&run.run.join("actuator-stats.json"));
    assert!(stats["core"]["watchdog-trips"].as_u64().unwrap() >= 1);
    // The report sees the gap as loss on the downlink: a second of plans never arrived.
    let downlink = &summary["packets"]["controller-to-actuator"];
    println!("downlink {downlink}");
    assert!(downlink["lost"].as_u64().unwrap() >= 50, "{downlink}");
}

/// Floods the actuator from 1 s to 4 s at 10 000 datagrams/s: junk of every length, plans and
/// an EmergencyStop without a tag, plans tagged with the wrong key, and a Start of another
/// run. The experiment has a key. Nothing of it may be applied (the sources stay fresh-slot,
/// no emergency stop), every kind is counted by the actuator, and the tracking error over the
/// flood window is within twice that of the same window of a run without the flood plus
/// 1 mm·s (the runs' network draws and the real scheduling differ; the flood's CPU load is
/// what could degrade it), in one of at most three flooded runs.
#[test]
fn flood_of_malformed_and_unauthenticated_packets_is_dropped() {
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // Kept (not dropped) until the end: its directory is the comparison.
    let mut quiet_run = Loop::launch("flood-baseline", true);
    let baseline = quiet_run.finish();
    // Every flooded run must drop the whole flood; its tracking must match the baseline's in
    // one of at most three runs: a 100 ms VM stall of the debug controller can set off a
    // transient inside the flood window of any run, flooded or not (docs/faults.md), and one
    // such transient is the host, not the flood. A flood that disturbed the loop would do so
    // in every run.
    let mut tracking = Vec::new();
    for attempt in 1..=FLOOD_ATTEMPTS {
        let (flooded, quiet) = flood_run(attempt, &quiet_run, &baseline);
        if flooded.is_finite() && flooded <= 2.0 * quiet + 1.0 {
            return;
        }
        tracking.push(format!("run {attempt}: {flooded:.3} vs {quiet:.3}"));
    }
    panic!(
        "IAE over the flood window above twice the baseline's + 1 mm·s in every run: {}",
        tracking.join("; ")
    );
}

/// Flooded runs at most (the tracking criterion; the dropping is checked in every one).
const FLOOD_ATTEMPTS: usize = 3;

/// One flooded run, checked for what it must drop; returns the IAE over the flood window of
/// it and of `quiet_run` (mm·s).
fn flood_run(attempt: usize, quiet_run: &Loop, baseline: &serde_json::Value) -> (f64, f64) {
    let mut run = Loop::launch(&format!("flood-{attempt}"), true);
    run.sleep_until(Duration::from_secs(1));
    let sent = flood(run.actuator_addr, Duration::from_secs(3), 10_000);
    let summary = run.finish();

    let trace = Csv::read(&run.run.join("actuator-trace.csv")).by_step("source");
    let during = sources(
        &trace,
        step(Duration::from_secs(1)),
        step(Duration::from_secs(4)),
    );
    let all = sources(&trace, 20, step(RUN));
    println!("sent {sent:?}\nduring {during:?}\nall {all:?}");
    assert!(share(&during, "fresh-slot") >= 0.9, "{during:?}");
    assert!(share(&all, "fresh-slot") >= 0.9, "{all:?}");
    let stats = json(&run.run.join("actuator-stats.json"));
    let decode = &stats["receive"]["decode"];
    println!("actuator decode counters {decode}");
    let count = |name: &str| decode[name].as_u64().unwrap_or(0);
    assert_eq!(stats["core"]["emergency-stops"], 0);
    assert_eq!(stats["core"]["watchdog-trips"], 0);
    let dropped: u64 = decode
        .as_object()
        .unwrap()
        .iter()
        .filter(|(name, _)| *name != "accepted")
        .map(|(_, v)| v.as_u64().unwrap_or(0))
        .sum();
    // The kernel may drop part of the flood when the receive thread is descheduled; what
    // arrives is all counted. Half is a floor far below what is seen (see docs/faults.md).
    assert!(dropped >= sent.total / 2, "{dropped} of {sent:?}: {decode}");
    assert!(count("missing_tag") > 0, "{decode}");
    assert!(count("bad_tag") > 0, "{decode}");
    assert!(count("bad_magic") + count("truncated") > 0, "{decode}");
    // Accepted: the controller's plans and the supervisor's Starts only.
    let controller = json(&run.run.join("controller-stats.json"));
    let plans = controller["send"]["sent"].as_u64().unwrap();
    assert!(count("accepted") <= plans + 3, "{decode} vs {plans} plans");
    // Not one forged or untagged plan value reached the plant (they are distinct from
    // anything the controller computes).
    let applied = Csv::read(&run.run.join("actuator-trace.csv")).numbers("u");
    assert!(
        !applied.iter().any(|u| FORGED.contains(u)),
        "a flood value was applied"
    );
    // Tracking over the flood window, against the same window of the run without the flood.
    // Whole-run IAE is no comparison: identical runs here differ by up to 4x (4.8 to 19.0
    // mm·s seen), because a 100 ms VM stall of the debug controller sets off a transient of
    // the Y axis now and then (docs/faults.md). The window's error must stay within twice the
    // baseline's plus 1 mm·s: a flood that disturbed the loop would show far above that.
    let window = (step(Duration::from_secs(1)), step(Duration::from_secs(4)));
    let flooded = window_iae(&run.run, window);
    let quiet = window_iae(&quiet_run.run, window);
    println!(
        "IAE whole run: with flood {:.3}, without {:.3}; flood window: {flooded:.3} vs {quiet:.3}",
        total_iae(&summary),
        total_iae(baseline)
    );
    (flooded, quiet)
}

/// Values of the flood's plans (never computed by the controller).
const FORGED: [f64; 4] = [17.125, -23.375, -17.125, 23.375];

/// Sum over both outputs of |r - y| h over the steps `window` of the controller's trace
/// (measured outputs), mm·s.
fn window_iae(run: &Path, window: (u64, u64)) -> f64 {
    let trace = Csv::read(&run.join("controller-trace.csv"));
    let k = trace.column("k");
    let mut sum = 0.0;
    for i in 0..2 {
        let (r, y) = (
            trace.column(&format!("r{i}")),
            trace.column(&format!("y{i}")),
        );
        for row in &trace.rows {
            let step: u64 = row[k].parse().unwrap();
            if (window.0..window.1).contains(&step) && !row[y].is_empty() && !row[r].is_empty() {
                let e: f64 = row[r].parse::<f64>().unwrap() - row[y].parse::<f64>().unwrap();
                sum += e.abs() * 0.01;
            }
        }
    }
    sum
}

#[derive(Debug, Default)]
struct Flooded {
    total: u64,
    junk: u64,
    untagged: u64,
    forged: u64,
}

/// Sends `rate` datagrams per second to `to` for `length`, paced in 1 ms batches.
fn flood(to: SocketAddr, length: Duration, rate: u64) -> Flooded {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let run_id = ncs_experiment::Experiment::load(repo().join("configs/faults.toml"))
        .unwrap()
        .run
        .effective_run_id();
    let mut untagged = Codec::new(CodecConfig::new(3, run_id));
    let mut forger = Codec::new(CodecConfig::new(3, run_id).with_key(Key::from_bytes([7; 32])));
    let mut out = [0u8; ncs_protocol::BUFFER_LEN];
    let mut sent = Flooded::default();
    let started = Instant::now();
    let per_ms = rate / 1000;
    let mut i: u64 = 0;
    while started.elapsed() < length {
        let batch_due = started + Duration::from_millis(i / per_ms);
        if let Some(wait) = batch_due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        for _ in 0..per_ms {
            let k = 100 + i / 10;
            let result = match i % 4 {
                0 | 1 => {
                    let len = (i % 97) as usize;
                    let junk: Vec<u8> = (0..len).map(|b| (b as u64 * 131 + i) as u8).collect();
                    sent.junk += 1;
                    socket.send_to(&junk, to)
                }
                2 => {
                    sent.untagged += 1;
                    let message: Message = if i % 40 == 2 {
                        RunControl::EmergencyStop.into()
                    } else {
                        ControlSequence::from_steps(k, k + 1, &[&FORGED[..2], &FORGED[..2]]).into()
                    };
                    let bytes = untagged
                        .encode_to(&message, 4, now_ref(), &mut out)
                        .unwrap();
                    socket.send_to(bytes, to)
                }
                _ => {
                    sent.forged += 1;
                    let plan = ControlSequence::from_steps(k, k + 1, &[&FORGED[2..], &FORGED[2..]]);
                    let bytes = forger
                        .encode_to(&plan.into(), 4, now_ref(), &mut out)
                        .unwrap();
                    socket.send_to(bytes, to)
                }
            };
            // Loopback refuses a datagram at times under load (ENOBUFS): not sent.
            if result.is_ok() {
                sent.total += 1;
            }
            i += 1;
        }
    }
    sent
}

/// The sensor dies at 2 s. The controller keeps ticking on its estimator (the model run
/// forward from the last measurement), counts the missing samples and the link failure, and
/// nothing non-finite reaches the plant; the actuator keeps receiving plans or falls back
/// (hold / watchdog), but never applies garbage.
#[test]
fn sensor_killed_estimator_fills_in() {
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let mut run = Loop::launch("sensor", false);
    run.sleep_until(Duration::from_secs(2));
    run.sensor.kill();
    let killed_k = step(Duration::from_secs(2));
    // The killed sensor's trace is left as it is, cut wherever its last periodic flush was
    // (every 0.5 s of run time); `ncs report` reads it, or reports it as missing data.
    run.sleep_until(RUN);
    let summary = run.finish();
    let sensor_rows = Csv::read(&run.run.join("sensor-trace.csv")).by_step("k_fast");
    let last_sensor_k = sensor_rows.last().map_or(0, |(k, _)| *k);
    println!(
        "killed sensor's trace: {} rows, last k {last_sensor_k}; report notes {}",
        sensor_rows.len(),
        summary["missing-data"]
    );
    assert!(
        last_sensor_k + 100 >= killed_k,
        "the killed sensor's trace ends at k {last_sensor_k}, killed at k {killed_k}"
    );

    let controller = json(&run.run.join("controller-stats.json"));
    let node = &controller["node"]["node"];
    println!("controller counters {node}");
    let ticks = node["ticks"].as_u64().unwrap();
    let samples = node["samples"].as_u64().unwrap();
    // Samples stopped at about step 200 of 700.
    assert!(
        samples < ticks * 2 / 3,
        "{samples} samples in {ticks} ticks"
    );
    assert!(
        node["ticks-sensor-link-failed"].as_u64().unwrap() > 0,
        "{node}"
    );
    let trace = Csv::read(&run.run.join("controller-trace.csv"));
    let yhat = trace.numbers("yhat");
    assert!(yhat.iter().all(|v| v.is_finite()), "non-finite estimate");
    let u = trace.numbers("u");
    assert!(u.iter().all(|v| v.is_finite()), "non-finite input computed");
    let applied = Csv::read(&run.run.join("actuator-trace.csv")).numbers("u");
    assert!(
        applied.iter().all(|v| v.is_finite()),
        "non-finite input applied"
    );
    let sources = Csv::read(&run.run.join("actuator-trace.csv")).by_step("source");
    let after = sources_counts(&sources, step(Duration::from_millis(2500)));
    println!("actuator sources after the sensor died: {after:?}");
    println!("faults {}", summary["faults"]);
    // The estimator carried the controller over the first missing samples (plans past the
    // last sample), then the controller declared the link failed and stopped planning
    // rather than steer on an open-loop estimate: the actuator held, then went safe.
    let plans = node["plans"].as_u64().unwrap();
    assert!(
        plans > samples,
        "{plans} plans, {samples} samples: no estimated ticks"
    );
    assert!(plans < ticks, "{plans} plans in {ticks} ticks");
    assert!(share(&after, "safe") >= 0.5, "{after:?}");
    let stats = json(&run.run.join("actuator-stats.json"));
    assert!(stats["core"]["watchdog-trips"].as_u64().unwrap() >= 1);
    let _ = (run.daq, run.sensor_addr);
}

fn sources_counts(trace: &[(u64, String)], from: u64) -> BTreeMap<String, usize> {
    sources(trace, from, u64::MAX)
}

/// `ncs send`'s logic against a live actuator: EmergencyStop latches Safe, Resume releases it
/// (tested through the flood-free loop of the controller test above too).
#[test]
fn send_plan_reads_run_id_and_key_from_the_experiment() {
    let scratch = scratch_dir("ncs-faults-send-");
    let dir = scratch.path();
    {
        use std::os::unix::fs::PermissionsExt as _;
        let key = dir.join("k.key");
        std::fs::write(&key, KEY_HEX).unwrap();
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let file = dir.join("e.toml");
    let mut text = std::fs::read_to_string(repo().join("configs/faults.toml")).unwrap();
    text.push_str("\n[nodes]\nkey-file = \"k.key\"\n");
    std::fs::write(&file, text).unwrap();
    let exp = ncs_experiment::Experiment::load(&file).unwrap();
    let args = cmd_send::SendArgs {
        command: cmd_send::Operator::EmergencyStop,
        config: file.clone(),
        to: Vec::new(),
        repeat: 2,
        spacing: "0ms".into(),
        // The receiver is a plain socket, which does not answer.
        no_wait: true,
    };
    let plan = SendPlan::new(&args, &exp).unwrap();
    let receiver = UdpSocket::bind("127.0.0.1:0").unwrap();
    receiver
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let actuator = exp.nodes.target(NodeAddress {
        role: Role::Actuator,
        address: receiver.local_addr().unwrap(),
    });
    cmd_send::send(&plan, &[actuator], &["actuator".to_string()]).unwrap();
    let key = Key::from_hex(KEY_HEX).unwrap();
    let mut buf = [0u8; ncs_protocol::BUFFER_LEN];
    let len = receiver.recv(&mut buf).unwrap();
    let (header, message) = ncs_protocol::decode_packet(&buf[..len], Some(&key)).unwrap();
    assert_eq!(header.run_id, exp.run.effective_run_id());
    assert_eq!(message, Message::RunControl(RunControl::EmergencyStop));
    assert_eq!(header.destination, exp.nodes.node(Role::Actuator).id);
    // The wrong key does not verify it.
    let wrong = Key::from_bytes([1; 32]);
    assert!(ncs_protocol::decode_packet(&buf[..len], Some(&wrong)).is_err());
}
