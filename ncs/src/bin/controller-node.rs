//! `controller-node`: the controller daemon.
//!
//! Loads the experiment file (exit 78 with the problem on a bad file, before anything starts),
//! builds the daemon configuration from `[run]`, `[nodes]`, `[clock]` and `[controller]`,
//! prints `{"node":"controller","listen":"IP:PORT"}` on stdout once its socket is bound, and
//! runs [`controller_node::daemon`] until `Stop` or the run's duration.
#![forbid(unsafe_code)]

#[path = "common/node_setup.rs"]
mod node_setup;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use clap::Parser;
use controller_node::ControllerConfig;
use controller_node::daemon::{ControllerDaemon, ControllerDaemonConfig, DaemonError, StartMode};
use ncs_experiment::{Experiment, Role};
use ncs_protocol::time::TimeDelta;
use node_setup::{ConfigProblem, EXIT_CONFIG};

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
    let (exp, config) = match configure(&cli) {
        Ok(configured) => configured,
        Err(problem) => {
            eprintln!("controller-node: {problem}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    match run(&exp, config, &cli.clock) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            let code = match error.downcast_ref::<DaemonError>() {
                Some(DaemonError::Config(_)) => ExitCode::from(EXIT_CONFIG),
                _ => ExitCode::FAILURE,
            };
            tracing::error!(error = format!("{error:#}"), "controller-node failed");
            eprintln!("controller-node: {error:#}");
            code
        }
    }
}

/// The experiment and its `[controller]` section (checked with the rest of the file).
fn load(path: &Path) -> Result<(Experiment, ControllerConfig), ConfigProblem> {
    let exp = node_setup::load_experiment(path)?;
    let controller = exp.controller.clone();
    Ok((exp, controller))
}

fn configure(cli: &Cli) -> Result<(Experiment, ControllerDaemonConfig), ConfigProblem> {
    let (exp, controller) = load(&cli.config)?;
    controller
        .check(exp.run.period)
        .map_err(|e| ConfigProblem(format!("{}: {e}", cli.config.display())))?;
    let listen = node_setup::address(&exp, Role::Controller, cli.listen, "--listen", true)?;
    let actuator = node_setup::address(&exp, Role::Actuator, cli.actuator, "--actuator", false)?;
    let key = node_setup::load_key(&exp, &cli.config)?;
    let config = ControllerDaemonConfig {
        controller,
        node_id: exp.nodes.node(Role::Controller).id,
        run_id: exp.run.effective_run_id(),
        key,
        listen,
        actuator,
        period: exp.run.period,
        duration: Some(exp.run.duration),
        start: StartMode::WaitForStart,
        out_dir: cli.out.clone(),
        realtime: Default::default(),
        spin: TimeDelta::ZERO,
    };
    Ok((exp, config))
}

fn run(
    exp: &Experiment,
    config: ControllerDaemonConfig,
    clock: &node_setup::ClockArgs,
) -> anyhow::Result<()> {
    // The controller is not the reference node by default: its time base comes from the
    // clocksync service against --clock-server (see `node_setup::time_base`).
    let (time_base, _clock_sync) = node_setup::time_base(
        exp,
        Role::Controller,
        clock,
        config.key.clone(),
        &config.out_dir,
    )?;
    let listen = config.listen;
    let daemon = ControllerDaemon::bind(config, time_base)
        .with_context(|| format!("starting the controller on {listen}"))?;
    node_setup::announce(Role::Controller, daemon.local_addr());
    let stats = daemon.run().context("running the controller")?;
    tracing::info!(
        ticks = stats.ticker.ticks,
        plans = stats.node.node.plans,
        compute_p50_ns = stats.compute.p50_ns,
        "Done"
    );
    Ok(())
}
