//! `ncs`: the user's command for experiment files.
//!
//! It validates them, runs them in virtual time (`sim`, `sweep`), builds reports of testbed and
//! daemon runs, runs the offline analysis and design tools, and starts and commands running
//! daemons. Exit codes follow sysexits: 0 on success, 78 (`EX_CONFIG`) when a file is not
//! valid, 64 (`EX_USAGE`) on bad flags (clap's own 2 is remapped).
//!
//! Warnings from the libraries (a certificate whose delay bound the network exceeds, a frame
//! the testbed's cores refused) go to stderr through the project's subscriber, filtered by
//! `RUST_LOG`, exactly as in the daemons.
#![forbid(unsafe_code)]

mod acknowledged;
mod cmd_analyze;
mod cmd_design;
mod cmd_report;
mod cmd_send;
mod cmd_sim;
mod cmd_start;
mod cmd_sweep;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use ncs_experiment::{EXIT_CONFIG, Experiment};

/// The exit code of a tool this build does not have (sysexits `EX_UNAVAILABLE`): the SDP
/// solver, without the `sdp` feature.
const EX_UNAVAILABLE: u8 = 69;

#[derive(Parser, Debug)]
#[command(name = "ncs", version, about = "Networked control experiments")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run an experiment in virtual time and write its run directory.
    Sim(cmd_sim::SimArgs),
    /// Run a grid of parameter variations (several seeds each) and summarise them.
    Sweep(cmd_sweep::SweepArgs),
    /// (Re)build summary.json and the plots of a run directory (testbed or daemons).
    Report(cmd_report::ReportArgs),
    /// Start a run: send `Start{epoch = now + lead}` to every node (run it on the reference
    /// node's host: the epoch is that host's CLOCK_MONOTONIC).
    Start(cmd_start::StartArgs),
    /// Offline analysis of an experiment's controller (MPC stability bounds).
    Analyze(cmd_analyze::AnalyzeArgs),
    /// Controller design tools (H-infinity: Theorem 1 analysis, Theorem 2 + CCL synthesis).
    Design(cmd_design::DesignArgs),
    /// Send an operator command (resume, stop, hold, emergency-stop) to running nodes.
    Send(cmd_send::SendArgs),
    /// Check experiment files: print every problem with file, key and what was expected.
    Validate {
        /// Experiment files (TOML).
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Print an experiment file resolved: every default filled in, the hinf gains inline, the
    /// key file and the explicit tree by absolute paths (what a run directory keeps, and what
    /// the launch scripts give the daemons on other hosts).
    Resolve {
        /// Experiment file (TOML).
        file: PathBuf,
        /// Override one key of the file, e.g. `--set nodes.key-file="/run/dir/run.key"`
        /// (repeatable; values read as TOML).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Print only what this run reads: leave out the sections of the strategies it does
        /// not run and of the design and analysis tools.
        #[arg(long)]
        only_used: bool,
    },
    /// Print the experiment file's schema: every key with its type, unit, default and
    /// meaning (`--markdown`, the text of docs/experiment-file.md), or a JSON Schema for
    /// editors (`--json`, draft 2020-12).
    Schema {
        /// A JSON Schema (draft 2020-12) of the experiment file.
        #[arg(
            long,
            conflicts_with = "markdown",
            required_unless_present = "markdown"
        )]
        json: bool,
        /// The key reference as Markdown.
        #[arg(long)]
        markdown: bool,
    },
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
    match cli.command {
        Command::Validate { files } => validate(&files),
        Command::Resolve {
            file,
            set,
            only_used,
        } => resolve(&file, &set, only_used),
        Command::Schema { json, .. } => schema(json),
        Command::Sim(args) => cmd_sim::run(args),
        Command::Sweep(args) => cmd_sweep::run(args),
        Command::Report(args) => cmd_report::run(args),
        Command::Start(args) => cmd_start::run(args),
        Command::Analyze(args) => cmd_analyze::run(args),
        Command::Design(args) => cmd_design::run(args),
        Command::Send(args) => cmd_send::run(args),
    }
}

fn schema(json: bool) -> ExitCode {
    if json {
        match serde_json::to_string_pretty(&ncs_experiment::schema::json_schema()) {
            Ok(text) => ncs_shell::outln!("{text}"),
            Err(e) => {
                eprintln!("cannot write the schema: {e}");
                return ExitCode::FAILURE;
            }
        }
    } else {
        ncs_shell::out!("{}", ncs_experiment::schema::markdown());
    }
    ExitCode::SUCCESS
}

fn resolve(file: &std::path::Path, set: &[String], only_used: bool) -> ExitCode {
    let overrides = set
        .iter()
        .map(|text| {
            ncs_experiment::Override::parse(text)
                .map_err(|e| format!("{}: --set {text}: {e}", file.display()))
        })
        .collect::<Result<Vec<_>, _>>();
    let resolved = overrides
        .and_then(|o| Experiment::load_with_overrides(file, &o).map_err(|e| e.to_string()))
        .and_then(|exp| {
            let mut lines = network_lines(&exp, "");
            let text = if only_used {
                exp.to_used_toml().map(|(text, left_out)| {
                    if !left_out.is_empty() {
                        lines.push(format!("not read by this run: {}", left_out.join(", ")));
                    }
                    text
                })
            } else {
                exp.to_resolved_toml()
            };
            text.map(|text| (lines, text)).map_err(|e| {
                format!(
                    "{}: cannot write the resolved experiment: {e}",
                    file.display()
                )
            })
        });
    match resolved {
        Ok((lines, text)) => {
            // As comments, so the output is still the experiment file it was.
            for line in lines {
                ncs_shell::outln!("# {line}");
            }
            ncs_shell::out!("{text}");
            ExitCode::SUCCESS
        }
        Err(message) => {
            eprintln!("{message}");
            ExitCode::from(EXIT_CONFIG as u8)
        }
    }
}

fn validate(files: &[PathBuf]) -> ExitCode {
    let mut all_valid = true;
    for file in files {
        match validate_one(file) {
            Ok(line) if line.contains('\n') => ncs_shell::outln!("{}: ok ({line}", file.display()),
            Ok(line) => ncs_shell::outln!("{}: ok ({line})", file.display()),
            Err(message) => {
                all_valid = false;
                eprintln!("{message}");
            }
        }
    }
    if all_valid {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_CONFIG as u8)
    }
}

/// An experiment file, or a sweep file (a `[sweep]` table naming its base experiment), whose
/// every run is then resolved and checked.
fn validate_one(file: &std::path::Path) -> Result<String, String> {
    let is_sweep = std::fs::read_to_string(file)
        .ok()
        .and_then(|text| text.parse::<toml::Table>().ok())
        .is_some_and(|table| table.contains_key("sweep"));
    if is_sweep {
        let plan = ncs_testbed::report::sweep::plan::Plan::load(file).map_err(|e| e.to_string())?;
        let expansion = plan.expand().map_err(|e| e.to_string())?;
        let figure = ncs_testbed::report::sweep::SweepFigure::of(
            &plan.spec.plot,
            &expansion.keys,
            plan.spec.baseline.is_some(),
        );
        cmd_sweep::check_figure(&expansion, &figure, plan.spec.baseline.is_some())
            .map_err(|e| format!("{}: {e}", file.display()))?;
        return Ok(format!(
            "sweep of {} runs over {}",
            expansion.runs.len(),
            expansion.keys.join(", ")
        ));
    }
    let exp = Experiment::load(file).map_err(|e| e.to_string())?;
    // The key as the daemons load it: a missing, malformed or world-readable file is refused.
    exp.load_key(file).map_err(|e| e.to_string())?;
    Ok(format!(
        "{} steps of {} ms)\n{}",
        exp.run.steps(),
        exp.run.period.as_millis_f64(),
        network_lines(&exp, "  ").join("\n")
    ))
}

/// What each direction of the network does end to end (per crossing times the crossings), one
/// line each, with `prefix`.
fn network_lines(exp: &Experiment, prefix: &str) -> Vec<String> {
    [
        ("uplink", &exp.network.uplink),
        ("downlink", &exp.network.downlink),
    ]
    .into_iter()
    .map(|(name, path)| format!("{prefix}network.{name}: {}", path.effective()))
    .collect()
}
