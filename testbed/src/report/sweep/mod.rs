//! Sweeps: a grid of `--set`-style variations of one experiment, several seeds each, run in
//! parallel, summarised in one CSV row per run and one figure of a metric against a
//! parameter. The description ([`plan`]) and the results ([`results`]) are plain data; the
//! engine that makes a run is passed to [`execute::execute`] as a function. A sweep too big
//! for one machine runs as shards ([`shard`]) whose partial results [`merge`] puts together.

pub mod execute;
pub mod merge;
pub mod plan;
pub mod results;
pub mod shard;

pub use execute::{
    ExecuteOptions, Progress, RUN_MARKER, RunOutcome, Runner, execute, this_program,
};
pub use merge::{
    MergeError, Merged, Partial, merge, partial_file_name, read_partial, write_partial,
};
pub use plan::{Expansion, GridAxis, Plan, RunSpec, Seeds, SweepSpec};
pub use results::{
    RunFigures, RunRow, SweepFigure, axis_label, csv, csv_of_rows, lines, lines_of_rows,
    metric_names, metrics, plot, readable, rows, write_csv, write_csv_of_rows,
};
pub use shard::{PROGRAM_VERSION, Shard, ShardError, shards, sweep_identity};

/// File name of the sweep's CSV.
pub const SWEEP_CSV: &str = "sweep.csv";
/// File stem of the sweep's figure.
pub const SWEEP_FIGURE: &str = "sweep-figure";
