//! `ncs sweep`.

use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `ncs sweep`.
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// Experiment file (TOML) with a `[sweep]` description, or the base of `--grid`.
    pub file: PathBuf,
    /// Directory for the sweep's runs, CSV and plot.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Run `ncs sweep`.
pub fn run(args: SweepArgs) -> ExitCode {
    eprintln!("ncs sweep: not available yet in this build ({})", args_summary(&args));
    ExitCode::from(69)
}

fn args_summary(args: &SweepArgs) -> String {
    format!("{args:?}")
}
