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
//! uncertainty comes in two forms:
//! * constant: 5-20 % on the pole and the gain, `pole-scale` and `gain-scale` of
//!   [`crate::Uncertainty`];
//! * time-varying, as the paper simulates it (paper §4, Example 1, Table 2 data):
//!   `[plant.uncertainty.norm-bounded]` ([`crate::norm_bounded`]) with `G = [0 0; 0 1.9]`,
//!   `E_a = [0 0; 0 0.65 i]`, `E_b = [0; i]` and `F(t) = [0 0; 0 0.98 cos t]`, i.e.
//!   `ΔA = [0 0; 0 1.2103 i cos t]`, `ΔB = [0; 1.862 i cos t]`. The model is then integrated by
//!   RK4.
//!
//! Its disturbance `w = 0.1 sin 5t` through `B_w = [0 b_w]ᵀ` is an input disturbance of
//! amplitude `0.1 b_w / 36.96` (`B_w = B` gives 0.1). It enters through the nominal `B`, also
//! under the time-varying perturbation, as in the paper.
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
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
        let mut plant = LinearPlant::uncertain(self.model()?, u)?.with_signals(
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

    /// The paper's Table 2 perturbation at level `i` (5 i %).
    fn paper_perturbation(i: f64) -> crate::NormBoundedConfig {
        toml::from_str(&format!(
            "g = [[0.0, 0.0], [0.0, 1.9]]\ne-a = [[0.0, 0.0], [0.0, {}]]\n\
             e-b = [[0.0], [{i}]]\nf = [[0.0, 0.0], [0.0, 0.98]]\n",
            0.65 * i
        ))
        .unwrap()
    }

    /// An independent fine-step RK4 of the perturbed motor, written out by hand:
    /// `θ'' = −(a0 − 1.2103 i c(t)) θ' + (b0 + 1.862 i c(t)) u + b0 d`, `c(t) = cos t`,
    /// with `u(t)` the commanded input and `d(t)` the input disturbance.
    fn reference_motor(
        i: f64,
        t_end: f64,
        dt: f64,
        u: impl Fn(f64) -> f64,
        d: impl Fn(f64) -> f64,
    ) -> (f64, f64) {
        let (a0, b0) = (24.15, 36.96);
        let (da, db) = (1.9 * 0.98 * 0.65 * i, 1.9 * 0.98 * i);
        // Inputs are held over 1 ms, as the plant sees them.
        let held = |f: &dyn Fn(f64) -> f64, t: f64| f((t * 1000.0 + 1e-9).floor() / 1000.0);
        let rhs = |t: f64, th: f64, om: f64, ut: f64, dt_: f64| {
            let c = t.cos();
            let _ = th;
            (om, (-a0 + da * c) * om + (b0 + db * c) * ut + b0 * dt_)
        };
        let steps = (t_end / dt).round() as usize;
        let (mut th, mut om) = (0.0, 0.0);
        for k in 0..steps {
            let t = k as f64 * dt;
            let (ut, dt_) = (held(&u, t), held(&d, t));
            let (k1a, k1b) = rhs(t, th, om, ut, dt_);
            let (k2a, k2b) = rhs(
                t + dt / 2.0,
                th + k1a * dt / 2.0,
                om + k1b * dt / 2.0,
                ut,
                dt_,
            );
            let (k3a, k3b) = rhs(
                t + dt / 2.0,
                th + k2a * dt / 2.0,
                om + k2b * dt / 2.0,
                ut,
                dt_,
            );
            let (k4a, k4b) = rhs(t + dt, th + k3a * dt, om + k3b * dt, ut, dt_);
            th += (k1a + 2.0 * k2a + 2.0 * k3a + k4a) * dt / 6.0;
            om += (k1b + 2.0 * k2b + 2.0 * k3b + k4b) * dt / 6.0;
        }
        (th, om)
    }

    #[test]
    fn time_varying_perturbation_matches_an_independent_integration() {
        use crate::{PlantConfig, SimulatedPlant};
        // 20 % (i = 4), a 2 Hz input, w = 0.1 sin 5t through B_w = B, for 3 s at the
        // testbed's 1 ms steps, against a hand-written RK4 at 0.05 ms.
        let i = 4.0;
        let config = PlantConfig {
            model: crate::ModelConfig::DcMotor(DcMotorConfig::default()),
            uncertainty: Uncertainty {
                norm_bounded: Some(paper_perturbation(i)),
                ..Uncertainty::NOMINAL
            },
            measurement: Default::default(),
            disturbances: vec![crate::Disturbance::Sine(crate::SineDisturbance {
                input: 0,
                amplitude: 0.1,
                angular_frequency: 5.0,
                phase: 0.0,
                offset: 0.0,
                start_s: 0.0,
            })],
        };
        let mut plant = SimulatedPlant::new(&config, 1).unwrap();
        let u = |t: f64| 0.5 * (2.0 * std::f64::consts::TAU * t).sin();
        let d = |t: f64| 0.1 * (5.0 * t).sin();
        let h = TimeDelta::from_millis(1);
        for k in 0..3000 {
            plant.step(h, &[u(k as f64 * 1e-3)]).unwrap();
        }
        let (theta, omega) = reference_motor(i, 3.0, 5e-5, u, d);
        let state = plant.model().state();
        assert!((state[0] - theta).abs() < 1e-8, "{} vs {theta}", state[0]);
        assert!((state[1] - omega).abs() < 1e-7, "{} vs {omega}", state[1]);
        // The perturbation is not negligible: the nominal motor ends elsewhere, and so does a
        // motor whose disturbance is perturbed too (the disturbance counted as commanded).
        let (nominal, _) = reference_motor(0.0, 3.0, 5e-5, u, d);
        assert!((theta - nominal).abs() > 1e-3, "{theta} vs {nominal}");
        let (all_perturbed, _) = reference_motor(i, 3.0, 5e-5, |t| u(t) + d(t), |_| 0.0);
        assert!(
            (theta - all_perturbed).abs() > 1e-5,
            "{theta} vs {all_perturbed}"
        );
    }

    #[test]
    fn zero_perturbation_reproduces_the_exact_hold() {
        let mut exact = DcMotorConfig::default()
            .build(&Uncertainty::NOMINAL)
            .unwrap();
        let mut integrated = DcMotorConfig::default()
            .build(&Uncertainty {
                norm_bounded: Some(paper_perturbation(0.0)),
                ..Uncertainty::NOMINAL
            })
            .unwrap();
        assert!(integrated.perturbation().is_some());
        let mut faults = Vec::new();
        for k in 0..500 {
            let u = [(k as f64 * 0.01).cos()];
            exact
                .step(TimeDelta::from_millis(1), &u, &mut faults)
                .unwrap();
            integrated
                .step(TimeDelta::from_millis(1), &u, &mut faults)
                .unwrap();
        }
        for s in 0..2 {
            assert!(
                (exact.state()[s] - integrated.state()[s]).abs() < 1e-10,
                "{:?} vs {:?}",
                exact.state(),
                integrated.state()
            );
        }
    }

    #[test]
    fn twenty_percent_uncertainty_moves_pole_and_gain() {
        let u = Uncertainty {
            gain_scale: 1.2,
            pole_scale: 0.8,
            ..Uncertainty::NOMINAL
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
