//! `ncs report DIR`: (re)builds `summary.json` and the plots of a run directory, written by
//! `ncs sim` or collected from the real daemons, and prints a short summary.
//!
//! Exit codes (sysexits): 0 on success, 66 (`EX_NOINPUT`) when a file the report needs is
//! missing, 65 (`EX_DATAERR`) when a trace or stats file is malformed or the traces do not
//! overlap, 78 (`EX_CONFIG`) when the run's `experiment.toml` is invalid, 73
//! (`EX_CANTCREAT`) when the summary or a plot cannot be written. Every error names the file.

use std::path::PathBuf;
use std::process::ExitCode;

use ncs_experiment::EXIT_CONFIG;
use ncs_testbed::report::{self, ReportError, ReportOptions};

/// Arguments of `ncs report`.
#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// A run directory written by `ncs sim` or by the daemons.
    pub dir: PathBuf,
    /// Run directory of the local (non-networked) baseline for the normalized IAE (default:
    /// `DIR/baseline/` when it exists).
    #[arg(long, value_name = "DIR")]
    pub baseline: Option<PathBuf>,
    /// Only the summary, no plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Print the summary as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The sysexits code for a report error.
pub fn exit_code(e: &ReportError) -> u8 {
    match e {
        ReportError::Missing { .. } | ReportError::Read { .. } => 66,
        ReportError::Experiment(_) | ReportError::Sweep { .. } => EXIT_CONFIG as u8,
        ReportError::Write { .. } => 73,
        _ => 65,
    }
}

/// Run `ncs report`.
pub fn run(args: ReportArgs) -> ExitCode {
    let options = ReportOptions {
        baseline: args.baseline.clone(),
        skip_plots: args.no_plots,
    };
    match report::build_with(&args.dir, &options) {
        Ok(summary) => {
            if args.json {
                match serde_json::to_string_pretty(&summary) {
                    Ok(json) => ncs_shell::outln!("{json}"),
                    Err(e) => {
                        eprintln!("ncs report {}: {e}", args.dir.display());
                        return ExitCode::from(70);
                    }
                }
            } else {
                ncs_shell::out!("{}", report::text(&summary));
                ncs_shell::outln!(
                    "  summary: {}",
                    args.dir.join(report::files::SUMMARY).display()
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("ncs report {}: {e}", args.dir.display());
            ExitCode::from(exit_code(&e))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_map_to_sysexits() {
        let scratch = tempfile::Builder::new()
            .prefix("ncs-report-exit-")
            .tempdir()
            .unwrap();
        // Not there yet: the first build must find no run directory at all.
        let dir = scratch.path().join("run");
        let missing = report::build(&dir).unwrap_err();
        assert_eq!(exit_code(&missing), 66, "{missing}");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("plant-trace.csv"), "").unwrap();
        let malformed = report::build(&dir).unwrap_err();
        assert_eq!(exit_code(&malformed), 65, "{malformed}");
        std::fs::write(dir.join("experiment.toml"), "[run]\nno-such-key = 1\n").unwrap();
        let config = report::build(&dir).unwrap_err();
        assert_eq!(exit_code(&config), 78, "{config}");
    }
}
