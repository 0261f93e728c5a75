//! The plant's side of the loop in real time, on loopback: the built `sensor-node` and
//! `actuator-node` binaries, a virtual DAQ server with a test plant in this process, and this
//! test as the controller.
//!
//! The test sends `Start` to both nodes, answers every `SensorSample` for step `k` with a plan
//! computed at `k` for steps `k + 1 ..= k + 5` whose values are a known function of the step,
//! injects garbage, forged and replayed packets at the actuator mid-run, then stops sending
//! plans and waits for the actuator's watchdog, and finally sends `Stop`.
//!
//! All processes share this host's `CLOCK_MONOTONIC`, so the identity mapping the daemons use
//! (the actuator is the reference node; the sensor has no clocksync service yet) is exact, and
//! this test stamps its packets with the same clock.
//!
//! The VM this runs on stalls for 50-100 ms at times, so the criteria are robust: a plan
//! covers 5 steps, at least 90 % of the steps in the plan window must apply their plan's value
//! exactly, and a fresh slot must never hold a wrong value. Set `NCS_LOOPBACK_SECONDS` to run
//! the plan phase longer (the measurements in docs/plant-side.md use 10 s, release build) and
//! run with `--nocapture` to see the nodes' latency figures.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

mod support;

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ncs_daq::wire::MAX_PACKET_LEN;
use ncs_daq::{DaqPlant, ServerCounters, VirtualDaqServer};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    AppliedSource, Codec, CodecConfig, ControlSequence, Key, Message, RunControl, node_id,
};
use ncs_runtime::clock::now_local;
use support::Csv;

const RUN_ID: u32 = 0x5eed_0001;
const SENSOR_ID: u16 = 2;
const CONTROLLER_ID: u16 = 3;
const ACTUATOR_ID: u16 = 4;
const PLAN_STEPS: u64 = 5;
const KEY_HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

/// The plan value for step `j`: distinct from its neighbours, so a shifted or stale slot
/// shows.
fn plan_value(j: u64) -> [f64; 2] {
    [(j % 50) as f64 * 0.01 - 0.25, (j % 7) as f64 * -0.5]
}

/// Reference time now: this host's monotonic clock (see the module docs).
fn now_ref() -> RefTime {
    RefTime::from_nanos(now_local().as_nanos())
}

// ---------------------------------------------------------------------------------------------
// The test plant and its DAQ server.

/// A test plant, not a model of anything: two integrators, `y_i' = u_i`, evaluated exactly at
/// the request times (inputs are held between writes). It records every write.
#[derive(Debug, Default)]
struct TestPlant {
    y: [f64; 2],
    u: [f64; 2],
    at: Option<RefTime>,
    writes: Vec<[f64; 2]>,
}

impl TestPlant {
    fn advance(&mut self, now: RefTime) {
        if let Some(at) = self.at {
            let dt = (now - at).as_secs_f64();
            for (y, u) in self.y.iter_mut().zip(self.u) {
                *y += u * dt;
            }
        }
        self.at = Some(now);
    }
}

impl DaqPlant for TestPlant {
    fn output_count(&self) -> usize {
        2
    }
    fn input_count(&self) -> usize {
        2
    }
    fn read_outputs(&mut self, now: RefTime, out: &mut [f64]) {
        self.advance(now);
        out.copy_from_slice(&self.y);
    }
    fn write_inputs(&mut self, now: RefTime, inputs: &[f64]) {
        self.advance(now);
        self.u.copy_from_slice(inputs);
        self.writes.push([inputs[0], inputs[1]]);
    }
}

/// The DAQ server on a loopback socket, in a thread of this process.
struct DaqServerThread {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<VirtualDaqServer<TestPlant>>>,
}

impl DaqServerThread {
    fn start() -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let addr = socket.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            // The nodes' DAQ link is authenticated with the run's key, as plant-sim's is.
            let access = ncs_daq::DaqAccess {
                key: Some(ncs_daq::LinkKey::derive(&Key::from_hex(KEY_HEX).unwrap())),
                writer: Some(ACTUATOR_ID),
            };
            let mut server = VirtualDaqServer::new(TestPlant::default())
                .unwrap()
                .with_access(access);
            let (mut request, mut reply) = ([0u8; MAX_PACKET_LEN], [0u8; MAX_PACKET_LEN]);
            while !stopping.load(Ordering::Relaxed) {
                let Ok((len, from)) = socket.recv_from(&mut request) else {
                    continue;
                };
                if let Some(bytes) = server.handle(&request[..len], now_ref(), &mut reply) {
                    let _ = socket.send_to(bytes, from);
                }
            }
            server
        });
        DaqServerThread {
            addr,
            stop,
            thread: Some(thread),
        }
    }

    fn finish(mut self) -> VirtualDaqServer<TestPlant> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

impl Drop for DaqServerThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

// ---------------------------------------------------------------------------------------------
// Child processes.

/// Kills every child still running when dropped, on every path out of the test.
#[derive(Default)]
struct Children(Vec<(String, Child)>);

impl Children {
    fn spawn(&mut self, name: &str, mut command: Command) -> SocketAddr {
        let mut child = command
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        self.0.push((name.to_owned(), child));
        // The first line announces the bound address; read it with a bound on the wait.
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let line = rx
            .recv_timeout(Duration::from_secs(20))
            .unwrap_or_else(|_| panic!("{name} did not announce its address"));
        let addr = line
            .split("\"listen\":\"")
            .nth(1)
            .and_then(|rest| rest.split('"').next())
            .unwrap_or_else(|| panic!("{name} announced {line:?}"));
        addr.parse().unwrap()
    }

    /// Starts `sensor-node` and `actuator-node` on `config`, writing into `outs` (sensor,
    /// actuator); returns their announced addresses.
    fn spawn_nodes(
        &mut self,
        config: &Path,
        outs: (&Path, &Path),
        controller: SocketAddr,
        daq: SocketAddr,
    ) -> (SocketAddr, SocketAddr) {
        let sensor = self.spawn(
            "sensor",
            node(
                env!("CARGO_BIN_EXE_sensor-node"),
                config,
                outs.0,
                controller,
                daq,
            ),
        );
        let actuator = self.spawn(
            "actuator",
            node(
                env!("CARGO_BIN_EXE_actuator-node"),
                config,
                outs.1,
                controller,
                daq,
            ),
        );
        (sensor, actuator)
    }

    /// Waits for every child to exit (at most `limit`), returning the exit codes by name.
    fn wait_all(&mut self, limit: Duration) -> HashMap<String, Option<i32>> {
        let deadline = Instant::now() + limit;
        let mut codes = HashMap::new();
        while codes.len() < self.0.len() && Instant::now() < deadline {
            for (name, child) in &mut self.0 {
                if !codes.contains_key(name)
                    && let Ok(Some(status)) = child.try_wait()
                {
                    codes.insert(name.clone(), status.code());
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        codes
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (_, child) in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// A fresh directory for one test, removed when the returned `TempDir` drops (also when the
/// test fails). Declare it before `Children`, so that the children are killed first.
fn temp_dir(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("ncs-{name}-"))
        .tempdir()
        .unwrap()
}

fn write_key(dir: &Path) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.join("run.key");
    std::fs::write(&path, format!("{KEY_HEX}\n")).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    path
}

fn experiment(dir: &Path) -> PathBuf {
    write_key(dir);
    let path = dir.join("loopback.toml");
    std::fs::write(
        &path,
        format!(
            r#"
[run]
name = "plant-side-loopback"
duration = "60s"     # a bound only: the test ends the run with Stop
period = "10ms"
run-id = {RUN_ID}

[nodes]
key-file = "run.key"

[sensor]
channels = 2

[actuator]
inputs = 2
watchdog = "250ms"   # well above the VM's 50-100 ms stalls, so only the end of the plans trips it
"#
        ),
    )
    .unwrap();
    path
}

fn node(
    binary: &str,
    config: &Path,
    out: &Path,
    controller: SocketAddr,
    daq: SocketAddr,
) -> Command {
    let mut command = Command::new(binary);
    command
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(["--listen", "127.0.0.1:0"])
        .arg("--controller")
        .arg(controller.to_string())
        .arg("--daq")
        .arg(daq.to_string());
    command
}

// ---------------------------------------------------------------------------------------------
// Reading the traces.

// ---------------------------------------------------------------------------------------------

#[derive(Default, Debug)]
struct Observed {
    sample_steps: Vec<u64>,
    first_plan_at: Option<u64>,
    last_plan_at: Option<u64>,
    report_sources: Vec<(u64, AppliedSource)>,
    plans_sent: u64,
}

/// Acts as the controller until the sensor reaches step `end_k` (or the wall-clock bound).
fn control(
    socket: &UdpSocket,
    codec: &mut Codec,
    sensor: SocketAddr,
    actuator: SocketAddr,
    plans_until: u64,
    end_k: u64,
    limit: Duration,
) -> Observed {
    let mut observed = Observed::default();
    let mut buf = [0u8; 2048];
    let mut out = [0u8; ncs_protocol::BUFFER_LEN];
    let mut attacked = false;
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        let Ok((len, _)) = socket.recv_from(&mut buf) else {
            continue;
        };
        let Ok(received) = codec.decode(&buf[..len], now_ref()) else {
            continue;
        };
        match received.message {
            Message::SensorSample(sample) => {
                let k = sample.k;
                observed.sample_steps.push(k);
                if k >= end_k {
                    break;
                }
                if k >= plans_until {
                    continue;
                }
                let values: Vec<[f64; 2]> = (k + 1..=k + PLAN_STEPS).map(plan_value).collect();
                let steps: Vec<&[f64]> = values.iter().map(|v| &v[..]).collect();
                let plan = ControlSequence::from_steps(k, k + 1, &steps);
                let bytes = codec.encode(&plan.into(), now_ref(), &mut out).unwrap();
                socket.send_to(bytes, actuator).unwrap();
                observed.plans_sent += 1;
                observed.first_plan_at.get_or_insert(k);
                observed.last_plan_at = Some(k);
                if !attacked && observed.plans_sent == 50 {
                    attacked = true;
                    // The same plan again (a replay), then garbage and forged plans: all must
                    // be dropped and counted without touching what the actuator applies.
                    let replay = bytes.to_vec();
                    socket.send_to(&replay, actuator).unwrap();
                    attack(socket, actuator, k);
                }
            }
            Message::ActuatorReport(report) => {
                observed.report_sources.push((report.step, report.source));
            }
            _ => {}
        }
    }
    let _ = sensor;
    observed
}

/// Malformed packets and plans with wrong values signed by another key.
fn attack(socket: &UdpSocket, actuator: SocketAddr, k: u64) {
    for i in 0..200u32 {
        let len = (i % 80) as usize;
        let junk: Vec<u8> = (0..len).map(|b| (b as u32 * 31 + i) as u8).collect();
        socket.send_to(&junk, actuator).unwrap();
        if i % 20 == 19 {
            // Paced, so that the burst fits the actuator's socket buffer even if its receive
            // thread is descheduled for a moment: the point is decoding, not kernel drops.
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let mut forger = Codec::new(
        CodecConfig::new(CONTROLLER_ID, RUN_ID)
            .with_key(Key::from_bytes([7; 32]))
            .sending(MessageKind::ControlSequence, ACTUATOR_ID),
    );
    let mut out = [0u8; ncs_protocol::BUFFER_LEN];
    for j in 0..20 {
        let bad = [9.0, 9.0];
        let plan = ControlSequence::from_steps(k + 1 + j, k + 2 + j, &[&bad, &bad, &bad]);
        let bytes = forger.encode(&plan.into(), now_ref(), &mut out).unwrap();
        socket.send_to(bytes, actuator).unwrap();
    }
}

/// Sends run control as the supervisor does: from its node id, to each node's id.
fn send_control(socket: &UdpSocket, command: RunControl, to: &[(u16, SocketAddr)]) {
    let mut supervisor = Codec::new(
        CodecConfig::new(node_id::SUPERVISOR, RUN_ID).with_key(Key::from_hex(KEY_HEX).unwrap()),
    );
    let mut out = [0u8; ncs_protocol::BUFFER_LEN];
    for &(node, addr) in to {
        let bytes = supervisor
            .encode_to(&command.into(), node, now_ref(), &mut out)
            .unwrap();
        socket.send_to(bytes, addr).unwrap();
    }
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn print_latencies(sensor: &serde_json::Value, actuator: &serde_json::Value) {
    let us = |v: &serde_json::Value| {
        v.as_i64()
            .map_or("-".to_owned(), |ns| format!("{:.1}", ns as f64 / 1e3))
    };
    let line = |name: &str, s: &serde_json::Value| {
        println!(
            "{name:<34} n={:<6} p50={:>8} us  p99={:>8} us  max={:>8} us",
            s["count"],
            us(&s["p50-ns"]),
            us(&s["p99-ns"]),
            us(&s["max-ns"])
        );
    };
    line(
        "sensor tick lateness (1 kHz)",
        &sensor["ticker"]["lateness"],
    );
    line("sensor DAQ read", &sensor["daq-read"]);
    line("sensor DAQ read -> packet sent", &sensor["read-to-send"]);
    line(
        "actuator tick lateness (100 Hz)",
        &actuator["ticker"]["lateness"],
    );
    line("actuator rx -> core", &actuator["rx-to-core"]);
    line(
        "actuator e-stop rx -> DAQ write",
        &actuator["immediate-write"],
    );
    line("actuator DAQ write", &actuator["daq-write"]);
    line("actuator tick -> DAQ write", &actuator["tick-to-write"]);
    line(
        "actuator rx -> DAQ write (buffered)",
        &actuator["rx-to-write"],
    );
    line(
        "sensor overdue ticks' lateness",
        &sensor["ticker"]["overdue-lateness"],
    );
    line(
        "actuator overdue ticks' lateness",
        &actuator["ticker"]["overdue-lateness"],
    );
    println!(
        "sensor: ticks {} overruns {} skipped {}; steps sent {} late {} missed {}; DAQ read \
         timeouts {} retries {}",
        sensor["ticker"]["ticks"],
        sensor["ticker"]["overruns"],
        sensor["ticker"]["skipped"],
        sensor["send"]["sent"],
        sensor["core"]["emitted-late"],
        sensor["core"]["missed-steps"],
        sensor["daq"]["read-timeouts"],
        sensor["daq"]["read-retries"],
    );
    println!(
        "actuator: ticks {} overruns {} skipped {}; fresh {} hold {} safe {}; DAQ write \
         timeouts {}",
        actuator["ticker"]["ticks"],
        actuator["ticker"]["overruns"],
        actuator["ticker"]["skipped"],
        actuator["core"]["ticks-fresh"],
        actuator["core"]["ticks-hold"],
        actuator["core"]["ticks-safe"],
        actuator["daq"]["write-timeouts"],
    );
}

#[test]
fn actuator_applies_plans_step_by_step_and_the_watchdog_fires_when_they_stop() {
    let plan_seconds: f64 = std::env::var("NCS_LOOPBACK_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.5);
    let mut scratch = temp_dir("plant-side-loopback");
    // Keep the run directory when NCS_KEEP_RUN is set, for a look at the traces (also when
    // the test fails).
    let keep = std::env::var_os("NCS_KEEP_RUN").is_some();
    scratch.disable_cleanup(keep);
    let dir = scratch.path().to_path_buf();
    let config = experiment(&dir);
    let daq = DaqServerThread::start();
    let controller = UdpSocket::bind("127.0.0.1:0").unwrap();
    controller
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let controller_addr = controller.local_addr().unwrap();
    let mut codec = Codec::new(
        CodecConfig::new(CONTROLLER_ID, RUN_ID)
            .with_key(Key::from_hex(KEY_HEX).unwrap())
            .sending(MessageKind::ControlSequence, ACTUATOR_ID),
    );

    let mut children = Children::default();
    let (sensor_out, actuator_out) = (dir.join("sensor"), dir.join("actuator"));
    let (sensor, actuator) = children.spawn_nodes(
        &config,
        (&sensor_out, &actuator_out),
        controller_addr,
        daq.addr,
    );

    // Both nodes are listening (they announced after binding); start them 300 ms from now,
    // on a whole multiple of h so the step numbers are small and readable.
    let h = TimeDelta::from_millis(10);
    let epoch = now_ref() + TimeDelta::from_millis(300);
    send_control(
        &controller,
        RunControl::Start { epoch, period: h },
        &[(SENSOR_ID, sensor), (ACTUATOR_ID, actuator)],
    );
    let plans_until = (plan_seconds * 100.0) as u64;
    // Plans stop at `plans_until`; 0.6 s later (the watchdog is 0.25 s) the run ends.
    let observed = control(
        &controller,
        &mut codec,
        sensor,
        actuator,
        plans_until,
        plans_until + 60,
        Duration::from_secs_f64(plan_seconds + 15.0),
    );
    // An emergency stop on top of the watchdog's safe state: written at once (its own
    // latency figure), latched; then the end of the run.
    send_control(
        &controller,
        RunControl::EmergencyStop,
        &[(ACTUATOR_ID, actuator)],
    );
    std::thread::sleep(Duration::from_millis(50));
    send_control(
        &controller,
        RunControl::Stop,
        &[(SENSOR_ID, sensor), (ACTUATOR_ID, actuator)],
    );
    let codes = children.wait_all(Duration::from_secs(10));
    let server = daq.finish();
    assert_eq!(codes.get("sensor"), Some(&Some(0)), "{codes:?}");
    assert_eq!(codes.get("actuator"), Some(&Some(0)), "{codes:?}");

    // Sensor samples: increasing steps, most of them there.
    let steps = &observed.sample_steps;
    assert!(
        steps.windows(2).all(|w| w[0] < w[1]),
        "sensor steps not increasing: {steps:?}"
    );
    assert!(
        steps.len() as u64 >= (plans_until + 60) * 8 / 10,
        "only {} samples",
        steps.len()
    );
    let (first_plan, last_plan) = (
        observed.first_plan_at.unwrap(),
        observed.last_plan_at.unwrap(),
    );

    // The actuator's trace: in the plan window every fresh slot holds its plan's value, and at
    // least 90 % of the steps are fresh.
    let trace = Csv::read(&actuator_out.join("actuator-trace.csv"));
    let mut window = 0;
    let mut matching = 0;
    let mut safe_after_plans = Vec::new();
    let mut fresh_written = Vec::new();
    for row in &trace.rows {
        let k: u64 = trace.get(row, "k").parse().unwrap();
        let source = trace.get(row, "source");
        let applied = [
            trace.get(row, "u0").parse::<f64>().unwrap(),
            trace.get(row, "u1").parse::<f64>().unwrap(),
        ];
        if source == "fresh-slot" {
            assert_eq!(applied, plan_value(k), "wrong value applied at step {k}");
            // An acknowledged write (a DAQ write time in the row) reached the plant.
            if !trace.get(row, "daq_write_ns").is_empty() {
                fresh_written.push(applied);
            }
        }
        if k > first_plan + PLAN_STEPS && k <= last_plan {
            window += 1;
            matching += u64::from(source == "fresh-slot");
        }
        if k > last_plan && source == "safe" {
            let state = trace.get(row, "state");
            assert!(state.starts_with("safe-"), "{state} at step {k}");
            assert_eq!(applied, [0.0, 0.0]);
            safe_after_plans.push(k);
        }
    }
    assert!(window >= plans_until / 2, "plan window of {window} steps");
    assert!(
        matching * 10 >= window * 9,
        "only {matching} of {window} steps applied their plan"
    );
    // The watchdog fired after the plans stopped, and the safe state was latched to the end.
    let first_safe = *safe_after_plans.first().expect("watchdog never fired");
    assert!(
        first_safe > last_plan + PLAN_STEPS,
        "safe at {first_safe} while plans covered it"
    );
    let last_row = trace.rows.last().unwrap();
    assert!(trace.get(last_row, "state").starts_with("safe-"));
    let watchdog_rows = trace
        .rows
        .iter()
        .filter(|r| trace.get(r, "state") == "safe-watchdog")
        .count();
    assert!(watchdog_rows >= 1, "the watchdog never fired");
    assert!(
        observed
            .report_sources
            .iter()
            .any(|&(k, s)| s == AppliedSource::Safe && k > last_plan),
        "no Safe report"
    );
    assert!(
        observed
            .report_sources
            .iter()
            .any(|&(_, s)| s == AppliedSource::FreshSlot)
    );

    // The attack was dropped and counted; nothing of it was applied (checked above: no fresh
    // slot holds anything but its plan's value).
    let actuator_stats = json(&actuator_out.join("actuator-stats.json"));
    let decode = &actuator_stats["receive"]["decode"];
    // The counters' field names are the protocol crate's (kebab or snake case).
    let count = |name: &str| {
        decode
            .get(name)
            .or_else(|| decode.get(name.replace('-', "_")))
            .and_then(serde_json::Value::as_u64)
            .unwrap_or_else(|| panic!("no counter {name} in {decode}"))
    };
    let all_dropped: u64 = decode
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum::<u64>()
        - count("accepted");
    assert!(count("replayed") >= 1, "{decode}");
    // 200 junk datagrams, 20 forged, 1 replayed: all dropped by cause, none accepted (a junk
    // datagram may fail as anything). Upper bounds are exact; the lower ones leave room for the
    // kernel dropping part of the burst when the VM stalls the receive thread.
    assert!((15..=20).contains(&count("bad-tag")), "{decode}");
    assert!((180..=221).contains(&all_dropped), "{decode}");
    // Everything accepted is ours: plans, Start, EmergencyStop, Stop.
    assert!(count("accepted") <= observed.plans_sent + 3, "{decode}");
    assert_eq!(actuator_stats["ended-by"], "stop");
    let events = Csv::read(&actuator_out.join("actuator-events.csv"));
    let commands: Vec<&str> = events
        .rows
        .iter()
        .map(|r| events.get(r, "command"))
        .collect();
    assert_eq!(commands, ["start", "emergency-stop", "stop"]);
    let estop = &events.rows[1];
    assert_eq!(events.get(estop, "state"), "safe-emergency-stop");
    assert!(
        !events.get(estop, "rx_to_write_ns").is_empty(),
        "safe input not written at once"
    );
    assert_eq!(actuator_stats["final-state"], "safe-emergency-stop");
    // The virtual DAQ client's own counters are in the stats.
    assert!(actuator_stats["daq-device"]["requests"].as_u64().unwrap() > 0);

    // The plant received the inputs the actuator applied.
    let counters: ServerCounters = server.counters();
    assert_eq!(counters.malformed, 0);
    let plant = server.into_plant();
    for value in &fresh_written {
        assert!(
            plant.writes.contains(value),
            "{value:?} never reached the plant"
        );
    }
    assert_eq!(*plant.writes.last().unwrap(), [0.0, 0.0]);

    let sensor_stats = json(&sensor_out.join("sensor-stats.json"));
    assert_eq!(sensor_stats["ended-by"], "stop");
    assert!(sensor_stats["ticker"]["ticks"].as_u64().unwrap() >= steps.len() as u64 * 10 / 2);
    let sensor_trace = Csv::read(&sensor_out.join("sensor-trace.csv"));
    assert!(sensor_trace.rows.len() >= steps.len());
    print_latencies(&sensor_stats, &actuator_stats);
    if keep {
        println!("run directory: {}", dir.display());
    }
}

#[test]
fn bad_experiment_files_exit_78_before_starting() {
    let scratch = temp_dir("plant-side-bad-config");
    let dir = scratch.path().to_path_buf();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[sensor]\nchanels = 2\n").unwrap();
    let missing_key = dir.join("missing-key.toml");
    std::fs::write(&missing_key, "[nodes]\nkey-file = \"nope.key\"\n").unwrap();
    for binary in [
        env!("CARGO_BIN_EXE_sensor-node"),
        env!("CARGO_BIN_EXE_actuator-node"),
    ] {
        for (file, needle) in [(&bad, "chanels"), (&missing_key, "nope.key")] {
            let out = Command::new(binary)
                .arg("--config")
                .arg(file)
                .arg("--out")
                .arg(dir.join("out"))
                .args(["--controller", "127.0.0.1:9", "--daq", "127.0.0.1:9"])
                .output()
                .unwrap();
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(78), "{binary}: {stderr}");
            assert!(stderr.contains(needle), "{binary}: {stderr}");
            assert!(out.stdout.is_empty(), "started anyway: {binary}");
        }
        // A destination with port 0 (the file's default) cannot be sent to.
        let out = Command::new(binary)
            .arg("--config")
            .arg(&missing_key)
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(78));
    }
}

/// SIGTERM to the running sensor and actuator ends their runs as the end of the duration does:
/// each exits 0 with its trace whole and its stats written (`ended-by: signal`), and the
/// actuator's last write to the plant is its safe input, after a plan had moved it.
#[test]
fn sigterm_ends_the_runs_with_the_safe_input_written_and_nothing_lost() {
    let scratch = temp_dir("plant-side-sigterm");
    let dir = scratch.path().to_path_buf();
    let config = experiment(&dir);
    let daq = DaqServerThread::start();
    let controller = UdpSocket::bind("127.0.0.1:0").unwrap();
    let controller_addr = controller.local_addr().unwrap();
    let mut codec = Codec::new(
        CodecConfig::new(CONTROLLER_ID, RUN_ID)
            .with_key(Key::from_hex(KEY_HEX).unwrap())
            .sending(MessageKind::ControlSequence, ACTUATOR_ID),
    );
    let mut children = Children::default();
    let (sensor_out, actuator_out) = (dir.join("sensor"), dir.join("actuator"));
    let (sensor, actuator) = children.spawn_nodes(
        &config,
        (&sensor_out, &actuator_out),
        controller_addr,
        daq.addr,
    );
    let h = TimeDelta::from_millis(10);
    let epoch = now_ref() + TimeDelta::from_millis(200);
    send_control(
        &controller,
        RunControl::Start { epoch, period: h },
        &[(SENSOR_ID, sensor), (ACTUATOR_ID, actuator)],
    );
    // One long plan (64 steps of a non-safe input) from the first step on.
    std::thread::sleep(Duration::from_millis(250));
    let values: Vec<[f64; 2]> = (0..64).map(|_| [7.0, -7.0]).collect();
    let steps: Vec<&[f64]> = values.iter().map(|v| &v[..]).collect();
    let k_now = u64::try_from(((now_ref() - epoch).as_nanos() / h.as_nanos()).max(0)).unwrap();
    let plan = ControlSequence::from_steps(k_now, k_now, &steps);
    let mut out = [0u8; ncs_protocol::BUFFER_LEN];
    let bytes = codec.encode(&plan.into(), now_ref(), &mut out).unwrap();
    controller.send_to(bytes, actuator).unwrap();
    std::thread::sleep(Duration::from_millis(150));
    for (_, child) in &children.0 {
        let pid = child.id().to_string();
        assert!(
            Command::new("kill")
                .args(["-TERM", &pid])
                .status()
                .unwrap()
                .success()
        );
    }
    let codes = children.wait_all(Duration::from_secs(20));
    assert_eq!(codes.get("sensor"), Some(&Some(0)), "{codes:?}");
    assert_eq!(codes.get("actuator"), Some(&Some(0)), "{codes:?}");

    for (out, trace) in [
        (&sensor_out, "sensor-trace.csv"),
        (&actuator_out, "actuator-trace.csv"),
    ] {
        let text = std::fs::read_to_string(out.join(trace)).unwrap();
        assert!(text.ends_with('\n') && text.lines().count() > 5, "{trace}");
    }
    let actuator_stats = json(&actuator_out.join("actuator-stats.json"));
    assert_eq!(actuator_stats["ended-by"], "signal");
    assert_eq!(
        json(&sensor_out.join("sensor-stats.json"))["ended-by"],
        "signal"
    );
    let events = Csv::read(&actuator_out.join("actuator-events.csv"));
    let commands: Vec<&str> = events
        .rows
        .iter()
        .map(|r| events.get(r, "command"))
        .collect();
    assert_eq!(commands, ["start", "stop"]);
    let plant = daq.finish().into_plant();
    assert!(
        plant.writes.contains(&[7.0, -7.0]),
        "the plan never moved the plant"
    );
    assert_eq!(
        *plant.writes.last().unwrap(),
        [0.0, 0.0],
        "the safe input last"
    );
}
