//! Parameter uncertainty: the plant in the loop is not the model the controller was designed on.
//!
//! The thesis's controller used the identified model while the rig drifted (oil temperature,
//! load); the paper's Table 2 designs for 5-20 % perturbations of the motor's pole and gain. Two
//! scale factors cover both in a model-independent way:
//!
//! * `gain-scale` multiplies the input gain (the ARX `b` coefficients, `B` of a state-space
//!   model, the hydraulic flow gain): `1.1` is a plant 10 % more sensitive than nominal;
//! * `pole-scale` multiplies the speed of every mode: continuous poles `s -> pole-scale · s`
//!   (state-space `A -> pole-scale · A`, the hydraulic valve bandwidth and load lag), discrete
//!   poles `p -> p^pole-scale`. Integrators stay integrators. `1.1` is a plant 10 % faster.
//!
//! The paper's *time-varying* perturbation `ΔA(t) = G F(t) E_a`, `ΔB(t) = G F(t) E_b` is the
//! optional sub-table `[plant.uncertainty.norm-bounded]` ([`crate::norm_bounded`]), for the
//! continuous linear models only. With both, `A(t) = pole-scale · A + ΔA(t)` and
//! `B(t) = gain-scale · B + ΔB(t)`.

use serde::{Deserialize, Serialize};

use crate::error::{ModelError, positive};
use crate::norm_bounded::NormBoundedConfig;

/// The `[plant.uncertainty]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Uncertainty {
    /// Factor on the input gain (> 0).
    #[serde(default = "default_scale")]
    pub gain_scale: f64,
    /// Factor on the speed of every mode (> 0).
    #[serde(default = "default_scale")]
    pub pole_scale: f64,
    /// The time-varying `G F(t) [E_a E_b]` (continuous linear models only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub norm_bounded: Option<NormBoundedConfig>,
}

fn default_scale() -> f64 {
    1.0
}

impl Default for Uncertainty {
    fn default() -> Self {
        Uncertainty {
            gain_scale: default_scale(),
            pole_scale: default_scale(),
            norm_bounded: None,
        }
    }
}

impl Uncertainty {
    /// No uncertainty: the nominal model.
    pub const NOMINAL: Uncertainty = Uncertainty {
        gain_scale: 1.0,
        pole_scale: 1.0,
        norm_bounded: None,
    };

    /// Check both factors are positive and finite.
    pub fn check(&self) -> Result<(), ModelError> {
        positive("gain-scale", self.gain_scale)?;
        positive("pole-scale", self.pole_scale)?;
        Ok(())
    }
}
