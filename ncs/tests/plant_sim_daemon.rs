//! The built `plant-sim` binary on loopback, driven through `ncs_shell::VirtualDaq` as the
//! sensor and actuator nodes drive it, and through run-control packets as a supervisor does.
//!
//! What is checked: the physics responds to a written input with the thesis model's gain and
//! direction; the ground-truth trace is exactly an offline `SimulatedPlant` stepped at 1 ms
//! with the trace's own commanded inputs (so the trace is the truth, not an approximation of
//! it); malformed datagrams are counted and do not disturb serving; `Stop`, the duration and
//! SIGINT each end the run with the trace and stats written; stroke-limit contacts reach the
//! stats; a bad experiment file exits 78 before anything starts.
//!
//! Every wait is bounded, every child is killed by a drop guard, ports come from the kernel
//! (the daemon announces the one it bound). Timing numbers are printed, never asserted (run
//! with `--nocapture` to see the DAQ round trip on loopback; `NCS_PLANT_READ_SECONDS=10`
//! measures over a longer run).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

mod support;

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ncs_daq::Daq;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{Codec, CodecConfig, Message, RunControl};
use ncs_runtime::clock::now_local;
use ncs_shell::{VirtualDaq, VirtualDaqConfig};
use plant_sim::SimulatedPlant;
use support::Csv;

const RUN_ID: u32 = 0x0b1a_5e01;
const MS: TimeDelta = TimeDelta::from_millis(1);
const PERIOD: TimeDelta = TimeDelta::from_millis(10);
const BOUND: Duration = Duration::from_secs(15);

/// Reference time now: this host's monotonic clock ([clock] reference = "plant" and every
/// process on this host, so the daemon's identity time base is exact).
fn now_ref() -> RefTime {
    RefTime::from_nanos(now_local().as_nanos())
}

/// A fresh directory for one test, removed when the returned `TempDir` drops (also when the
/// test fails). Declare it before any `PlantSim`, so that the child is killed first.
fn test_dir(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("plant-sim-daemon-{name}-"))
        .tempdir()
        .unwrap()
}

/// An experiment file with the given `[plant]` tables and run duration.
fn write_config(dir: &Path, duration: &str, plant: &str) -> PathBuf {
    let text = format!(
        r#"
[run]
name = "plant-daemon-test"
duration = "{duration}"
period = "10ms"
seed = 7
run-id = {RUN_ID}

[clock]
reference = "plant"

[nodes.plant]
id = 1
address = "127.0.0.1:0"

{plant}
"#
    );
    let path = dir.join("experiment.toml");
    std::fs::write(&path, text).unwrap();
    path
}

const NOMINAL_WITH_NOISE: &str = r#"
[plant.model]
kind = "thesis-arx"
variant = "nominal"

[plant.measurement]
noise-std = [0.01, 0.01]
quantisation = [0.025, 0.025]
"#;

/// The running binary; killed on drop unless it has exited.
struct PlantSim {
    child: Child,
    addr: SocketAddr,
    /// The node id run control is addressed to.
    node_id: u16,
    out: PathBuf,
}

impl PlantSim {
    fn spawn(config: &Path, out: &Path, extra: &[&str]) -> PlantSim {
        let mut child = Command::new(env!("CARGO_BIN_EXE_plant-sim"))
            .arg("--config")
            .arg(config)
            .arg("--out")
            .arg(out)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let mut guard = PlantSim {
            child,
            addr: "0.0.0.0:0".parse().unwrap(),
            node_id: 1,
            out: out.to_owned(),
        };
        let line = rx
            .recv_timeout(BOUND)
            .expect("plant-sim did not announce its address");
        let announced: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(announced["node"], "plant", "{line}");
        guard.addr = announced["listen"].as_str().unwrap().parse().unwrap();
        guard
    }

    fn wait(&mut self) -> ExitStatus {
        let deadline = Instant::now() + BOUND;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(Instant::now() < deadline, "plant-sim did not exit in time");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn stats(&self) -> serde_json::Value {
        let text = std::fs::read_to_string(self.out.join("plant-stats.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    }

    fn trace(&self) -> Csv {
        Csv::read(&self.out.join("plant-trace.csv"))
    }

    fn send_run_control(&self, command: RunControl) {
        self.send_run_control_for(RUN_ID, command);
    }

    fn send_run_control_for(&self, run_id: u32, command: RunControl) {
        let mut codec = Codec::new(CodecConfig::new(ncs_protocol::node_id::SUPERVISOR, run_id));
        let mut buf = [0u8; ncs_protocol::BUFFER_LEN];
        let bytes = codec
            .encode_to(
                &Message::RunControl(command),
                self.node_id,
                now_ref(),
                &mut buf,
            )
            .unwrap();
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket.send_to(bytes, self.addr).unwrap();
    }

    fn send_raw(&self, bytes: &[u8]) {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket.send_to(bytes, self.addr).unwrap();
    }

    fn daq(&self) -> VirtualDaq {
        let mut config = VirtualDaqConfig::new(self.addr, 4, None);
        // Debug build on a loaded 2-core VM: be patient per attempt.
        config.timeout = Duration::from_millis(50);
        VirtualDaq::connect(config).unwrap()
    }
}

impl Drop for PlantSim {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The ground-truth trace's cells.
impl Csv {
    fn f64(&self, row: usize, name: &str) -> f64 {
        self.rows[row][self.column(name)].parse().unwrap()
    }

    fn i64(&self, row: usize, name: &str) -> i64 {
        self.rows[row][self.column(name)].parse().unwrap()
    }

    /// Rows are consecutive steps from 1, each at `epoch + k * 1 ms`.
    fn check_grid(&self, epoch_ns: i64) {
        for (i, _) in self.rows.iter().enumerate() {
            let k = self.i64(i, "k");
            assert_eq!(k, i as i64 + 1, "row {i}");
            assert_eq!(self.i64(i, "t_ns"), epoch_ns + k * MS.as_nanos(), "row {i}");
        }
    }
}

fn quantile(sorted: &[Duration], q: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn a_constant_input_moves_the_plant_with_the_model_gain_and_the_trace_is_the_truth() {
    let scratch = test_dir("gain");
    let dir = scratch.path().to_path_buf();
    let config = write_config(&dir, "30s", NOMINAL_WITH_NOISE);
    let out = dir.join("run");
    let mut plant = PlantSim::spawn(&config, &out, &[]);
    let mut daq = plant.daq();
    assert_eq!((daq.output_count(), daq.input_count()), (2, 2));

    // Garbage on the DAQ socket: a bad magic, a DAQ header with a bad body, an envelope that
    // does not authenticate as anything. Counted and dropped; serving goes on.
    plant.send_raw(b"hello");
    plant.send_raw(&[0xDA, 0x01, 0x09, 0x09]);
    plant.send_raw(b"NC\x01garbage");

    // 5 mA into X, -5 mA into Y, written before the start: held from the first step on.
    daq.write(&[5.0, -5.0]).unwrap();

    // A Start with the wrong period is refused; the right one starts the run 50 ms from now.
    let epoch = now_ref() + TimeDelta::from_millis(50);
    plant.send_run_control(RunControl::Start {
        epoch,
        period: TimeDelta::from_millis(20),
    });
    plant.send_run_control(RunControl::Start {
        epoch,
        period: PERIOD,
    });
    // A Stop for another run is refused by the codec: the run goes on.
    plant.send_run_control_for(RUN_ID + 1, RunControl::Stop);
    let mut y = [0.0; 2];
    let mut round_trips = Vec::new();
    // Long enough to settle; `NCS_PLANT_READ_SECONDS` reads for longer (for measurements).
    let read_for = std::env::var("NCS_PLANT_READ_SECONDS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .map_or(TimeDelta::from_millis(1_600), TimeDelta::from_secs_f64)
        .max(TimeDelta::from_millis(1_600));
    while now_ref() < epoch + read_for {
        let sent = Instant::now();
        daq.read(&mut y).unwrap();
        round_trips.push(sent.elapsed());
        std::thread::sleep(Duration::from_millis(1));
    }
    daq.read(&mut y).unwrap();
    // DC gains of the identified models in mm/mA (sum b / sum a, times 25 mm / 42 mA).
    let units = 25.0 / 42.0;
    let gain_x = units * (0.007691 + 0.01608 + 0.004824 - 0.006505 - 0.002786) / 0.0265;
    let gain_y = units * (0.01153 + 0.02643 + 0.003392 - 0.01742 - 0.005612) / 0.0196;
    // Settled after 1.5 s (slow poles 0.9275 and 0.9264 per 10 ms); quantisation 0.025 mm and
    // noise 0.01 mm bound the difference.
    assert!((y[0] - 5.0 * gain_x).abs() < 0.06, "x = {} mm", y[0]);
    assert!((y[1] + 5.0 * gain_y).abs() < 0.06, "y = {} mm", y[1]);

    plant.send_run_control(RunControl::Stop);
    let status = plant.wait();
    assert!(status.success(), "{status}");

    let stats = plant.stats();
    assert_eq!(stats["ended-by"], "stop");
    assert_eq!(stats["epoch-ns"], epoch.as_nanos());
    assert_eq!(stats["run-control"]["starts"], 1);
    assert_eq!(stats["run-control"]["starts-refused"], 1);
    assert_eq!(stats["run-control"]["stops"], 1);
    assert!(stats["daq"]["malformed"].as_u64().unwrap() >= 1, "{stats}");
    let decode = &stats["run-control"]["decode"];
    assert_eq!(decode["accepted"], 3, "two Starts and the Stop: {decode}");
    assert_eq!(decode["wrong_run"], 1, "{decode}");
    assert_eq!(decode["truncated"], 1, "{decode}");
    // Every read was served (a retried one counts once per attempt).
    let reads = stats["daq"]["reads"].as_u64().unwrap();
    assert!(reads > round_trips.len() as u64, "{reads} reads");
    assert_eq!(stats["daq"]["writes"], 1);
    assert_eq!(stats["outputs"][0]["unit"], "mm");
    assert_eq!(stats["inputs"][0]["unit"], "mA");

    // The trace: one row per millisecond from the epoch to the Stop.
    let trace = plant.trace();
    assert_eq!(
        trace.rows.len() as u64,
        stats["trace-rows"].as_u64().unwrap()
    );
    assert_eq!(
        trace.rows.len() as i64 * MS.as_nanos(),
        stats["plant-time-ns"].as_i64().unwrap()
    );
    assert!(trace.rows.len() >= 1_600, "{} rows", trace.rows.len());
    trace.check_grid(epoch.as_nanos());
    // The write came before the epoch: held from the first step to the last.
    for i in 0..trace.rows.len() {
        assert_eq!(trace.f64(i, "u_cmd0"), 5.0, "row {i}");
        assert_eq!(trace.f64(i, "u_cmd1"), -5.0, "row {i}");
    }

    // Bit for bit the plant stepped offline at 1 ms with the same seed and held inputs.
    let exp = ncs_experiment::Experiment::load(&config).unwrap();
    let mut offline = SimulatedPlant::new(&exp.plant, exp.run.seed).unwrap();
    for i in 0..trace.rows.len() {
        let u = [trace.f64(i, "u_cmd0"), trace.f64(i, "u_cmd1")];
        let expected = offline.step(MS, &u).unwrap();
        for (j, name) in ["y_true0", "y_true1"].iter().enumerate() {
            assert_eq!(
                trace.f64(i, name),
                expected.true_outputs[j],
                "row {i} {name}"
            );
        }
        for (j, name) in ["y_meas0", "y_meas1"].iter().enumerate() {
            assert_eq!(
                trace.f64(i, name),
                expected.measured_outputs[j],
                "row {i} {name}"
            );
        }
        for (j, name) in ["u_applied0", "u_applied1"].iter().enumerate() {
            assert_eq!(trace.f64(i, name), expected.applied[j], "row {i} {name}");
        }
    }

    round_trips.sort();
    println!(
        "DAQ read round trip on loopback, {} reads: p50 {:?}, p99 {:?}, max {:?}; \
         server service time p50 {} ns, p99 {} ns (of which handling p50 {} ns, p99 {} ns); \
         physics lag p50 {} ns, p99 {} ns",
        round_trips.len(),
        quantile(&round_trips, 0.5),
        quantile(&round_trips, 0.99),
        round_trips.last().unwrap(),
        stats["service-time"]["p50-ns"],
        stats["service-time"]["p99-ns"],
        stats["handling-time"]["p50-ns"],
        stats["handling-time"]["p99-ns"],
        stats["physics-lag"]["p50-ns"],
        stats["physics-lag"]["p99-ns"],
    );
}

#[test]
fn the_duration_ends_the_run_and_stroke_contacts_reach_the_stats() {
    let scratch = test_dir("duration");
    let dir = scratch.path().to_path_buf();
    let plant_section = "[plant.model]\nkind = \"thesis-arx\"\nvariant = \"integrating\"\n";
    let config = write_config(&dir, "600ms", plant_section);
    let out = dir.join("run");
    let epoch = now_ref() + TimeDelta::from_millis(300);
    let epoch_arg = epoch.as_nanos().to_string();
    let mut plant = PlantSim::spawn(&config, &out, &["--epoch-ns", &epoch_arg]);
    // 40 mA into the integrating X axis drives the piston into its +25 mm stop (~230 ms).
    plant.daq().write(&[40.0, 0.0]).unwrap();
    let status = plant.wait();
    assert!(status.success(), "{status}");

    let stats = plant.stats();
    assert_eq!(stats["ended-by"], "duration");
    assert_eq!(stats["plant-time-ns"], 600_000_000);
    assert_eq!(stats["trace-rows"], 600);
    assert_eq!(stats["plant"]["stroke-limit-faults"], 1);
    let contact = &stats["stroke-limits"][0];
    assert_eq!(contact["axis"], 0);
    assert_eq!(contact["end"], "upper");
    let t = contact["t-ns"].as_i64().unwrap() - epoch.as_nanos();
    assert!((100_000_000..500_000_000).contains(&t), "contact at {t} ns");
    assert_eq!(stats["final-true-outputs"][0], 25.0);

    let trace = plant.trace();
    assert_eq!(trace.rows.len(), 600);
    trace.check_grid(epoch.as_nanos());
    let faults = trace.column("faults");
    let marked: Vec<usize> = (0..trace.rows.len())
        .filter(|&i| !trace.rows[i][faults].is_empty())
        .collect();
    assert_eq!(marked.len(), 1);
    assert_eq!(trace.rows[marked[0]][faults], "stroke-limit:0:upper");
    assert_eq!(
        trace.i64(marked[0], "t_ns"),
        contact["t-ns"].as_i64().unwrap(),
        "the contact is on the row of its step"
    );
}

#[test]
fn sigint_ends_the_run_cleanly() {
    let scratch = test_dir("sigint");
    let dir = scratch.path().to_path_buf();
    let config = write_config(&dir, "60s", NOMINAL_WITH_NOISE);
    let out = dir.join("run");
    let epoch_arg = now_ref().as_nanos().to_string();
    let mut plant = PlantSim::spawn(&config, &out, &["--epoch-ns", &epoch_arg]);
    // The physics runs with nobody asking.
    std::thread::sleep(Duration::from_millis(300));
    let killed = Command::new("kill")
        .args(["-INT", &plant.child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = plant.wait();
    assert!(status.success(), "{status}");
    let stats = plant.stats();
    assert_eq!(stats["ended-by"], "signal");
    let rows = stats["trace-rows"].as_u64().unwrap();
    assert!(rows >= 250, "{rows} rows after 300 ms");
    let trace = plant.trace();
    assert_eq!(trace.rows.len() as u64, rows, "the trace was flushed");
    trace.check_grid(epoch_arg.parse().unwrap());
}

/// finding 4 of `docs/security.md`: with a key, the DAQ takes only tagged requests, and writes
/// only from the actuator's node id.
#[test]
fn with_a_key_only_the_actuators_tagged_writes_reach_the_plant() {
    use std::os::unix::fs::PermissionsExt as _;
    let scratch = test_dir("daq-key");
    let dir = scratch.path().to_path_buf();
    let key_hex = "3a".repeat(32);
    let key_file = dir.join("run.key");
    std::fs::write(&key_file, &key_hex).unwrap();
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let config = write_config(&dir, "60s", NOMINAL_WITH_NOISE);
    let mut text = std::fs::read_to_string(&config).unwrap();
    text.push_str("\n[nodes]\nkey-file = \"run.key\"\n");
    std::fs::write(&config, text).unwrap();
    let key = ncs_protocol::Key::from_hex(&key_hex).unwrap();
    let out = dir.join("run");
    let mut plant = PlantSim::spawn(&config, &out, &[]);
    let client = |node: u16, key: Option<ncs_protocol::Key>| VirtualDaqConfig {
        timeout: Duration::from_millis(50),
        connect_timeout: Duration::from_millis(500),
        ..VirtualDaqConfig::new(plant.addr, node, key)
    };

    // The actuator (4) with the key: described, and its write acknowledged.
    let mut actuator = VirtualDaq::connect(client(4, Some(key.clone()))).unwrap();
    actuator.write(&[5.0, -5.0]).unwrap();
    // Any local process without the key: not even described.
    assert!(VirtualDaq::connect(client(4, None)).is_err());
    // The sensor (2) with the key reads, but its writes are not taken.
    let mut sensor = VirtualDaq::connect(client(2, Some(key))).unwrap();
    let mut y = [0.0; 2];
    sensor.read(&mut y).unwrap();
    assert!(sensor.write(&[9.0, 9.0]).is_err());
    // A raw write as the actuator, untagged.
    let mut raw = [0u8; ncs_daq::wire::MAX_PACKET_LEN];
    let request = ncs_daq::Request::WriteInputs {
        id: u32::MAX,
        ack: true,
        inputs: vec![9.0, 9.0],
    };
    let n = ncs_daq::wire::encode_request(&request, 4, None, &mut raw).unwrap();
    plant.send_raw(&raw[..n]);

    let killed = Command::new("kill")
        .args(["-INT", &plant.child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    assert!(plant.wait().success());
    let daq = &plant.stats()["daq"];
    // One write applied (retries of it count again); the sensor's three attempts refused; the
    // unkeyed client's describes and the raw write refused unauthenticated.
    assert!(daq["writes"].as_u64().unwrap() >= 1, "{daq}");
    assert_eq!(daq["not-writer"], 3, "{daq}");
    assert!(daq["unauthenticated"].as_u64().unwrap() >= 2, "{daq}");
    assert_eq!(daq["refused"], 0, "{daq}");
}

#[test]
fn a_bad_experiment_file_exits_78_before_starting_anything() {
    let scratch = test_dir("bad");
    let dir = scratch.path().to_path_buf();
    let cases = [
        // A misspelt key: a parse error naming it.
        (
            "[plant.model]\nkind = \"thesis-arx\"\nvarient = \"nominal\"\n",
            "varient",
        ),
        // A discrete model at 0.5 ms cannot run on the 1 ms physics grid.
        (
            "[plant.model]\nkind = \"state-space\"\na = [[0.5]]\nb = [[1.0]]\nc = [[1.0]]\nsample-period = \"0.5ms\"\n\
             [controller]\nstrategy = \"pid\"\n",
            "physics step",
        ),
    ];
    for (plant_section, expected) in cases {
        let config = write_config(&dir, "1s", plant_section);
        let out = dir.join("never-created");
        let output = Command::new(env!("CARGO_BIN_EXE_plant-sim"))
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(78), "{stderr}");
        assert!(stderr.contains(expected), "{stderr}");
        assert!(output.stdout.is_empty(), "nothing was bound");
        assert!(!out.exists(), "nothing was written");
    }
}

/// The built `sensor-node` against the built `plant-sim`: the sensor samples the real plant
/// at 1 kHz through the virtual DAQ, and this test, as the controller, receives its samples.
#[test]
fn the_sensor_node_measures_the_plant_through_the_virtual_daq() {
    let scratch = test_dir("sensor");
    let dir = scratch.path().to_path_buf();
    let config = write_config(
        &dir,
        "30s",
        &format!("{NOMINAL_WITH_NOISE}\n[sensor]\nchannels = 2\n"),
    );
    let plant = PlantSim::spawn(&config, &dir.join("plant"), &[]);
    plant.daq().write(&[5.0, -5.0]).unwrap();

    let controller = UdpSocket::bind("127.0.0.1:0").unwrap();
    controller
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let mut sensor = Command::new(env!("CARGO_BIN_EXE_sensor-node"))
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(dir.join("sensor"))
        .args(["--listen", "127.0.0.1:0"])
        .arg("--controller")
        .arg(controller.local_addr().unwrap().to_string())
        .arg("--daq")
        .arg(plant.addr.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let sensor_stdout = sensor.stdout.take().unwrap();
    // Kill the sensor on every way out of the test, too.
    let mut sensor = PlantSim {
        child: sensor,
        addr: "0.0.0.0:0".parse().unwrap(),
        node_id: 2,
        out: dir.join("sensor"),
    };
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(sensor_stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx
        .recv_timeout(BOUND)
        .expect("sensor-node did not announce");
    let announced: serde_json::Value = serde_json::from_str(&line).unwrap();
    sensor.addr = announced["listen"].as_str().unwrap().parse().unwrap();

    let epoch = now_ref() + TimeDelta::from_millis(200);
    let start = RunControl::Start {
        epoch,
        period: PERIOD,
    };
    plant.send_run_control(start);
    sensor.send_run_control(start);

    // Receive samples until step 180 (1.8 s: the plant has settled, the filter too).
    let mut codec = Codec::new(CodecConfig::new(3, RUN_ID));
    let mut buf = [0u8; 2048];
    let mut samples = Vec::new();
    let deadline = Instant::now() + BOUND;
    while samples
        .last()
        .is_none_or(|(k, _): &(u64, Vec<f64>)| *k < 180)
    {
        assert!(Instant::now() < deadline, "{} samples only", samples.len());
        let Ok((len, _)) = controller.recv_from(&mut buf) else {
            continue;
        };
        if let Ok(received) = codec.decode(&buf[..len], now_ref())
            && let Message::SensorSample(sample) = received.message
        {
            samples.push((sample.k, sample.outputs));
        }
    }
    plant.send_run_control(RunControl::Stop);
    sensor.send_run_control(RunControl::Stop);
    let mut plant = plant;
    assert!(plant.wait().success());
    assert!(sensor.wait().success());

    // The filtered measurement of the settled plant: the model's DC gain, within the
    // quantisation and the (filtered) noise.
    let (_, y) = samples.last().unwrap();
    let units = 25.0 / 42.0;
    let gain_x = units * (0.007691 + 0.01608 + 0.004824 - 0.006505 - 0.002786) / 0.0265;
    let gain_y = units * (0.01153 + 0.02643 + 0.003392 - 0.01742 - 0.005612) / 0.0196;
    assert!((y[0] - 5.0 * gain_x).abs() < 0.06, "{y:?}");
    assert!((y[1] + 5.0 * gain_y).abs() < 0.06, "{y:?}");
    // Early samples saw the plant still at rest (two samples of dead time, then a slow rise).
    assert!(samples[0].1[0].abs() < 0.1, "{:?}", samples[0]);

    // Both sides agree on the reads: the plant served every read the sensor made.
    let plant_stats = plant.stats();
    let sensor_stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("sensor").join("sensor-stats.json")).unwrap(),
    )
    .unwrap();
    let sensor_reads = sensor_stats["daq"]["reads"].as_u64().unwrap();
    let plant_reads = plant_stats["daq"]["reads"].as_u64().unwrap();
    // About 2000 reads at 1 kHz; the VM's 50-200 ms stalls skip ticks, so only a floor that a
    // stalled run still clears is asserted (1407 seen under heavy load).
    assert!(sensor_reads >= 1_000, "{sensor_reads} reads");
    assert!(
        plant_reads >= sensor_reads,
        "{plant_reads} < {sensor_reads}"
    );
    println!(
        "sensor-node on plant-sim: {sensor_reads} reads, read p50 {} ns, p99 {} ns; \
         plant handling p50 {} ns, p99 {} ns",
        sensor_stats["daq-read"]["p50-ns"],
        sensor_stats["daq-read"]["p99-ns"],
        plant_stats["handling-time"]["p50-ns"],
        plant_stats["handling-time"]["p99-ns"],
    );
}
