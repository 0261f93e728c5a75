//! The controller daemon in a closed loop on loopback, to measure its compute time per tick.
//!
//! One thread plays sensor, actuator and plant (the thesis's nominal 2x2 model, a slot
//! buffer, reports of what was applied): every `h` it applies the slot for `k`, advances the
//! plant, sends the report of `k - 1` and the sample of `k`. The daemon runs as in production
//! (receive thread, ticker thread) and writes its trace and stats; this prints the numbers.
//!
//! ```text
//! cargo run --release -p ncs-shell --example daemon_loop -- [SECONDS] [STRATEGY] [OFFSET_US]
//! ```
//! STRATEGY: gpc-ncs (default), gpc-local or pid; OFFSET_US: `tick-offset` (default 0).

// An example that cannot set up its sockets has nothing to measure.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::net::UdpSocket;
use std::time::Duration;

use controller_node::{ControllerConfig, StrategyKind};
use ncs_control::carima::{Carima, Simulator};
use ncs_control::reference::ReferenceConfig;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{
    ActuatorCounters, ActuatorReport, AppliedSource, BUFFER_LEN, Codec, CodecConfig, Message,
    Routes, SensorSample, wire::MessageKind,
};
use ncs_runtime::clock::now_local;
use ncs_shell::controller::{ControllerDaemon, ControllerDaemonConfig, RunConfig, StartMode};

const RUN: u32 = 99;
const H: TimeDelta = TimeDelta::from_millis(10);

fn main() {
    let mut args = std::env::args().skip(1);
    let seconds: i64 = args.next().map_or(5, |s| s.parse().expect("SECONDS"));
    let strategy = match args.next().as_deref() {
        None | Some("gpc-ncs") => StrategyKind::GpcNcs,
        Some("gpc-local") => StrategyKind::GpcLocal,
        Some("pid") => StrategyKind::Pid,
        Some(other) => panic!("unknown strategy {other}"),
    };
    let tick_offset_us: u64 = args.next().map_or(0, |s| s.parse().expect("OFFSET_US"));
    let out_dir = std::env::temp_dir().join("controller-daemon-loop");
    let plant_socket = UdpSocket::bind("127.0.0.1:0").expect("bind");
    // Non-blocking with short sleeps: a socket read timeout is rounded up to whole jiffies
    // (4 ms at HZ=250), which would make the samples late.
    plant_socket.set_nonblocking(true).unwrap();
    // One host: reference time is CLOCK_MONOTONIC (identity mapping).
    let epoch = RefTime::from_nanos(now_local().as_nanos()) + TimeDelta::from_millis(200);
    let config = ControllerDaemonConfig {
        controller: ControllerConfig {
            strategy,
            tick_offset_us,
            ..Default::default()
        },
        actuator: plant_socket.local_addr().unwrap(),
        spin: TimeDelta::ZERO,
        telemetry: None,
        supervisor: None,
        run: RunConfig {
            node_id: 3,
            run_id: RUN,
            key: None,
            routes: Routes::default().sending(MessageKind::ControlSequence, 4),
            listen: "127.0.0.1:0".parse().unwrap(),
            period: H,
            duration: Some(TimeDelta::from_millis(seconds * 1000)),
            start: StartMode::At(epoch),
            out_dir: out_dir.clone(),
            realtime: Default::default(),
            signals: Default::default(),
        },
    };
    let daemon = ControllerDaemon::bind(config, ncs_shell::TimeBase::identity().unwrap())
        .expect("bind the daemon");
    let controller = daemon.local_addr();
    let handle = std::thread::spawn(move || daemon.run());

    let steps = (seconds * 1_000_000_000 / H.as_nanos()) as u64;
    let reference = ReferenceConfig::default().build(H).unwrap();
    let mut plant = Simulator::new(Carima::manipulator_nominal());
    let mut sensor = Codec::new(CodecConfig::new(2, RUN));
    let mut actuator = Codec::new(CodecConfig::new(4, RUN));
    let mut slots: BTreeMap<u64, (u64, Vec<f64>)> = BTreeMap::new();
    let mut newest: Option<(u64, RefTime)> = None;
    let mut tau_ca = None;
    let mut applied = vec![0.0, 0.0];
    let mut max_err = 0.0f64;
    let mut buf = [0u8; BUFFER_LEN];
    for k in 0..steps {
        let due = epoch + H.saturating_mul(k as i64);
        // Plans that arrive before the step's deadline go into the buffer.
        loop {
            let now = RefTime::from_nanos(now_local().as_nanos());
            if now >= due {
                break;
            }
            let Ok(len) = plant_socket.recv(&mut buf) else {
                std::thread::sleep(Duration::from_micros(50));
                continue;
            };
            let Ok(received) = actuator.decode(&buf[..len], now) else {
                continue;
            };
            let Message::ControlSequence(plan) = received.message else {
                continue;
            };
            if newest.is_none_or(|(c, _)| plan.computed_at > c) {
                newest = Some((plan.computed_at, received.header.timestamp));
                tau_ca = Some(now - received.header.timestamp);
            }
            for (j, u) in plan.step_vectors().enumerate() {
                let slot = plan.first_step + j as u64;
                if slots.get(&slot).is_none_or(|(c, _)| *c < plan.computed_at) {
                    slots.insert(slot, (plan.computed_at, u.to_vec()));
                }
            }
        }
        if let Some((_, u)) = slots.get(&k) {
            applied.clone_from(u);
        }
        slots.retain(|slot, _| *slot > k);
        let y: Vec<f64> = plant.output().iter().map(|v| v * 25.0).collect();
        max_err = max_err.max((y[0] - reference.value(k as i64)).abs());
        let now = RefTime::from_nanos(now_local().as_nanos());
        let sample = Message::SensorSample(SensorSample {
            k,
            sampled_at: now,
            outputs: y,
            actuator: None,
        });
        let bytes = sensor.encode_to(&sample, 3, now, &mut buf).unwrap();
        plant_socket.send_to(bytes, controller).unwrap();
        let report = Message::ActuatorReport(ActuatorReport {
            step: k,
            applied: applied.clone(),
            source: AppliedSource::FreshSlot,
            newest_plan: newest.map(|(c, _)| c),
            tau_ca,
            buffer_depth: slots.len() as u32,
            counters: ActuatorCounters::default(),
        });
        let bytes = actuator.encode_to(&report, 3, now, &mut buf).unwrap();
        plant_socket.send_to(bytes, controller).unwrap();
        plant.advance(&[applied[0] / 42.0, applied[1] / 42.0]);
    }
    let stats = handle.join().unwrap().expect("daemon run");
    let us = |ns: Option<i64>| ns.map_or(f64::NAN, |v| v as f64 / 1e3);
    println!(
        "{strategy} (tick offset {tick_offset_us} us): {} ticks, {} plans, {} overruns; compute per tick p50 {:.1} us, p99 {:.1} us, max {:.1} us; \
         wake-up lateness p50 {:.1} us, p99 {:.1} us; tick-to-send p50 {:.1} us; max |e_x| {max_err:.2} mm",
        stats.ticker.ticks,
        stats.node.node.plans,
        stats.ticker.overruns,
        us(stats.compute.p50_ns),
        us(stats.compute.p99_ns),
        us(stats.compute.max_ns),
        us(stats.ticker.lateness.p50_ns),
        us(stats.ticker.lateness.p99_ns),
        us(stats.tick_to_send.p50_ns),
    );
    println!("trace and stats in {}", out_dir.display());
}
