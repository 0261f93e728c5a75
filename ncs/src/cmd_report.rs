//! `ncs report`.

use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `ncs report`.
#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// A run directory written by `ncs sim` or by the daemons.
    pub dir: PathBuf,
}

/// Run `ncs report`.
pub fn run(args: ReportArgs) -> ExitCode {
    eprintln!("ncs report: not available yet in this build ({})", args_summary(&args));
    ExitCode::from(69)
}

fn args_summary(args: &ReportArgs) -> String {
    format!("{args:?}")
}
