//! A plan: the control sequence one controller tick computed.
//!
//! The controller at step `k_c` computes `u(k_c), u(k_c + 1), ...` and sends them as one packet
//! (`reference/thesis-ch3.md` §10, `thesis-ch2-4.md` §3.6). Its `computed_at` step is what makes
//! one plan newer than another; `first_step` says which step its first input vector is for
//! (normally `computed_at`). Inputs are stored flat, `m` values per step, so one allocation
//! carries the whole sequence.

use serde::{Deserialize, Serialize};

/// A control sequence as received (not yet validated).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The controller step at which the plan was computed; larger is newer.
    pub computed_at: u64,
    /// The step the first input vector is for.
    pub first_step: u64,
    /// `steps * m` input values, step by step.
    pub inputs: Vec<f64>,
    /// Inputs per step.
    pub m: usize,
}

/// Why a plan was refused. Every refusal is counted; none changes the actuator's output.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// The plan belongs to another run (a stale controller, or a misrouted packet).
    #[error("plan for run {got}, this actuator runs {expected}")]
    WrongRun {
        /// This actuator's run id.
        expected: u32,
        /// The plan's run id.
        got: u32,
    },
    /// The plan has a value that is NaN or infinite.
    #[error("plan computed at step {computed_at} has a non-finite input at index {index}")]
    NonFinite {
        /// The plan's step.
        computed_at: u64,
        /// Index into the flat inputs.
        index: usize,
    },
    /// The plan does not hold a whole, non-zero number of input vectors of this actuator's size.
    #[error("plan has {len} values with m = {m}; this actuator has {expected_m} inputs")]
    Shape {
        /// Number of values.
        len: usize,
        /// The plan's inputs per step.
        m: usize,
        /// This actuator's inputs per step.
        expected_m: usize,
    },
    /// The plan was computed further ahead than the buffer reaches (a corrupt or foreign
    /// step count; accepting it would make every genuine plan look older).
    #[error(
        "plan computed at step {computed_at} is beyond the buffer (current step {current}, capacity {capacity})"
    )]
    TooFarAhead {
        /// The plan's step.
        computed_at: u64,
        /// The actuator's current step.
        current: u64,
        /// Buffer capacity in steps.
        capacity: usize,
    },
    /// The actuator is not applying plans in its current state (idle, stopped, holding, or
    /// latched in the safe state).
    #[error("plan ignored: actuator is {state}")]
    NotAccepting {
        /// The state, for the log.
        state: &'static str,
    },
}

impl Plan {
    /// Number of steps the plan covers (`inputs.len() / m`, 0 for a malformed plan).
    pub fn steps(&self) -> usize {
        self.inputs.len().checked_div(self.m).unwrap_or(0)
    }

    /// The input vector for the `j`-th step of the plan.
    pub fn step_inputs(&self, j: usize) -> Option<&[f64]> {
        let start = j.checked_mul(self.m)?;
        self.inputs.get(start..start.checked_add(self.m)?)
    }

    /// Check the plan's shape against an actuator with `expected_m` inputs, and that every value
    /// is finite.
    pub fn validate(&self, expected_m: usize) -> Result<(), PlanError> {
        if self.m != expected_m
            || self.m == 0
            || self.inputs.is_empty()
            || !self.inputs.len().is_multiple_of(self.m)
        {
            return Err(PlanError::Shape {
                len: self.inputs.len(),
                m: self.m,
                expected_m,
            });
        }
        if let Some(index) = self.inputs.iter().position(|v| !v.is_finite()) {
            return Err(PlanError::NonFinite {
                computed_at: self.computed_at,
                index,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(inputs: Vec<f64>, m: usize) -> Plan {
        Plan {
            computed_at: 7,
            first_step: 7,
            inputs,
            m,
        }
    }

    #[test]
    fn steps_and_slices() {
        let p = plan(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2);
        assert_eq!(p.steps(), 3);
        assert_eq!(p.step_inputs(1), Some(&[3.0, 4.0][..]));
        assert_eq!(p.step_inputs(3), None);
        p.validate(2).unwrap();
    }

    #[test]
    fn malformed_plans_are_refused() {
        assert!(matches!(
            plan(vec![1.0, 2.0, 3.0], 2).validate(2),
            Err(PlanError::Shape { .. })
        ));
        assert!(matches!(
            plan(vec![], 2).validate(2),
            Err(PlanError::Shape { .. })
        ));
        assert!(matches!(
            plan(vec![1.0], 0).validate(0),
            Err(PlanError::Shape { .. })
        ));
        assert!(matches!(
            plan(vec![1.0, 2.0], 1).validate(2),
            Err(PlanError::Shape { .. })
        ));
        assert_eq!(
            plan(vec![1.0, 2.0, f64::NAN, 0.0], 2).validate(2),
            Err(PlanError::NonFinite {
                computed_at: 7,
                index: 2
            })
        );
        assert!(plan(vec![f64::NEG_INFINITY, 0.0], 2).validate(2).is_err());
        assert_eq!(plan(vec![1.0], 0).steps(), 0);
    }
}
