//! Sweeps: a grid of `--set`-style variations of one experiment, several seeds each, run in
//! parallel, summarised in one CSV row per run and one figure of a metric against a
//! parameter. The description ([`plan`]) and the results ([`results`]) are plain data; the
//! engine that makes a run is passed to [`execute::execute`] as a function.

pub mod execute;
pub mod plan;
pub mod results;

pub use execute::{ExecuteOptions, Progress, RunOutcome, Runner, execute};
pub use plan::{Expansion, GridAxis, Plan, RunSpec, Seeds, SweepSpec};
pub use results::{axis_label, csv, lines, metrics, plot, write_csv};

/// File name of the sweep's CSV.
pub const SWEEP_CSV: &str = "sweep.csv";
/// File stem of the sweep's figure.
pub const SWEEP_FIGURE: &str = "sweep-figure";
