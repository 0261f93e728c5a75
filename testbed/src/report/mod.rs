//! Run reports: `summary.json` and plots from a run directory, for runs of the virtual-time
//! testbed and of the real daemons alike.
//!
//! Evaluation never depends on what the nodes believe: tracking error is the plant's true
//! output (its ground-truth trace) minus the reference, at every tick `epoch + k h`. Delays,
//! losses and real-time figures come from the nodes' own traces and stats, each labelled with
//! where it was measured. See [`run_dir`] for the files read, [`Summary`] for what is written.
//!
//! ```no_run
//! let summary = ncs_testbed::report::build(std::path::Path::new("runs/default-1"))?;
//! println!("{}", ncs_testbed::report::text(&summary));
//! # Ok::<(), ncs_testbed::report::ReportError>(())
//! ```

mod csv;
mod error;
mod metrics;
pub mod plot;
mod run_dir;
mod run_figure;
mod stats;
mod summary;
pub mod sweep;
mod text;

use std::path::{Path, PathBuf};

pub use error::ReportError;
pub use metrics::{Distribution, ErrorIntegrals};
pub use run_dir::files;
pub use run_figure::RUN_FIGURE;
pub use summary::{
    ClockSync, Delays, Direction, Faults, NodeTiming, OutputTracking, Packets, RelayPath, RunInfo,
    SUMMARY_VERSION, Summary, TrueOneWay,
};
pub use text::text;

/// What [`build_with`] does besides the summary.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReportOptions {
    /// The run directory of the local (non-networked) baseline for the normalized IAE. When
    /// `None`, `<run>/baseline/` is used if it exists.
    pub baseline: Option<PathBuf>,
    /// Skip the plots (sweeps plot their own figure; a run's plots cost about as much as
    /// the run itself).
    pub skip_plots: bool,
}

/// Builds `summary.json` and the plots of `run_dir` (baseline from `<run>/baseline/` if it
/// exists). Returns the summary written.
pub fn build(run_dir: &Path) -> Result<Summary, ReportError> {
    build_with(run_dir, &ReportOptions::default())
}

/// [`build`] with options.
pub fn build_with(run_dir: &Path, options: &ReportOptions) -> Result<Summary, ReportError> {
    let data = run_dir::load(run_dir)?;
    let baseline_dir = match &options.baseline {
        Some(dir) => Some(dir.clone()),
        None => Some(run_dir.join(files::BASELINE_DIR)).filter(|d| d.is_dir()),
    };
    let baseline = match &baseline_dir {
        Some(dir) => {
            let base = run_dir::load(dir)?;
            Some(summary::summarize(&base, None)?.tracking)
        }
        None => None,
    };
    let mut summary = summary::summarize(&data, baseline_dir.as_deref().zip(baseline.as_deref()))?;
    if !options.skip_plots {
        let title = figure_title(&summary, run_dir);
        summary.plots = run_figure::run_figure(&data, &title).write(run_dir, RUN_FIGURE)?;
    }
    let path = run_dir.join(files::SUMMARY);
    let json = serde_json::to_string_pretty(&summary).map_err(|e| ReportError::write(&path, e))?;
    std::fs::write(&path, json + "\n").map_err(|e| ReportError::write(&path, e))?;
    Ok(summary)
}

/// Reads a `summary.json` written by [`build`].
pub fn read_summary(path: &Path) -> Result<Summary, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|source| ReportError::Read {
        file: path.to_owned(),
        source,
    })?;
    serde_json::from_str(&text)
        .map_err(|e| ReportError::malformed(path, e.line(), format!("not a summary: {e}")))
}

fn figure_title(summary: &Summary, run_dir: &Path) -> String {
    let name = summary.run.name.clone().unwrap_or_else(|| {
        run_dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    });
    let mut title = name;
    if let Some(s) = &summary.run.strategy {
        title.push_str(&format!(" — {s}"));
    }
    if let Some(seed) = summary.run.seed {
        title.push_str(&format!(", seed {seed}"));
    }
    if let Some(t) = summary.tracking.first() {
        title.push_str(&format!(
            "   (max |e| {:.3} {}, IAE {:.3} {}·s)",
            t.error.max_abs_error, t.unit, t.error.iae, t.unit
        ));
    }
    title
}
