//! The paper's Quanser DC motor (Example 1): `θ/V = 36.96 / (s (s + 24.15))`.
//!
//! State `x = [θ, θ']` (rad, rad/s), input the armature voltage `V`, output the load angle
//! `θ` in rad:
//!
//! ```text
//! A = [0 1; 0 −24.15]   B = [0; 36.96]   C = [1 0]   D = 0
//! ```
//!
//! Continuous-time and integrated exactly (zero-order hold) over each step. The paper's
//! uncertainty (Table 2: 5-20 % on the pole and the gain) maps to `pole-scale` and
//! `gain-scale` of [`crate::Uncertainty`]; its disturbance `w = 0.1 sin 5t` with
//! `B_w = B` is an input disturbance (for `B_w = [0 b_w]ᵀ` scale the amplitude by `b_w/36.96`).
//!
//! Unit step response (derived by partial fractions, tested below):
//! `θ(t) = (b0/a0) (t − (1 − e^{−a0 t}) / a0)`.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, finite, positive};
use crate::plant::Signal;
use crate::state_space::{LinearPlant, StateSpaceModel, TimeDomain};
use crate::uncertainty::Uncertainty;

/// The `[plant.model]` table for `kind = "dc-motor"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct DcMotorConfig {
    /// `a0` in `b0 / (s (s + a0))`, 1/s.
    #[serde(default = "default_pole")]
    pub pole: f64,
    /// `b0`, rad/(V s²).
    #[serde(default = "default_gain")]
    pub gain: f64,
    /// Initial `[θ, θ']`.
    #[serde(default)]
    pub initial_state: [f64; 2],
}

fn default_pole() -> f64 {
    24.15
}
fn default_gain() -> f64 {
    36.96
}

impl Default for DcMotorConfig {
    fn default() -> Self {
        DcMotorConfig {
            pole: default_pole(),
            gain: default_gain(),
            initial_state: [0.0; 2],
        }
    }
}

impl DcMotorConfig {
    /// The continuous model `(A, B, C, D)`.
    pub fn model(&self) -> Result<StateSpaceModel, ModelError> {
        let a0 = positive("pole", self.pole)?;
        let b0 = finite("gain", self.gain)?;
        Ok(StateSpaceModel::new(
            DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, -a0]),
            DMatrix::from_row_slice(2, 1, &[0.0, b0]),
            DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
            None,
            TimeDomain::Continuous,
        )?)
    }

    /// The plant, with uncertainty applied.
    pub fn build(&self, u: &Uncertainty) -> Result<LinearPlant, ModelError> {
        let mut plant = LinearPlant::new(self.model()?.with_uncertainty(u)?).with_signals(
            vec![Signal::new("voltage", "V")],
            vec![Signal::new("angle", "rad")],
        )?;
        plant.set_state(&self.initial_state)?;
        Ok(plant)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::Plant;
    use ncs_protocol::time::TimeDelta;

    fn analytic_step(t: f64) -> (f64, f64) {
        let (a0, b0) = (24.15, 36.96);
        let theta = b0 / a0 * (t - (1.0 - (-a0 * t).exp()) / a0);
        let omega = b0 / a0 * (1.0 - (-a0 * t).exp());
        (theta, omega)
    }

    #[test]
    fn unit_step_response_matches_the_closed_form() {
        let mut plant = DcMotorConfig::default()
            .build(&Uncertainty::NOMINAL)
            .unwrap();
        let mut faults = Vec::new();
        let h = TimeDelta::from_millis(15); // the paper's period
        for k in 1..=200 {
            plant.step(h, &[1.0], &mut faults).unwrap();
            let (theta, omega) = analytic_step(k as f64 * 0.015);
            assert!(
                (plant.outputs()[0] - theta).abs() < 1e-11 * (1.0 + theta),
                "k = {k}: {} vs {theta}",
                plant.outputs()[0]
            );
            assert!((plant.state()[1] - omega).abs() < 1e-11 * (1.0 + omega));
        }
        // Final velocity b0/a0 rad/s per volt.
        assert!((plant.state()[1] - 36.96 / 24.15).abs() < 1e-9);
    }

    #[test]
    fn step_length_does_not_change_the_trajectory() {
        let mut coarse = DcMotorConfig::default()
            .build(&Uncertainty::NOMINAL)
            .unwrap();
        let mut fine = coarse.clone();
        let mut faults = Vec::new();
        coarse
            .step(TimeDelta::from_millis(300), &[2.0], &mut faults)
            .unwrap();
        for _ in 0..300 {
            fine.step(TimeDelta::from_millis(1), &[2.0], &mut faults)
                .unwrap();
        }
        assert!((coarse.outputs()[0] - fine.outputs()[0]).abs() < 1e-12);
        assert!((coarse.outputs()[0] - 2.0 * analytic_step(0.3).0).abs() < 1e-12);
    }

    #[test]
    fn twenty_percent_uncertainty_moves_pole_and_gain() {
        let u = Uncertainty {
            gain_scale: 1.2,
            pole_scale: 0.8,
        };
        let m = DcMotorConfig::default()
            .model()
            .unwrap()
            .with_uncertainty(&u)
            .unwrap();
        assert!((m.a[(1, 1)] + 0.8 * 24.15).abs() < 1e-12);
        assert!((m.b[(1, 0)] - 1.2 * 36.96).abs() < 1e-12);
    }
}
