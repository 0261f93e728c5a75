//! `controller-node`: the controller daemon.
//!
//! Loads the experiment file (exit 78 with the problem on a bad file, before anything starts),
//! builds the daemon configuration from `[run]`, `[nodes]`, `[clock]` and `[controller]`,
//! prints `{"node":"controller","listen":"IP:PORT"}` on stdout once its socket is bound, and
//! runs [`ncs_shell::controller`] until `Stop` or the run's duration.
#![forbid(unsafe_code)]

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use ncs_experiment::Role;
use ncs_protocol::time::TimeDelta;
use ncs_shell::controller::{ControllerDaemon, ControllerDaemonConfig};
use ncs_shell::node_setup::{self, ClockArgs};
use ncs_shell::{Failure, daemon_main};

/// Runs the control strategy: sensor samples and actuator reports in, control sequences out.
#[derive(Parser, Debug)]
#[command(name = "controller-node", version)]
struct Cli {
    /// Experiment file (TOML); everything but the addresses below comes from it.
    #[arg(long)]
    config: PathBuf,
    /// Directory for `controller-trace.csv` and `controller-stats.json`.
    #[arg(long)]
    out: PathBuf,
    /// Address to listen on (default: `[nodes.controller] address`).
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// The actuator's address, for the control sequences (default: `[nodes.actuator] address`).
    #[arg(long)]
    actuator: Option<SocketAddr>,
    #[command(flatten)]
    clock: ClockArgs,
}

fn main() -> ExitCode {
    daemon_main("controller-node", run)
}

fn run(cli: Cli) -> Result<(), Failure> {
    let exp = node_setup::load_experiment(&cli.config)?;
    let controller = exp.controller.clone();
    controller
        .check(exp.run.period)
        .map_err(|e| Failure::config(format!("{}: {e}", cli.config.display())))?;
    let listen = node_setup::address(&exp, Role::Controller, cli.listen, "--listen", true)?;
    let actuator = node_setup::address(&exp, Role::Actuator, cli.actuator, "--actuator", false)?;
    let key = node_setup::load_key(&exp, &cli.config)?;
    let config = ControllerDaemonConfig {
        controller,
        actuator,
        spin: TimeDelta::ZERO,
        run: node_setup::run_config(&exp, Role::Controller, listen, key.clone(), &cli.out),
    };
    // The controller is not the reference node by default: its time base comes from the
    // clocksync service against --clock-server (see `node_setup::time_base`).
    let time_base = node_setup::time_base(&exp, Role::Controller, &cli.clock, key, &cli.out)
        .map_err(Failure::from_error)?;
    let daemon = ControllerDaemon::bind(config, time_base).map_err(Failure::context(format!(
        "starting the controller on {listen}"
    )))?;
    node_setup::announce(Role::Controller, daemon.local_addr());
    let stats = daemon
        .run()
        .map_err(Failure::context("running the controller"))?;
    tracing::info!(
        ticks = stats.ticker.ticks,
        plans = stats.node.node.plans,
        compute_p50_ns = stats.compute.p50_ns,
        "Done"
    );
    Ok(())
}
