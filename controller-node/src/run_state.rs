//! The controller's run state, as run-control commands move it (see [`crate::node`]).
//!
//! Its own module so that the per-tick record ([`crate::record`]) and the node core can both
//! name it without importing each other.

use ncs_protocol::NodeRunState;
use serde::Serialize;

/// The node's run state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunState {
    /// No `Start` yet.
    Idle,
    /// Ticking and sending.
    Running,
    /// `Hold`: computing, not sending, until `Resume`.
    Holding,
    /// `EmergencyStop`: computing, not sending, until `Resume`.
    EmergencyStopped,
    /// `Stop`: the run is over.
    Stopped,
}

impl RunState {
    /// The name for traces and logs.
    pub fn name(self) -> &'static str {
        match self {
            RunState::Idle => "idle",
            RunState::Running => "running",
            RunState::Holding => "holding",
            RunState::EmergencyStopped => "emergency-stopped",
            RunState::Stopped => "stopped",
        }
    }

    /// The state as a run-control acknowledgement reports it.
    pub fn acknowledged(self) -> NodeRunState {
        match self {
            RunState::Idle => NodeRunState::Idle,
            RunState::Running => NodeRunState::Running,
            RunState::Holding => NodeRunState::Holding,
            RunState::EmergencyStopped => NodeRunState::EmergencyStopped,
            RunState::Stopped => NodeRunState::Stopped,
        }
    }
}
