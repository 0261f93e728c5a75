//! Minimum-effort estimator of the missing outputs (thesis §3.1.2, (3.2)–(3.7)).
//!
//! Sensor packets arrive late, out of order or never. Before the predictor can run at tick `k`
//! it needs `y(k)`, `y(k−1)`, … so the outputs after the newest measured sample `k_new` are
//! filled in by running the model forward from the measured history with the inputs the
//! controller already knows. Measurements replace estimates as soon as they arrive (the
//! histories are indexed by sample, so a late packet simply fills its own slot), and all
//! estimates after `k_new` are recomputed every tick.
//!
//! The correction `ε = y(k_new) − ŷ₁(k_new)` (one-step prediction error of the newest
//! measurement) enters in one of three ways, see [`EstimatorMode`].

use serde::{Deserialize, Serialize};

use crate::carima::Carima;
use crate::ring::{IndexedRing, SlotState};

/// How the correction `ε` enters the estimates ((3.3)–(3.7) allow more than one reading).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorMode {
    /// The model chain runs uncorrected from the measured history; each stored estimate is
    /// `chain + ε` (a constant bias correction). The default, this project's choice: a constant `ε`
    /// fed back through `1/Ã` (which contains an integrator) grows with the horizon.
    #[default]
    Bias,
    /// The literal reading of (3.7): the corrected estimates are fed back into the chain.
    Recursive,
    /// No correction (ablation).
    None,
}

/// Estimator settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct EstimatorConfig {
    /// How `ε` enters.
    #[serde(default)]
    pub mode: EstimatorMode,
    /// Largest number of missing samples filled in; beyond it the sensor link counts as failed.
    #[serde(default = "default_tau_max")]
    pub tau_max: usize,
}

fn default_tau_max() -> usize {
    50
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            mode: EstimatorMode::default(),
            tau_max: default_tau_max(),
        }
    }
}

/// Why the estimator refused to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum EstimatorError {
    /// More samples are missing than `tau_max`: the sensor link is treated as failed.
    #[error("{missing} samples missing, more than the limit of {limit}")]
    TooManyMissing {
        /// Samples that would have to be estimated.
        missing: i64,
        /// The configured `tau_max`.
        limit: usize,
    },
    /// The newest measurement is after the tick (the caller's bookkeeping is wrong).
    #[error("newest measurement {k_new} is after tick {k}")]
    MeasurementAfterTick {
        /// The newest measured index.
        k_new: i64,
        /// The tick.
        k: i64,
    },
}

/// The estimator's working memory, sized once for the model and `tau_max`.
#[derive(Clone, Debug)]
pub struct Estimator {
    config: EstimatorConfig,
    y_window: Vec<f64>,
    du_window: Vec<f64>,
    epsilon: Vec<f64>,
    scratch: Vec<f64>,
    stored: Vec<f64>,
}

impl Estimator {
    /// An estimator for models with up to `na` A-coefficients and `nb` B-degree, for `p`
    /// outputs and `m` inputs.
    pub fn new(model: &Carima, config: EstimatorConfig) -> Self {
        let (p, m) = (model.outputs(), model.inputs());
        let tau = config.tau_max;
        Self {
            y_window: vec![0.0; (model.na() + 2 + tau) * p],
            du_window: vec![0.0; (model.nb() + 2 + tau) * m],
            epsilon: vec![0.0; p],
            scratch: vec![0.0; p],
            stored: vec![0.0; p],
            config,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &EstimatorConfig {
        &self.config
    }

    /// `ε(k_new)` of the last call.
    pub fn epsilon(&self) -> &[f64] {
        &self.epsilon
    }

    /// Fills `y[k_new+1 ..= k]` with estimates and returns `τ = k − k_new`.
    ///
    /// `k_new` is the newest measured index (−1 when nothing has been measured: the plant is
    /// taken to be at rest before the run). `u` holds the inputs up to `k−1`. The model must be
    /// the one this estimator was sized for (same `p`, `m`, degrees not larger).
    pub fn fill(
        &mut self,
        model: &Carima,
        y: &mut IndexedRing,
        u: &IndexedRing,
        k_new: i64,
        k: i64,
    ) -> Result<usize, EstimatorError> {
        if k_new > k {
            return Err(EstimatorError::MeasurementAfterTick { k_new, k });
        }
        let tau = k - k_new;
        if tau > self.config.tau_max as i64 {
            return Err(EstimatorError::TooManyMissing {
                missing: tau,
                limit: self.config.tau_max,
            });
        }
        let tau = tau as usize;
        let (p, m, na, nb) = (model.outputs(), model.inputs(), model.na(), model.nb());
        // y window: index i <-> y(k_new − na − 1 + i); the first na+1 entries are history.
        for i in 0..=na {
            let t = k_new - (na as i64) - 1 + i as i64;
            y.copy_to(t, &mut self.y_window[i * p..(i + 1) * p]);
        }
        // Δu window: index i <-> Δu(k_new − 1 − nb + i), up to Δu(k − 1).
        for i in 0..=(nb + tau) {
            let t = k_new - 1 - nb as i64 + i as i64;
            let (cur, prev) = (u.get(t), u.get(t - 1));
            for c in 0..m {
                self.du_window[i * m + c] = cur[c] - prev[c];
            }
        }
        // ε = y(k_new) − ŷ₁(k_new), the uncorrected one-step prediction (thesis
        // (3.2); measuring against the uncorrected prediction is this project's reading).
        model.incremental_step(
            &self.y_window[..(na + 1) * p],
            &self.du_window[..(nb + 1) * m],
            &mut self.scratch,
        );
        let measured = y.get(k_new);
        for r in 0..p {
            self.epsilon[r] = measured[r] - self.scratch[r];
        }
        self.y_window[(na + 1) * p..(na + 2) * p].copy_from_slice(measured);
        let correct = !matches!(self.config.mode, EstimatorMode::None);
        for i in 1..=tau {
            let y_end = (na + 1 + i) * p;
            let du_end = (nb + 1 + i) * m;
            model.incremental_step(
                &self.y_window[..y_end],
                &self.du_window[..du_end],
                &mut self.scratch,
            );
            for r in 0..p {
                self.stored[r] = self.scratch[r] + if correct { self.epsilon[r] } else { 0.0 };
            }
            let fed_back = if matches!(self.config.mode, EstimatorMode::Recursive) {
                &self.stored
            } else {
                &self.scratch
            };
            self.y_window[y_end..y_end + p].copy_from_slice(fed_back);
            y.set(k_new + i as i64, &self.stored, SlotState::Estimated);
        }
        Ok(tau)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::carima::Simulator;

    /// E1 data: inputs on both axes, outputs from `plant`, y measured up to 16, u up to 19.
    fn e1_histories(plant: Carima) -> (IndexedRing, IndexedRing, Vec<Vec<f64>>) {
        let mut sim = Simulator::new(plant);
        let mut y = IndexedRing::new(2, 64);
        let mut u = IndexedRing::new(2, 64);
        let mut truth = vec![sim.output().to_vec()];
        for t in 0..20 {
            let ut = [0.1 * (0.3 * t as f64).sin(), 0.1 * (0.2 * t as f64).cos()];
            u.set(t, &ut, SlotState::Measured);
            truth.push(sim.advance(&ut).to_vec());
        }
        for (t, yt) in truth.iter().enumerate().take(17) {
            y.set(t as i64, yt, SlotState::Measured);
        }
        (y, u, truth)
    }

    fn assert_vec(got: &[f64], want: &[f64], tol: f64, what: &str) {
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() <= tol, "{what}: got {got:?}, want {want:?}");
        }
    }

    #[test]
    fn e1_vector_all_modes() {
        let nominal = Carima::manipulator_nominal();
        let cases = [
            (
                EstimatorMode::Bias,
                [
                    [0.0255394950, 0.0108914152],
                    [0.0211746052, 0.0039976232],
                    [0.0168017801, -0.0025605986],
                ],
            ),
            (
                EstimatorMode::Recursive,
                [
                    [0.0255394950, 0.0108914152],
                    [0.0208908646, 0.0035506729],
                    [0.0160292632, -0.0038033221],
                ],
            ),
            (
                EstimatorMode::None,
                [
                    [0.0256502446, 0.0110594417],
                    [0.0212853548, 0.0041656497],
                    [0.0169125298, -0.0023925722],
                ],
            ),
        ];
        for (mode, want) in cases {
            let (mut y, u, truth) = e1_histories(Carima::manipulator_integrating());
            assert_vec(
                &truth[17],
                &[0.0255105705, 0.0108871159],
                1e-9,
                "true y(17)",
            );
            assert_vec(
                &truth[19],
                &[0.0157374920, -0.0038206716],
                1e-9,
                "true y(19)",
            );
            let mut est = Estimator::new(&nominal, EstimatorConfig { mode, tau_max: 50 });
            let tau = est.fill(&nominal, &mut y, &u, 16, 19).unwrap();
            assert_eq!(tau, 3);
            assert_vec(
                est.epsilon(),
                &[-1.107496e-4, -1.680264e-4],
                1e-9,
                "epsilon",
            );
            for (i, w) in want.iter().enumerate() {
                let t = 17 + i as i64;
                assert_eq!(y.state(t), SlotState::Estimated);
                assert_vec(y.get(t), w, 2e-10, &format!("{mode:?} y({t})"));
            }
        }
    }

    #[test]
    fn exact_model_gives_exact_estimates_and_measurements_replace_them() {
        let model = Carima::manipulator_nominal();
        let mut sim = Simulator::new(model.clone());
        let mut y = IndexedRing::new(2, 128);
        let mut u = IndexedRing::new(2, 128);
        let mut truth = vec![sim.output().to_vec()];
        for t in 0..80i64 {
            let ut = [
                0.3 * ((t * 7 % 11) as f64 - 5.0) / 5.0,
                0.2 * (0.13 * t as f64).sin(),
            ];
            u.set(t, &ut, SlotState::Measured);
            truth.push(sim.advance(&ut).to_vec());
        }
        let mut est = Estimator::new(&model, EstimatorConfig::default());
        // Measurements arrive with gaps and out of order; estimate up to k each time.
        let arrivals: [(i64, i64); 6] = [(0, 5), (3, 9), (2, 12), (10, 30), (25, 40), (31, 70)];
        for (measured_upto, k) in arrivals {
            for t in 0..=measured_upto {
                if t % 4 != 1 || t == measured_upto {
                    y.set(t, &truth[t as usize], SlotState::Measured);
                }
            }
            let k_new = (0..=k)
                .rev()
                .find(|&t| y.state(t) == SlotState::Measured)
                .unwrap();
            est.fill(&model, &mut y, &u, k_new, k).unwrap();
            assert!(est.epsilon().iter().all(|e| e.abs() < 1e-13));
            for t in 0..=k {
                assert_vec(
                    y.get(t),
                    &truth[t as usize],
                    1e-12,
                    &format!("y({t}) at k={k}"),
                );
            }
        }
    }

    #[test]
    fn too_many_missing_is_an_error() {
        let model = Carima::manipulator_nominal();
        let mut y = IndexedRing::new(2, 128);
        let u = IndexedRing::new(2, 128);
        let mut est = Estimator::new(
            &model,
            EstimatorConfig {
                mode: EstimatorMode::Bias,
                tau_max: 5,
            },
        );
        assert!(matches!(
            est.fill(&model, &mut y, &u, 0, 6),
            Err(EstimatorError::TooManyMissing { .. })
        ));
        assert!(matches!(
            est.fill(&model, &mut y, &u, 7, 6),
            Err(EstimatorError::MeasurementAfterTick { .. })
        ));
        assert_eq!(est.fill(&model, &mut y, &u, -1, 4), Ok(5));
    }
}
