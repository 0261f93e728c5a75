//! `ncs analyze`: offline analysis of an experiment's controller.
//!
//! `ncs analyze stability FILE [--out CSV]` runs the thesis's stability computation
//! (Theorem 4.3, Riccati bounds and the recursion of Definition 4.6) for the file's
//! `[controller.mpc]` over the grid of its `[stability]` section (defaults when absent), in
//! the thesis mode and the corrected mode, and writes the CSV (stdout without `--out`). See
//! `docs/mpc.md`.

use std::path::PathBuf;
use std::process::ExitCode;

use ncs_experiment::{EXIT_CONFIG, Experiment};

/// Arguments of `ncs analyze`.
#[derive(clap::Args, Debug)]
pub struct AnalyzeArgs {
    #[command(subcommand)]
    what: Analysis,
}

#[derive(clap::Subcommand, Debug)]
enum Analysis {
    /// Stability bounds of the buffered MPC (thesis Theorem 4.3) over a grid of horizons and
    /// terminal-weight fractions.
    Stability {
        /// Experiment file with `[controller.mpc]` and optionally `[stability]`.
        file: PathBuf,
        /// Write the CSV here instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// Run `ncs analyze`.
pub fn run(args: AnalyzeArgs) -> ExitCode {
    match args.what {
        Analysis::Stability { file, out } => stability(&file, out.as_deref()),
    }
}

fn stability(file: &std::path::Path, out: Option<&std::path::Path>) -> ExitCode {
    let exp = match Experiment::load(file) {
        Ok(exp) => exp,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    let grid = exp.stability.clone().unwrap_or_default();
    let csv = match grid.run(&exp.controller.mpc) {
        Ok(csv) => csv,
        Err(e) => {
            eprintln!("{}: [stability]: {e}", file.display());
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    match out {
        Some(path) => {
            if let Err(e) = std::fs::write(path, csv) {
                eprintln!("ncs analyze: cannot write {}: {e}", path.display());
                return ExitCode::from(73);
            }
            println!("wrote {}", path.display());
        }
        None => print!("{csv}"),
    }
    ExitCode::SUCCESS
}
