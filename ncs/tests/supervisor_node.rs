//! The built `supervisor-node` and `controller-node` binaries on loopback, the servo
//! supervised remotely: the test plays sensor, actuator and run supervisor; the controller
//! sends its servo's state to the supervisor node, whose MRAFC decision comes back as a gain
//! set, is acknowledged, and is in force in the controller's trace. And a run whose servo
//! supervises itself is refused with exit 78.
//!
//! Every child is killed on every path (a Drop guard), every wait is bounded, and the
//! scratch directory is removed.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{
    BUFFER_LEN, Codec, CodecConfig, Message, RunControl, SensorSample, node_id, wire::MessageKind,
};

const RUN: u32 = 4343;
const H: TimeDelta = TimeDelta::from_millis(5);

/// Kills and reaps the child when the test ends, however it ends.
struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl ChildGuard {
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

fn now_ref() -> RefTime {
    // One host: reference time is this host's CLOCK_MONOTONIC (both binaries' identity).
    RefTime::from_nanos(ncs_runtime::clock::now_local().as_nanos())
}

/// MRAFC (control mode 2) on a square wave of 1 s half-period; no safety layer. The plant the
/// test plays lags the reference (first order, 0.3 s), slower than the reference model at
/// first and without its overshoot, so the first step's ITAE is past MRAFC's neutral zone and
/// it retunes at once.
fn experiment(supervision: &str) -> String {
    format!(
        "[run]\nperiod = \"5ms\"\nduration = \"20s\"\nrun-id = {RUN}\n\
         [sensor]\nperiod = \"5ms\"\n\
         [controller]\nstrategy = \"servo\"\ncontrol-mode = 2\n\
         [controller.reference]\nkind = \"square\"\namplitude = 5.0\nperiod = \"2s\"\n\
         [controller.servo]\nchannels = 2\nsupervision = \"{supervision}\"\n"
    )
}

#[test]
fn a_decision_of_the_supervisor_node_is_acknowledged_and_in_force_in_the_trace() {
    let scratch = tempfile::Builder::new()
        .prefix("ncs-supervisor-node-")
        .tempdir()
        .unwrap();
    let dir = scratch.path().to_path_buf();
    let config = dir.join("exp.toml");
    std::fs::write(&config, experiment("remote")).unwrap();
    let actuator = UdpSocket::bind("127.0.0.1:0").unwrap();
    actuator
        .set_read_timeout(Some(Duration::from_millis(2)))
        .unwrap();
    let sensor = UdpSocket::bind("127.0.0.1:0").unwrap();
    // The controller's port first: the supervisor node sends its commands there.
    let controller_addr = {
        let probe = UdpSocket::bind("127.0.0.1:0").unwrap();
        probe.local_addr().unwrap()
    };
    let mut supervisor = ChildGuard(
        Command::new(env!("CARGO_BIN_EXE_supervisor-node"))
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(&dir)
            .args(["--listen", "127.0.0.1:0"])
            .arg("--controller")
            .arg(controller_addr.to_string())
            .env("RUST_LOG", "error")
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let supervisor_addr = supervisor.announced_listen();
    let mut controller = ChildGuard(
        Command::new(env!("CARGO_BIN_EXE_controller-node"))
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(&dir)
            .arg("--listen")
            .arg(controller_addr.to_string())
            .arg("--actuator")
            .arg(actuator.local_addr().unwrap().to_string())
            .arg("--supervisor")
            .arg(supervisor_addr.to_string())
            .env("RUST_LOG", "error")
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let listen = controller.announced_listen();
    assert_eq!(listen, controller_addr);

    let mut buf = [0u8; BUFFER_LEN];
    let mut sensor_codec =
        Codec::new(CodecConfig::new(2, RUN).sending(MessageKind::SensorSample, 3));
    let mut run_supervisor = Codec::new(CodecConfig::new(node_id::SUPERVISOR, RUN));
    let epoch = now_ref() + TimeDelta::from_millis(100);
    let start = Message::RunControl(RunControl::Start { epoch, period: H });
    let bytes = run_supervisor
        .encode_to(&start, 3, now_ref(), &mut buf)
        .unwrap();
    sensor.send_to(bytes, listen).unwrap();

    // 3 s of samples: the first step's window closes at 1 s.
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut drain = [0u8; BUFFER_LEN];
    let mut y = 0.0;
    for k in 0..600u64 {
        let r = if k % 400 < 200 { 5.0 } else { -5.0 };
        y += (0.005 / 0.3) * (r - y);
        let due = epoch + H.saturating_mul(k as i64);
        while now_ref() < due && Instant::now() < deadline {
            let _ = actuator.recv(&mut drain);
        }
        let sample = Message::SensorSample(SensorSample {
            k,
            sampled_at: due,
            outputs: vec![y, y],
            actuator: None,
        });
        let bytes = sensor_codec.encode(&sample, now_ref(), &mut buf).unwrap();
        sensor.send_to(bytes, listen).unwrap();
    }
    let stop = Message::RunControl(RunControl::Stop);
    for to in [(3, listen), (node_id::SUPERVISION, supervisor_addr)] {
        let bytes = run_supervisor
            .encode_to(&stop, to.0, now_ref(), &mut buf)
            .unwrap();
        sensor.send_to(bytes, to.1).unwrap();
    }
    for (name, child) in [
        ("controller", &mut controller),
        ("supervisor", &mut supervisor),
    ] {
        let status = child
            .wait_for_exit(Duration::from_secs(10))
            .unwrap_or_else(|| panic!("{name} did not stop"));
        assert!(status.success(), "{name}: exit {status:?}");
    }

    let read = |name: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(dir.join(name)).unwrap()).unwrap()
    };
    let sup = read("supervisor-stats.json");
    assert_eq!(sup["ended-by"], "stop", "{sup}");
    let core = &sup["core"];
    assert!(core["reports"].as_u64().unwrap() >= 400, "{sup}");
    assert!(core["decisions"].as_u64().unwrap() >= 1, "{sup}");
    assert!(core["acked"].as_u64().unwrap() >= 1, "{sup}");
    assert_eq!(core["refused"], 0, "{sup}");
    let ctrl = read("controller-stats.json");
    assert!(
        ctrl["send"]["servo-states"].as_u64().unwrap() >= 200,
        "{ctrl}"
    );
    assert!(
        ctrl["node"]["node"]["supervisory-applied"]
            .as_u64()
            .unwrap()
            >= 1,
        "{ctrl}"
    );
    // The trace's gains leave the configured set once the decision is in force.
    let trace = std::fs::read_to_string(dir.join("controller-trace.csv")).unwrap();
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|c| c.starts_with(name)).unwrap();
    let (kp, ki, kd) = (column("kp0"), column("ki0"), column("kd0"));
    let gains: Vec<[f64; 3]> = lines
        .filter_map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            let at = |i: usize| cells.get(i).and_then(|v| v.parse().ok());
            Some([at(kp)?, at(ki)?, at(kd)?])
        })
        .collect();
    assert_eq!(
        gains.first(),
        Some(&[4.3, 0.077, 2.2]),
        "the thesis's good gains first"
    );
    assert!(
        gains.iter().any(|g| *g != [4.3, 0.077, 2.2]),
        "no decision in force: {sup}"
    );
}

#[test]
fn a_servo_that_supervises_itself_has_no_supervisor_node() {
    let scratch = tempfile::Builder::new()
        .prefix("ncs-supervisor-node-local-")
        .tempdir()
        .unwrap();
    let config = scratch.path().join("exp.toml");
    std::fs::write(&config, experiment("local")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_supervisor-node"))
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(scratch.path())
        .args(["--controller", "127.0.0.1:9"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("controller.servo.supervision"), "{stderr}");
}
