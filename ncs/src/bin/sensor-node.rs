//! `sensor-node`: the sensor daemon.
//!
//! Loads the experiment file (exit 78 with the problem on a bad file, before anything starts),
//! builds the daemon configuration from `[run]`, `[nodes]`, `[clock]` and `[sensor]`, prints
//! `{"node":"sensor","listen":"IP:PORT"}` on stdout once its socket is bound, connects to the
//! plant's virtual DAQ and runs [`sensor_node::daemon`] until `Stop` or the run's duration.
#![forbid(unsafe_code)]

#[path = "common/node_setup.rs"]
mod node_setup;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::Parser;
use ncs_daq::{VirtualDaq, VirtualDaqConfig};
use ncs_experiment::{Experiment, Role};
use ncs_protocol::time::TimeDelta;
use node_setup::{ConfigProblem, EXIT_CONFIG};
use sensor_node::daemon::{DaemonError, SensorDaemon, SensorDaemonConfig, StartMode};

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
    clock: node_setup::ClockArgs,
}

fn main() -> ExitCode {
    ncs_runtime::logging::init(ncs_runtime::logging::DEFAULT_FILTER);
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { 64 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let (exp, config, daq) = match configure(&cli) {
        Ok(configured) => configured,
        Err(problem) => {
            eprintln!("sensor-node: {problem}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    match run(&exp, config, daq, &cli.clock) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            let code = match error.downcast_ref::<DaemonError>() {
                Some(DaemonError::Config(_))
                | Some(DaemonError::PeriodMismatch { .. })
                | Some(DaemonError::SamplePeriod { .. })
                | Some(DaemonError::Channels { .. }) => ExitCode::from(EXIT_CONFIG),
                _ => ExitCode::FAILURE,
            };
            tracing::error!(error = format!("{error:#}"), "sensor-node failed");
            eprintln!("sensor-node: {error:#}");
            code
        }
    }
}

fn configure(
    cli: &Cli,
) -> Result<(Experiment, SensorDaemonConfig, VirtualDaqConfig), ConfigProblem> {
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
        node_id: exp.nodes.node(Role::Sensor).id,
        run_id: exp.run.effective_run_id(),
        key,
        listen,
        controller,
        period: exp.run.period,
        duration: Some(exp.run.duration),
        start: StartMode::WaitForStart,
        out_dir: cli.out.clone(),
        realtime: Default::default(),
        spin: TimeDelta::ZERO,
    };
    Ok((exp, config, VirtualDaqConfig::new(daq)))
}

fn run(
    exp: &Experiment,
    config: SensorDaemonConfig,
    daq: VirtualDaqConfig,
    clock: &node_setup::ClockArgs,
) -> anyhow::Result<()> {
    let (time_base, _clock_sync) = node_setup::time_base(
        exp,
        Role::Sensor,
        clock,
        config.key.clone(),
        &config.out_dir,
    )?;
    let listen = config.listen;
    let daemon = SensorDaemon::bind(config, time_base)
        .with_context(|| format!("starting the sensor on {listen}"))?;
    node_setup::announce(Role::Sensor, daemon.local_addr());
    let server = daq.server;
    let daq = VirtualDaq::connect(daq)
        .with_context(|| format!("connecting to the virtual DAQ at {server}"))?;
    let stats = daemon.run(daq).context("running the sensor")?;
    tracing::info!(
        ticks = stats.ticker.ticks,
        sent = stats.send.sent,
        overruns = stats.ticker.overruns,
        "Done"
    );
    Ok(())
}
