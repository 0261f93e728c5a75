//! `controller-node`: the controller daemon.
//!
//! Loads the experiment file (exit 78 with the problem on a bad file, before anything starts),
//! builds the daemon configuration from `[run]`, `[nodes]`, `[clock]` and `[controller]`,
//! prints `{"node":"controller","listen":"IP:PORT"}` on stdout once its socket is bound, and
//! runs [`ncs_shell::controller`] until `Stop` or the run's duration. It writes
//! `controller-trace.csv` and `controller-stats.json` into `--out`.
#![forbid(unsafe_code)]

use std::net::SocketAddr;
use std::process::ExitCode;

use clap::Parser;
use ncs_experiment::Role;
use ncs_protocol::frequency_text::parse_frequency;
use ncs_protocol::time::TimeDelta;
use ncs_shell::controller::{ControllerDaemon, ControllerDaemonConfig};
use ncs_shell::node_setup::{NodeArgs, NodeSetup};
use ncs_shell::{Failure, daemon_main};

/// Runs the control strategy: sensor samples and actuator reports in, control sequences out.
#[derive(Parser, Debug)]
#[command(name = "controller-node", version)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Address to listen on (default: `[nodes.controller] address`).
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// The actuator's address, for the control sequences (default: `[nodes.actuator] address`).
    #[arg(long)]
    actuator: Option<SocketAddr>,
    /// Send live telemetry to this address, the web service's receiver (default:
    /// `[nodes] telemetry`; neither: no telemetry).
    #[arg(long)]
    telemetry: Option<SocketAddr>,
    /// Telemetry windows per second, decimated min/max from the ticks, a frequency with its
    /// unit such as `50Hz` (default: `[nodes] telemetry-rate`, else 50Hz).
    #[arg(long, value_parser = parse_frequency)]
    telemetry_rate: Option<f64>,
    /// The supervisor node's address, for the servo's state when `[controller.servo]
    /// supervision = "remote"` (default: `[nodes.supervisor] address`).
    #[arg(long)]
    supervisor: Option<SocketAddr>,
}

fn main() -> ExitCode {
    daemon_main("controller-node", run)
}

fn run(cli: Cli) -> Result<(), Failure> {
    // SIGINT/SIGTERM end the run as its duration does: traces flushed, stats written.
    ncs_shell::signal::install_shutdown().map_err(Failure::from_error)?;
    let setup = NodeSetup::load(Role::Controller, &cli.node)?;
    let controller = setup.exp.controller.clone();
    controller
        .check(setup.exp.run.period)
        .map_err(|e| Failure::config(format!("{}: {e}", cli.node.config.display())))?;
    let listen = setup.listen(cli.listen, "--listen")?;
    let actuator = setup.peer(Role::Actuator, cli.actuator, "--actuator")?;
    let telemetry = setup.telemetry(cli.telemetry, cli.telemetry_rate)?;
    let supervisor = if setup.exp.remote_supervision() {
        let to = match cli.supervisor {
            Some(to) => to,
            None => {
                let text = setup.exp.nodes.supervisor_address();
                text.parse::<SocketAddr>().map_err(|e| {
                    Failure::config(format!(
                        "{}: nodes.supervisor.address = {text:?}: expected IP:PORT ({e})",
                        cli.node.config.display()
                    ))
                })?
            }
        };
        if to.port() == 0 {
            return Err(Failure::config(format!(
                "{}: nodes.supervisor.address has port 0 (pick a free port), but the controller \
                 must send the servo's state to it (controller.servo.supervision = \"remote\"): \
                 give the address with --supervisor",
                cli.node.config.display()
            )));
        }
        Some(to)
    } else {
        None
    };
    let config = ControllerDaemonConfig {
        controller,
        actuator,
        spin: TimeDelta::ZERO,
        telemetry,
        supervisor,
        run: setup.run_config(listen),
    };
    // The controller is not the reference node by default: its time base comes from the
    // clocksync service against --clock-server (see `node_setup::time_base`).
    let daemon = ControllerDaemon::bind(config, setup.time_base()?).map_err(Failure::context(
        format!("starting the controller on {listen}"),
    ))?;
    setup.announce(daemon.local_addr());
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
