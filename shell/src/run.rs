//! How a daemon's run starts and how it ended: one vocabulary for every node, so that the
//! stats files (`ended-by`) and the launchers read the same words from each.

use ncs_protocol::time::RefTime;
use serde::Serialize;

/// When the run starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartMode {
    /// Wait for a `Start { epoch, period }` run-control packet (the normal case).
    WaitForStart,
    /// Start at this epoch without waiting (tests, or a node that joins a running loop).
    At(RefTime),
}

/// How the run ended (`ended-by` in every node's stats file).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunEnd {
    /// A `Stop` command.
    Stop,
    /// The configured duration elapsed.
    Duration,
    /// SIGINT or SIGTERM (only a daemon that installs a signal flag, the plant's, ends so).
    Signal,
    /// `Stop` arrived before `Start`.
    StoppedBeforeStart,
}
