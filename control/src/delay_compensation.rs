//! Delay compensation for `gpc-ncs` (`[controller.gpc.compensation]`): plan from the step where
//! the plan takes effect, not from the tick that computes it.
//!
//! Why: a plan computed at tick `k` reaches the actuator `⌈τ_ca/h⌉ = d` steps later, so the
//! actuator applies `u(k … k+d−1)` from the plans sent before it. The plain `gpc-ncs` tick
//! optimises those `d` inputs anyway (its moves start at `k`) and predicts the plant as if they
//! were applied. With compensation on, the prediction uses the inputs the actuator really holds
//! and, with an exact model, fixed delays and the zero-delay horizons, the loop is the
//! zero-delay loop (the tests below). It runs the model open loop over `τ_sc + d` steps, so it
//! depends on the model more than the plain tick: on the thesis plant with the nominal model
//! it is worse, with online identification and `horizon = "delay"` it is the best setting
//! measured (`docs/reproduction.md`, "the tolerated network"). The tick:
//!
//! 1. takes `d` as a quantile of the `τ_ca` the actuator reported over a recent window (a
//!    plan that arrives earlier than `d` costs nothing: its first `d` inputs are the ones the
//!    actuator already holds; one that arrives later loses its first moves, so a high quantile
//!    is the safe side);
//! 2. fills `u(k … k+d−1)` with what the remembered plans put in the actuator for those steps
//!    (the actuator's reports replace these as they arrive);
//! 3. runs the model forward from the newest measurement through those inputs to `y(k+d)`
//!    (the time stamps give both legs: `τ_sc` from the sample's index, `d` from the actuator);
//! 4. solves the GPC at `k+d` (with the zero-delay horizons `Hu = α + β`, or with
//!    `horizon = "delay"` the `gpc-ncs` rule's `Hu = α + d + β`), and sends
//!    `u(k … k+d−1)` (as held) followed by the optimised `u(k+d … k+d+Hu)`, first step `k`,
//!    so the actuator applies the element for its own step whenever the plan arrives.
//!
//! This module holds the configuration and the `τ_ca` quantile; the tick is in
//! [`crate::gpc_ncs`].

use ncs_protocol::duration_text::format_duration;
use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::horizon::delay_steps;

/// `[controller.gpc.compensation]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct CompensationConfig {
    /// Plan from the step where the plan takes effect: the inputs until then as the actuator
    /// holds them, the model run forward to that step, the GPC solved there. Off: the thesis's
    /// `gpc-ncs`.
    #[serde(default)]
    pub enabled: bool,
    /// Quantile of the reported `τ_ca` (in whole steps) taken as the steps until a plan takes
    /// effect, from 0 (the smallest) to 1 (the largest in the window).
    #[serde(default = "default_quantile")]
    pub quantile: f64,
    /// How far back the reported `τ_ca` values are kept (a duration with its unit), at least
    /// one period.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_window", with = "ncs_protocol::unit_serde::delta")]
    pub window: TimeDelta,
    /// The horizons of the compensated tick: `zero-delay` (`Hu = alpha + beta`, the local
    /// controller) or `delay` (`Hu = alpha + lead + beta`, the `gpc-ncs` rule with the steps
    /// until the plan takes effect as the delay).
    #[serde(default)]
    pub horizon: CompensatedHorizon,
}

/// The horizons the compensated tick solves with.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum CompensatedHorizon {
    /// `Hu = α + β`, `H2 = Hu + 1`: the zero-delay local controller, applied at `k + lead`
    /// (with an exact prediction the loop is the local loop).
    #[default]
    ZeroDelay,
    /// `Hu = α + lead + β`, `H2 = Hu + 1`: the `gpc-ncs` rule with the lead as the delay (the
    /// longer prediction horizon anticipates the reference further; the lead is then at most
    /// `(hu-max − α − β) / 2`).
    Delay,
}

fn default_quantile() -> f64 {
    0.9
}

fn default_window() -> TimeDelta {
    TimeDelta::from_millis(1000)
}

impl Default for CompensationConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            quantile: default_quantile(),
            window: default_window(),
            horizon: CompensatedHorizon::default(),
        }
    }
}

/// Why a compensation setting is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CompensationError {
    /// `quantile` outside `[0, 1]` or not finite.
    #[error("compensation.quantile = {0}: expected a number from 0 to 1")]
    Quantile(f64),
    /// `window` shorter than one period.
    #[error(
        "compensation.window = \"{}\": expected at least one period (\"{}\")",
        format_duration(*window),
        format_duration(*period)
    )]
    Window {
        /// The window given.
        window: TimeDelta,
        /// The control period.
        period: TimeDelta,
    },
}

impl CompensationConfig {
    /// Checks the settings for a loop with period `period` (positive).
    pub fn check(&self, period: TimeDelta) -> Result<(), CompensationError> {
        if !(self.quantile.is_finite() && (0.0..=1.0).contains(&self.quantile)) {
            return Err(CompensationError::Quantile(self.quantile));
        }
        if self.window < period {
            return Err(CompensationError::Window {
                window: self.window,
                period,
            });
        }
        Ok(())
    }
}

/// The recent reported `τ_ca`, in whole steps, one value per accepted report, and their
/// quantile. Sized once; no allocation per report or tick.
#[derive(Clone, Debug)]
pub struct DelayQuantile {
    period: TimeDelta,
    quantile: f64,
    values: Vec<usize>,
    next: usize,
    len: usize,
    sorted: Vec<usize>,
}

impl DelayQuantile {
    /// Room for `window / period` reports (at least one), returning quantile `quantile`.
    pub fn new(config: &CompensationConfig, period: TimeDelta) -> Self {
        let capacity = if period > TimeDelta::ZERO {
            usize::try_from(config.window.as_nanos() / period.as_nanos())
                .unwrap_or(1)
                .max(1)
        } else {
            1
        };
        Self {
            period,
            quantile: config.quantile,
            values: vec![0; capacity],
            next: 0,
            len: 0,
            sorted: Vec::with_capacity(capacity),
        }
    }

    /// The quantile in use.
    pub fn quantile(&self) -> f64 {
        self.quantile
    }

    /// Changes the quantile (the caller checks it is in `[0, 1]`).
    pub fn set_quantile(&mut self, quantile: f64) {
        self.quantile = quantile;
    }

    /// A reported `τ_ca`.
    pub fn record(&mut self, tau_ca: TimeDelta) {
        self.values[self.next] = delay_steps(tau_ca, self.period);
        self.next = (self.next + 1) % self.values.len();
        self.len = (self.len + 1).min(self.values.len());
    }

    /// The quantile of the recorded steps (the nearest-rank value at or above it), or `None`
    /// before any report.
    pub fn steps(&mut self) -> Option<usize> {
        if self.len == 0 {
            return None;
        }
        self.sorted.clear();
        self.sorted.extend_from_slice(&self.values[..self.len]);
        self.sorted.sort_unstable();
        let rank = (self.quantile * self.len as f64).ceil() as usize;
        Some(self.sorted[rank.clamp(1, self.len) - 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::carima::{Carima, Simulator};
    use crate::gpc_ncs::{GpcNcs, GpcNcsConfig};
    use crate::history::InputHistoryMode;
    use crate::law::ControlLaw;
    use crate::reference::{QuinticPath, Reference};
    use std::collections::VecDeque;

    const H: TimeDelta = TimeDelta::from_millis(10);

    /// What one closed loop of [`run_loop`] measured.
    struct LoopRun {
        /// IAE of axis 0 in mm·steps.
        iae: f64,
        /// Largest |y(k+lead) predicted at tick k − the plant's y(k+lead)| after the warm-up, mm.
        prediction_error: f64,
        /// The lead of the last tick.
        lead: usize,
    }

    /// The exact manipulator model as the plant, no noise, fixed delays: the sample `y(t)`
    /// (with the report of step `t − 1`) reaches the controller `tau_sc` steps late, and the
    /// plan computed at `s` fills the actuator's buffer from step `s + tau_ca` (the actuator
    /// applies the element for its step of the newest plan it holds, as the actuator node does).
    fn run_loop(compensated: bool, tau_sc: u64, tau_ca: u64) -> LoopRun {
        run_loop_with(compensated, CompensatedHorizon::ZeroDelay, tau_sc, tau_ca)
    }

    fn run_loop_with(
        compensated: bool,
        horizon: CompensatedHorizon,
        tau_sc: u64,
        tau_ca: u64,
    ) -> LoopRun {
        let path = QuinticPath::rest_to_rest(0.0, &[(20, 120, 10.0), (220, 320, -10.0)]).unwrap();
        let refs = vec![Reference::Quintic(path.clone()), Reference::Constant(0.0)];
        let config = GpcNcsConfig {
            input_history: InputHistoryMode::Reported,
            compensation: CompensationConfig {
                enabled: compensated,
                horizon,
                ..CompensationConfig::default()
            },
            ..GpcNcsConfig::default()
        };
        let mut ctrl = GpcNcs::with_model(&config, Carima::manipulator_nominal(), refs, H).unwrap();
        let mut plant = Simulator::new(Carima::manipulator_nominal());
        let tau_ca_delay = TimeDelta::from_millis(10 * tau_ca as i64);
        let mut samples: VecDeque<(u64, Vec<f64>)> = VecDeque::new();
        let mut applied: Vec<Vec<f64>> = Vec::new();
        let mut plans: VecDeque<(u64, Vec<f64>)> = VecDeque::new();
        let mut held: Option<(u64, Vec<f64>)> = None;
        let mut predictions: Vec<(u64, Vec<f64>)> = Vec::new();
        let (mut iae, mut prediction_error, mut lead) = (0.0, 0.0f64, 0);
        for t in 0..450u64 {
            let y: Vec<f64> = plant.output().iter().map(|v| v * 25.0).collect();
            iae += (y[0] - path.value(t as i64)).abs();
            for (step, predicted) in predictions.iter().filter(|(s, _)| *s == t) {
                if *step >= 60 {
                    let e = (predicted[0] - y[0]).abs().max((predicted[1] - y[1]).abs());
                    prediction_error = prediction_error.max(e);
                }
            }
            samples.push_back((t, y));
            while samples.front().is_some_and(|(s, _)| s + tau_sc <= t) {
                let (s, y) = samples.pop_front().unwrap();
                ctrl.handle_sample(s, &y).unwrap();
                if s >= 1 {
                    let report = &applied[(s - 1) as usize];
                    ctrl.handle_actuator_report(s - 1, report, Some(tau_ca_delay))
                        .unwrap();
                }
            }
            let plan = ControlLaw::tick(&mut ctrl, t).unwrap();
            plans.push_back((t, plan.inputs.to_vec()));
            lead = ctrl.last_tick_info().lead_steps;
            let mut predicted = vec![0.0; 2];
            ctrl.output_history(t as i64 + lead as i64, &mut predicted);
            predictions.push((t + lead as u64, predicted));
            while plans.front().is_some_and(|(s, _)| s + tau_ca <= t) {
                held = plans.pop_front();
            }
            let u = match &held {
                Some((s, inputs)) => {
                    let j = ((t - s) as usize).min(inputs.len() / 2 - 1);
                    inputs[2 * j..2 * j + 2].to_vec()
                }
                None => vec![0.0, 0.0],
            };
            plant.advance(&[u[0] / 42.0, u[1] / 42.0]);
            applied.push(u);
        }
        LoopRun {
            iae,
            prediction_error,
            lead,
        }
    }

    #[test]
    fn the_prediction_to_the_step_the_plan_takes_effect_is_the_plants_trajectory() {
        for (tau_sc, tau_ca, horizon) in [
            (3, 4, CompensatedHorizon::ZeroDelay),
            (5, 5, CompensatedHorizon::ZeroDelay),
            (1, 2, CompensatedHorizon::ZeroDelay),
            (4, 5, CompensatedHorizon::Delay),
        ] {
            let run = run_loop_with(true, horizon, tau_sc, tau_ca);
            assert_eq!(
                run.lead as u64, tau_ca,
                "lead = the reported tau_ca in steps"
            );
            assert!(
                run.prediction_error < 1e-9,
                "tau_sc {tau_sc}, tau_ca {tau_ca}: predicted y(k+lead) off by {} mm",
                run.prediction_error
            );
        }
    }

    #[test]
    fn with_exact_prediction_the_delayed_loop_is_the_zero_delay_loop() {
        // The plan takes effect tau_ca steps late but starts from the predicted y(k + tau_ca)
        // and the reference there: the plant's trajectory is the local loop's.
        let local = run_loop(false, 0, 0);
        for (tau_sc, tau_ca) in [(4, 5), (0, 3), (6, 1)] {
            let compensated = run_loop(true, tau_sc, tau_ca);
            assert!(
                (compensated.iae - local.iae).abs() < 1e-6 * local.iae,
                "tau_sc {tau_sc}, tau_ca {tau_ca}: IAE {} against the local {}",
                compensated.iae,
                local.iae
            );
        }
        // Without compensation the same delays change the loop (here: the longer horizon
        // Hu = alpha + tau_ca + beta tracks this reference more tightly than the local Hu = 4).
        let plain = run_loop(false, 4, 5);
        assert!(
            (plain.iae - local.iae).abs() > 0.1 * local.iae,
            "plain {} local {}",
            plain.iae,
            local.iae
        );
        // With the delay's horizons the compensated loop is the plain one's controller
        // applied at the step the plan takes effect: here it tracks as the plain loop does
        // (the same longer horizon) and differs from the local loop.
        let long = run_loop_with(true, CompensatedHorizon::Delay, 4, 5);
        assert!(
            (long.iae - local.iae).abs() > 0.1 * local.iae,
            "long {} local {}",
            long.iae,
            local.iae
        );
    }

    #[test]
    fn the_quantile_is_taken_over_the_window_in_whole_steps() {
        let config = CompensationConfig {
            enabled: true,
            quantile: 0.9,
            window: TimeDelta::from_millis(100),
            ..CompensationConfig::default()
        };
        let mut q = DelayQuantile::new(&config, H);
        assert_eq!(q.steps(), None);
        // 10 reports: 9 of 31 ms (4 steps), one of 61 ms (7 steps).
        for _ in 0..9 {
            q.record(TimeDelta::from_millis(31));
        }
        q.record(TimeDelta::from_millis(61));
        assert_eq!(q.steps(), Some(4), "90 % of ten: the ninth value");
        q.set_quantile(1.0);
        assert_eq!(q.steps(), Some(7));
        q.set_quantile(0.0);
        assert_eq!(q.steps(), Some(4));
        // The window holds ten: ten exact 20 ms reports push everything else out.
        q.set_quantile(1.0);
        for _ in 0..10 {
            q.record(TimeDelta::from_millis(20));
        }
        assert_eq!(q.steps(), Some(2));
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let mut c = CompensationConfig {
            quantile: 1.5,
            ..CompensationConfig::default()
        };
        assert_eq!(
            c.check(H).unwrap_err().to_string(),
            "compensation.quantile = 1.5: expected a number from 0 to 1"
        );
        c.quantile = f64::NAN;
        assert!(c.check(H).is_err());
        c.quantile = 0.5;
        c.window = TimeDelta::from_millis(5);
        assert!(
            c.check(H)
                .unwrap_err()
                .to_string()
                .starts_with("compensation.window")
        );
        c.window = H;
        assert!(c.check(H).is_ok());
    }
}
