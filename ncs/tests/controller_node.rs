//! The built `controller-node` binary on loopback: the test plays sensor, actuator and
//! supervisor, sends `Start`, samples and reports, and checks that control sequences come back
//! for increasing `k`; and that a bad configuration exits 78 before anything starts.
//!
//! Every child is killed on every path (a Drop guard), and every wait is bounded.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{
    ActuatorCounters, ActuatorReport, AppliedSource, BUFFER_LEN, Codec, CodecConfig, Message,
    RunControl, SensorSample, node_id, wire::MessageKind,
};

const RUN: u32 = 4242;
const H: TimeDelta = TimeDelta::from_millis(10);

/// Kills and reaps the child when the test ends, however it ends.
struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl ChildGuard {
    /// The address the daemon announced on its first stdout line (the port the kernel chose).
    fn announced_listen(&mut self) -> SocketAddr {
        let mut line = String::new();
        BufReader::new(self.0.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        line.split("\"listen\":\"")
            .nth(1)
            .and_then(|rest| rest.split('"').next())
            .unwrap_or_else(|| panic!("no listen address in {line:?}"))
            .parse()
            .unwrap()
    }

    /// Waits at most `limit` for the child to exit.
    fn wait_for_exit(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let until = Instant::now() + limit;
        while Instant::now() < until {
            if let Some(status) = self.0.try_wait().unwrap() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }
}

/// A fresh directory for one test, removed when the returned `TempDir` drops (also when the
/// test fails). Declare it before any `ChildGuard`, so that the child is killed first.
fn temp_dir(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("ncs-controller-{name}-"))
        .tempdir()
        .unwrap()
}

fn now_ref() -> RefTime {
    // One host: reference time is this host's CLOCK_MONOTONIC (the binary's identity mapping).
    RefTime::from_nanos(ncs_runtime::clock::now_local().as_nanos())
}

fn controller(config: &std::path::Path, out: &std::path::Path, actuator: SocketAddr) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_controller-node"));
    cmd.arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(["--listen", "127.0.0.1:0"])
        .arg("--actuator")
        .arg(actuator.to_string())
        .env("RUST_LOG", "error");
    cmd
}

#[test]
fn answers_samples_with_control_sequences_for_increasing_k() {
    let scratch = temp_dir("loop");
    let dir = scratch.path().to_path_buf();
    let config = dir.join("exp.toml");
    std::fs::write(
        &config,
        format!(
            "[run]\nperiod = \"10ms\"\nduration = \"5s\"\nrun-id = {RUN}\n\
             [controller]\nstrategy = \"gpc-ncs\"\n"
        ),
    )
    .unwrap();
    // The actuator's socket: receives the plans, sends the reports. The sensor's and the
    // supervisor's: send samples and run control.
    let actuator = UdpSocket::bind("127.0.0.1:0").unwrap();
    actuator
        .set_read_timeout(Some(Duration::from_millis(5)))
        .unwrap();
    let sensor = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut child = ChildGuard(
        controller(&config, &dir, actuator.local_addr().unwrap())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let listen = child.announced_listen();

    let mut buf = [0u8; BUFFER_LEN];
    let mut sensor_codec =
        Codec::new(CodecConfig::new(2, RUN).sending(MessageKind::SensorSample, 3));
    let mut actuator_codec =
        Codec::new(CodecConfig::new(4, RUN).sending(MessageKind::ActuatorReport, 3));
    let mut supervisor =
        Codec::new(CodecConfig::new(node_id::SUPERVISOR, RUN).sending(MessageKind::RunControl, 3));
    let epoch = now_ref() + TimeDelta::from_millis(100);
    let start = RunControl::Start { epoch, period: H };
    let bytes = supervisor
        .encode(&start.into(), now_ref(), &mut buf)
        .unwrap();
    sensor.send_to(bytes, listen).unwrap();

    // 60 steps: sample k at epoch + k h, the report of k - 1 with it; collect the plans.
    let mut plans = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    for k in 0..60u64 {
        let due = epoch + H.saturating_mul(k as i64);
        while now_ref() < due && Instant::now() < deadline {
            receive_plans(&actuator, &mut actuator_codec, &mut plans);
        }
        let sample = Message::SensorSample(SensorSample {
            k,
            sampled_at: due,
            outputs: vec![0.0, 0.0],
            actuator: None,
        });
        let bytes = sensor_codec.encode(&sample, now_ref(), &mut buf).unwrap();
        sensor.send_to(bytes, listen).unwrap();
        if k > 0 {
            let report = Message::ActuatorReport(ActuatorReport {
                step: k - 1,
                applied: vec![0.0, 0.0],
                source: AppliedSource::FreshSlot,
                newest_plan: None,
                tau_ca: Some(TimeDelta::from_millis(15)),
                buffer_depth: 0,
                counters: ActuatorCounters::default(),
            });
            let bytes = actuator_codec.encode(&report, now_ref(), &mut buf).unwrap();
            actuator.send_to(bytes, listen).unwrap();
        }
    }
    receive_plans(&actuator, &mut actuator_codec, &mut plans);
    let stop = supervisor
        .encode(&RunControl::Stop.into(), now_ref(), &mut buf)
        .unwrap();
    sensor.send_to(stop, listen).unwrap();
    let status = child
        .wait_for_exit(Duration::from_secs(10))
        .expect("controller-node did not stop");
    assert!(status.success(), "exit {status:?}");

    // Plans for increasing k, the whole sequence: Hu = 1 + ceil(15 ms / h) + 3 = 6 once the
    // first report is in. (A VM stall may skip a tick; the count is kept loose.)
    assert!(plans.len() >= 30, "only {} plans", plans.len());
    assert!(plans.windows(2).all(|w| w[0].0 < w[1].0), "{plans:?}");
    // Robust to stalls: a tick that runs before the first report (or in a burst after a
    // stall) may still use the start-up horizon, so only a large majority is required.
    let later: Vec<_> = plans.iter().skip(10).collect();
    let whole = later.iter().filter(|(_, steps)| *steps == 7).count();
    assert!(
        whole * 10 >= later.len() * 8 && later.last().is_some_and(|(_, s)| *s == 7),
        "{plans:?}"
    );

    let stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("controller-stats.json")).unwrap()).unwrap();
    assert_eq!(stats["ended-by"], "stop");
    assert!(stats["compute"]["p50-ns"].as_i64().unwrap() > 0, "{stats}");
    assert!(stats["node"]["node"]["samples"].as_u64().unwrap() >= 30);
    assert!(stats["node"]["decode"]["accepted"].as_u64().unwrap() > 0);
    let trace = std::fs::read_to_string(dir.join("controller-trace.csv")).unwrap();
    assert!(trace.lines().next().unwrap().starts_with("t_s,k,now_ns,"));
    assert!(trace.lines().count() > 30);
}

/// Collects `(k, steps)` of every control sequence waiting on the actuator's socket.
fn receive_plans(socket: &UdpSocket, codec: &mut Codec, plans: &mut Vec<(u64, usize)>) {
    let mut buf = [0u8; BUFFER_LEN];
    while let Ok(len) = socket.recv(&mut buf) {
        match codec.decode(&buf[..len], now_ref()).map(|r| r.message) {
            Ok(Message::ControlSequence(plan)) => {
                assert_eq!(plan.first_step, plan.computed_at);
                assert!(plan.inputs.iter().all(|v| v.is_finite()));
                plans.push((plan.computed_at, plan.steps()));
            }
            other => panic!("unexpected datagram at the actuator: {other:?}"),
        }
    }
}

#[test]
fn a_bad_controller_section_exits_78_before_starting() {
    let actuator: SocketAddr = "127.0.0.1:9".parse().unwrap();
    for (name, text, needle) in [
        (
            "unknown-strategy",
            "[controller]\nstrategy = \"lqg\"\n",
            "lqg",
        ),
        ("unknown-key", "[controller]\nbogus = 1\n", "bogus"),
        (
            "bad-weights",
            "[controller.gpc.gpc]\nq = [0.1, 0.2, 0.3]\n",
            "controller.gpc.gpc.q",
        ),
        (
            "bad-run",
            "[run]\nperiod = \"10 parsecs\"\n[controller]\nstrategy = \"pid\"\n",
            "run.period",
        ),
    ] {
        let scratch = temp_dir(name);
        let dir = scratch.path().to_path_buf();
        let config = dir.join("exp.toml");
        std::fs::write(&config, text).unwrap();
        let mut child = ChildGuard(
            controller(&config, &dir.join("out"), actuator)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
        );
        let status = child
            .wait_for_exit(Duration::from_secs(10))
            .expect("did not exit");
        assert_eq!(status.code(), Some(78), "{name}");
        let mut stderr = String::new();
        std::io::Read::read_to_string(&mut child.0.stderr.take().unwrap(), &mut stderr).unwrap();
        assert!(stderr.contains(needle), "{name}: {stderr}");
        assert!(!dir.join("out").exists(), "{name}: started before failing");
    }
}

/// SIGTERM ends the run as its duration does: the node exits 0 with its trace flushed and its
/// stats file written (`ended-by: signal`), so a launcher that stops a run early loses
/// nothing; before the Start it ends the same way.
#[test]
fn sigterm_ends_the_run_with_the_trace_and_the_stats_written() {
    for started in [true, false] {
        let scratch = temp_dir("sigterm");
        let dir = scratch.path().to_path_buf();
        let config = dir.join("exp.toml");
        std::fs::write(
            &config,
            format!(
                "[run]\nperiod = \"10ms\"\nduration = \"60s\"\nrun-id = {RUN}\n\
                 [controller]\nstrategy = \"pid\"\n"
            ),
        )
        .unwrap();
        let actuator = UdpSocket::bind("127.0.0.1:0").unwrap();
        let supervisor_socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut child = ChildGuard(
            controller(&config, &dir, actuator.local_addr().unwrap())
                .stdout(Stdio::piped())
                .spawn()
                .unwrap(),
        );
        let listen = child.announced_listen();
        if started {
            let mut supervisor = Codec::new(
                CodecConfig::new(node_id::SUPERVISOR, RUN).sending(MessageKind::RunControl, 3),
            );
            let mut buf = [0u8; BUFFER_LEN];
            let start = RunControl::Start {
                epoch: now_ref() + TimeDelta::from_millis(50),
                period: H,
            };
            let bytes = supervisor
                .encode(&start.into(), now_ref(), &mut buf)
                .unwrap();
            supervisor_socket.send_to(bytes, listen).unwrap();
            // Let it tick for a while (it sends nothing without samples, but it traces).
            std::thread::sleep(Duration::from_millis(400));
        } else {
            std::thread::sleep(Duration::from_millis(200));
        }
        let pid = child.0.id().to_string();
        assert!(
            Command::new("kill")
                .args(["-TERM", &pid])
                .status()
                .unwrap()
                .success()
        );
        let status = child
            .wait_for_exit(Duration::from_secs(10))
            .expect("controller-node did not end on SIGTERM");
        assert!(status.success(), "started {started}: exit {status:?}");
        let stats: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("controller-stats.json")).unwrap())
                .unwrap();
        assert_eq!(stats["ended-by"], "signal", "started {started}");
        let trace = std::fs::read_to_string(dir.join("controller-trace.csv")).unwrap();
        let rows = trace.lines().count() - 1;
        if started {
            assert!(rows >= 10, "{rows} rows");
            assert!(trace.ends_with('\n'), "the last row is whole");
        }
    }
}
