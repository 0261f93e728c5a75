//! The verdict of an SDP solve, in the design tool's own words.
//!
//! Why a type of its own: reports (the stability CSV, the H-infinity design report) name the
//! status of every solve, and they are built and parsed also when the solver is compiled out
//! (the `sdp` feature off), so the type cannot live in the solver's module.

use serde::Serialize;

/// The solver's verdict, as clarabel reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SolveStatus {
    /// Converged to the requested accuracy.
    Solved,
    /// Converged to reduced accuracy: a candidate only.
    AlmostSolved,
    /// Primal infeasible (possibly at reduced accuracy).
    Infeasible,
    /// Dual infeasible (the objective is unbounded below).
    Unbounded,
    /// Iteration or time limit, numerical error, stalled progress.
    Failed,
}

impl SolveStatus {
    /// Whether the returned point is worth verifying.
    pub fn has_candidate(self) -> bool {
        matches!(self, Self::Solved | Self::AlmostSolved)
    }
}
