//! `ncs analyze estimation-bound FILE [--out CSV] [--surface CSV]`: Chapter 5's bound on the
//! tolerable state-estimation error (the algorithm of the thesis's Table 5.1) for the model
//! and weights of the file's `[controller.mpc]`, over the horizons and terminal fractions of
//! its `[estimation-bound]` section (the thesis's §5.5 study when absent). Writes one CSV row
//! per `(H, P0)` (stdout without `--out`) and, with `--surface`, the `K_z` / `K_B` surfaces of
//! Figs. 5.1–5.2. See `docs/estimation-bound.md`.
//!
//! The `[estimation-bound]` table is read here and removed before the rest of the file is
//! checked as an experiment, so the command works whether or not the experiment schema knows
//! the section.

use std::path::Path;
use std::process::ExitCode;

use ncs_control::mpc::estimation_bound::{EstimationBoundConfig, TerminalBasis};
use ncs_experiment::{ConfigError, EXIT_CONFIG, Experiment};

const SECTION: &str = "estimation-bound";

/// Loads the experiment and its `[estimation-bound]` settings.
fn load(file: &Path) -> Result<(Experiment, EstimationBoundConfig), String> {
    let text = std::fs::read_to_string(file)
        .map_err(|e| format!("{}: cannot read: {e}", file.display()))?;
    let mut doc: toml::Table = match toml::from_str(&text) {
        Ok(doc) => doc,
        // Let the experiment parser report the syntax error with its position.
        Err(_) => {
            return Err(Experiment::from_toml_str(&text, file).err().map_or_else(
                || format!("{}: invalid TOML", file.display()),
                |e| e.to_string(),
            ));
        }
    };
    let Some(section) = doc.remove(SECTION) else {
        let exp = Experiment::from_toml_str(&text, file).map_err(|e| e.to_string())?;
        return Ok((exp, EstimationBoundConfig::default()));
    };
    let config: EstimationBoundConfig = section
        .try_into()
        .map_err(|e| format!("{}: [{SECTION}]: {e}", file.display()))?;
    let rest = toml::to_string(&doc)
        .map_err(|e| format!("{}: cannot re-read the file: {e}", file.display()))?;
    // Positions would point into the rewritten text, so they are dropped.
    let exp = Experiment::from_toml_str(&rest, file).map_err(|e| match e {
        ConfigError::Parse {
            file, key, message, ..
        } => ConfigError::Parse {
            file,
            key,
            message,
            line: None,
            column: None,
        }
        .to_string(),
        other => other.to_string(),
    })?;
    Ok((exp, config))
}

fn write(path: Option<&Path>, text: &str) -> Result<(), ExitCode> {
    match path {
        Some(path) => {
            if let Err(e) = std::fs::write(path, text) {
                eprintln!("ncs analyze: cannot write {}: {e}", path.display());
                return Err(ExitCode::from(73));
            }
            println!("wrote {}", path.display());
        }
        None => print!("{text}"),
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
            eprintln!("{}: [{SECTION}] with [controller.mpc]: {e}", file.display());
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
