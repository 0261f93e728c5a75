//! `supervisor-node`: the supervisor node daemon (thesis Fig. 7.3), run when
//! `[controller.servo] supervision = "remote"`.
//!
//! Loads the experiment file (exit 78 with the problem on a bad file, or on a run whose servo
//! supervises itself), builds the remote supervisor from `[controller.servo]` and
//! `[supervisor]`, prints `{"node":"supervisor","listen":"IP:PORT"}` on stdout once its socket
//! is bound, and runs [`ncs_shell::supervisor_node`] until `Stop`, SIGINT/SIGTERM or the run's
//! duration and a margin after the first servo state. It writes `supervisor-stats.json` into
//! `--out`.
#![forbid(unsafe_code)]

use std::io::Write as _;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use ncs_experiment::Role;
use ncs_protocol::time::TimeDelta;
use ncs_shell::node_setup::{
    ClockArgs, ClockClient, address, client_time_base, load_experiment, load_key,
};
use ncs_shell::supervisor_node::{SupervisorDaemon, SupervisorDaemonConfig};
use ncs_shell::{Failure, daemon_main};
use ncs_supervisor::remote::RemoteConfig;

/// The margin past the run's duration after which the node ends by itself.
const MARGIN: TimeDelta = TimeDelta::from_millis(30_000);

/// Supervises the controller's servo: its state in, gain sets and MRFC switches out.
#[derive(Parser, Debug)]
#[command(name = "supervisor-node", version)]
struct Cli {
    /// Experiment file (TOML).
    #[arg(long)]
    config: PathBuf,
    /// Directory for `supervisor-stats.json`.
    #[arg(long)]
    out: PathBuf,
    /// Address to listen on (default: `[nodes.supervisor] address`).
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// The controller's address, for the commands (default: `[nodes.controller] address`).
    #[arg(long)]
    controller: Option<SocketAddr>,
    #[command(flatten)]
    clock: ClockArgs,
}

fn main() -> ExitCode {
    daemon_main("supervisor-node", run)
}

fn run(cli: Cli) -> Result<(), Failure> {
    ncs_shell::signal::install_shutdown().map_err(Failure::from_error)?;
    let exp = load_experiment(&cli.config)?;
    let key = load_key(&exp, &cli.config)?;
    let file = cli.config.display();
    if !exp.remote_supervision() {
        return Err(Failure::config(format!(
            "{file}: controller.servo.supervision = {:?} with strategy = {:?}: expected \
             supervision = \"remote\" with strategy = \"servo\" (the supervisor node runs only \
             then)",
            exp.controller.servo.supervision, exp.controller.strategy
        )));
    }
    let control = exp
        .controller
        .servo_control_mode()
        .map_err(|e| Failure::config(format!("{file}: {e}")))?;
    let s = &exp.supervisor;
    let remote = RemoteConfig {
        reorder: s.reorder,
        max_gap: s.max_gap,
        resend: s.resend,
        retries: s.retries,
        ..RemoteConfig::from_servo(&exp.controller.servo, control, exp.run.period)
    };
    let listen = match cli.listen {
        Some(listen) => listen,
        None => {
            let text = exp.nodes.supervisor_address();
            text.parse().map_err(|_| {
                Failure::config(format!(
                    "{file}: nodes.supervisor.address = {text:?}: expected IP:port"
                ))
            })?
        }
    };
    let controller = address(
        &exp,
        Role::Controller,
        cli.controller,
        "--controller",
        false,
    )?;
    let config = SupervisorDaemonConfig {
        remote,
        codec: exp.supervision_codec_config(key.as_ref()),
        listen,
        controller,
        out_dir: cli.out.clone(),
        limit: Some(exp.run.duration + MARGIN),
    };
    // Never the reference: the reference is one of the loop's nodes, and the supervisor
    // follows it like any other node (its stamps are held to the codec's freshness bound).
    let node = ClockClient {
        name: "supervisor".into(),
        node_id: ncs_protocol::node_id::SUPERVISION,
        is_reference: false,
    };
    let time_base = client_time_base(&exp, &node, &cli.clock, key.clone(), &cli.out)
        .map_err(Failure::from_error)?;
    let daemon = SupervisorDaemon::bind(config, time_base).map_err(Failure::context(format!(
        "starting the supervisor node on {listen}"
    )))?;
    {
        let mut stdout = std::io::stdout().lock();
        let _ = writeln!(
            stdout,
            "{{\"node\":\"supervisor\",\"listen\":\"{}\"}}",
            daemon.local_addr()
        );
        let _ = stdout.flush();
    }
    let stats = daemon
        .run()
        .map_err(Failure::context("running the supervisor node"))?;
    tracing::info!(
        ticks = stats.core.reports,
        commands = stats.socket.commands_sent,
        "Done"
    );
    Ok(())
}
