//! The [`Plant`] trait: what every model offers to the simulator and the virtual DAQ.
//!
//! A plant is a sans-IO core in the same sense as the nodes: it never reads a clock. The
//! caller says how much time passes (`dt`) and which inputs were applied during it, and the
//! plant advances. This is what lets the same model run in lock-step inside the virtual-time
//! testbed and behind the real-time DAQ daemon.
//!
//! Input semantics, shared by all models: the inputs passed to [`Plant::step`] are held
//! constant over the half-open interval `[t, t + dt)` (a zero-order hold, which is what a DAC
//! or a current amplifier does between writes). Models with an internal sample grid (the ARX
//! models, discrete state space, the hydraulic model's 1 kHz integrator) sample the input at
//! their grid instants and change their outputs only at those instants; continuous linear
//! models are integrated exactly over any `dt`.

use core::fmt;

use ncs_protocol::time::TimeDelta;

use crate::discretise::DiscretisationError;
use crate::fault::Fault;

/// Name, unit and physical range of one input or output.
#[derive(Clone, Debug, PartialEq)]
pub struct Signal {
    /// Short name, e.g. `"x-current"`.
    pub name: String,
    /// Unit, e.g. `"mA"` or `"mm"`.
    pub unit: String,
    /// Physical range `(min, max)`. For inputs the model saturates to it; for outputs it is
    /// informative (the stroke, say).
    pub range: Option<(f64, f64)>,
}

impl Signal {
    /// A signal without a physical range.
    pub fn new(name: impl Into<String>, unit: impl Into<String>) -> Self {
        Signal {
            name: name.into(),
            unit: unit.into(),
            range: None,
        }
    }

    /// A signal limited to `[-limit, limit]`.
    pub fn symmetric(name: impl Into<String>, unit: impl Into<String>, limit: f64) -> Self {
        Signal {
            name: name.into(),
            unit: unit.into(),
            range: Some((-limit, limit)),
        }
    }

    /// Clamp `value` to the range, if any (saturation).
    pub fn clamp(&self, value: f64) -> f64 {
        match self.range {
            Some((lo, hi)) => value.clamp(lo, hi),
            None => value,
        }
    }
}

/// Why a step was refused. The plant's state is unchanged when a step fails.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum StepError {
    /// The number of inputs does not match the model.
    #[error("expected {expected} inputs, got {got}")]
    InputCount {
        /// What the model takes.
        expected: usize,
        /// What was passed.
        got: usize,
    },
    /// An input is NaN or infinite.
    #[error("input {index} is not finite")]
    NonFiniteInput {
        /// Index of the offending input.
        index: usize,
    },
    /// Time cannot run backwards.
    #[error("negative step {dt:?}")]
    NegativeStep {
        /// The step that was passed.
        dt: TimeDelta,
    },
    /// The exact discretisation for this step length could not be computed.
    #[error("discretisation failed: {0}")]
    Discretisation(#[from] DiscretisationError),
}

/// A plant model stepped in explicit time.
///
/// Drive it like this (the simulator and the testbed do exactly this):
///
/// ```
/// use ncs_protocol::time::TimeDelta;
/// use plant_sim::{Plant, ThesisArx, ArxVariant};
///
/// let mut plant = ThesisArx::new(ArxVariant::Integrating);
/// let mut faults = Vec::new();
/// for _ in 0..100 {
///     // 1 kHz steps; the ARX model itself advances every 10 ms.
///     plant.step(TimeDelta::from_millis(1), &[5.0, 0.0], &mut faults).unwrap();
/// }
/// assert!(plant.outputs()[0] > 0.0); // 5 mA into X moves the piston out
/// ```
pub trait Plant: fmt::Debug + Send {
    /// The inputs, in the order [`Plant::step`] takes them.
    fn input_signals(&self) -> &[Signal];

    /// The outputs, in the order [`Plant::outputs`] returns them.
    fn output_signals(&self) -> &[Signal];

    /// Number of inputs.
    fn n_inputs(&self) -> usize {
        self.input_signals().len()
    }

    /// Number of outputs.
    fn n_outputs(&self) -> usize {
        self.output_signals().len()
    }

    /// Advance by `dt` with `inputs` held over `[now, now + dt)`. Events such as the piston
    /// reaching an end stop are appended to `faults`. On error nothing changes.
    fn step(
        &mut self,
        dt: TimeDelta,
        inputs: &[f64],
        faults: &mut Vec<Fault>,
    ) -> Result<(), StepError>;

    /// [`Plant::step`] with `inputs` split: `disturbance` is the part of `inputs` (already
    /// included in them) that input disturbances added. Only a model with time-varying
    /// uncertainty on its input gain uses the split: the paper's `(B + ΔB) u + B_w w` perturbs
    /// the commanded input, not the disturbance ([`crate::norm_bounded`]). The default ignores
    /// it.
    fn step_disturbed(
        &mut self,
        dt: TimeDelta,
        inputs: &[f64],
        disturbance: &[f64],
        faults: &mut Vec<Fault>,
    ) -> Result<(), StepError> {
        let _ = disturbance;
        self.step(dt, inputs, faults)
    }

    /// The true (noise-free) outputs at the current time.
    fn outputs(&self) -> &[f64];

    /// The internal state; its layout is documented by each model.
    fn state(&self) -> &[f64];

    /// Time since the model was created.
    fn elapsed(&self) -> TimeDelta;

    /// The model's own grid, if it has one: its outputs change only at multiples of this, so
    /// a simulator gains nothing by stepping faster. `None` for models integrated exactly over
    /// any step (continuous linear models).
    fn sample_period(&self) -> Option<TimeDelta>;
}

/// Check an input vector against a model's input count and for finiteness.
pub(crate) fn check_inputs(
    expected: usize,
    dt: TimeDelta,
    inputs: &[f64],
) -> Result<(), StepError> {
    if inputs.len() != expected {
        return Err(StepError::InputCount {
            expected,
            got: inputs.len(),
        });
    }
    if let Some(index) = inputs.iter().position(|v| !v.is_finite()) {
        return Err(StepError::NonFiniteInput { index });
    }
    if dt < TimeDelta::ZERO {
        return Err(StepError::NegativeStep { dt });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamp_saturates_only_with_a_range() {
        let limited = Signal::symmetric("i", "mA", 42.0);
        assert_eq!(limited.clamp(50.0), 42.0);
        assert_eq!(limited.clamp(-50.0), -42.0);
        assert_eq!(limited.clamp(3.0), 3.0);
        assert_eq!(Signal::new("v", "V").clamp(1e9), 1e9);
    }

    #[test]
    fn check_inputs_reports_each_problem() {
        let dt = TimeDelta::from_millis(1);
        assert_eq!(
            check_inputs(2, dt, &[1.0]),
            Err(StepError::InputCount {
                expected: 2,
                got: 1
            })
        );
        assert_eq!(
            check_inputs(2, dt, &[1.0, f64::NAN]),
            Err(StepError::NonFiniteInput { index: 1 })
        );
        assert!(matches!(
            check_inputs(1, TimeDelta::from_millis(-1), &[0.0]),
            Err(StepError::NegativeStep { .. })
        ));
        assert_eq!(check_inputs(1, dt, &[0.0]), Ok(()));
    }
}
