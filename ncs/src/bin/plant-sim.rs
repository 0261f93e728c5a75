//! `plant-sim`: the simulated plant behind the virtual DAQ.
//!
//! Loads the experiment file and builds the plant from `[plant]` and `[run] seed` (exit 78 with
//! the problem on a bad file or a plant that does not build, before anything starts), binds
//! the DAQ socket at `[nodes.plant] address` (or `--daq`), prints
//! `{"node":"plant","listen":"IP:PORT"}` on stdout once bound, and runs
//! [`plant_sim::daemon`] until `Stop`, SIGINT/SIGTERM or the run's duration after the epoch.
//! The epoch comes from a `Start` run-control packet sent to the same address, or from
//! `--epoch-ns`. A second SIGINT while shutting down exits at once (code 1).
#![forbid(unsafe_code)]

#[path = "common/node_setup.rs"]
mod node_setup;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Context as _;
use clap::Parser;
use ncs_experiment::{Experiment, Role};
use ncs_protocol::time::RefTime;
use node_setup::{ConfigProblem, EXIT_CONFIG};
use plant_sim::SimulatedPlant;
use plant_sim::daemon::{
    DEFAULT_PHYSICS_STEP, DaemonError, GridPlant, PlantDaemon, PlantDaemonConfig, StartMode,
};

/// Simulates the plant and serves it as a virtual DAQ; writes the ground-truth trace.
#[derive(Parser, Debug)]
#[command(name = "plant-sim", version)]
struct Cli {
    /// Experiment file (TOML); everything but the flags below comes from it.
    #[arg(long)]
    config: PathBuf,
    /// Directory for `plant-trace.csv` and `plant-stats.json`.
    #[arg(long)]
    out: PathBuf,
    /// Address of the virtual DAQ socket (default: `[nodes.plant] address`).
    #[arg(long)]
    daq: Option<SocketAddr>,
    /// Start at this epoch (reference time, ns) instead of waiting for `Start`.
    #[arg(long, allow_hyphen_values = true)]
    epoch_ns: Option<i64>,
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
            eprintln!("plant-sim: {problem}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    match run(&exp, config, &cli.clock) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            let code = match error.downcast_ref::<DaemonError>() {
                Some(DaemonError::Plant(_) | DaemonError::Grid(_) | DaemonError::Channels(_)) => {
                    ExitCode::from(EXIT_CONFIG)
                }
                _ => ExitCode::FAILURE,
            };
            tracing::error!(error = format!("{error:#}"), "plant-sim failed");
            eprintln!("plant-sim: {error:#}");
            code
        }
    }
}

fn configure(cli: &Cli) -> Result<(Experiment, PlantDaemonConfig), ConfigProblem> {
    let exp = node_setup::load_experiment(&cli.config)?;
    let listen = node_setup::address(&exp, Role::Plant, cli.daq, "--daq", true)?;
    let key = node_setup::load_key(&exp, &cli.config)?;
    // The experiment check builds the plant already; the physics grid is checked here, so
    // that every problem is reported before a socket or a file is opened.
    let plant = SimulatedPlant::new(&exp.plant, exp.run.seed)
        .map_err(|e| ConfigProblem(format!("plant: {e}")))?;
    GridPlant::new(plant, DEFAULT_PHYSICS_STEP)
        .map_err(|e| ConfigProblem(format!("plant.model: {e}")))?;
    let config = PlantDaemonConfig {
        plant: exp.plant.clone(),
        seed: exp.run.seed,
        node_id: exp.nodes.node(Role::Plant).id,
        run_id: exp.run.effective_run_id(),
        key,
        listen,
        period: exp.run.period,
        duration: Some(exp.run.duration),
        start: match cli.epoch_ns {
            Some(ns) => StartMode::At(RefTime::from_nanos(ns)),
            None => StartMode::WaitForStart,
        },
        physics_step: DEFAULT_PHYSICS_STEP,
        out_dir: cli.out.clone(),
        realtime: Default::default(),
    };
    Ok((exp, config))
}

fn run(
    exp: &Experiment,
    config: PlantDaemonConfig,
    clock: &node_setup::ClockArgs,
) -> anyhow::Result<()> {
    // SIGINT/SIGTERM raise the flag the serving loop polls (every physics step); a second one
    // while the flag is up exits at once.
    let shutdown = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(signal, 1, Arc::clone(&shutdown))
            .and_then(|_| signal_hook::flag::register(signal, Arc::clone(&shutdown)))
            .with_context(|| format!("installing the handler for signal {signal}"))?;
    }
    let (time_base, _clock_sync) =
        node_setup::time_base(exp, Role::Plant, clock, config.key.clone(), &config.out_dir)?;
    let listen = config.listen;
    let daemon = PlantDaemon::bind(config, time_base)
        .with_context(|| format!("starting the plant on {listen}"))?;
    node_setup::announce(Role::Plant, daemon.local_addr());
    let stats = daemon.run(&shutdown).context("running the plant")?;
    tracing::info!(
        ended_by = ?stats.ended_by,
        rows = stats.trace_rows,
        reads = stats.daq.reads,
        writes = stats.daq.writes,
        "Done"
    );
    Ok(())
}
