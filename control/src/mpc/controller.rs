//! The `mpc` controller core (thesis Ch. 4): at each tick the extended observer fills the
//! state up to `k`, the condensed QP is solved from a warm start (the previous plan shifted to
//! `k`), and the *whole* plan `u(k … k+H−1)` is returned for the actuator to buffer; the
//! actuator applies element `k − k_c` of the newest plan it holds (thesis §4.1 and §4.3.2).
//!
//! Drive it like [`crate::gpc_ncs::GpcNcs`]:
//!
//! ```
//! use ncs_control::mpc::{Mpc, MpcConfig};
//! use ncs_protocol::time::TimeDelta;
//! let mut ctrl = Mpc::new(&MpcConfig::default(), TimeDelta::from_millis(10)).unwrap();
//! // State packet for sample 0 in physical units (mm, mm/s, psi, psi): a 5 mm offset.
//! ctrl.handle_sample(0, &[5.0, 0.0, 0.0, 0.0]).unwrap();
//! let plan = ctrl.tick(0).unwrap();
//! assert_eq!((plan.first_step, plan.steps(), plan.inputs_per_step), (0, 15, 1)); // u(0) … u(14), in mA
//! // Later: ctrl.handle_actuator_report(step, &applied_ma, Some(tau_ca)) for each report.
//! ```
//!
//! Per tick: the newest measured state `k_n ≤ k` gives `τ_sc = k − k_n`; the observer
//! propagates it to `k` with the input history (actuator reports, else the element of the
//! remembered plans the actuator is expected to apply under the latest `τ_ca`); the QP is
//! solved within the iteration cap and the caller's deadline; a finite plan is always
//! returned, or `None` with a counter. A plan cut short by the budget is feasible (the
//! active-set iterates are) but suboptimal, and counted.

use nalgebra::{DMatrix, DVector};
use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use super::condensed::{CondensedMpc, DesignError, MpcDesign, StateBound};
use super::explicit::{ExplicitMpc, Hit, ParametricQp};
use super::model::{
    ModelError, StateSpace, THESIS_X_AXIS_A, THESIS_X_AXIS_B, THESIS_X_AXIS_INPUT_SCALE,
    THESIS_X_AXIS_STATE_SCALE, discrete_lyapunov,
};
use super::observer::StateObserver;
use super::qp::{DenseQp, QpError, QpOutcome, QpSettings, QpStatus};
use crate::history::{HistoryShape, InputHistoryMode, LoopHistory, NoPlanInput, SampleError};
use crate::horizon::delay_steps;
use crate::law::{
    ControlLaw, HandOver, LawCounters, LawTickInfo, NoPlan, ParameterError, ParameterInfo, checked,
    indexed,
};
use ncs_protocol::PlanView;

/// The prediction model: `A` (n×n) and `B` (n×m), row-major, normalised units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct StateSpaceConfig {
    /// `A`, one list per row.
    #[serde(default = "default_a")]
    pub a: Vec<Vec<f64>>,
    /// `B`, one list per row.
    #[serde(default = "default_b")]
    pub b: Vec<Vec<f64>>,
}

fn default_a() -> Vec<Vec<f64>> {
    THESIS_X_AXIS_A.iter().map(|r| r.to_vec()).collect()
}
fn default_b() -> Vec<Vec<f64>> {
    THESIS_X_AXIS_B.iter().map(|v| vec![*v]).collect()
}

impl Default for StateSpaceConfig {
    fn default() -> Self {
        Self {
            a: default_a(),
            b: default_b(),
        }
    }
}

/// A soft state bound in normalised units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct StateBoundConfig {
    /// State index (0-based; 1 is the velocity of the thesis model).
    pub state: usize,
    /// Lower bound.
    pub min: f64,
    /// Upper bound.
    pub max: f64,
}

/// The `mpc` controller settings (the experiment file's `[controller]` for `strategy = "mpc"`).
/// Weights, bounds and states are in the model's normalised units; `scaling` converts the
/// sensor packets and the plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct MpcConfig {
    /// Prediction model (default: the thesis's X axis, (2.17)).
    #[serde(default)]
    pub model: StateSpaceConfig,
    /// Horizon `H` = plan length (thesis §4.6: 15).
    #[serde(default = "default_horizon")]
    pub horizon: usize,
    /// Diagonal of `Q` (one per state, or one for all).
    #[serde(default = "default_q")]
    pub q: Vec<f64>,
    /// Diagonal of `R` (one per input, or one for all).
    #[serde(default = "default_r")]
    pub r: Vec<f64>,
    /// `P0 = c·U∞` with `U∞ = Q + AᵀU∞A` (thesis §4.6: 0.5).
    #[serde(default = "default_terminal_fraction")]
    pub terminal_fraction: f64,
    /// Input lower bound (per input or one for all).
    #[serde(default = "default_u_min")]
    pub u_min: Vec<f64>,
    /// Input upper bound.
    #[serde(default = "default_u_max")]
    pub u_max: Vec<f64>,
    /// Optional rate bound `|u(k+i) − u(k+i−1)|`.
    #[serde(default)]
    pub du_max: Option<Vec<f64>>,
    /// Soft state bounds (default: the thesis's `|ẏ| ≤ 0.1`).
    #[serde(default = "default_state_bounds")]
    pub state_bounds: Vec<StateBoundConfig>,
    /// Exact-penalty weight `ρ₁` on each slack (one slack per soft bound and predicted step).
    /// It must exceed the multiplier of every softened row of the hard problem for the soft
    /// problem to return the hard plan whenever one exists. The default 1e5 is two orders
    /// of magnitude above the largest such multiplier measured on the thesis's design
    /// (test `exact_penalty_weight_exceeds_the_hard_multipliers` in `mpc::tests`), and low
    /// enough that the QP stays well conditioned (the Hessian's entries are up to ~1e4).
    #[serde(default = "default_slack_penalty")]
    pub slack_penalty: f64,
    /// Quadratic slack weight `ρ₂` (per slack; keeps the Hessian positive definite).
    #[serde(default = "default_slack_quadratic")]
    pub slack_quadratic: f64,
    /// The linear slack weight used when the hard problem is infeasible (the exact solve
    /// needed a slack): the tick is re-solved from the exact solution with this weight in
    /// place of `slack-penalty`, keeping `slack-quadratic`.
    ///
    /// Why: the exact penalty makes "least violation over the horizon" the first goal. On the
    /// thesis's model a rise of the input first drives the velocity *down* for about 25
    /// steps (its step response dips to −0.92 before it settles at +0.87), so with H = 15 the
    /// plan of least violation from a state beyond `|ẏ| ≤ 0.1` holds the input at its
    /// bound, which keeps the velocity where it is: the loop locks at u = −0.2,
    /// ẏ = −0.175, y = −0.256 mm for good (docs/mpc.md). Escaping needs the regulation cost
    /// to outweigh the extra violation, which an exact weight forbids. The default 0 leaves
    /// the quadratic `ρ₂ s²` only while the bounds cannot hold; the plan is then close to
    /// the input-bounded one, and the bound is exact again once the state can satisfy it.
    /// Set it to `slack-penalty` for the pure exact penalty (least violation, no re-solve).
    #[serde(default)]
    pub infeasible_slack_penalty: f64,
    /// Wall-clock budget of the QP per tick (`qp-budget = "2ms"`; kept in µs), for the
    /// controller daemon (it builds the
    /// deadline closure from its monotonic clock; default: a fifth of the period). The core
    /// never reads a clock and the virtual-time testbed ignores this, so its runs stay
    /// deterministic with `max-iterations` as their only budget.
    #[schemars(with = "Option<ncs_protocol::unit_serde::DurationSchema>")]
    #[serde(
        rename = "qp-budget",
        default,
        with = "ncs_protocol::unit_serde::opt_micros_u64",
        skip_serializing_if = "Option::is_none"
    )]
    pub qp_budget_us: Option<u64>,
    /// An explicit-MPC tree file (`ncs analyze explicit FILE --out TREE`) to take plans from
    /// instead of the online QP where it has a region for the state (the QP elsewhere). The
    /// experiment loader resolves it against the experiment file's directory, reads it into
    /// [`MpcConfig::explicit`] and refuses a tree built for another design.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub explicit_tree: Option<std::path::PathBuf>,
    /// The tree read from `explicit-tree` (set by the loader; not part of the file).
    #[serde(skip)]
    pub explicit: Option<std::sync::Arc<ExplicitMpc>>,
    /// QP iteration cap per tick (the time budget is the caller's deadline callback).
    #[serde(default = "default_max_iterations")]
    pub max_iterations: usize,
    /// Observer innovation gain `g` (`L′ = g·I`).
    #[serde(default)]
    pub innovation_gain: f64,
    /// Most samples the observer may bridge before the tick fails.
    #[serde(default = "default_tau_max")]
    pub tau_max: usize,
    /// Which inputs the observer's history holds.
    #[serde(default)]
    pub input_history: InputHistoryMode,
    /// Physical units per normalised state (mm, mm/s, psi, psi).
    #[serde(default = "default_state_scale")]
    pub state_scale: Vec<f64>,
    /// Physical units per normalised input (mA).
    #[serde(default = "default_input_scale")]
    pub input_scale: Vec<f64>,
    /// What the sensor sends: the full state of `model` (`"state"`), or the plant's outputs
    /// only (`"output"`: the CARIMA model, scaling, estimator and identification `rls` of
    /// `[controller.gpc]`, `q` one per output, `r` the weight on `Δu`, no `state-bounds`).
    #[serde(default)]
    pub feedback: MpcFeedback,
    /// With `feedback = "output"`: plan from the step where the plan takes effect (the
    /// `gpc-ncs` delay compensation; its `horizon` is not used, the QP keeps `H`).
    #[serde(default)]
    pub compensation: crate::delay_compensation::CompensationConfig,
}

/// What the `mpc` law is fed back.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum MpcFeedback {
    /// The full state of `model`, sensed (thesis Ch. 4).
    #[default]
    State,
    /// The outputs only, with the experiment's CARIMA model in its incremental realisation.
    Output,
}

fn default_horizon() -> usize {
    15
}
fn default_q() -> Vec<f64> {
    vec![1.0, 10.0, 0.001, 0.001]
}
fn default_r() -> Vec<f64> {
    vec![100.0]
}
fn default_terminal_fraction() -> f64 {
    0.5
}
fn default_u_min() -> Vec<f64> {
    vec![-0.2]
}
fn default_u_max() -> Vec<f64> {
    vec![0.2]
}
fn default_state_bounds() -> Vec<StateBoundConfig> {
    vec![StateBoundConfig {
        state: 1,
        min: -0.1,
        max: 0.1,
    }]
}
fn default_slack_penalty() -> f64 {
    1e5
}
fn default_slack_quadratic() -> f64 {
    10.0
}
fn default_max_iterations() -> usize {
    200
}
fn default_tau_max() -> usize {
    20
}
fn default_state_scale() -> Vec<f64> {
    THESIS_X_AXIS_STATE_SCALE.to_vec()
}
fn default_input_scale() -> Vec<f64> {
    vec![THESIS_X_AXIS_INPUT_SCALE]
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            model: StateSpaceConfig::default(),
            horizon: default_horizon(),
            q: default_q(),
            r: default_r(),
            terminal_fraction: default_terminal_fraction(),
            u_min: default_u_min(),
            u_max: default_u_max(),
            du_max: None,
            state_bounds: default_state_bounds(),
            slack_penalty: default_slack_penalty(),
            slack_quadratic: default_slack_quadratic(),
            infeasible_slack_penalty: 0.0,
            qp_budget_us: None,
            explicit_tree: None,
            explicit: None,
            max_iterations: default_max_iterations(),
            innovation_gain: 0.0,
            tau_max: default_tau_max(),
            input_history: InputHistoryMode::default(),
            state_scale: default_state_scale(),
            input_scale: default_input_scale(),
            feedback: MpcFeedback::State,
            compensation: crate::delay_compensation::CompensationConfig::default(),
        }
    }
}

/// Why an `mpc` configuration is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MpcConfigError {
    /// The model (or `U∞`).
    #[error("model: {0}")]
    Model(#[from] ModelError),
    /// The QP design.
    #[error("design: {0}")]
    Design(#[from] DesignError),
    /// The QP solver.
    #[error("qp: {0}")]
    Qp(#[from] QpError),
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
}

fn per_channel(values: &[f64], n: usize, name: &'static str) -> Result<Vec<f64>, MpcConfigError> {
    match values.len() {
        1 => Ok(vec![values[0]; n]),
        l if l == n => Ok(values.to_vec()),
        got => Err(MpcConfigError::Channels { name, got, want: n }),
    }
}

impl MpcConfig {
    /// The model and QP design this configuration describes (`P0 = c·U∞` solved here).
    pub fn design(&self) -> Result<(StateSpace, MpcDesign), MpcConfigError> {
        let model = StateSpace::from_rows(&self.model.a, &self.model.b)?;
        let (n, m) = (model.states(), model.inputs());
        let q = per_channel(&self.q, n, "q")?;
        let r = per_channel(&self.r, m, "r")?;
        if q.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(MpcConfigError::Range("q must be positive (Q ≻ 0)"));
        }
        if r.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(MpcConfigError::Range("r must be positive (R ≻ 0)"));
        }
        if !(self.terminal_fraction.is_finite() && self.terminal_fraction >= 0.0) {
            return Err(MpcConfigError::Range("terminal-fraction must be >= 0"));
        }
        let q = DMatrix::from_diagonal(&DVector::from_vec(q));
        let p0 = discrete_lyapunov(model.a(), &q)? * self.terminal_fraction;
        let design = MpcDesign {
            horizon: self.horizon,
            r: DMatrix::from_diagonal(&DVector::from_vec(r)),
            q,
            p0,
            u_min: per_channel(&self.u_min, m, "u-min")?,
            u_max: per_channel(&self.u_max, m, "u-max")?,
            du_max: self
                .du_max
                .as_ref()
                .map(|d| per_channel(d, m, "du-max"))
                .transpose()?,
            state_bounds: self
                .state_bounds
                .iter()
                .map(|b| StateBound {
                    state: b.state,
                    min: b.min,
                    max: b.max,
                })
                .collect(),
            slack_linear: self.slack_penalty,
            slack_quadratic: self.slack_quadratic,
        };
        Ok((model, design))
    }
}

pub use crate::counters::MpcCounters;

/// What the last tick decided, for the trace.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct MpcTickInfo {
    /// The tick.
    pub k: i64,
    /// Newest measured sample.
    pub k_new: i64,
    /// `τ_sc` in steps.
    pub tau_sc_steps: usize,
    /// Latest `⌈τ_ca/h⌉` (the expected-input lookup uses it).
    pub tau_ca_steps: usize,
    /// QP iterations.
    pub qp_iterations: usize,
    /// Whether the QP reached optimality.
    pub optimal: bool,
    /// Largest slack (0 when the state bounds held).
    pub max_slack: f64,
    /// Predicted steps (summed over the soft bounds) whose slack is positive.
    pub softened_steps: usize,
    /// QP objective (cost minus the state-only constant).
    pub objective: f64,
}

/// A slack above this (normalised units) counts as a softened bound; below it is round-off
/// of the feasible start's margin.
const SLACK_USED: f64 = 1e-9;

/// The `mpc` controller core.
#[derive(Debug)]
pub struct Mpc {
    n: usize,
    m: usize,
    period: TimeDelta,
    model: StateSpace,
    problem: CondensedMpc,
    qp: DenseQp,
    settings: QpSettings,
    slack_penalty: f64,
    infeasible_penalty: f64,
    observer: StateObserver,
    history: LoopHistory,
    state_scale: Vec<f64>,
    in_scale: Vec<f64>,
    last_plan_at: Option<i64>,
    x_hat: Vec<f64>,
    f: Vec<f64>,
    w: Vec<f64>,
    z: Vec<f64>,
    guess: Vec<f64>,
    plan_buf: Vec<f64>,
    out_buf: Vec<f64>,
    info: MpcTickInfo,
    counters: MpcCounters,
    explicit: Option<ExplicitMpc>,
    /// The configuration the QP was designed from, per-channel lists expanded, kept to
    /// redesign the QP when a weight is tuned at run time (`None` when the design was given
    /// directly: [`Mpc::with_design`]).
    design_source: Option<MpcConfig>,
}

/// The weights that can be tuned at run time: a change redesigns the QP (`P0` included) from
/// the configuration with the new value, as [`Mpc::new`] would have built it.
const WEIGHT_MAX: f64 = 1e12;

impl Mpc {
    /// A controller from its configuration and the sampling period `h`.
    pub fn new(config: &MpcConfig, period: TimeDelta) -> Result<Self, MpcConfigError> {
        let (model, design) = config.design()?;
        let (n, m) = (model.states(), model.inputs());
        let mut mpc = Self::with_design(config, model, &design, period)?;
        if let Some(tree) = &config.explicit {
            mpc.set_explicit(config, ExplicitMpc::clone(tree))?;
        }
        mpc.design_source = Some(MpcConfig {
            q: per_channel(&config.q, n, "q")?,
            r: per_channel(&config.r, m, "r")?,
            explicit: None,
            explicit_tree: None,
            ..config.clone()
        });
        Ok(mpc)
    }

    /// Redesigns the QP from `config` (same model and horizon, other weights). The old design
    /// stays if the new one is refused.
    fn redesign(&mut self, config: MpcConfig) -> Result<(), MpcConfigError> {
        let (model, design) = config.design()?;
        let problem = CondensedMpc::new(&model, &design)?;
        if (
            problem.variables(),
            problem.constraints(),
            problem.plan_len(),
        ) != (
            self.problem.variables(),
            self.problem.constraints(),
            self.problem.plan_len(),
        ) {
            return Err(MpcConfigError::Range(
                "a weight change must keep the QP's size",
            ));
        }
        let qp = DenseQp::new(problem.hessian(), problem.constraint_matrix())?;
        self.problem = problem;
        self.qp = qp;
        self.design_source = Some(config);
        Ok(())
    }

    /// As [`Mpc::new`] with the model and design given directly (the configuration's model,
    /// weights and bounds are ignored; its observer, history, budget and scaling are used).
    pub fn with_design(
        config: &MpcConfig,
        model: StateSpace,
        design: &MpcDesign,
        period: TimeDelta,
    ) -> Result<Self, MpcConfigError> {
        if period <= TimeDelta::ZERO {
            return Err(MpcConfigError::Range("period must be positive"));
        }
        if config.max_iterations == 0 {
            return Err(MpcConfigError::Range("max-iterations must be at least 1"));
        }
        if !(config.infeasible_slack_penalty.is_finite() && config.infeasible_slack_penalty >= 0.0)
        {
            return Err(MpcConfigError::Range(
                "infeasible-slack-penalty must be finite and >= 0",
            ));
        }
        if config.feedback == MpcFeedback::Output {
            return Err(MpcConfigError::Range(
                "feedback = \"output\" is the law OutputMpc (mpc::output_feedback), built from the CARIMA model",
            ));
        }
        if config.compensation.enabled {
            return Err(MpcConfigError::Range(
                "compensation needs feedback = \"output\"",
            ));
        }
        if !config.innovation_gain.is_finite() {
            return Err(MpcConfigError::Range("innovation-gain must be finite"));
        }
        let (n, m) = (model.states(), model.inputs());
        let state_scale = per_channel(&config.state_scale, n, "state-scale")?;
        let in_scale = per_channel(&config.input_scale, m, "input-scale")?;
        if state_scale
            .iter()
            .chain(&in_scale)
            .any(|v| !(v.is_finite() && *v != 0.0))
        {
            return Err(MpcConfigError::Range(
                "scaling factors must be finite and non-zero",
            ));
        }
        let problem = CondensedMpc::new(&model, design)?;
        let qp = DenseQp::new(problem.hessian(), problem.constraint_matrix())?;
        let h = problem.horizon();
        let history = 2 * (config.tau_max + h + 8);
        let (nz, rows, nu) = (
            problem.variables(),
            problem.constraints(),
            problem.plan_len(),
        );
        Ok(Self {
            n,
            m,
            period,
            observer: StateObserver::new(n, config.innovation_gain, config.tau_max, history),
            history: LoopHistory::new(HistoryShape {
                output_scale: state_scale.clone(),
                input_scale: in_scale.clone(),
                capacity: history,
                plan_steps: h,
                plans: 2 * (h + 2) + 4,
                period,
                mode: config.input_history,
                // Before any plan can have arrived the actuator applies its fallback: zero.
                no_plan_input: NoPlanInput::Zero,
            }),
            settings: QpSettings {
                max_iterations: config.max_iterations,
                ..QpSettings::default()
            },
            slack_penalty: design.slack_linear,
            infeasible_penalty: config.infeasible_slack_penalty,
            model,
            problem,
            qp,
            state_scale,
            in_scale,
            last_plan_at: None,
            x_hat: vec![0.0; n],
            f: vec![0.0; nz],
            w: vec![0.0; rows],
            z: vec![0.0; nz],
            guess: vec![0.0; nu],
            plan_buf: vec![0.0; nu],
            out_buf: vec![0.0; nu],
            info: MpcTickInfo::default(),
            counters: MpcCounters::default(),
            explicit: None,
            design_source: None,
        })
    }

    /// Uses the explicit tree `tree` (docs/mpc-explicit.md) instead of the online QP wherever
    /// it has a region containing the state; elsewhere (outside the explored box or set) the
    /// tick falls back to the QP. `config` must be the configuration this controller was
    /// built from: the tree's fingerprint must match its QP.
    pub fn set_explicit(
        &mut self,
        config: &MpcConfig,
        tree: ExplicitMpc,
    ) -> Result<(), MpcConfigError> {
        let (model, design) = config.design()?;
        let qp = ParametricQp::new(&model, &design)
            .map_err(|_| MpcConfigError::Range("the explicit MPC needs a design without du-max"))?;
        if tree.fingerprint != qp.fingerprint()
            || tree.states != self.n
            || tree.plan_len != self.problem.plan_len()
            || tree.variables != self.problem.variables()
        {
            return Err(MpcConfigError::Range(
                "the explicit tree was built for another design (fingerprint mismatch)",
            ));
        }
        self.explicit = Some(tree);
        Ok(())
    }

    /// States `n`.
    pub fn states(&self) -> usize {
        self.n
    }
    /// Inputs `m`.
    pub fn inputs(&self) -> usize {
        self.m
    }
    /// Horizon `H`.
    pub fn horizon(&self) -> usize {
        self.problem.horizon()
    }
    /// Event counters.
    pub fn counters(&self) -> MpcCounters {
        self.counters
    }
    /// What the last tick decided.
    pub fn last_tick_info(&self) -> MpcTickInfo {
        self.info
    }
    /// The condensed QP (for analysis and benchmarks).
    pub fn problem(&self) -> &CondensedMpc {
        &self.problem
    }
    /// The state estimate `x̂(k)` of the last tick in physical units.
    pub fn state_estimate(&self, out: &mut [f64]) {
        for i in 0..self.n {
            out[i] = self.x_hat[i] * self.state_scale[i];
        }
    }

    /// A state packet `x(k_sample)` in physical units (all states sensed). It replaces any
    /// estimate of that index.
    pub fn handle_sample(&mut self, k_sample: u64, state: &[f64]) -> Result<(), SampleError> {
        let result = self.history.accept_sample(k_sample, state);
        match result {
            Ok(()) => self.counters.samples += 1,
            Err(_) => self.counters.samples_dropped += 1,
        }
        result
    }

    /// The actuator's report: at `step` it applied `applied` (physical units), and the newest
    /// plan it had received took `tau_ca` to arrive (None before any plan arrived).
    pub fn handle_actuator_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError> {
        let result = self.history.accept_report(step, applied, tau_ca);
        match result {
            Ok(()) => self.counters.reports += 1,
            Err(_) => self.counters.reports_dropped += 1,
        }
        result
    }

    /// Runs the controller at tick `k` with only the iteration cap as budget.
    pub fn tick(&mut self, k: u64) -> Option<PlanView<'_>> {
        self.tick_with_deadline(k, || false)
    }

    /// Runs the controller at tick `k` and returns the plan `u(k … k+H−1)` in physical units,
    /// or `None` (counted) when no safe plan exists. `deadline` is polled once per QP
    /// iteration; when it returns `true` the best feasible plan so far is returned.
    pub fn tick_with_deadline(
        &mut self,
        k: u64,
        deadline: impl FnMut() -> bool,
    ) -> Option<PlanView<'_>> {
        self.run_tick(k, deadline).ok()
    }

    /// [`Mpc::tick_with_deadline`] with the reason when there is no plan.
    fn run_tick(&mut self, k: u64, deadline: impl FnMut() -> bool) -> Result<PlanView<'_>, NoPlan> {
        let Some(k_i) = self.history.begin_tick(k) else {
            self.counters.non_monotonic_ticks += 1;
            return Err(NoPlan::NotMonotonic);
        };
        self.counters.ticks += 1;
        if let Err(why) = self.plan(k_i, deadline) {
            self.history.set_expected_input(k_i);
            return Err(why);
        }
        Ok(PlanView {
            computed_at: k,
            first_step: k,
            inputs_per_step: self.m,
            inputs: &self.out_buf,
        })
    }

    /// One QP solve from `self.z` with `self.f`/`self.w`; `None` (counted) when the solver
    /// fails or the result is not finite.
    fn solve(&mut self, deadline: impl FnMut() -> bool) -> Option<QpOutcome> {
        let outcome = self
            .qp
            .solve(&self.f, &self.w, &mut self.z, &self.settings, deadline);
        let finite = self.z.iter().all(|v| v.is_finite());
        match outcome {
            Ok(outcome) if finite => {
                self.counters.qp_iterations += outcome.iterations as u64;
                Some(outcome)
            }
            _ => {
                self.counters.solver_failed += 1;
                None
            }
        }
    }

    fn plan(&mut self, k: i64, deadline: impl FnMut() -> bool) -> Result<(), NoPlan> {
        let (m, nu) = (self.m, self.problem.plan_len());
        let k_new = self.history.newest_measured_upto(k);
        let tau_sc = match self.observer.estimate(
            &self.model,
            self.history.outputs(),
            self.history.inputs(),
            k_new,
            k,
            &mut self.x_hat,
        ) {
            Ok(tau) => tau,
            Err(_) => {
                self.counters.sensor_link_failed += 1;
                return Err(if self.counters.samples == 0 {
                    NoPlan::NoMeasurement
                } else {
                    NoPlan::SensorLinkFailed
                });
            }
        };
        // Warm start: the previous plan shifted to k, its last input held.
        match self.last_plan_at {
            Some(prev) => {
                let shift = usize::try_from(k - prev).unwrap_or(usize::MAX);
                let steps = nu / m;
                for i in 0..steps {
                    let src = (i.saturating_add(shift)).min(steps - 1);
                    for j in 0..m {
                        self.guess[i * m + j] = self.plan_buf[src * m + j];
                    }
                }
            }
            None => self.guess.fill(0.0),
        }
        let u_prev = self.history.inputs().get(k - 1);
        self.problem
            .fill(&self.x_hat, u_prev, &mut self.f, &mut self.w);
        self.problem
            .feasible_start(&self.guess, &self.x_hat, u_prev, &mut self.z);
        // The deadline is shared by both solves; remember whether it (and not the iteration
        // cap) stopped one.
        let mut deadline = deadline;
        let mut deadline_hit = false;
        let mut budget = || {
            let spent = deadline();
            deadline_hit |= spent;
            spent
        };
        // The explicit law is the exact solution wherever the tree has a region for x̂.
        let from_tree = match &self.explicit {
            Some(tree) => match tree.lookup(&self.x_hat, &mut self.z[..nu]) {
                Ok(Hit::Inside { region }) => {
                    tree.regions[region as usize].evaluate(&self.x_hat, &mut self.z);
                    self.counters.explicit_plans += 1;
                    Some(QpOutcome {
                        status: QpStatus::Optimal,
                        iterations: 0,
                        objective: self.qp.objective(&self.f, &self.z),
                        active: 0,
                    })
                }
                // Outside every region, or a bad state: the online QP decides (and z still
                // holds the feasible start only if the lookup did not write; redo it).
                _ => {
                    self.problem
                        .feasible_start(&self.guess, &self.x_hat, u_prev, &mut self.z);
                    None
                }
            },
            None => None,
        };
        let Some(mut outcome) = from_tree.or_else(|| self.solve(&mut budget)) else {
            return Err(NoPlan::SolverFailed);
        };
        let mut iterations = outcome.iterations;
        let exact_slack = self
            .problem
            .slacks(&self.z)
            .iter()
            .fold(0.0f64, |a, s| a.max(*s));
        let infeasible = exact_slack > SLACK_USED;
        if infeasible {
            self.counters.soft_constraint_active += 1;
        }
        // The hard bounds cannot hold from this state: the exact solution is the plan of
        // least violation, which on a model whose bounded state responds the wrong way first
        // holds the input saturated for good (see `MpcConfig::infeasible_slack_penalty`).
        // Re-solve from it with the lighter penalty: same rows, so it is a feasible start.
        if infeasible
            && self.infeasible_penalty < self.slack_penalty
            && outcome.status == QpStatus::Optimal
        {
            self.problem
                .set_slack_linear(self.infeasible_penalty, &mut self.f);
            match self.solve(&mut budget) {
                Some(second) => {
                    iterations += second.iterations;
                    outcome = second;
                    self.counters.infeasible_resolved += 1;
                }
                None => return Err(NoPlan::SolverFailed),
            }
        }
        let plan = &self.z[..nu];
        if outcome.status == QpStatus::BudgetExhausted {
            self.counters.budget_exhausted += 1;
            if deadline_hit {
                self.counters.deadline_exhausted += 1;
            }
        }
        let slacks = self.problem.slacks(&self.z);
        let max_slack = slacks.iter().fold(0.0f64, |a, s| a.max(*s));
        let softened_steps = slacks.iter().filter(|s| **s > SLACK_USED).count();
        self.plan_buf.copy_from_slice(plan);
        self.last_plan_at = Some(k);
        self.history.record_plan(k, &self.plan_buf);
        for (i, v) in self.plan_buf.iter().enumerate() {
            self.out_buf[i] = v * self.in_scale[i % m];
        }
        self.counters.plans += 1;
        self.info = MpcTickInfo {
            k,
            k_new,
            tau_sc_steps: tau_sc,
            tau_ca_steps: delay_steps(self.history.tau_ca(), self.period),
            qp_iterations: iterations,
            optimal: outcome.status == QpStatus::Optimal,
            max_slack,
            softened_steps,
            objective: outcome.objective,
        };
        Ok(())
    }
}

impl Mpc {
    fn law_parameters(&self) -> Vec<ParameterInfo> {
        let mut list = vec![
            ParameterInfo {
                name: "infeasible-slack-penalty".into(),
                description: "linear slack weight of the re-solve when the state bounds cannot hold",
                value: self.infeasible_penalty,
                min: 0.0,
                max: self.slack_penalty,
                integer: false,
            },
            ParameterInfo {
                name: "max-iterations".into(),
                description: "QP iteration cap per tick",
                value: self.settings.max_iterations as f64,
                min: 1.0,
                max: 100_000.0,
                integer: true,
            },
        ];
        // The weights, while the QP runs from its own design: an explicit tree was built for
        // the configured weights and would no longer match them.
        if let (Some(source), None) = (&self.design_source, &self.explicit) {
            let weight = |name: String, description, value| ParameterInfo {
                name,
                description,
                value,
                min: f64::MIN_POSITIVE,
                max: WEIGHT_MAX,
                integer: false,
            };
            let (n, m) = (source.q.len(), source.r.len());
            for (i, q) in source.q.iter().enumerate() {
                list.push(weight(indexed("q", i, n), "state weight (Q diagonal)", *q));
            }
            for (j, r) in source.r.iter().enumerate() {
                list.push(weight(indexed("r", j, m), "input weight (R diagonal)", *r));
            }
            list.push(ParameterInfo {
                name: "terminal-fraction".into(),
                description: "terminal weight P0 as a fraction of the open-loop tail U",
                value: source.terminal_fraction,
                min: 0.0,
                max: WEIGHT_MAX,
                integer: false,
            });
        }
        list
    }

    /// The configuration with weight `name` set to `value`, if `name` is one.
    fn with_weight(source: &MpcConfig, name: &str, value: f64) -> Option<MpcConfig> {
        let mut config = source.clone();
        if name == "terminal-fraction" {
            config.terminal_fraction = value;
            return Some(config);
        }
        let (n, m) = (config.q.len(), config.r.len());
        let slot = match (0..n).find(|i| indexed("q", *i, n) == name) {
            Some(i) => config.q.get_mut(i)?,
            None => {
                let j = (0..m).find(|j| indexed("r", *j, m) == name)?;
                config.r.get_mut(j)?
            }
        };
        *slot = value;
        Some(config)
    }
}

impl ControlLaw for Mpc {
    fn name(&self) -> &'static str {
        "mpc"
    }

    fn outputs(&self) -> usize {
        self.n
    }

    fn inputs(&self) -> usize {
        self.m
    }

    fn max_plan_steps(&self) -> usize {
        self.horizon()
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
        deadline: &mut dyn FnMut() -> bool,
    ) -> Result<PlanView<'_>, NoPlan> {
        self.run_tick(k, deadline)
    }

    fn counters(&self) -> LawCounters {
        LawCounters::Mpc(self.counters)
    }

    /// A fixed horizon: the whole plan of H steps, every tick.
    fn tick_info(&self) -> LawTickInfo {
        LawTickInfo {
            hu: Some(self.horizon()),
            h2: Some(self.horizon()),
            weight: None,
        }
    }

    /// The observer's state estimate of the last tick, when that tick was `k` and planned.
    fn estimated_output(&self, k: u64, out: &mut [f64]) -> bool {
        if self.counters.plans > 0 && u64::try_from(self.info.k) == Ok(k) {
            self.state_estimate(out);
            true
        } else {
            false
        }
    }

    fn parameters(&self) -> Vec<ParameterInfo> {
        self.law_parameters()
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), ParameterError> {
        let list = self.law_parameters();
        let info = checked("mpc", &list, name, value)?;
        match info.name.as_str() {
            "infeasible-slack-penalty" => self.infeasible_penalty = value,
            "max-iterations" => self.settings.max_iterations = value as usize,
            weight => {
                let config = self
                    .design_source
                    .as_ref()
                    .and_then(|source| Self::with_weight(source, weight, value));
                let Some(config) = config else {
                    return Err(ParameterError::Rejected {
                        name: weight.to_owned(),
                        value,
                        reason: "not a weight of this design".into(),
                    });
                };
                self.redesign(config)
                    .map_err(|e| ParameterError::Rejected {
                        name: weight.to_owned(),
                        value,
                        reason: e.to_string(),
                    })?;
            }
        }
        Ok(())
    }

    fn hand_over(&self) -> HandOver {
        self.history.hand_over()
    }

    /// The observer continues from the handed-over states (when the outgoing law was fed the
    /// same full state packets) and inputs; the QP's `u(k − 1)` is the applied input.
    fn take_over(&mut self, from: &HandOver) {
        self.history.take_over(from);
    }
}
