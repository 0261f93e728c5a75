//! The paper's two-body flexible satellite (Example 3).
//!
//! Two rigid bodies with inertias `J1`, `J2` joined by a flexible link of stiffness `k` and
//! damping `f`; the actuator torque acts on body 1 and the sensor measures body 2's angle
//! (non-collocated, hence the difficulty):
//!
//! ```text
//! J1 θ1'' = −k (θ1 − θ2) − f (θ1' − θ2') + u
//! J2 θ2'' =  k (θ1 − θ2) + f (θ1' − θ2')
//! x = [θ1, θ2, θ1', θ2'],  y = θ2
//! ```
//!
//! With the paper's `J1 = J2 = 1, k = 0.09, f = 0.04` this is exactly its `A_p`, `B_p = e3`,
//! `C_p = e2ᵀ`. Units are the paper's (normalised torque, rad). Continuous-time, integrated
//! exactly over each step.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, non_negative, positive};
use crate::plant::Signal;
use crate::state_space::{LinearPlant, StateSpaceModel, TimeDomain};
use crate::uncertainty::Uncertainty;

/// The `[plant.model]` table for `kind = "satellite"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SatelliteConfig {
    /// Inertia of the actuated body.
    #[serde(default = "one")]
    pub inertia_1: f64,
    /// Inertia of the measured body.
    #[serde(default = "one")]
    pub inertia_2: f64,
    /// Link stiffness `k`.
    #[serde(default = "default_spring")]
    pub spring: f64,
    /// Link damping `f`.
    #[serde(default = "default_damping")]
    pub damping: f64,
    /// Initial `[θ1, θ2, θ1', θ2']`.
    #[serde(default)]
    pub initial_state: [f64; 4],
}

fn one() -> f64 {
    1.0
}
fn default_spring() -> f64 {
    0.09
}
fn default_damping() -> f64 {
    0.04
}

impl Default for SatelliteConfig {
    fn default() -> Self {
        SatelliteConfig {
            inertia_1: one(),
            inertia_2: one(),
            spring: default_spring(),
            damping: default_damping(),
            initial_state: [0.0; 4],
        }
    }
}

impl SatelliteConfig {
    /// The continuous model.
    pub fn model(&self) -> Result<StateSpaceModel, ModelError> {
        let j1 = positive("inertia-1", self.inertia_1)?;
        let j2 = positive("inertia-2", self.inertia_2)?;
        let k = non_negative("spring", self.spring)?;
        let f = non_negative("damping", self.damping)?;
        #[rustfmt::skip]
        let a = DMatrix::from_row_slice(4, 4, &[
            0.0,     0.0,     1.0,     0.0,
            0.0,     0.0,     0.0,     1.0,
            -k / j1, k / j1,  -f / j1, f / j1,
            k / j2,  -k / j2, f / j2,  -f / j2,
        ]);
        Ok(StateSpaceModel::new(
            a,
            DMatrix::from_row_slice(4, 1, &[0.0, 0.0, 1.0 / j1, 0.0]),
            DMatrix::from_row_slice(1, 4, &[0.0, 1.0, 0.0, 0.0]),
            None,
            TimeDomain::Continuous,
        )?)
    }

    /// The plant, with uncertainty applied.
    pub fn build(&self, u: &Uncertainty) -> Result<LinearPlant, ModelError> {
        let mut plant = LinearPlant::uncertain(self.model()?, u)?.with_signals(
            vec![Signal::new("torque", "")],
            vec![Signal::new("theta-2", "rad")],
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

    #[test]
    fn default_matrix_is_the_papers() {
        let m = SatelliteConfig::default().model().unwrap();
        #[rustfmt::skip]
        let expected = [
            0.0, 0.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            -0.09, 0.09, -0.04, 0.04,
            0.09, -0.09, 0.04, -0.04,
        ];
        assert_eq!(m.a, DMatrix::from_row_slice(4, 4, &expected));
    }

    #[test]
    fn torque_accelerates_the_pair_and_momentum_is_conserved() {
        let mut plant = SatelliteConfig::default()
            .build(&Uncertainty::NOMINAL)
            .unwrap();
        let mut faults = Vec::new();
        // 1 s of unit torque, then free motion for 20 s.
        plant
            .step(TimeDelta::from_secs_f64(1.0), &[1.0], &mut faults)
            .unwrap();
        for _ in 0..2000 {
            plant
                .step(TimeDelta::from_millis(10), &[0.0], &mut faults)
                .unwrap();
        }
        let x = plant.state();
        // Angular momentum J1 θ1' + J2 θ2' equals the impulse, 1 N·m·s.
        assert!((x[2] + x[3] - 1.0).abs() < 1e-10, "{x:?}");
        // θ1'' + θ2'' = u, so θ1 + θ2 = 1/2 at t = 1 s and grows at 1 rad/s afterwards.
        let t: f64 = 21.0;
        let centre = 0.5 * (0.5 + (t - 1.0));
        assert!(((x[0] + x[1]) / 2.0 - centre).abs() < 1e-9);
    }
}
