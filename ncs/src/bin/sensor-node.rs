//! `sensor-node`: the sensor daemon.
//!
//! Loads the experiment file (exit 78 with the problem on a bad file, before anything starts),
//! builds the daemon configuration from `[run]`, `[nodes]`, `[clock]` and `[sensor]`, prints
//! `{"node":"sensor","listen":"IP:PORT"}` on stdout once its socket is bound, connects to the
//! plant's virtual DAQ and runs [`ncs_shell::sensor`] until `Stop` or the run's duration.
#![forbid(unsafe_code)]

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use ncs_experiment::Role;
use ncs_protocol::time::TimeDelta;
use ncs_shell::node_setup::{self, ClockArgs};
use ncs_shell::sensor::{SensorDaemon, SensorDaemonConfig};
use ncs_shell::{Failure, VirtualDaq, VirtualDaqConfig, daemon_main};

/// Samples the plant through its DAQ and sends one measurement per control period.
#[derive(Parser, Debug)]
#[command(name = "sensor-node", version)]
struct Cli {
    /// Experiment file (TOML); everything but the addresses below comes from it.
    #[arg(long)]
    config: PathBuf,
    /// Directory for `sensor-trace.csv` and `sensor-stats.json`.
    #[arg(long)]
    out: PathBuf,
    /// Address to listen on (default: `[nodes.sensor] address`).
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// The controller's address (default: `[nodes.controller] address`).
    #[arg(long)]
    controller: Option<SocketAddr>,
    /// The plant's virtual DAQ (default: `[nodes.plant] address`).
    #[arg(long)]
    daq: Option<SocketAddr>,
    #[command(flatten)]
    clock: ClockArgs,
}

fn main() -> ExitCode {
    daemon_main("sensor-node", run)
}

fn run(cli: Cli) -> Result<(), Failure> {
    let exp = node_setup::load_experiment(&cli.config)?;
    let listen = node_setup::address(&exp, Role::Sensor, cli.listen, "--listen", true)?;
    let controller = node_setup::address(
        &exp,
        Role::Controller,
        cli.controller,
        "--controller",
        false,
    )?;
    let daq = node_setup::address(&exp, Role::Plant, cli.daq, "--daq", false)?;
    let key = node_setup::load_key(&exp, &cli.config)?;
    let config = SensorDaemonConfig {
        sensor: exp.sensor.clone(),
        controller,
        spin: TimeDelta::ZERO,
        run: node_setup::run_config(&exp, Role::Sensor, listen, key.clone(), &cli.out),
    };
    let time_base = node_setup::time_base(&exp, Role::Sensor, &cli.clock, key, &cli.out)
        .map_err(Failure::from_error)?;
    let daemon = SensorDaemon::bind(config, time_base)
        .map_err(Failure::context(format!("starting the sensor on {listen}")))?;
    node_setup::announce(Role::Sensor, daemon.local_addr());
    let daq = VirtualDaq::connect(VirtualDaqConfig::new(daq)).map_err(Failure::context(
        format!("connecting to the virtual DAQ at {daq}"),
    ))?;
    let stats = daemon
        .run(daq)
        .map_err(Failure::context("running the sensor"))?;
    tracing::info!(
        ticks = stats.ticker.ticks,
        sent = stats.send.sent,
        overruns = stats.ticker.overruns,
        "Done"
    );
    Ok(())
}
