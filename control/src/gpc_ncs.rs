//! The thesis's predictive networked controller (`gpc-ncs`, Ch. 3; reference §9): the program
//! steps of one controller tick, as a sans-IO core.
//!
//! Drive it with explicit sample indices, never a clock:
//!
//! ```no_run
//! # use ncs_control::gpc_ncs::{GpcNcs, GpcNcsConfig};
//! let mut ctrl = GpcNcs::new(&GpcNcsConfig::default(), 10_000_000).unwrap();
//! # let (k, j, y, applied, tau_ca) = (0u64, 0u64, [0.0, 0.0], [0.0, 0.0], Some(20_000_000));
//! // For every sensor packet delivered since the last tick (any order):
//! let _ = ctrl.on_sensor(j, &y);                        // y(j) in mm
//! let _ = ctrl.on_actuator_report(j.wrapping_sub(1), &applied, tau_ca); // what was applied at j−1
//! // At tick k:
//! if let Some(plan) = ctrl.tick(k) {
//!     // send plan.inputs (mA) for steps plan.first_step.. to the actuator
//! }
//! ```
//!
//! Per tick (reference §9.2): RLS on the newly measured samples (optional); the newest
//! measurement `k_new` gives `τ_sc = k − k_new`; the estimator fills `y(k_new+1 … k)`; the
//! latest `τ_ca` sets `Hu = α + ⌈τ_ca/h⌉ + β`, `H2 = Hu + 1`; the EWMA of the round trip
//! schedules the weights (optional); the GPC computes the moves; the plan `u(k … k+Hu)` is
//! clipped, scaled to physical units, dead-band compensated (optional) and returned; the input
//! history is updated per [`InputHistoryMode`].
//!
//! Bad input is counted and dropped, never a panic: samples of the wrong width, non-finite,
//! from the future, duplicated, or older than the history; a tick that would produce
//! non-finite inputs returns `None` and is counted.

use serde::{Deserialize, Serialize};

use crate::carima::{Carima, ModelConfig, ModelError};
use crate::deadband::{DeadbandConfig, compensation};
use crate::estimator::{Estimator, EstimatorConfig};
use crate::gpc::{Gpc, GpcConfig, GpcError, Horizons, Weights, per_channel, plan_from_moves};
use crate::horizon::{DelayEwma, HorizonRule, ScheduledWeight, WeightScheduleConfig, delay_steps};
use crate::plan::{Plan, PlanStore};
pub use crate::reference::ReferenceList;
use crate::reference::{Reference, ReferenceError};
use crate::ring::{IndexedRing, SlotState};
use crate::rls::{Excitation, Rls, RlsConfig, RlsError};

/// Which inputs the controller's history holds (reference §9.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InputHistoryMode {
    /// The first element of the plan computed at each tick (literal reading; unstable at
    /// round trips of 6 steps and more; ablation only).
    Computed,
    /// The element the actuator is expected to apply, from the remembered plans and the latest
    /// `τ_ca`.
    Expected,
    /// The actuator's reports of what it applied; `expected` until a report arrives.
    #[default]
    Reported,
}

/// Physical units per normalised unit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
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
    /// The RLS settings.
    #[error("rls: {0}")]
    Rls(#[from] RlsError),
    /// The GPC rejects the weights or horizons.
    #[error("gpc: {0}")]
    Gpc(#[from] GpcError),
}

/// Why a sensor sample or actuator report was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SampleError {
    /// Wrong number of values.
    #[error("expected {want} values, got {got}")]
    Width {
        /// Values given.
        got: usize,
        /// Values expected.
        want: usize,
    },
    /// A value is NaN or infinite.
    #[error("non-finite value")]
    NonFinite,
    /// The index is after the next tick.
    #[error("index {0} is in the future")]
    Future(u64),
    /// The index is older than the history.
    #[error("index {0} is older than the history")]
    Stale(u64),
    /// The index was already measured (or reported).
    #[error("index {0} already received")]
    Duplicate(u64),
}

/// Event counters (a serde snapshot for the node's observer and trace).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct GpcNcsCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Plans produced.
    pub plans: u64,
    /// Ticks refused because `k` did not increase.
    pub non_monotonic_ticks: u64,
    /// Ticks that produced non-finite values (nothing sent).
    pub non_finite: u64,
    /// Ticks with more than `tau-max` samples missing (nothing sent).
    pub sensor_link_failed: u64,
    /// Ticks where the GPC failed (nothing sent).
    pub solver_failed: u64,
    /// Sensor samples accepted.
    pub samples: u64,
    /// Sensor samples dropped (any cause).
    pub samples_dropped: u64,
    /// Actuator reports accepted.
    pub reports: u64,
    /// Actuator reports dropped.
    pub reports_dropped: u64,
    /// RLS updates applied.
    pub rls_updates: u64,
    /// RLS updates refused or models rejected.
    pub rls_rejected: u64,
    /// Gains rebuilt.
    pub gain_rebuilds: u64,
}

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
}

/// The `gpc-ncs` controller core.
#[derive(Debug)]
pub struct GpcNcs {
    p: usize,
    m: usize,
    period_ns: i64,
    h1: usize,
    rule: HorizonRule,
    mode: InputHistoryMode,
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
    y: IndexedRing,
    u: IndexedRing,
    plans: PlanStore,
    newest_measured: i64,
    newest_report: i64,
    tau_ca_ns: i64,
    last_tick: Option<i64>,
    rls_next: i64,
    reference_buf: Vec<f64>,
    plan_buf: Vec<f64>,
    out_buf: Vec<f64>,
    scratch_p: Vec<f64>,
    scratch_m: Vec<f64>,
    moves: Vec<f64>,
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

impl GpcNcs {
    /// A controller from its configuration and the sampling period `h` in nanoseconds.
    pub fn new(config: &GpcNcsConfig, period_ns: i64) -> Result<Self, ControllerConfigError> {
        let model = config.model.build()?;
        let references = config.reference.build(model.outputs())?;
        Self::with_model(config, model, references, period_ns)
    }

    /// As [`GpcNcs::new`], with the model and references given directly (the configuration's
    /// `model` and `reference` are ignored).
    pub fn with_model(
        config: &GpcNcsConfig,
        model: Carima,
        references: Vec<Reference>,
        period_ns: i64,
    ) -> Result<Self, ControllerConfigError> {
        let (p, m) = (model.outputs(), model.inputs());
        let g = &config.gpc;
        if period_ns <= 0 {
            return Err(ControllerConfigError::Range("period must be positive"));
        }
        if g.h1 == 0 || g.hu_max == 0 || g.alpha + g.beta == 0 || g.alpha + g.beta + 1 < g.h1 {
            return Err(ControllerConfigError::Range(
                "need h1 >= 1, hu-max >= 1 and alpha + beta + 1 >= h1 >= 1",
            ));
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
        Ok(Self {
            p,
            m,
            period_ns,
            h1: g.h1,
            rule,
            mode: config.input_history,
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
            y: IndexedRing::new(p, history_len),
            u: IndexedRing::new(m, history_len),
            plans: PlanStore::new(m, g.hu_max + 1, plan_capacity),
            newest_measured: -1,
            newest_report: -1,
            tau_ca_ns: 0,
            last_tick: None,
            rls_next: 0,
            reference_buf: vec![0.0; h2_max * p],
            plan_buf: vec![0.0; (g.hu_max + 1) * m],
            out_buf: vec![0.0; (g.hu_max + 1) * m],
            scratch_p: vec![0.0; p],
            scratch_m: vec![0.0; m],
            moves: Vec::with_capacity(g.hu_max * m),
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
        self.rls_next = self.newest_measured + 1;
        Ok(())
    }
    /// Whether online identification runs.
    pub fn rls_enabled(&self) -> bool {
        self.rls.is_some()
    }
    /// The output history value at `k` in physical units (measured or estimated), for traces.
    pub fn output_history(&self, k: i64, out: &mut [f64]) {
        for (i, v) in self.y.get(k).iter().enumerate() {
            out[i] = v * self.out_scale[i];
        }
    }
    /// The input history value at `k` in physical units, for traces.
    pub fn input_history(&self, k: i64, out: &mut [f64]) {
        for (i, v) in self.u.get(k).iter().enumerate() {
            out[i] = v * self.in_scale[i];
        }
    }

    /// The newest index that may be in the histories.
    fn reach(&self) -> i64 {
        self.last_tick.unwrap_or(-1).max(self.newest_measured)
    }

    fn check_index(&self, index: u64, slack: i64) -> Result<i64, SampleError> {
        let k = i64::try_from(index).map_err(|_| SampleError::Future(index))?;
        if self.last_tick.is_some_and(|last| k > last + slack) {
            return Err(SampleError::Future(index));
        }
        // A slot older than the ring would overwrite a newer sample.
        if k + (self.y.capacity().min(self.u.capacity()) as i64) <= self.reach() {
            return Err(SampleError::Stale(index));
        }
        Ok(k)
    }

    /// A sensor sample `y(k_sample)` in physical units. It replaces any estimate of that index.
    pub fn on_sensor(&mut self, k_sample: u64, outputs: &[f64]) -> Result<(), SampleError> {
        let result = self.accept_sensor(k_sample, outputs);
        match result {
            Ok(()) => self.counters.samples += 1,
            Err(_) => self.counters.samples_dropped += 1,
        }
        result
    }

    fn accept_sensor(&mut self, k_sample: u64, outputs: &[f64]) -> Result<(), SampleError> {
        if outputs.len() != self.p {
            return Err(SampleError::Width {
                got: outputs.len(),
                want: self.p,
            });
        }
        if outputs.iter().any(|v| !v.is_finite()) {
            return Err(SampleError::NonFinite);
        }
        let k = self.check_index(k_sample, 1)?;
        if self.y.state(k) == SlotState::Measured {
            return Err(SampleError::Duplicate(k_sample));
        }
        for (i, v) in outputs.iter().enumerate() {
            self.scratch_p[i] = v / self.out_scale[i];
        }
        self.y.set(k, &self.scratch_p, SlotState::Measured);
        self.newest_measured = self.newest_measured.max(k);
        Ok(())
    }

    /// The actuator's report: at `step` it applied `applied` (physical units), and the newest
    /// plan arrival it had measured by then took `tau_ca_ns` (None before any plan arrived).
    /// The newest report (by step) sets the delay used for the horizon; in `reported` mode the
    /// applied values replace the controller's expectation.
    pub fn on_actuator_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca_ns: Option<i64>,
    ) -> Result<(), SampleError> {
        let result = self.accept_report(step, applied, tau_ca_ns);
        match result {
            Ok(()) => self.counters.reports += 1,
            Err(_) => self.counters.reports_dropped += 1,
        }
        result
    }

    fn accept_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca_ns: Option<i64>,
    ) -> Result<(), SampleError> {
        if applied.len() != self.m {
            return Err(SampleError::Width {
                got: applied.len(),
                want: self.m,
            });
        }
        if applied.iter().any(|v| !v.is_finite()) {
            return Err(SampleError::NonFinite);
        }
        let s = self.check_index(step, 1)?;
        if self.u.state(s) == SlotState::Measured {
            return Err(SampleError::Duplicate(step));
        }
        if s > self.newest_report {
            self.newest_report = s;
            if let Some(tau) = tau_ca_ns {
                self.tau_ca_ns = tau.max(0);
            }
        }
        if self.mode == InputHistoryMode::Reported {
            for (i, v) in applied.iter().enumerate() {
                self.scratch_m[i] = v / self.in_scale[i];
            }
            self.u.set(s, &self.scratch_m, SlotState::Measured);
        }
        Ok(())
    }

    /// Sets `u(t)` to the expected applied input unless a report already filled it.
    fn set_expected_input(&mut self, t: i64) {
        if self.u.state(t) == SlotState::Measured {
            return;
        }
        let delay = delay_steps(self.tau_ca_ns, self.period_ns);
        match self.plans.expected(t, delay) {
            Some(v) => self.scratch_m.copy_from_slice(v),
            None => self.scratch_m.copy_from_slice(self.u.get(t - 1)), // hold last
        }
        self.u.set(t, &self.scratch_m, SlotState::Estimated);
    }

    fn newest_measured_upto(&self, k: i64) -> i64 {
        if self.newest_measured <= k {
            return self.newest_measured;
        }
        ((k - self.y.capacity() as i64).max(0)..=k)
            .rev()
            .find(|&t| self.y.state(t) == SlotState::Measured)
            .unwrap_or(-1)
    }

    fn run_rls(&mut self, k: i64, k_new: i64) {
        let Some(rls) = self.rls.as_mut() else { return };
        let oldest = k_new - self.y.capacity() as i64 + 8;
        let mut updated = false;
        for t in self.rls_next.max(oldest).max(0)..=k_new {
            match rls.update_from_history(&self.y, &self.u, t) {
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
    pub fn tick(&mut self, k: u64) -> Option<Plan<'_>> {
        let Ok(k_i) = i64::try_from(k) else {
            self.counters.non_monotonic_ticks += 1;
            return None;
        };
        if self.last_tick.is_some_and(|last| k_i <= last) {
            self.counters.non_monotonic_ticks += 1;
            return None;
        }
        self.counters.ticks += 1;
        // Inputs of ticks that were skipped: what the actuator is expected to have applied.
        if let Some(last) = self.last_tick {
            let from = (last + 1).max(k_i - self.u.capacity() as i64 + 1);
            for t in from..k_i {
                self.set_expected_input(t);
            }
        }
        self.last_tick = Some(k_i);
        let Some(n) = self.plan(k_i) else {
            // Nothing is sent: the actuator keeps executing the plans it has.
            self.set_expected_input(k_i);
            return None;
        };
        Some(Plan {
            computed_at: k,
            first_step: k,
            m: self.m,
            inputs: &self.out_buf[..n * self.m],
        })
    }

    /// Steps 2–13 of the tick; returns the number of plan steps written to `out_buf`.
    fn plan(&mut self, k: i64) -> Option<usize> {
        let (p, m) = (self.p, self.m);
        let k_new = self.newest_measured_upto(k);
        self.run_rls(k, k_new);
        let tau_sc = match self
            .estimator
            .fill(self.gpc.model(), &mut self.y, &self.u, k_new, k)
        {
            Ok(tau) => tau,
            Err(_) => {
                self.counters.sensor_link_failed += 1;
                return None;
            }
        };
        let tau_ca_steps = delay_steps(self.tau_ca_ns, self.period_ns);
        let h = self.rule.horizons(tau_ca_steps);
        let period_ms = self.period_ns as f64 / 1e6;
        let tau_hat = self
            .ewma
            .update(tau_sc as f64 * period_ms + self.tau_ca_ns as f64 / 1e6)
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
        // Excitation needs the identifier; switching RLS off at run time ends it.
        let exciting = self.rls.is_some() && !self.excitation.is_done();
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
        };
        let n = h.hu + 1;
        if exciting {
            for j in 0..n {
                for i in 0..m {
                    self.plan_buf[j * m + i] = self
                        .excitation
                        .value(i, k + j as i64)
                        .clamp(-self.u_limit[i], self.u_limit[i]);
                }
            }
        } else if !self.solve(k, h) {
            return None;
        }
        if self.plan_buf[..n * m].iter().any(|v| !v.is_finite()) {
            self.counters.non_finite += 1;
            return None;
        }
        self.plans.insert(k, &self.plan_buf[..n * m]);
        match self.mode {
            InputHistoryMode::Computed => {
                if self.u.state(k) != SlotState::Measured {
                    self.u.set(k, &self.plan_buf[..m], SlotState::Estimated);
                }
            }
            InputHistoryMode::Expected | InputHistoryMode::Reported => self.set_expected_input(k),
        }
        for j in 0..n {
            for i in 0..m {
                self.out_buf[j * m + i] = self.plan_buf[j * m + i] * self.in_scale[i];
            }
        }
        if let Some(i_f) = &self.deadband {
            // sgn(ŷ(k+j|k) − r(k+j)); ŷ(k|k) is the estimate y(k) (reference §11.1).
            let du_len = h.hu * m;
            for j in 0..n {
                if j == 0 {
                    self.scratch_p.copy_from_slice(self.y.get(k));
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
            return None;
        }
        self.counters.plans += 1;
        Some(n)
    }

    /// Free response, reference, moves and the clipped plan into `plan_buf`.
    fn solve(&mut self, k: i64, h: Horizons) -> bool {
        let p = self.p;
        for (row, j) in (h.h1..=h.h2).enumerate() {
            for i in 0..p {
                self.reference_buf[row * p + i] =
                    self.references[i].value(k + j as i64) / self.out_scale[i];
            }
        }
        if self.gpc.free_response(&self.y, &self.u, k, h.h2).is_err() {
            self.counters.solver_failed += 1;
            return false;
        }
        let rows = h.rows() * p;
        let du = match self
            .gpc
            .solve(h, &self.weights, &self.reference_buf[..rows])
        {
            Ok(du) => du,
            Err(_) => {
                self.counters.solver_failed += 1;
                return false;
            }
        };
        if du.iter().any(|v| !v.is_finite()) {
            // Clipping would turn ±inf into a finite limit: refuse before it gets there.
            self.counters.non_finite += 1;
            return false;
        }
        self.moves.clear();
        self.moves.extend_from_slice(du);
        self.scratch_m.copy_from_slice(self.u.get(k - 1));
        plan_from_moves(
            &self.scratch_m,
            &self.moves,
            &self.u_limit,
            &mut self.plan_buf[..(h.hu + 1) * self.m],
        );
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::carima::Simulator;
    use crate::reference::{QuinticPath, ReferenceConfig};

    const H: i64 = 10_000_000;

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
            ctrl.on_sensor(k, &y).unwrap();
            let u: Vec<f64> = ctrl.tick(k).unwrap().step(0).to_vec();
            ctrl.on_actuator_report(k, &u, Some(0)).unwrap();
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
            c.on_sensor(0, &[1.0]),
            Err(SampleError::Width { got: 1, want: 2 })
        );
        assert_eq!(
            c.on_sensor(0, &[f64::NAN, 0.0]),
            Err(SampleError::NonFinite)
        );
        c.on_sensor(0, &[1.0, 1.0]).unwrap();
        assert_eq!(c.on_sensor(0, &[2.0, 2.0]), Err(SampleError::Duplicate(0)));
        assert!(c.tick(0).is_some());
        assert!(c.tick(0).is_none(), "same tick twice");
        assert_eq!(c.on_sensor(5, &[0.0, 0.0]), Err(SampleError::Future(5)));
        assert_eq!(
            c.on_sensor(u64::MAX, &[0.0, 0.0]),
            Err(SampleError::Future(u64::MAX))
        );
        // Far ahead: samples older than the history are refused instead of aliasing.
        for k in 1..400 {
            c.on_sensor(k, &[0.0, 0.0]).unwrap();
            c.tick(k).unwrap();
        }
        assert!(matches!(
            c.on_sensor(3, &[0.0, 0.0]),
            Err(SampleError::Stale(3))
        ));
        assert_eq!(
            c.on_actuator_report(398, &[0.0], None),
            Err(SampleError::Width { got: 1, want: 2 })
        );
        c.on_actuator_report(398, &[0.0, 0.0], None).unwrap();
        assert_eq!(
            c.on_actuator_report(398, &[0.0, 0.0], None),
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
        c.on_sensor(0, &[1.0]).unwrap();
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
        c.on_sensor(0, &[0.0, 0.0]).unwrap();
        for k in 0..=5 {
            assert!(c.tick(k).is_some());
        }
        assert!(c.tick(6).is_none());
        assert_eq!(c.counters().sensor_link_failed, 1);
        c.on_sensor(7, &[0.0, 0.0]).unwrap();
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
                c.on_sensor(k, &ys[k as usize]).unwrap();
            }
            if k == 25 {
                c.on_sensor(20, &ys[20]).unwrap();
            }
            let u = c.tick(k).unwrap().step(0).to_vec();
            c.on_actuator_report(k, &u, Some(0)).unwrap();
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
            c.on_sensor(k, &[0.0, 0.0]).unwrap();
            if k > 0 {
                c.on_actuator_report(k - 1, &[0.0, 0.0], tau).unwrap();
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
        c.on_actuator_report(2, &[0.0, 0.0], Some(0)).unwrap_err(); // duplicate of step 2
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
            c.on_sensor(k, &[0.0, 0.0]).unwrap();
            if k > 0 {
                c.on_actuator_report(k - 1, &[0.0, 0.0], Some(tau_ms * 1_000_000))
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
            c.on_sensor(k, &y).unwrap();
            let plan = c.tick(k).unwrap();
            let u = plan.step(0).to_vec();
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
            c.on_actuator_report(k, &u, Some(0)).unwrap();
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
        with.on_sensor(0, &[0.0, 0.0]).unwrap();
        without.on_sensor(0, &[0.0, 0.0]).unwrap();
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
            period = 200.0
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
        assert!(GpcNcs::new(&GpcNcsConfig::default(), 0).is_err());
    }
}
