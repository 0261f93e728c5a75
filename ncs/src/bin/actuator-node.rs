//! `actuator-node`: the actuator daemon.
//!
//! Loads the experiment file (exit 78 with the problem on a bad file, before anything starts),
//! builds the daemon configuration from `[run]`, `[nodes]`, `[clock]` and `[actuator]`,
//! prints `{"node":"actuator","listen":"IP:PORT"}` on stdout once its socket is bound,
//! connects to the plant's virtual DAQ and runs [`ncs_shell::actuator`] until `Stop` or the
//! run's duration.
#![forbid(unsafe_code)]

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use ncs_experiment::Role;
use ncs_protocol::time::TimeDelta;
use ncs_shell::actuator::{ActuatorDaemon, ActuatorDaemonConfig};
use ncs_shell::node_setup::{self, ClockArgs};
use ncs_shell::{Failure, VirtualDaq, VirtualDaqConfig, daemon_main};

/// Buffers the controller's plans by step and writes one input per period to the plant.
#[derive(Parser, Debug)]
#[command(name = "actuator-node", version)]
struct Cli {
    /// Experiment file (TOML); everything but the addresses below comes from it.
    #[arg(long)]
    config: PathBuf,
    /// Directory for `actuator-trace.csv`, `actuator-events.csv` and `actuator-stats.json`.
    #[arg(long)]
    out: PathBuf,
    /// Address to listen on (default: `[nodes.actuator] address`).
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// The controller's address, for the reports (default: `[nodes.controller] address`).
    #[arg(long)]
    controller: Option<SocketAddr>,
    /// The plant's virtual DAQ (default: `[nodes.plant] address`).
    #[arg(long)]
    daq: Option<SocketAddr>,
    #[command(flatten)]
    clock: ClockArgs,
}

fn main() -> ExitCode {
    daemon_main("actuator-node", run)
}

fn run(cli: Cli) -> Result<(), Failure> {
    let exp = node_setup::load_experiment(&cli.config)?;
    let listen = node_setup::address(&exp, Role::Actuator, cli.listen, "--listen", true)?;
    let controller = node_setup::address(
        &exp,
        Role::Controller,
        cli.controller,
        "--controller",
        false,
    )?;
    let daq = node_setup::address(&exp, Role::Plant, cli.daq, "--daq", false)?;
    let key = node_setup::load_key(&exp, &cli.config)?;
    let config = ActuatorDaemonConfig {
        actuator: exp.actuator.clone(),
        controller,
        spin: TimeDelta::ZERO,
        run: node_setup::run_config(&exp, Role::Actuator, listen, key.clone(), &cli.out),
    };
    let time_base = node_setup::time_base(&exp, Role::Actuator, &cli.clock, key, &cli.out)
        .map_err(Failure::from_error)?;
    let daemon = ActuatorDaemon::bind(config, time_base).map_err(Failure::context(format!(
        "starting the actuator on {listen}"
    )))?;
    node_setup::announce(Role::Actuator, daemon.local_addr());
    let daq = VirtualDaq::connect(VirtualDaqConfig::new(daq)).map_err(Failure::context(
        format!("connecting to the virtual DAQ at {daq}"),
    ))?;
    let stats = daemon
        .run(daq)
        .map_err(Failure::context("running the actuator"))?;
    tracing::info!(
        ticks = stats.ticker.ticks,
        fresh = stats.core.ticks_fresh,
        final_state = stats.final_state,
        "Done"
    );
    Ok(())
}
