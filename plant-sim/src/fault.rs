//! Events the plant records while it runs.
//!
//! The thesis's unstable runs end with the piston hitting its end stops: the hydraulic cylinder
//! cannot move beyond ±25 mm, so a loop that goes unstable shows up as a position clamped at a
//! limit rather than as an unbounded number. Recording each contact as a [`Fault`], with the
//! time it happened, lets evaluation count and locate instability without guessing from traces.

use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

/// Which end stop of a stroke.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum StrokeEnd {
    /// The negative end (e.g. −25 mm).
    Lower,
    /// The positive end (e.g. +25 mm).
    Upper,
}

/// Something physically noteworthy happened during a step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Fault {
    /// The piston of `axis` reached an end stop at time `at` (since the plant started) and its
    /// position was clamped. Recorded once per contact, not on every step it rests there.
    StrokeLimit {
        /// Output index of the axis (0 = X, 1 = Y for the manipulator).
        axis: usize,
        /// Which end.
        end: StrokeEnd,
        /// When the contact happened, since the plant started.
        at: TimeDelta,
    },
    /// A commanded input was NaN or infinite; the previous applied value was held instead.
    NonFiniteInput {
        /// Index of the input.
        input: usize,
        /// Start of the step that carried it.
        at: TimeDelta,
    },
}

/// Tracks whether an axis rests at an end stop, so each contact is recorded once.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct StrokeGuard {
    at_end: Option<StrokeEnd>,
}

impl StrokeGuard {
    /// Clamp `position` to `[-limit, limit]`. Returns the clamped position and the end reached,
    /// if it was reached now (not already resting there).
    pub(crate) fn clamp(&mut self, position: f64, limit: f64) -> (f64, Option<StrokeEnd>) {
        let (clamped, end) = if position >= limit {
            (limit, Some(StrokeEnd::Upper))
        } else if position <= -limit {
            (-limit, Some(StrokeEnd::Lower))
        } else {
            (position, None)
        };
        let new_contact = match end {
            Some(e) if self.at_end != Some(e) => Some(e),
            _ => None,
        };
        self.at_end = end;
        (clamped, new_contact)
    }

    /// The end stop the axis rests at, if any.
    pub(crate) fn resting_at(&self) -> Option<StrokeEnd> {
        self.at_end
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn guard_reports_each_contact_once() {
        let mut g = StrokeGuard::default();
        assert_eq!(g.clamp(10.0, 25.0), (10.0, None));
        assert_eq!(g.clamp(26.0, 25.0), (25.0, Some(StrokeEnd::Upper)));
        assert_eq!(g.clamp(30.0, 25.0), (25.0, None));
        assert_eq!(g.resting_at(), Some(StrokeEnd::Upper));
        assert_eq!(g.clamp(24.0, 25.0), (24.0, None));
        assert_eq!(g.clamp(25.5, 25.0), (25.0, Some(StrokeEnd::Upper)));
        assert_eq!(g.clamp(-25.0, 25.0), (-25.0, Some(StrokeEnd::Lower)));
    }
}
