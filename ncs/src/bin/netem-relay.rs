//! `netem-relay`: the user-space network emulator, as a daemon.
//!
//! Two ways to configure it (everything else is [`ncs_shell::relay`], the flags and
//! their checks [`ncs_shell::relay::setup`]):
//!
//! - from the experiment file: `netem-relay --config FILE --flow uplink|downlink|both`, each
//!   flow taking its `[network]` direction as the forward path and the other direction as the
//!   reverse path (replies); listen addresses default to `127.0.0.1:0` and forward addresses to
//!   the controller (uplink) and actuator (downlink) of `[nodes]`, both overridable
//!   (`--listen/--forward` for one flow, `--uplink-listen` ... for both) so a launcher can wire
//!   free ports;
//! - ad hoc: `netem-relay --listen 127.0.0.1:9000 --forward 127.0.0.1:9001 --delay 10ms
//!   --jitter 1ms --distribution normal --loss 5% --seed 1` impairs the forward direction
//!   (like netem on one egress); `--symmetric` applies the same profile to the replies.
//!
//! Juggling between two instances: `--hop a|b --juggle-bind ADDR --peer ADDR` on both.
//! `--control 127.0.0.1:PORT` serves stats and live changes over HTTP. SIGHUP (or `POST
//! /reload`) re-reads the file. Once every socket is bound, one JSON line on stdout gives the
//! addresses. A bad configuration exits 78 before anything is bound.
//!
//! `netem-relay tc --config FILE [--dev DEV] [--flow ...]` prints the nearest kernel netem
//! commands and what netem cannot express.
#![forbid(unsafe_code)]

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use ncs_shell::relay::setup::{self, RunArgs, TcArgs};
use ncs_shell::{Failure, daemon_main};

/// A user-space network emulator with netem's semantics.
#[derive(Parser, Debug)]
#[command(name = "netem-relay", version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print the equivalent `tc qdisc ... netem ...` commands for the file's `[network]`.
    Tc(TcArgs),
}

fn main() -> ExitCode {
    daemon_main("netem-relay", run)
}

fn run(cli: Cli) -> Result<(), Failure> {
    if let Some(Command::Tc(args)) = &cli.command {
        ncs_shell::out!("{}", setup::tc(args).map_err(Failure::config)?);
        return Ok(());
    }
    let (config, _exp) = setup::configure(&cli.run).map_err(Failure::config)?;
    setup::serve(&cli.run, config)
}
