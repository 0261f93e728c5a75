//! `ncs analyze estimation-bound FILE [--out CSV] [--surface CSV]`: Chapter 5's bound on the
//! tolerable state-estimation error (the algorithm of the thesis's Table 5.1) for the model
//! and weights of the file's `[controller.mpc]`, over the horizons and terminal fractions of
//! its `[estimation-bound]` section (the thesis's §5.5 study when absent). Writes one CSV row
//! per `(H, P0)` (stdout without `--out`) and, with `--surface`, the `K_z` / `K_B` surfaces of
//! Figs. 5.1–5.2. See `docs/estimation-bound.md`.

use std::path::Path;
use std::process::ExitCode;

use ncs_design::estimation_bound::{EstimationBoundConfig, TerminalBasis};
use ncs_experiment::{EXIT_CONFIG, Experiment};

/// Loads the experiment and its `[estimation-bound]` settings (defaults when absent).
fn load(file: &Path) -> Result<(Experiment, EstimationBoundConfig), String> {
    let exp = Experiment::load(file).map_err(|e| e.to_string())?;
    let config = exp.estimation_bound.clone().unwrap_or_default();
    Ok((exp, config))
}

fn write(path: Option<&Path>, text: &str) -> Result<(), ExitCode> {
    match path {
        Some(path) => {
            if let Err(e) = std::fs::write(path, text) {
                eprintln!("ncs analyze: cannot write {}: {e}", path.display());
                return Err(ExitCode::from(73));
            }
            ncs_shell::outln!("wrote {}", path.display());
        }
        None => ncs_shell::out!("{text}"),
    }
    Ok(())
}

/// Run `ncs analyze estimation-bound`.
pub fn run(file: &Path, out: Option<&Path>, surface: Option<&Path>) -> ExitCode {
    let (exp, config) = match load(file) {
        Ok(loaded) => loaded,
        Err(message) => {
            eprintln!("{message}");
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    let report = match config.run(&exp.controller.mpc) {
        Ok(report) => report,
        Err(e) => {
            eprintln!(
                "{}: [estimation-bound] with [controller.mpc]: {e}",
                file.display()
            );
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    if config.terminal_basis == TerminalBasis::Auto && report.basis == TerminalBasis::Riccati {
        eprintln!(
            "{}: A is not Schur stable, so U∞ does not exist: P0 is a fraction of the LQ (Riccati) cost-to-go",
            file.display()
        );
    }
    if let Err(code) = write(out, &report.csv()) {
        return code;
    }
    if let Some(path) = surface
        && let Err(code) = write(Some(path), &report.surfaces_csv())
    {
        return code;
    }
    ExitCode::SUCCESS
}
