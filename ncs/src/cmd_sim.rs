//! `ncs sim`.

use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `ncs sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Experiment file (TOML).
    pub file: PathBuf,
    /// Run directory to write (default: `runs/<name>-<seed>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seed of every random draw (overrides `run.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override one key of the file, e.g. `--set network.downlink.juggle=15` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

/// Run `ncs sim`.
pub fn run(args: SimArgs) -> ExitCode {
    eprintln!("ncs sim: not available yet in this build ({})", args_summary(&args));
    ExitCode::from(69)
}

fn args_summary(args: &SimArgs) -> String {
    format!("{args:?}")
}
