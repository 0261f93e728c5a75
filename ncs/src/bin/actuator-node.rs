//! `actuator-node`: the actuator daemon.
//!
//! Loads the experiment file (exit 78 with the problem on a bad file, before anything starts),
//! builds the daemon configuration from `[run]`, `[nodes]`, `[clock]` and `[actuator]`,
//! prints `{"node":"actuator","listen":"IP:PORT"}` on stdout once its socket is bound,
//! connects to the plant's virtual DAQ and runs [`ncs_shell::actuator`] until `Stop` or the
//! run's duration, sending its live telemetry to `--telemetry` (else `[nodes] telemetry`)
//! when one is given. It writes `actuator-trace.csv`, `actuator-events.csv` (and, applying on
//! arrival, `actuator-arrivals.csv`) and `actuator-stats.json` into `--out`.
#![forbid(unsafe_code)]

use std::process::ExitCode;

use actuator_node::ReportTo;
use clap::Parser;
use ncs_experiment::Role;
use ncs_protocol::frequency_text::parse_frequency;
use ncs_protocol::time::TimeDelta;
use ncs_shell::actuator::{ActuatorDaemon, ActuatorDaemonConfig};
use ncs_shell::node_setup::{NodeArgs, NodeSetup, PlantSideArgs};
use ncs_shell::{Failure, VirtualDaq, VirtualDaqConfig, daemon_main};

/// Buffers the controller's plans by step and writes one input per period to the plant.
#[derive(Parser, Debug)]
#[command(name = "actuator-node", version)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    #[command(flatten)]
    addresses: PlantSideArgs,
    /// The sensor's address, where the reports go with `[actuator] report-to = "sensor"`
    /// (default: `[nodes.sensor] address`).
    #[arg(long)]
    sensor: Option<std::net::SocketAddr>,
    /// Send live telemetry (applied input, buffer, fallback, watchdog) to this address, the
    /// web service's receiver (default: `[nodes] telemetry`; neither: no telemetry).
    #[arg(long)]
    telemetry: Option<std::net::SocketAddr>,
    /// Telemetry windows per second, decimated min/max from the ticks, a frequency with its
    /// unit such as `50Hz` (default: `[nodes] telemetry-rate`, else 50Hz).
    #[arg(long, value_parser = parse_frequency)]
    telemetry_rate: Option<f64>,
}

fn main() -> ExitCode {
    daemon_main("actuator-node", run)
}

fn run(cli: Cli) -> Result<(), Failure> {
    // SIGINT/SIGTERM end the run as its duration does: traces flushed, stats written.
    ncs_shell::signal::install_shutdown().map_err(Failure::from_error)?;
    let setup = NodeSetup::load(Role::Actuator, &cli.node)?;
    let listen = setup.listen(cli.addresses.listen, "--listen")?;
    let controller = match setup.exp.actuator.report_to {
        ReportTo::Controller => {
            setup.peer(Role::Controller, cli.addresses.controller, "--controller")?
        }
        ReportTo::Sensor => setup.peer(Role::Sensor, cli.sensor, "--sensor")?,
    };
    let daq = setup.peer(Role::Plant, cli.addresses.daq, "--daq")?;
    let telemetry = setup.telemetry(cli.telemetry, cli.telemetry_rate)?;
    let config = ActuatorDaemonConfig {
        actuator: setup.exp.actuator.clone(),
        controller,
        spin: TimeDelta::ZERO,
        telemetry,
        run: setup.run_config(listen),
    };
    let daemon = ActuatorDaemon::bind(config, setup.time_base()?).map_err(Failure::context(
        format!("starting the actuator on {listen}"),
    ))?;
    setup.announce(daemon.local_addr());
    let daq_config = VirtualDaqConfig::new(
        daq,
        setup.exp.nodes.node(Role::Actuator).id,
        setup.key.clone(),
    );
    let daq = VirtualDaq::connect(daq_config).map_err(Failure::context(format!(
        "connecting to the virtual DAQ at {daq}"
    )))?;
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
