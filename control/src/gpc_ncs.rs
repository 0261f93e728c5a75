//! The thesis's predictive networked controller (`gpc-ncs`, thesis Ch. 3): the program
//! steps of one controller tick (listed at the end of thesis §3.1.6), as a sans-IO core.
//!
//! Drive it with explicit sample indices, never a clock:
//!
//! ```no_run
//! # use ncs_control::gpc_ncs::{GpcNcs, GpcNcsConfig};
//! # use ncs_protocol::time::TimeDelta;
//! let mut ctrl = GpcNcs::new(&GpcNcsConfig::default(), TimeDelta::from_millis(10)).unwrap();
//! # let (k, j, y, applied, tau_ca) = (0u64, 0u64, [0.0, 0.0], [0.0, 0.0], Some(TimeDelta::from_millis(20)));
//! // For every sensor packet delivered since the last tick (any order):
//! let _ = ctrl.handle_sample(j, &y);                        // y(j) in mm
//! let _ = ctrl.handle_actuator_report(j.wrapping_sub(1), &applied, tau_ca); // what was applied at j−1
//! // At tick k:
//! if let Some(plan) = ctrl.tick(k) {
//!     // send plan.inputs (mA) for steps plan.first_step.. to the actuator
//! }
//! ```
//!
//! Per tick (this project's ordering of those steps): RLS on the newly measured samples (optional);
//! the newest measurement `k_new` gives `τ_sc = k − k_new`; the estimator fills `y(k_new+1 … k)`;
//! the latest `τ_ca` sets `Hu = α + ⌈τ_ca/h⌉ + β`, `H2 = Hu + 1`; the EWMA of the round trip
//! schedules the weights (optional); the GPC computes the moves; the plan `u(k … k+Hu)` is clipped,
//! scaled to physical units, dead-band compensated (optional) and returned; the input history is
//! updated per [`InputHistoryMode`]. With `[controller.gpc.compensation]` the tick plans from
//! the step where the plan takes effect instead ([`crate::delay_compensation`]).
//!
//! Bad input is counted and dropped, never a panic: samples of the wrong width, non-finite,
//! from the future, duplicated, or older than the history; a tick that would produce
//! non-finite inputs returns `None` and is counted.

use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::carima::{Carima, ModelConfig, ModelError};
use crate::deadband::{DeadbandConfig, compensation};
use crate::delay_compensation::{
    CompensatedHorizon, CompensationConfig, CompensationError, DelayQuantile,
};
use crate::estimator::{Estimator, EstimatorConfig};
use crate::gpc::{Gpc, GpcConfig, GpcError, Horizons, Weights, per_channel, plan_from_moves};
use crate::history::{HistoryShape, LoopHistory, NoPlanInput};
pub use crate::history::{InputHistoryMode, SampleError};
use crate::horizon::{DelayEwma, HorizonRule, ScheduledWeight, WeightScheduleConfig, delay_steps};
use crate::law::{
    ControlLaw, HandOver, LawCounters, LawTickInfo, NoPlan, ParameterError, ParameterInfo, checked,
    indexed,
};
pub use crate::reference::ReferenceList;
use crate::reference::{Reference, ReferenceError};
use crate::rls::{Excitation, Rls, RlsConfig, RlsError};
use ncs_protocol::PlanView;

/// Physical units per normalised unit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ScalingConfig {
    /// Per output (or one for all): physical output per model unit (25 mm for the manipulator).
    #[serde(default = "default_output_scale")]
    pub output: Vec<f64>,
    /// Per input (or one for all): physical input per model unit (42 mA for the manipulator).
    #[serde(default = "default_input_scale")]
    pub input: Vec<f64>,
}

fn default_output_scale() -> Vec<f64> {
    vec![25.0]
}
fn default_input_scale() -> Vec<f64> {
    vec![42.0]
}

impl Default for ScalingConfig {
    fn default() -> Self {
        Self {
            output: default_output_scale(),
            input: default_input_scale(),
        }
    }
}

/// The `gpc-ncs` controller settings, as embedded in the experiment file's `[controller]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct GpcNcsConfig {
    /// The controller's model.
    #[serde(default)]
    pub model: ModelConfig,
    /// Horizons, weights, limits.
    #[serde(default)]
    pub gpc: GpcConfig,
    /// Estimator of missing outputs.
    #[serde(default)]
    pub estimator: EstimatorConfig,
    /// Input-history semantics.
    #[serde(default)]
    pub input_history: InputHistoryMode,
    /// Delay-scheduled weights.
    #[serde(default)]
    pub weights: WeightScheduleConfig,
    /// Online identification.
    #[serde(default)]
    pub rls: RlsConfig,
    /// Dead-band compensation.
    #[serde(default)]
    pub deadband: DeadbandConfig,
    /// References: one for every output, or one per output.
    #[serde(default)]
    pub reference: ReferenceList,
    /// Unit scaling.
    #[serde(default)]
    pub scaling: ScalingConfig,
    /// History depth in samples (at least `tau-max + hu-max + 8`).
    #[serde(default)]
    pub history_len: Option<usize>,
    /// Delay compensation: planning from the step where the plan takes effect (`gpc-ncs` only;
    /// `gpc-local` ignores it).
    #[serde(default)]
    pub compensation: CompensationConfig,
}

/// Why a controller configuration is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ControllerConfigError {
    /// The model.
    #[error("model: {0}")]
    Model(#[from] ModelError),
    /// The reference.
    #[error("reference: {0}")]
    Reference(#[from] ReferenceError),
    /// A per-channel list has the wrong length.
    #[error("{name} has {got} values; give 1 or {want}")]
    Channels {
        /// Which setting.
        name: &'static str,
        /// Values given.
        got: usize,
        /// Channels.
        want: usize,
    },
    /// A value is out of range.
    #[error("{0}")]
    Range(&'static str),
    /// A key holds a value outside its domain (`key` relative to the GPC section).
    #[error("{key} = {value}: expected {expected}")]
    Value {
        /// The key, e.g. `gpc.alpha`.
        key: &'static str,
        /// Its value.
        value: String,
        /// What would be accepted.
        expected: String,
    },
    /// The RLS settings.
    #[error("rls: {0}")]
    Rls(#[from] RlsError),
    /// The GPC rejects the weights or horizons.
    #[error("gpc: {0}")]
    Gpc(#[from] GpcError),
    /// The delay compensation settings.
    #[error("{0}")]
    Compensation(#[from] CompensationError),
}

pub use crate::counters::GpcNcsCounters;

/// What the last tick decided, for the trace.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct TickInfo {
    /// The tick.
    pub k: i64,
    /// Newest measured sample.
    pub k_new: i64,
    /// `τ_sc` in steps.
    pub tau_sc_steps: usize,
    /// `⌈τ_ca/h⌉` used for the horizon.
    pub tau_ca_steps: usize,
    /// Control horizon.
    pub hu: usize,
    /// Maximum prediction horizon.
    pub h2: usize,
    /// Smoothed round trip in ms.
    pub tau_hat_ms: f64,
    /// Scheduled weight (the configured one when the schedule is off).
    pub weight: f64,
    /// Whether the plan is start-up excitation.
    pub exciting: bool,
    /// Steps from the tick to where the optimised inputs start (delay compensation; 0 off).
    pub lead_steps: usize,
}

/// The `gpc-ncs` controller core.
#[derive(Debug)]
pub struct GpcNcs {
    p: usize,
    m: usize,
    period: TimeDelta,
    h1: usize,
    rule: HorizonRule,
    gpc: Gpc,
    estimator: Estimator,
    rls: Option<Rls>,
    excitation: Excitation,
    schedule: WeightScheduleConfig,
    deadband: Option<Vec<f64>>,
    ewma: DelayEwma,
    base_weights: Weights,
    weights: Weights,
    u_limit: Vec<f64>,
    out_scale: Vec<f64>,
    in_scale: Vec<f64>,
    references: Vec<Reference>,
    history: LoopHistory,
    rls_next: i64,
    reference_buf: Vec<f64>,
    plan_buf: Vec<f64>,
    out_buf: Vec<f64>,
    scratch_p: Vec<f64>,
    scratch_m: Vec<f64>,
    moves: Vec<f64>,
    compensation: Option<DelayQuantile>,
    compensated_horizon: CompensatedHorizon,
    info: TickInfo,
    counters: GpcNcsCounters,
}

fn channels(
    values: &[f64],
    n: usize,
    name: &'static str,
) -> Result<Vec<f64>, ControllerConfigError> {
    per_channel(values, n).ok_or(ControllerConfigError::Channels {
        name,
        got: values.len(),
        want: n,
    })
}

/// The horizons of `[controller.gpc.gpc]`, each refused with its key and value: `h1 >= 1`,
/// `hu-max >= 1`, `alpha + beta >= 1`, `alpha + beta + 1 >= h1`, and `alpha + beta <= hu-max`
/// (the rule `Hu = alpha + tau + beta` is cut to `hu-max`, so more would never be used).
fn check_horizons(g: &crate::gpc::GpcConfig) -> Result<(), ControllerConfigError> {
    let value = |key, value: usize, expected: String| {
        Err(ControllerConfigError::Value {
            key,
            value: value.to_string(),
            expected,
        })
    };
    if g.h1 == 0 {
        return value("gpc.h1", 0, "at least 1 step".to_owned());
    }
    if g.hu_max == 0 {
        return value("gpc.hu-max", 0, "at least 1 step".to_owned());
    }
    if g.alpha + g.beta == 0 {
        return value(
            "gpc.alpha",
            0,
            "alpha + beta >= 1 (gpc.beta is 0): the control horizon needs a step".to_owned(),
        );
    }
    if g.alpha + g.beta + 1 < g.h1 {
        return value(
            "gpc.h1",
            g.h1,
            format!(
                "at most alpha + beta + 1 = {} (gpc.alpha = {}, gpc.beta = {})",
                g.alpha + g.beta + 1,
                g.alpha,
                g.beta
            ),
        );
    }
    if g.alpha + g.beta > g.hu_max {
        return value(
            "gpc.alpha",
            g.alpha,
            format!(
                "alpha + beta (here {} + {}) at most gpc.hu-max = {}: the control horizon \
                 alpha + delay + beta is cut to hu-max, so a larger alpha would never act; \
                 raise hu-max or lower alpha",
                g.alpha, g.beta, g.hu_max
            ),
        );
    }
    Ok(())
}

impl GpcNcs {
    /// A controller from its configuration and the sampling period `h`.
    pub fn new(config: &GpcNcsConfig, period: TimeDelta) -> Result<Self, ControllerConfigError> {
        let model = config.model.build()?;
        let references = config.reference.build(model.outputs(), period)?;
        Self::with_model(config, model, references, period)
    }

    /// As [`GpcNcs::new`], with the model and references given directly (the configuration's
    /// `model` and `reference` are ignored).
    pub fn with_model(
        config: &GpcNcsConfig,
        model: Carima,
        references: Vec<Reference>,
        period: TimeDelta,
    ) -> Result<Self, ControllerConfigError> {
        let (p, m) = (model.outputs(), model.inputs());
        let g = &config.gpc;
        if period <= TimeDelta::ZERO {
            return Err(ControllerConfigError::Range("period must be positive"));
        }
        check_horizons(g)?;
        if config.estimator.tau_max == 0 {
            return Err(ControllerConfigError::Value {
                key: "estimator.tau-max",
                value: "0".to_owned(),
                expected: "at least 1 sample: the estimator fills in up to tau-max missing \
                           samples, and with 0 every tick that lacks its own sample (on any \
                           network, nearly all of them) fails and sends no plan"
                    .to_owned(),
            });
        }
        if references.len() != p {
            return Err(ReferenceError::Count {
                got: references.len(),
                want: p,
            }
            .into());
        }
        let q = channels(&g.q, p, "gpc.q")?;
        let r = channels(&g.r, m, "gpc.r")?;
        let u_limit = channels(&g.u_limit, m, "gpc.u-limit")?;
        if u_limit.iter().any(|v| v.is_nan() || *v < 0.0) {
            return Err(ControllerConfigError::Range(
                "gpc.u-limit must be non-negative",
            ));
        }
        let out_scale = channels(&config.scaling.output, p, "scaling.output")?;
        let in_scale = channels(&config.scaling.input, m, "scaling.input")?;
        if out_scale
            .iter()
            .chain(&in_scale)
            .any(|v| !(v.is_finite() && *v != 0.0))
        {
            return Err(ControllerConfigError::Range(
                "scaling factors must be finite and non-zero",
            ));
        }
        config
            .weights
            .check()
            .map_err(|_| ControllerConfigError::Range("weights schedule is invalid"))?;
        if config.compensation.enabled {
            config.compensation.check(period)?;
            if config.deadband.enabled {
                return Err(ControllerConfigError::Range(
                    "compensation and deadband cannot both be enabled: the dead-band term is \
                     computed on the tick's own prediction",
                ));
            }
            if g.alpha + g.beta >= g.hu_max {
                return Err(ControllerConfigError::Value {
                    key: "gpc.hu-max",
                    value: g.hu_max.to_string(),
                    expected: format!(
                        "more than alpha + beta = {} with compensation: the plan holds the \
                         steps until it takes effect (at most hu-max - alpha - beta) before \
                         its alpha + beta moves",
                        g.alpha + g.beta
                    ),
                });
            }
        }
        let deadband = if config.deadband.enabled {
            if p != m {
                return Err(ControllerConfigError::Range(
                    "dead-band compensation needs as many outputs as inputs",
                ));
            }
            let i_f = channels(&config.deadband.i_f, m, "deadband.i-f")?;
            Some(i_f.iter().zip(&in_scale).map(|(i, s)| i / s).collect())
        } else {
            None
        };
        let model = model.with_dead_time(g.h1);
        let h2_max = (g.hu_max + 1).max(g.h1);
        let mut gpc = Gpc::new(model.clone(), h2_max, g.gain_cache);
        let base_weights = Weights { q, r };
        // Build the zero-delay gain now: bad weights fail here, not at the first tick.
        let rule = HorizonRule {
            alpha: g.alpha,
            beta: g.beta,
            h1: g.h1,
            hu_max: g.hu_max,
        };
        gpc.gain(rule.horizons(0), &base_weights)?;
        // Prewarm every horizon the delay can select when the cache holds them all: a horizon
        // change is then a lookup from the first tick on (until a model change clears it).
        let horizons = g.hu_max.saturating_sub(g.alpha + g.beta) + 1;
        if g.gain_cache >= horizons {
            // A failure here (an ill-conditioned long horizon) is not fatal: the tick that
            // needs that horizon counts a solver failure and sends nothing.
            for tau in 1..horizons {
                if gpc.gain(rule.horizons(tau), &base_weights).is_err() {
                    break;
                }
            }
        }
        let rls = if config.rls.enabled {
            Some(Rls::new(&model, &config.rls)?)
        } else {
            None
        };
        let mut excitation_cfg = config.rls.excitation.clone();
        excitation_cfg.enabled &= config.rls.enabled;
        let tau_max = config.estimator.tau_max;
        let min_len = tau_max + g.hu_max + model.na().max(model.nb()) + 8;
        let history_len = config.history_len.unwrap_or(2 * min_len).max(min_len);
        let plan_capacity = 2 * (g.hu_max + 2) + 4;
        let (out_scale_copy, in_scale_copy) = (out_scale.clone(), in_scale.clone());
        Ok(Self {
            p,
            m,
            period,
            h1: g.h1,
            rule,
            estimator: Estimator::new(&model, config.estimator.clone()),
            gpc,
            rls,
            excitation: Excitation::new(excitation_cfg),
            schedule: config.weights.clone(),
            deadband,
            ewma: DelayEwma::new(config.weights.ewma_gain),
            weights: base_weights.clone(),
            base_weights,
            u_limit,
            out_scale,
            in_scale,
            references,
            history: LoopHistory::new(HistoryShape {
                output_scale: out_scale_copy,
                input_scale: in_scale_copy,
                capacity: history_len,
                plan_steps: g.hu_max + 1,
                plans: plan_capacity,
                period,
                mode: config.input_history,
                no_plan_input: NoPlanInput::HoldLast,
            }),
            rls_next: 0,
            reference_buf: vec![0.0; h2_max * p],
            plan_buf: vec![0.0; (g.hu_max + 1) * m],
            out_buf: vec![0.0; (g.hu_max + 1) * m],
            scratch_p: vec![0.0; p],
            scratch_m: vec![0.0; m],
            moves: Vec::with_capacity(g.hu_max * m),
            compensation: config
                .compensation
                .enabled
                .then(|| DelayQuantile::new(&config.compensation, period)),
            compensated_horizon: config.compensation.horizon,
            info: TickInfo::default(),
            counters: GpcNcsCounters::default(),
        })
    }

    /// Outputs `p`.
    pub fn outputs(&self) -> usize {
        self.p
    }
    /// Inputs `m`.
    pub fn inputs(&self) -> usize {
        self.m
    }
    /// Event counters.
    pub fn counters(&self) -> GpcNcsCounters {
        let mut c = self.counters;
        c.gain_rebuilds = self.gpc.cache_stats().rebuilds;
        c
    }
    /// What the last tick decided.
    pub fn last_tick_info(&self) -> TickInfo {
        self.info
    }
    /// The model in use (after dead-time zeroing and RLS).
    pub fn model(&self) -> &Carima {
        self.gpc.model()
    }
    /// Turns online identification on or off at run time (off keeps the current model).
    pub fn set_rls_enabled(&mut self, enabled: bool, config: &RlsConfig) -> Result<(), RlsError> {
        self.rls = if enabled {
            Some(Rls::new(self.gpc.model(), config)?)
        } else {
            None
        };
        self.rls_next = self.history.newest_measured() + 1;
        Ok(())
    }
    /// Whether online identification runs.
    pub fn rls_enabled(&self) -> bool {
        self.rls.is_some()
    }
    /// The output history value at `k` in physical units (measured or estimated), for traces.
    pub fn output_history(&self, k: i64, out: &mut [f64]) {
        self.history.output_physical(k, out);
    }
    /// The input history value at `k` in physical units, for traces.
    pub fn input_history(&self, k: i64, out: &mut [f64]) {
        self.history.input_physical(k, out);
    }

    /// The output, input and plan history.
    pub fn history(&self) -> &LoopHistory {
        &self.history
    }

    /// A sensor sample `y(k_sample)` in physical units. It replaces any estimate of that index.
    pub fn handle_sample(&mut self, k_sample: u64, outputs: &[f64]) -> Result<(), SampleError> {
        let result = self.history.accept_sample(k_sample, outputs);
        match result {
            Ok(()) => self.counters.samples += 1,
            Err(_) => self.counters.samples_dropped += 1,
        }
        result
    }

    /// The actuator's report: at `step` it applied `applied` (physical units), and the newest
    /// plan arrival it had measured by then took `tau_ca` (None before any plan arrived).
    /// The newest report (by step) sets the delay used for the horizon; in `reported` mode the
    /// applied values replace the controller's expectation.
    pub fn handle_actuator_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError> {
        let result = self.history.accept_report(step, applied, tau_ca);
        match result {
            Ok(()) => {
                self.counters.reports += 1;
                if let (Some(quantile), Some(tau)) = (self.compensation.as_mut(), tau_ca) {
                    quantile.record(tau);
                }
            }
            Err(_) => self.counters.reports_dropped += 1,
        }
        result
    }

    fn run_rls(&mut self, k: i64, k_new: i64) {
        let Some(rls) = self.rls.as_mut() else { return };
        let (y, u) = (self.history.outputs(), self.history.inputs());
        let oldest = k_new - y.capacity() as i64 + 8;
        let mut updated = false;
        for t in self.rls_next.max(oldest).max(0)..=k_new {
            match rls.update_from_history(y, u, t) {
                Ok(()) => {
                    updated = true;
                    self.counters.rls_updates += 1;
                }
                Err(RlsError::NotMeasured(_)) => {}
                Err(_) => self.counters.rls_rejected += 1,
            }
        }
        self.rls_next = self.rls_next.max(k_new + 1);
        if updated {
            match rls.model() {
                Ok(model) if model.is_finite() => {
                    if self.gpc.set_model(model.with_dead_time(self.h1)).is_err() {
                        self.counters.rls_rejected += 1;
                    }
                }
                _ => self.counters.rls_rejected += 1,
            }
        }
        self.excitation.observe(k, rls);
    }

    /// Runs the controller at tick `k` and returns the plan `u(k … k+Hu)` in physical units, or
    /// `None` (counted) when no safe plan exists: `k` not after the last tick, the sensor link
    /// failed (more than `tau-max` samples missing), the solver failed, or a value would be
    /// non-finite.
    pub fn tick(&mut self, k: u64) -> Option<PlanView<'_>> {
        self.run_tick(k).ok()
    }

    /// [`GpcNcs::tick`] with the reason when there is no plan.
    fn run_tick(&mut self, k: u64) -> Result<PlanView<'_>, NoPlan> {
        let Some(k_i) = self.history.begin_tick(k) else {
            self.counters.non_monotonic_ticks += 1;
            return Err(NoPlan::NotMonotonic);
        };
        self.counters.ticks += 1;
        let n = match self.plan(k_i) {
            Ok(n) => n,
            Err(why) => {
                // Nothing is sent: the actuator keeps executing the plans it has.
                self.history.set_expected_input(k_i);
                return Err(why);
            }
        };
        Ok(PlanView {
            computed_at: k,
            first_step: k,
            inputs_per_step: self.m,
            inputs: &self.out_buf[..n * self.m],
        })
    }

    /// Steps 2–13 of the tick; returns the number of plan steps written to `out_buf`.
    fn plan(&mut self, k: i64) -> Result<usize, NoPlan> {
        let (p, m) = (self.p, self.m);
        let k_new = self.history.newest_measured_upto(k);
        self.run_rls(k, k_new);
        let tau_ca = self.history.tau_ca();
        let tau_ca_steps = delay_steps(tau_ca, self.period);
        // Excitation needs the identifier; switching RLS off at run time ends it.
        let exciting = self.rls.is_some() && !self.excitation.is_done();
        let lead = match self.compensation.as_mut() {
            Some(quantile) if !exciting => {
                let mut room = self
                    .rule
                    .hu_max
                    .saturating_sub(self.rule.alpha + self.rule.beta);
                if self.compensated_horizon == CompensatedHorizon::Delay {
                    room /= 2;
                }
                let spare = self.estimator.config().tau_max as i64 - (k - k_new);
                let spare = usize::try_from(spare).unwrap_or(0);
                quantile
                    .steps()
                    .unwrap_or(tau_ca_steps)
                    .min(room)
                    .min(spare)
            }
            _ => 0,
        };
        // The inputs the actuator holds for the steps before this plan takes effect.
        for t in k..k + lead as i64 {
            self.history.set_expected_input(t);
        }
        let (y, u) = self.history.outputs_mut_with_inputs();
        let tau_sc = match self
            .estimator
            .fill(self.gpc.model(), y, u, k_new, k + lead as i64)
        {
            Ok(tau) => tau - lead,
            Err(_) => {
                self.counters.sensor_link_failed += 1;
                return Err(NoPlan::SensorLinkFailed);
            }
        };
        let h = if self.compensation.is_some() {
            match self.compensated_horizon {
                CompensatedHorizon::ZeroDelay => self.rule.horizons(0),
                CompensatedHorizon::Delay => self.rule.horizons(lead),
            }
        } else {
            self.rule.horizons(tau_ca_steps)
        };
        let period_ms = self.period.as_nanos() as f64 / 1e6;
        let tau_hat = self
            .ewma
            .update(tau_sc as f64 * period_ms + tau_ca.as_nanos() as f64 / 1e6)
            .unwrap_or(0.0);
        let weight = if self.schedule.enabled {
            let w = self.schedule.weight(tau_hat);
            match self.schedule.target {
                ScheduledWeight::Q => self.weights.q.fill(w),
                ScheduledWeight::R => self.weights.r.fill(w),
            }
            w
        } else {
            self.base_weights.q[0]
        };
        self.info = TickInfo {
            k,
            k_new,
            tau_sc_steps: tau_sc,
            tau_ca_steps,
            hu: h.hu,
            h2: h.h2,
            tau_hat_ms: tau_hat,
            weight,
            exciting,
            lead_steps: lead,
        };
        let n = lead + h.hu + 1;
        if exciting {
            for j in 0..n {
                for i in 0..m {
                    self.plan_buf[j * m + i] = self
                        .excitation
                        .value(i, k + j as i64)
                        .clamp(-self.u_limit[i], self.u_limit[i]);
                }
            }
        } else {
            self.solve(k + lead as i64, h)?;
            if lead > 0 {
                // u(k … k+lead−1) as the actuator holds them, then the optimised plan.
                self.plan_buf.copy_within(..(h.hu + 1) * m, lead * m);
                for j in 0..lead {
                    self.plan_buf[j * m..(j + 1) * m]
                        .copy_from_slice(self.history.inputs().get(k + j as i64));
                }
            }
        }
        if self.plan_buf[..n * m].iter().any(|v| !v.is_finite()) {
            self.counters.non_finite += 1;
            return Err(NoPlan::NonFinite);
        }
        self.history.record_plan(k, &self.plan_buf[..n * m]);
        for j in 0..n {
            for i in 0..m {
                self.out_buf[j * m + i] = self.plan_buf[j * m + i] * self.in_scale[i];
            }
        }
        if let Some(i_f) = &self.deadband {
            // sgn(ŷ(k+j|k) − r(k+j)); ŷ(k|k) is the estimate y(k) (where (3.23)
            // applies is this project's choice).
            let du_len = h.hu * m;
            for j in 0..n {
                if j == 0 {
                    self.scratch_p
                        .copy_from_slice(self.history.outputs().get(k));
                } else {
                    self.gpc
                        .predicted_output(j, &self.moves[..du_len], &mut self.scratch_p);
                }
                for i in 0..m.min(p) {
                    let r = self.references[i].value(k + j as i64) / self.out_scale[i];
                    self.out_buf[j * m + i] +=
                        compensation(i_f[i], self.scratch_p[i], r) * self.in_scale[i];
                }
            }
        }
        if self.out_buf[..n * m].iter().any(|v| !v.is_finite()) {
            self.counters.non_finite += 1;
            return Err(NoPlan::NonFinite);
        }
        self.counters.plans += 1;
        Ok(n)
    }

    /// Free response, reference, moves and the clipped plan into `plan_buf`.
    fn solve(&mut self, k: i64, h: Horizons) -> Result<(), NoPlan> {
        let p = self.p;
        for (row, j) in (h.h1..=h.h2).enumerate() {
            for i in 0..p {
                self.reference_buf[row * p + i] =
                    self.references[i].value(k + j as i64) / self.out_scale[i];
            }
        }
        if self
            .gpc
            .free_response(self.history.outputs(), self.history.inputs(), k, h.h2)
            .is_err()
        {
            self.counters.solver_failed += 1;
            return Err(NoPlan::SolverFailed);
        }
        let rows = h.rows() * p;
        let du = match self
            .gpc
            .solve(h, &self.weights, &self.reference_buf[..rows])
        {
            Ok(du) => du,
            Err(_) => {
                self.counters.solver_failed += 1;
                return Err(NoPlan::SolverFailed);
            }
        };
        if du.iter().any(|v| !v.is_finite()) {
            // Clipping would turn ±inf into a finite limit: refuse before it gets there.
            self.counters.non_finite += 1;
            return Err(NoPlan::NonFinite);
        }
        self.moves.clear();
        self.moves.extend_from_slice(du);
        self.scratch_m
            .copy_from_slice(self.history.inputs().get(k - 1));
        plan_from_moves(
            &self.scratch_m,
            &self.moves,
            &self.u_limit,
            &mut self.plan_buf[..(h.hu + 1) * self.m],
        );
        Ok(())
    }
}

/// The largest weight accepted at run time.
const MAX_WEIGHT: f64 = 1e9;

impl GpcNcs {
    fn law_parameters(&self) -> Vec<ParameterInfo> {
        let (p, m) = (self.p, self.m);
        let mut list = Vec::with_capacity(p + m + 2);
        for (i, q) in self.base_weights.q.iter().enumerate() {
            list.push(ParameterInfo {
                name: indexed("q", i, p),
                description: "output error weight",
                value: *q,
                min: 0.0,
                max: MAX_WEIGHT,
                integer: false,
            });
        }
        for (i, r) in self.base_weights.r.iter().enumerate() {
            list.push(ParameterInfo {
                name: indexed("r", i, m),
                description: "input move weight",
                value: *r,
                min: 0.0,
                max: MAX_WEIGHT,
                integer: false,
            });
        }
        let hu_max = self.rule.hu_max as f64;
        list.push(ParameterInfo {
            name: "alpha".into(),
            description: "steps added to the control horizon before the delay (Hu = alpha + tau_ca/h + beta)",
            value: self.rule.alpha as f64,
            min: 0.0,
            max: hu_max,
            integer: true,
        });
        list.push(ParameterInfo {
            name: "beta".into(),
            description: "steps added to the control horizon after the delay",
            value: self.rule.beta as f64,
            min: 0.0,
            max: hu_max,
            integer: true,
        });
        if let Some(quantile) = &self.compensation {
            list.push(ParameterInfo {
                name: "compensation-quantile".into(),
                description: "quantile of the reported tau_ca taken as the steps until a plan takes effect",
                value: quantile.quantile(),
                min: 0.0,
                max: 1.0,
                integer: false,
            });
        }
        list
    }

    fn apply_parameter(&mut self, name: &str, value: f64) -> Result<(), ParameterError> {
        let list = self.law_parameters();
        let info = checked("gpc-ncs", &list, name, value)?;
        let index = list.iter().position(|p| p.name == info.name).unwrap_or(0);
        let rejected = |reason: String| ParameterError::Rejected {
            name: name.to_owned(),
            value,
            reason,
        };
        let (p, m) = (self.p, self.m);
        if index < p + m {
            let mut weights = self.base_weights.clone();
            if index < p {
                weights.q[index] = value;
            } else {
                weights.r[index - p] = value;
            }
            // The zero-delay gain must exist with the new weights before they are used.
            self.gpc
                .gain(self.rule.horizons(0), &weights)
                .map_err(|e| rejected(e.to_string()))?;
            self.base_weights = weights.clone();
            self.weights = weights;
            return Ok(());
        }
        if index == p + m + 2 {
            if let Some(quantile) = self.compensation.as_mut() {
                quantile.set_quantile(value);
            }
            return Ok(());
        }
        let mut rule = self.rule;
        if index == p + m {
            rule.alpha = value as usize;
        } else {
            rule.beta = value as usize;
        }
        if rule.alpha + rule.beta == 0 || rule.alpha + rule.beta + 1 < rule.h1 {
            return Err(rejected(format!(
                "needs alpha + beta >= 1 and alpha + beta + 1 >= h1 = {}",
                rule.h1
            )));
        }
        if rule.alpha + rule.beta > rule.hu_max {
            return Err(rejected(format!(
                "alpha + beta must not exceed hu-max = {}",
                rule.hu_max
            )));
        }
        if self.compensation.is_some() && rule.alpha + rule.beta >= rule.hu_max {
            return Err(rejected(format!(
                "alpha + beta must stay below hu-max = {} with compensation",
                rule.hu_max
            )));
        }
        self.gpc
            .gain(rule.horizons(0), &self.weights)
            .map_err(|e| rejected(e.to_string()))?;
        self.rule = rule;
        Ok(())
    }
}

impl ControlLaw for GpcNcs {
    fn name(&self) -> &'static str {
        "gpc-ncs"
    }

    /// The set-points replace the configured references from the next tick: the future
    /// reference over the prediction horizon is then the constant set-point of each output
    /// (no preview of a later change).
    fn handle_set_reference(&mut self, values: &[f64]) -> Result<(), String> {
        self.references = crate::reference::set_points(values, self.p)?;
        Ok(())
    }

    fn outputs(&self) -> usize {
        self.p
    }

    fn inputs(&self) -> usize {
        self.m
    }

    fn max_plan_steps(&self) -> usize {
        self.rule.hu_max + 1
    }

    fn handle_sample(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        self.handle_sample(k, outputs)
    }

    fn handle_actuator_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError> {
        self.handle_actuator_report(step, applied, tau_ca)
    }

    fn tick_with_deadline(
        &mut self,
        k: u64,
        _deadline: &mut dyn FnMut() -> bool,
    ) -> Result<PlanView<'_>, NoPlan> {
        self.run_tick(k)
    }

    fn counters(&self) -> LawCounters {
        LawCounters::GpcNcs(GpcNcs::counters(self))
    }

    fn tick_info(&self) -> LawTickInfo {
        LawTickInfo {
            hu: Some(self.info.hu),
            h2: Some(self.info.h2),
            weight: Some(self.info.weight),
        }
    }

    fn estimated_output(&self, k: u64, out: &mut [f64]) -> bool {
        match i64::try_from(k) {
            Ok(k) => {
                self.output_history(k, out);
                true
            }
            Err(_) => false,
        }
    }

    fn parameters(&self) -> Vec<ParameterInfo> {
        self.law_parameters()
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), ParameterError> {
        self.apply_parameter(name, value)
    }

    fn hand_over(&self) -> HandOver {
        self.history.hand_over()
    }

    /// The input and output history continue the loop's: the estimator fills from the
    /// handed-over outputs, the free response starts from the applied inputs, and the plan
    /// is `u(k − 1)` plus the moves, so it starts where the actuator is.
    fn take_over(&mut self, from: &HandOver) {
        self.history.take_over(from);
        self.rls_next = self.history.newest_measured() + 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::carima::Simulator;
    use crate::reference::{QuinticPath, ReferenceConfig};

    const H: TimeDelta = TimeDelta::from_millis(10);

    fn controller(config: &GpcNcsConfig) -> GpcNcs {
        GpcNcs::new(config, H).unwrap()
    }

    #[test]
    fn zero_delay_exact_model_tracks_a_quintic_segment() {
        // One rest-to-rest move 0 → 10 mm over 200 steps on both axes; plant = model, no delay.
        let path = QuinticPath::rest_to_rest(0.0, &[(20, 220, 10.0)]).unwrap();
        let refs = vec![
            Reference::Quintic(path.clone()),
            Reference::Quintic(path.clone()),
        ];
        let config = GpcNcsConfig::default();
        let mut ctrl = GpcNcs::with_model(&config, Carima::manipulator_nominal(), refs, H).unwrap();
        let mut plant = Simulator::new(Carima::manipulator_nominal());
        let mut max_err = [0.0f64; 2];
        let mut last_err = [0.0f64; 2];
        for k in 0..600u64 {
            let y: Vec<f64> = plant.output().iter().map(|v| v * 25.0).collect();
            ctrl.handle_sample(k, &y).unwrap();
            let u: Vec<f64> = ctrl.tick(k).unwrap().step_inputs(0).unwrap().to_vec();
            ctrl.handle_actuator_report(k, &u, Some(TimeDelta::ZERO))
                .unwrap();
            let r = path.value(k as i64);
            for i in 0..2 {
                last_err[i] = (y[i] - r).abs();
                max_err[i] = max_err[i].max(last_err[i]);
            }
            plant.advance(&[u[0] / 42.0, u[1] / 42.0]);
            // The estimator never has anything to fill in: τ_sc = 0 and ε = 0.
            assert_eq!(ctrl.last_tick_info().tau_sc_steps, 0);
            assert_eq!(ctrl.last_tick_info().hu, 4);
        }
        // R0's first move gives max |e| ≈ 1.1 mm (2.18 mm on the ±10 mm reversals); the loop
        // lags the moving reference and settles with no steady-state error (CARIMA integral action).
        assert!(
            max_err[0] < 1.5 && max_err[1] < 1.0,
            "max errors {max_err:?}"
        );
        assert!(
            last_err[0] < 1e-3 && last_err[1] < 1e-3,
            "final errors {last_err:?}"
        );
    }

    #[test]
    fn bad_samples_are_counted_and_dropped() {
        let mut c = controller(&GpcNcsConfig::default());
        assert_eq!(
            c.handle_sample(0, &[1.0]),
            Err(SampleError::Width { got: 1, want: 2 })
        );
        assert_eq!(
            c.handle_sample(0, &[f64::NAN, 0.0]),
            Err(SampleError::NonFinite)
        );
        c.handle_sample(0, &[1.0, 1.0]).unwrap();
        assert_eq!(
            c.handle_sample(0, &[2.0, 2.0]),
            Err(SampleError::Duplicate(0))
        );
        assert!(c.tick(0).is_some());
        assert!(c.tick(0).is_none(), "same tick twice");
        assert_eq!(c.handle_sample(5, &[0.0, 0.0]), Err(SampleError::Future(5)));
        assert_eq!(
            c.handle_sample(u64::MAX, &[0.0, 0.0]),
            Err(SampleError::Future(u64::MAX))
        );
        // Far ahead: samples older than the history are refused instead of aliasing.
        for k in 1..400 {
            c.handle_sample(k, &[0.0, 0.0]).unwrap();
            c.tick(k).unwrap();
        }
        assert!(matches!(
            c.handle_sample(3, &[0.0, 0.0]),
            Err(SampleError::Stale(3))
        ));
        assert_eq!(
            c.handle_actuator_report(398, &[0.0], None),
            Err(SampleError::Width { got: 1, want: 2 })
        );
        c.handle_actuator_report(398, &[0.0, 0.0], None).unwrap();
        assert_eq!(
            c.handle_actuator_report(398, &[0.0, 0.0], None),
            Err(SampleError::Duplicate(398))
        );
        let n = c.counters();
        assert_eq!(
            (n.samples_dropped, n.reports_dropped, n.non_monotonic_ticks),
            (6, 2, 1)
        );
        assert_eq!(n.plans, 400);
    }

    #[test]
    fn non_finite_results_are_never_returned() {
        // A violently unstable model: the estimator's chain overflows to inf/NaN after a few
        // dozen missing samples. The tick must refuse rather than send (or clip) garbage.
        let model = Carima::diagonal(&[vec![-1e10]], &[vec![0.0, 1.0]]).unwrap();
        let refs = vec![Reference::Constant(0.0)];
        let mut c = GpcNcs::with_model(&GpcNcsConfig::default(), model, refs, H).unwrap();
        c.handle_sample(0, &[1.0]).unwrap();
        for k in 0..40u64 {
            if let Some(plan) = c.tick(k) {
                assert!(plan.inputs.iter().all(|v| v.is_finite()));
            }
        }
        assert!(c.counters().non_finite > 0);
        assert!(c.tick(40).is_none());
    }

    #[test]
    fn sensor_link_failure_after_tau_max() {
        let mut config = GpcNcsConfig::default();
        config.estimator.tau_max = 5;
        let mut c = controller(&config);
        c.handle_sample(0, &[0.0, 0.0]).unwrap();
        for k in 0..=5 {
            assert!(c.tick(k).is_some());
        }
        assert!(c.tick(6).is_none());
        assert_eq!(c.counters().sensor_link_failed, 1);
        c.handle_sample(7, &[0.0, 0.0]).unwrap();
        assert!(c.tick(7).is_some());
    }

    #[test]
    fn late_measurement_replaces_its_estimate() {
        let mut c = controller(&GpcNcsConfig::default());
        let mut plant = Simulator::new(Carima::manipulator_integrating());
        let mut ys = Vec::new();
        for k in 0..30u64 {
            ys.push(plant.output().iter().map(|v| v * 25.0).collect::<Vec<_>>());
            // Sample 20 is late: it arrives at tick 25.
            if k != 20 {
                c.handle_sample(k, &ys[k as usize]).unwrap();
            }
            if k == 25 {
                c.handle_sample(20, &ys[20]).unwrap();
            }
            let u = c.tick(k).unwrap().step_inputs(0).unwrap().to_vec();
            c.handle_actuator_report(k, &u, Some(TimeDelta::ZERO))
                .unwrap();
            plant.advance(&[u[0] / 42.0 + 0.05, u[1] / 42.0 - 0.02]);
            if k == 22 {
                // Estimated with the (mismatched) nominal model: not the true value.
                let mut est = [0.0; 2];
                c.output_history(20, &mut est);
                assert_ne!(est.to_vec(), ys[20]);
            }
        }
        let mut got = [0.0; 2];
        c.output_history(20, &mut got);
        assert!((got[0] - ys[20][0]).abs() < 1e-12 && (got[1] - ys[20][1]).abs() < 1e-12);
    }

    #[test]
    fn horizon_follows_the_newest_reported_delay() {
        let mut c = controller(&GpcNcsConfig::default());
        // Every horizon Hu = 4 … 20 is built at start-up.
        assert_eq!(c.counters().gain_rebuilds, 17);
        let mut k = 0u64;
        let mut step = |c: &mut GpcNcs, tau: Option<i64>| {
            c.handle_sample(k, &[0.0, 0.0]).unwrap();
            if k > 0 {
                c.handle_actuator_report(k - 1, &[0.0, 0.0], tau.map(TimeDelta::from_nanos))
                    .unwrap();
            }
            let n = c.tick(k).unwrap().steps();
            k += 1;
            (c.last_tick_info().hu, n)
        };
        assert_eq!(step(&mut c, None), (4, 5));
        assert_eq!(step(&mut c, Some(20 * 1_000_000)), (6, 7));
        assert_eq!(step(&mut c, Some(30 * 1_000_000)), (7, 8));
        assert_eq!(step(&mut c, Some(30 * 1_000_000 + 1)), (8, 9));
        assert_eq!(step(&mut c, Some(-5)), (4, 5)); // clock error: never below zero steps
        assert_eq!(step(&mut c, Some(1_000_000_000)), (20, 21)); // bounded by hu-max
        // An older report does not override a newer one.
        c.handle_actuator_report(2, &[0.0, 0.0], Some(TimeDelta::ZERO))
            .unwrap_err(); // duplicate of step 2
        let before = c.counters().gain_rebuilds;
        for _ in 0..3 {
            step(&mut c, Some(20 * 1_000_000));
            step(&mut c, Some(30 * 1_000_000));
        }
        // Both horizons were cached: switching back and forth costs no rebuild.
        assert_eq!(c.counters().gain_rebuilds, before);
        assert_eq!(before, 17);
        // With a small cache the first use of a horizon rebuilds once, later uses hit.
        let mut config = GpcNcsConfig::default();
        config.gpc.gain_cache = 4;
        let mut c = controller(&config);
        assert_eq!(c.counters().gain_rebuilds, 1);
        for _ in 0..3 {
            step(&mut c, Some(20 * 1_000_000));
            step(&mut c, Some(30 * 1_000_000));
        }
        assert_eq!(c.counters().gain_rebuilds, 3);
    }

    #[test]
    fn weight_schedule_switches_with_the_smoothed_round_trip() {
        let mut config = GpcNcsConfig::default();
        config.weights.enabled = true;
        let mut c = controller(&config);
        // Round trip = τ_sc·h + τ_ca; hold τ_sc = 0 and step τ_ca up.
        let mut weights = Vec::new();
        for k in 0..200u64 {
            let tau_ms = if k < 50 {
                5
            } else if k < 100 {
                15
            } else if k < 150 {
                22
            } else {
                40
            };
            c.handle_sample(k, &[0.0, 0.0]).unwrap();
            if k > 0 {
                c.handle_actuator_report(k - 1, &[0.0, 0.0], Some(TimeDelta::from_millis(tau_ms)))
                    .unwrap();
            }
            c.tick(k).unwrap();
            weights.push((c.last_tick_info().tau_hat_ms, c.last_tick_info().weight));
        }
        for (tau, w) in &weights {
            let want = if *tau < 10.0 {
                0.2
            } else if *tau < 20.0 {
                0.1
            } else if *tau < 25.0 {
                0.01
            } else {
                0.005
            };
            assert_eq!(*w, want, "tau_hat {tau}");
        }
        let seen: Vec<f64> = weights.iter().map(|(_, w)| *w).collect();
        for w in [0.2, 0.1, 0.01, 0.005] {
            assert!(seen.contains(&w), "weight {w} never scheduled");
        }
    }

    #[test]
    fn startup_excitation_sends_prbs_then_controls() {
        let mut config = GpcNcsConfig::default();
        config.rls.enabled = true;
        config.rls.excitation.enabled = true;
        config.rls.excitation.max_steps = 30;
        let mut c = controller(&config);
        let mut plant = Simulator::new(Carima::manipulator_nominal());
        for k in 0..60u64 {
            let y: Vec<f64> = plant.output().iter().map(|v| v * 25.0).collect();
            c.handle_sample(k, &y).unwrap();
            let plan = c.tick(k).unwrap();
            let u = plan.step_inputs(0).unwrap().to_vec();
            let exciting = c.last_tick_info().exciting;
            if k < 30 {
                assert!(exciting);
                assert!(
                    (u[0].abs() - 7.0).abs() < 1e-12 && (u[1].abs() - 7.0).abs() < 1e-12,
                    "{u:?}"
                );
            }
            if k > 32 {
                assert!(!exciting);
            }
            c.handle_actuator_report(k, &u, Some(TimeDelta::ZERO))
                .unwrap();
            plant.advance(&[u[0] / 42.0, u[1] / 42.0]);
        }
        assert!(c.counters().rls_updates >= 55);
    }

    #[test]
    fn deadband_term_is_added_to_the_plan_only() {
        let mut config = GpcNcsConfig::default();
        config.deadband.enabled = true;
        config.reference = ReferenceList::All(ReferenceConfig::Constant { value: 5.0 });
        let mut with = controller(&config);
        config.deadband.enabled = false;
        let mut without = controller(&config);
        with.handle_sample(0, &[0.0, 0.0]).unwrap();
        without.handle_sample(0, &[0.0, 0.0]).unwrap();
        let a = with.tick(0).unwrap().inputs.to_vec();
        let b = without.tick(0).unwrap().inputs.to_vec();
        // y(k) = 0 < r = 5 mm: +2 mA on the first element.
        assert!((a[0] - b[0] - 2.0).abs() < 1e-12 && (a[1] - b[1] - 2.0).abs() < 1e-12);
        let (mut ua, mut ub) = ([0.0; 2], [0.0; 2]);
        with.input_history(0, &mut ua);
        without.input_history(0, &mut ub);
        assert_eq!(ua, ub, "history without the dead-band term");
    }

    #[test]
    fn config_round_trips_through_toml() {
        let text = r#"
            input-history = "expected"
            [gpc]
            alpha = 2
            q = [0.1, 0.2]
            [estimator]
            mode = "recursive"
            [weights]
            enabled = true
            [rls]
            enabled = true
            lambda = 0.99
            [reference]
            kind = "sine"
            amplitude = 5.0
            period = "2s"
        "#;
        let cfg: GpcNcsConfig = toml::from_str(text).unwrap();
        assert_eq!(cfg.gpc.alpha, 2);
        assert_eq!(
            cfg.estimator.mode,
            crate::estimator::EstimatorMode::Recursive
        );
        assert!(GpcNcs::new(&cfg, H).is_ok());
        let back: GpcNcsConfig = toml::from_str(&toml::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
        assert!(toml::from_str::<GpcNcsConfig>("[gpc]\nalpha = 1\nbogus = 2").is_err());
        let bad = GpcNcsConfig {
            gpc: GpcConfig {
                q: vec![0.1, 0.2, 0.3],
                ..Default::default()
            },
            ..Default::default()
        };
        assert!(matches!(
            GpcNcs::new(&bad, H),
            Err(ControllerConfigError::Channels { name: "gpc.q", .. })
        ));
        assert!(GpcNcs::new(&GpcNcsConfig::default(), TimeDelta::ZERO).is_err());
    }
}
