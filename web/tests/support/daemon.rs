//! A real controller daemon on loopback and a thread playing its sensor, for the tests and
//! examples that drive the service against a running loop.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::thread::JoinHandle;
use std::time::Duration;

use controller_node::ControllerConfig;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{BUFFER_LEN, Codec, CodecConfig, Key, Message, Routes, SensorSample};
use ncs_runtime::clock::now_local;
use ncs_shell::controller::{
    ControllerDaemon, ControllerDaemonConfig, ControllerStats, RunConfig, StartMode,
    TelemetryTarget,
};

/// Reference time on this host (the tests run on one host: `TimeBase::identity`).
pub fn now_ref() -> RefTime {
    RefTime::from_nanos(now_local().as_nanos())
}

/// What the daemon is given.
pub struct DaemonSetup<'a> {
    pub controller: ControllerConfig,
    pub node_id: u16,
    pub run_id: u32,
    pub key: Key,
    pub routes: Routes,
    pub period: TimeDelta,
    pub duration: TimeDelta,
    /// Step 0.
    pub epoch: RefTime,
    pub telemetry: Option<TelemetryTarget>,
    pub out_dir: &'a Path,
}

/// A running controller daemon: where it listens, where its plans go, its thread.
pub struct RunningController {
    pub address: SocketAddr,
    /// The socket its control sequences go to (the test's stand-in for the actuator, and the
    /// sensor's sending socket).
    pub plant: UdpSocket,
    pub run: JoinHandle<Result<ControllerStats, ncs_shell::controller::DaemonError>>,
}

/// Binds and starts the daemon of `setup`.
pub fn spawn_controller(setup: &DaemonSetup<'_>) -> RunningController {
    let plant = UdpSocket::bind("127.0.0.1:0").unwrap();
    let config = ControllerDaemonConfig {
        controller: setup.controller.clone(),
        actuator: plant.local_addr().unwrap(),
        spin: TimeDelta::ZERO,
        telemetry: setup.telemetry,
        supervisor: None,
        run: RunConfig {
            node_id: setup.node_id,
            run_id: setup.run_id,
            key: Some(setup.key.clone()),
            routes: setup.routes.clone(),
            listen: "127.0.0.1:0".parse().unwrap(),
            period: setup.period,
            duration: Some(setup.duration),
            start: StartMode::At(setup.epoch),
            out_dir: setup.out_dir.to_path_buf(),
            realtime: Default::default(),
            signals: Default::default(),
        },
    };
    let daemon = ControllerDaemon::bind(config, ncs_shell::TimeBase::identity().unwrap()).unwrap();
    let address = daemon.local_addr();
    let run = std::thread::spawn(move || daemon.run());
    RunningController {
        address,
        plant,
        run,
    }
}

/// Plays sensor node 2 of `setup`'s run: sends `outputs(k)` for steps `0..steps` at their
/// ticks from `plant` to the controller `to`.
pub fn spawn_sensor(
    plant: UdpSocket,
    to: SocketAddr,
    setup: &DaemonSetup<'_>,
    steps: u64,
    outputs: impl Fn(u64) -> Vec<f64> + Send + 'static,
) -> JoinHandle<()> {
    let (run_id, key, epoch, period) = (setup.run_id, setup.key.clone(), setup.epoch, setup.period);
    std::thread::spawn(move || {
        let mut codec = Codec::new(CodecConfig::new(2, run_id).with_key(key));
        let mut buf = [0u8; BUFFER_LEN];
        for k in 0..steps {
            let due = epoch + period.saturating_mul(k as i64);
            while now_ref() < due {
                std::thread::sleep(Duration::from_micros(200));
            }
            let sample = Message::SensorSample(SensorSample {
                k,
                sampled_at: now_ref(),
                outputs: outputs(k),
                actuator: None,
            });
            let bytes = codec.encode_to(&sample, 3, now_ref(), &mut buf).unwrap();
            plant.send_to(bytes, to).unwrap();
        }
    })
}
