//! `mpc` with output feedback (`[controller.mpc] feedback = "output"`): the constrained MPC of
//! thesis Ch. 4 on a plant whose sensor sends only its outputs, with the experiment's CARIMA
//! model (`[controller.gpc] model` and `scaling`, the model `gpc-ncs` uses).
//!
//! Why a realisation of the CARIMA model and not an observer of a minimal one: the incremental
//! model `Ã(z⁻¹) y(t) = B(z⁻¹) Δu(t−1)` is a state-space model whose state is made of past
//! outputs and inputs,
//!
//! ```text
//! x(t) = [y(t); y(t−1); …; y(t−na); u(t−1); Δu(t−1); …; Δu(t−nb)]      input u(t)
//! y(t+1) = −Σ_{l=1..na+1} Ã_l y(t+1−l) + B_0 (u(t) − u(t−1)) + Σ_{j=1..nb} B_j Δu(t−j)
//! ```
//!
//! so the state at `k` is known exactly once the outputs up to `k` are: the observer is the
//! output history itself, filled where samples are missing or late by the thesis's
//! minimum-effort estimator ((3.2)–(3.7)) that `gpc-ncs` uses ([`crate::estimator`]): from the newest sample (its
//! index is its time stamp) through the inputs the actuator holds (its reports, else the
//! remembered plans under the reported `τ_ca`), with the one-step correction `ε`; a sample
//! that arrives replaces its estimate and every later estimate is redone at the next tick. The
//! realisation keeps the model's integral action: the QP's input is `u`, with its hard bounds
//! `u-min`/`u-max` (and `du-max`), and the cost weights the tracking error and `Δu` as the GPC
//! does, so a constant reference is tracked without offset under a model error.
//!
//! The cost over the horizon `H` (the last step weighted like the others: the integrator of
//! `Δ` leaves no finite open-loop tail `U∞` for a terminal weight):
//!
//! ```text
//! Σ_{i=1..H} Σ_outputs q (y(k+i) − r(k+i))² + Σ_inputs r Δu(k+i−1)²
//! ```
//!
//! with the reference known ahead, as `gpc-ncs` knows it. With `[controller.mpc.compensation]`
//! the tick plans from the step where the plan takes effect (as `gpc-ncs` does,
//! [`crate::delay_compensation`]): the outputs are predicted through the held inputs to
//! `k + d`, the QP is solved there, and the plan sent from `k` holds those inputs first.

use nalgebra::DMatrix;
use ncs_protocol::PlanView;
use ncs_protocol::time::TimeDelta;

use super::condensed::{CondensedMpc, MpcDesign};
use super::controller::{MpcConfig, MpcConfigError, MpcTickInfo};
use super::model::StateSpace;
use super::qp::{DenseQp, QpSettings, QpStatus};
use crate::carima::Carima;
use crate::counters::MpcCounters;
use crate::delay_compensation::DelayQuantile;
use crate::estimator::{Estimator, EstimatorConfig};
use crate::gpc_ncs::GpcNcsConfig;
use crate::history::{HistoryShape, LoopHistory, NoPlanInput, SampleError};
use crate::horizon::delay_steps;
use crate::law::{
    ControlLaw, HandOver, LawCounters, LawTickInfo, NoPlan, ParameterError, ParameterInfo,
};
use crate::reference::Reference;
use crate::ring::IndexedRing;
use crate::rls::Rls;

/// Where each block of the realisation's state sits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StateLayout {
    /// Outputs `p`.
    pub outputs: usize,
    /// Inputs `m`.
    pub inputs: usize,
    /// Output blocks `y(t) … y(t−na)`: `na + 1`.
    pub output_blocks: usize,
    /// Input-move blocks `Δu(t−1) … Δu(t−nb)`: `nb`.
    pub move_blocks: usize,
}

impl StateLayout {
    /// The layout for `model`.
    pub fn of(model: &Carima) -> Self {
        Self {
            outputs: model.outputs(),
            inputs: model.inputs(),
            output_blocks: model.na() + 1,
            move_blocks: model.nb(),
        }
    }
    /// States `n`.
    pub fn states(&self) -> usize {
        self.outputs * self.output_blocks + self.inputs * (1 + self.move_blocks)
    }
    /// First index of `y(t − l)`.
    pub fn output(&self, l: usize) -> usize {
        l * self.outputs
    }
    /// First index of `u(t − 1)`.
    pub fn held_input(&self) -> usize {
        self.outputs * self.output_blocks
    }
    /// First index of `Δu(t − j)`, `j ≥ 1`.
    pub fn input_move(&self, j: usize) -> usize {
        self.held_input() + self.inputs * j
    }
}

/// The state-space realisation of `model`'s incremental form (the module's `x(t)`), input
/// `u(t)`.
pub fn incremental_realisation(model: &Carima) -> Result<StateSpace, MpcConfigError> {
    let layout = StateLayout::of(model);
    let (p, m, n) = (layout.outputs, layout.inputs, layout.states());
    let mut a = DMatrix::zeros(n, n);
    let mut b = DMatrix::zeros(n, m);
    // y(t+1): the model's recursion.
    for (l, at) in model.a_tilde().iter().enumerate() {
        a.view_mut((0, layout.output(l)), (p, p)).copy_from(&(-at));
    }
    let b_all = model.b();
    if let Some(b0) = b_all.first() {
        b.view_mut((0, 0), (p, m)).copy_from(b0);
        a.view_mut((0, layout.held_input()), (p, m))
            .copy_from(&(-b0));
    }
    for (j, bj) in b_all.iter().enumerate().skip(1) {
        a.view_mut((0, layout.input_move(j)), (p, m)).copy_from(bj);
    }
    // y(t+1−l) ← y(t−(l−1)): the output blocks shift.
    for l in 1..layout.output_blocks {
        for i in 0..p {
            a[(layout.output(l) + i, layout.output(l - 1) + i)] = 1.0;
        }
    }
    // u(t) is the input; Δu(t) = u(t) − u(t−1); the older moves shift.
    for c in 0..m {
        b[(layout.held_input() + c, c)] = 1.0;
        if layout.move_blocks > 0 {
            b[(layout.input_move(1) + c, c)] = 1.0;
            a[(layout.input_move(1) + c, layout.held_input() + c)] = -1.0;
        }
        for j in 2..=layout.move_blocks {
            a[(layout.input_move(j) + c, layout.input_move(j - 1) + c)] = 1.0;
        }
    }
    Ok(StateSpace::new(a, b)?)
}

/// Reads the state `x(k)` from the output and input histories (normalised units).
pub fn state_from_history(
    layout: &StateLayout,
    y: &IndexedRing,
    u: &IndexedRing,
    k: i64,
    x: &mut [f64],
) {
    let (p, m) = (layout.outputs, layout.inputs);
    for l in 0..layout.output_blocks {
        let at = layout.output(l);
        x[at..at + p].copy_from_slice(y.get(k - l as i64));
    }
    let at = layout.held_input();
    x[at..at + m].copy_from_slice(u.get(k - 1));
    for j in 1..=layout.move_blocks {
        let t = k - j as i64;
        let (cur, prev) = (u.get(t), u.get(t - 1));
        let at = layout.input_move(j);
        for c in 0..m {
            x[at + c] = cur[c] - prev[c];
        }
    }
}

fn per_channel(values: &[f64], n: usize, name: &'static str) -> Result<Vec<f64>, MpcConfigError> {
    match values.len() {
        1 => Ok(vec![values[0]; n]),
        l if l == n => Ok(values.to_vec()),
        got => Err(MpcConfigError::Channels { name, got, want: n }),
    }
}

/// The `mpc` law on a plant's outputs: the module's realisation, the minimum-effort estimator, the
/// condensed QP of [`super::condensed`] with a tracking term.
#[derive(Debug)]
pub struct OutputMpc {
    layout: StateLayout,
    period: TimeDelta,
    horizon: usize,
    model: Carima,
    problem: CondensedMpc,
    qp: DenseQp,
    settings: QpSettings,
    /// `2ΓᵀQ̄` (H·m × n·H): the QP's linear term is `2ΓᵀQ̄(Φx − X_r)`.
    tracking: DMatrix<f64>,
    estimator: Estimator,
    history: LoopHistory,
    references: Vec<Reference>,
    out_scale: Vec<f64>,
    in_scale: Vec<f64>,
    compensation: Option<DelayQuantile>,
    last_plan_at: Option<i64>,
    x_hat: Vec<f64>,
    x_ref: Vec<f64>,
    f: Vec<f64>,
    w: Vec<f64>,
    z: Vec<f64>,
    guess: Vec<f64>,
    plan_buf: Vec<f64>,
    out_buf: Vec<f64>,
    info: MpcTickInfo,
    counters: MpcCounters,
    tau_max: usize,
    design: MpcDesign,
    h1: usize,
    rls: Option<Rls>,
    rls_next: i64,
}

/// `2ΓᵀQ̄` for a design whose `Q` (and `P0 = Q`) is diagonal.
fn tracking_term(problem: &CondensedMpc, design: &MpcDesign) -> DMatrix<f64> {
    let gamma = problem.gamma();
    let n = design.q.nrows();
    DMatrix::from_fn(gamma.ncols(), gamma.nrows(), |i, c| {
        2.0 * gamma[(c, i)] * design.q[(c % n, c % n)]
    })
}

impl OutputMpc {
    /// The law from the `mpc` settings, the CARIMA model `model` (normalised units) and from
    /// `gpc` its scaling, estimator mode, dead time `h1` and online identification (`rls`),
    /// and the references (physical units, one per output).
    pub fn new(
        config: &MpcConfig,
        gpc: &GpcNcsConfig,
        model: Carima,
        references: Vec<Reference>,
        period: TimeDelta,
    ) -> Result<Self, MpcConfigError> {
        let scaling = (&gpc.scaling.output[..], &gpc.scaling.input[..]);
        let estimator = &gpc.estimator;
        if period <= TimeDelta::ZERO {
            return Err(MpcConfigError::Range("period must be positive"));
        }
        if config.max_iterations == 0 {
            return Err(MpcConfigError::Range("max-iterations must be at least 1"));
        }
        if !config.state_bounds.is_empty() {
            return Err(MpcConfigError::Range(
                "state-bounds must be empty (state-bounds = []) with feedback = \"output\": the \
                 realisation's states are past outputs and inputs, bounded through u-min, \
                 u-max and du-max",
            ));
        }
        if config.explicit.is_some() || config.explicit_tree.is_some() {
            return Err(MpcConfigError::Range(
                "explicit-tree is built for the state-feedback design, not feedback = \"output\"",
            ));
        }
        let layout = StateLayout::of(&model);
        let (p, m) = (layout.outputs, layout.inputs);
        if references.len() != p {
            return Err(MpcConfigError::Channels {
                name: "reference",
                got: references.len(),
                want: p,
            });
        }
        let q = per_channel(
            &config.q,
            p,
            "q (one per output with feedback = \"output\")",
        )?;
        let r = per_channel(&config.r, m, "r")?;
        if q.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(MpcConfigError::Range("q must be finite and >= 0"));
        }
        if r.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(MpcConfigError::Range(
                "r (the weight on Δu) must be positive",
            ));
        }
        let out_scale = per_channel(scaling.0, p, "gpc.scaling.output")?;
        let in_scale = per_channel(scaling.1, m, "gpc.scaling.input")?;
        if out_scale
            .iter()
            .chain(&in_scale)
            .any(|v| !(v.is_finite() && *v != 0.0))
        {
            return Err(MpcConfigError::Range(
                "scaling factors must be finite and non-zero",
            ));
        }
        if config.compensation.enabled {
            config.compensation.check(period).map_err(|_| {
                MpcConfigError::Range(
                    "compensation: quantile from 0 to 1, window at least one period",
                )
            })?;
        }
        let model = model.with_dead_time(gpc.gpc.h1);
        let rls = if gpc.rls.enabled {
            if gpc.rls.excitation.enabled {
                return Err(MpcConfigError::Range(
                    "gpc.rls.excitation is not used by mpc: leave it disabled",
                ));
            }
            Some(
                Rls::new(&model, &gpc.rls)
                    .map_err(|_| MpcConfigError::Range("gpc.rls: lambda in (0, 1), s0 positive"))?,
            )
        } else {
            None
        };
        let state_space = incremental_realisation(&model)?;
        let n = layout.states();
        let mut weight = DMatrix::zeros(n, n);
        for (i, qi) in q.iter().enumerate() {
            weight[(layout.output(0) + i, layout.output(0) + i)] = *qi;
        }
        if layout.move_blocks > 0 {
            for (c, rc) in r.iter().enumerate() {
                weight[(layout.input_move(1) + c, layout.input_move(1) + c)] = *rc;
            }
        }
        let h = config.horizon;
        let design = MpcDesign {
            horizon: h,
            q: weight.clone(),
            // The moves are weighted through the state Δu(t−1); none on u itself.
            r: DMatrix::zeros(m, m),
            p0: weight.clone(),
            u_min: per_channel(&config.u_min, m, "u-min")?,
            u_max: per_channel(&config.u_max, m, "u-max")?,
            du_max: config
                .du_max
                .as_ref()
                .map(|d| per_channel(d, m, "du-max"))
                .transpose()?,
            state_bounds: Vec::new(),
            slack_linear: config.slack_penalty,
            slack_quadratic: config.slack_quadratic,
        };
        let problem = CondensedMpc::new(&state_space, &design)?;
        let qp = DenseQp::new(problem.hessian(), problem.constraint_matrix())?;
        let tracking = tracking_term(&problem, &design);
        let tau_max = config.tau_max;
        let estimator_config = EstimatorConfig {
            tau_max: tau_max + h,
            ..estimator.clone()
        };
        let capacity = 2 * (tau_max + 2 * h + model.na().max(model.nb()) + 8);
        let (nz, rows, nu) = (
            problem.variables(),
            problem.constraints(),
            problem.plan_len(),
        );
        Ok(Self {
            layout,
            design,
            h1: gpc.gpc.h1,
            rls,
            rls_next: 0,
            period,
            horizon: h,
            estimator: Estimator::new(&model, estimator_config),
            history: LoopHistory::new(HistoryShape {
                output_scale: out_scale.clone(),
                input_scale: in_scale.clone(),
                capacity,
                plan_steps: 2 * h,
                plans: 2 * (2 * h + 2) + 4,
                period,
                mode: config.input_history,
                no_plan_input: NoPlanInput::HoldLast,
            }),
            model,
            problem,
            qp,
            settings: QpSettings {
                max_iterations: config.max_iterations,
                ..QpSettings::default()
            },
            tracking,
            references,
            out_scale,
            in_scale,
            compensation: config
                .compensation
                .enabled
                .then(|| DelayQuantile::new(&config.compensation, period)),
            last_plan_at: None,
            x_hat: vec![0.0; n],
            x_ref: vec![0.0; n * h],
            f: vec![0.0; nz],
            w: vec![0.0; rows],
            z: vec![0.0; nz],
            guess: vec![0.0; nu],
            plan_buf: vec![0.0; 2 * h * m],
            out_buf: vec![0.0; 2 * h * m],
            info: MpcTickInfo::default(),
            counters: MpcCounters::default(),
            tau_max,
        })
    }
}

impl OutputMpc {
    /// Outputs `p`.
    pub fn outputs(&self) -> usize {
        self.layout.outputs
    }
    /// Inputs `m`.
    pub fn inputs(&self) -> usize {
        self.layout.inputs
    }
    /// Horizon `H`.
    pub fn horizon(&self) -> usize {
        self.horizon
    }
    /// The longest plan: `H`, plus up to `H` held steps with compensation.
    pub fn max_plan_steps(&self) -> usize {
        if self.compensation.is_some() {
            2 * self.horizon
        } else {
            self.horizon
        }
    }
    /// The realisation's layout.
    pub fn layout(&self) -> StateLayout {
        self.layout
    }
    /// Event counters.
    pub fn counters(&self) -> MpcCounters {
        self.counters
    }
    /// What the last tick decided.
    pub fn last_tick_info(&self) -> MpcTickInfo {
        self.info
    }
    /// The output history (estimates where no sample arrived), physical units.
    pub fn output_history(&self, k: i64, out: &mut [f64]) {
        self.history.output_physical(k, out);
    }

    /// A sample `y(k_sample)` of the outputs, physical units.
    pub fn handle_sample(&mut self, k_sample: u64, outputs: &[f64]) -> Result<(), SampleError> {
        let result = self.history.accept_sample(k_sample, outputs);
        match result {
            Ok(()) => self.counters.samples += 1,
            Err(_) => self.counters.samples_dropped += 1,
        }
        result
    }

    /// The actuator's report: at `step` it applied `applied` (physical units), and the newest
    /// plan it had received took `tau_ca` to arrive.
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

    /// The identifier's updates from the newly measured outputs, and the QP rebuilt on the
    /// identified model (the `gpc-ncs` identification, thesis §3.1.5).
    fn run_rls(&mut self, k_new: i64) {
        let Some(rls) = self.rls.as_mut() else { return };
        let (y, u) = (self.history.outputs(), self.history.inputs());
        let oldest = k_new - y.capacity() as i64 + 8;
        let mut updated = false;
        for t in self.rls_next.max(oldest).max(0)..=k_new {
            // An output not measured, or an update refused, leaves θ as it was.
            if rls.update_from_history(y, u, t).is_ok() {
                updated = true;
            }
        }
        self.rls_next = self.rls_next.max(k_new + 1);
        if !updated {
            return;
        }
        let Ok(model) = rls.model() else { return };
        if model.is_finite() {
            // A model the QP cannot be built on keeps the previous one.
            let _ = self.set_model(model.with_dead_time(self.h1));
        }
    }

    /// Rebuilds the realisation and the QP on `model` (same layout).
    fn set_model(&mut self, model: Carima) -> Result<(), MpcConfigError> {
        if StateLayout::of(&model) != self.layout {
            return Err(MpcConfigError::Range(
                "an identified model must keep the layout",
            ));
        }
        let state_space = incremental_realisation(&model)?;
        let problem = CondensedMpc::new(&state_space, &self.design)?;
        let qp = DenseQp::new(problem.hessian(), problem.constraint_matrix())?;
        self.tracking = tracking_term(&problem, &self.design);
        self.problem = problem;
        self.qp = qp;
        self.model = model;
        Ok(())
    }

    /// Runs the controller at tick `k`: the plan `u(k …)` in physical units, or why none.
    pub fn tick(&mut self, k: u64) -> Result<PlanView<'_>, NoPlan> {
        self.run_tick(k, &mut || false)
    }

    fn run_tick(
        &mut self,
        k: u64,
        deadline: &mut dyn FnMut() -> bool,
    ) -> Result<PlanView<'_>, NoPlan> {
        let Some(k_i) = self.history.begin_tick(k) else {
            self.counters.non_monotonic_ticks += 1;
            return Err(NoPlan::NotMonotonic);
        };
        self.counters.ticks += 1;
        let steps = match self.plan(k_i, deadline) {
            Ok(steps) => steps,
            Err(why) => {
                // Nothing is sent: the actuator keeps executing the plans it has.
                self.history.set_expected_input(k_i);
                return Err(why);
            }
        };
        Ok(PlanView {
            computed_at: k,
            first_step: k,
            inputs_per_step: self.layout.inputs,
            inputs: &self.out_buf[..steps * self.layout.inputs],
        })
    }

    /// The tick: estimate the outputs to `k + lead`, read the state, solve, write the plan
    /// (`lead + H` steps) to `out_buf`; returns its steps.
    fn plan(&mut self, k: i64, deadline: &mut dyn FnMut() -> bool) -> Result<usize, NoPlan> {
        let (p, m, h) = (self.layout.outputs, self.layout.inputs, self.horizon);
        let k_new = self.history.newest_measured_upto(k);
        let tau_sc = usize::try_from(k - k_new).unwrap_or(usize::MAX);
        if tau_sc > self.tau_max {
            self.counters.sensor_link_failed += 1;
            return Err(if self.counters.samples == 0 {
                NoPlan::NoMeasurement
            } else {
                NoPlan::SensorLinkFailed
            });
        }
        self.run_rls(k_new);
        let tau_ca_steps = delay_steps(self.history.tau_ca(), self.period);
        let lead = match self.compensation.as_mut() {
            Some(quantile) => quantile.steps().unwrap_or(tau_ca_steps).min(h),
            None => 0,
        };
        // The inputs the actuator holds for the steps before this plan takes effect.
        for t in k..k + lead as i64 {
            self.history.set_expected_input(t);
        }
        let start = k + lead as i64;
        let (y, u) = self.history.outputs_mut_with_inputs();
        if self
            .estimator
            .fill(&self.model, y, u, k_new, start)
            .is_err()
        {
            self.counters.sensor_link_failed += 1;
            return Err(NoPlan::SensorLinkFailed);
        }
        state_from_history(
            &self.layout,
            self.history.outputs(),
            self.history.inputs(),
            start,
            &mut self.x_hat,
        );
        // X_r: the reference's output blocks at every predicted step, the rest zero.
        let n = self.layout.states();
        self.x_ref.fill(0.0);
        for i in 1..=h {
            for l in 0..self.layout.output_blocks {
                let t = start + i as i64 - l as i64;
                for o in 0..p {
                    self.x_ref[(i - 1) * n + self.layout.output(l) + o] =
                        self.references[o].value(t) / self.out_scale[o];
                }
            }
        }
        let nu = self.problem.plan_len();
        // Warm start: the previous plan shifted to the start, its last input held.
        match self.last_plan_at {
            Some(prev) => {
                let shift = usize::try_from(start - prev).unwrap_or(usize::MAX);
                for i in 0..h {
                    let src = i.saturating_add(shift).min(h - 1);
                    for j in 0..m {
                        self.guess[i * m + j] = self.plan_buf[src * m + j];
                    }
                }
            }
            None => {
                for i in 0..h {
                    self.guess[i * m..(i + 1) * m]
                        .copy_from_slice(self.history.inputs().get(start - 1));
                }
            }
        }
        let u_prev = self.history.inputs().get(start - 1);
        self.problem
            .fill(&self.x_hat, u_prev, &mut self.f, &mut self.w);
        for (i, fi) in self.f[..nu].iter_mut().enumerate() {
            let row = self.tracking.row(i);
            let mut s = 0.0;
            for (c, xr) in self.x_ref.iter().enumerate() {
                s += row[c] * xr;
            }
            *fi -= s;
        }
        self.problem
            .feasible_start(&self.guess, &self.x_hat, u_prev, &mut self.z);
        let outcome = match self
            .qp
            .solve(&self.f, &self.w, &mut self.z, &self.settings, deadline)
        {
            Ok(outcome) if self.z.iter().all(|v| v.is_finite()) => outcome,
            _ => {
                self.counters.solver_failed += 1;
                return Err(NoPlan::SolverFailed);
            }
        };
        self.counters.qp_iterations += outcome.iterations as u64;
        if outcome.status == QpStatus::BudgetExhausted {
            self.counters.budget_exhausted += 1;
        }
        // The plan from k: the held inputs until it takes effect, then the QP's.
        let steps = lead + h;
        for j in 0..lead {
            let held = self.history.inputs().get(k + j as i64);
            self.plan_buf[(h + j) * m..(h + j + 1) * m].copy_from_slice(held);
        }
        // plan_buf keeps the QP's plan in its first H steps (the next warm start) and the
        // held prefix after them; out_buf is the sent order.
        self.plan_buf[..nu].copy_from_slice(&self.z[..nu]);
        for j in 0..steps {
            let src = if j < lead { h + j } else { j - lead };
            for c in 0..m {
                self.out_buf[j * m + c] = self.plan_buf[src * m + c];
            }
        }
        self.last_plan_at = Some(start);
        self.history.record_plan(k, &self.out_buf[..steps * m]);
        for (i, v) in self.out_buf[..steps * m].iter_mut().enumerate() {
            *v *= self.in_scale[i % m];
        }
        self.counters.plans += 1;
        self.info = MpcTickInfo {
            k,
            k_new,
            tau_sc_steps: tau_sc,
            tau_ca_steps,
            qp_iterations: outcome.iterations,
            optimal: outcome.status == QpStatus::Optimal,
            max_slack: 0.0,
            softened_steps: 0,
            objective: outcome.objective,
        };
        Ok(steps)
    }
}

impl ControlLaw for OutputMpc {
    fn name(&self) -> &'static str {
        "mpc"
    }

    fn outputs(&self) -> usize {
        self.layout.outputs
    }

    fn inputs(&self) -> usize {
        self.layout.inputs
    }

    fn max_plan_steps(&self) -> usize {
        OutputMpc::max_plan_steps(self)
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

    fn tick_info(&self) -> LawTickInfo {
        LawTickInfo {
            hu: Some(self.horizon),
            h2: Some(self.horizon),
            weight: None,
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

    /// The weights are fixed: the realisation's QP is built once.
    fn parameters(&self) -> Vec<ParameterInfo> {
        Vec::new()
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), ParameterError> {
        Err(ParameterError::Rejected {
            name: name.to_owned(),
            value,
            reason: "mpc with feedback = \"output\" has no run-time parameters".into(),
        })
    }

    fn hand_over(&self) -> HandOver {
        self.history.hand_over()
    }

    fn take_over(&mut self, from: &HandOver) {
        self.history.take_over(from);
        self.rls_next = self.history.newest_measured() + 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::carima::Simulator;
    use crate::reference::QuinticPath;
    use crate::ring::SlotState;

    const H: TimeDelta = TimeDelta::from_millis(10);

    fn output_config() -> MpcConfig {
        MpcConfig {
            feedback: super::super::controller::MpcFeedback::Output,
            q: vec![1.0],
            r: vec![0.1],
            u_min: vec![-1.0],
            u_max: vec![1.0],
            state_bounds: Vec::new(),
            ..MpcConfig::default()
        }
    }

    /// `y(t+1) = 0.5 y(t) + u(t−1)`: a = [−0.5], b = [0, 1].
    fn first_order() -> Carima {
        Carima::diagonal(&[vec![-0.5]], &[vec![0.0, 1.0]]).unwrap()
    }

    #[test]
    fn realisation_of_a_first_order_model_by_hand() {
        // Ã = (1 − z⁻¹)(1 − 0.5 z⁻¹) = 1 − 1.5 z⁻¹ + 0.5 z⁻²; x = [y(t), y(t−1), u(t−1), Δu(t−1)].
        // y(t+1) = 1.5 y(t) − 0.5 y(t−1) + 0·Δu(t) + 1·Δu(t−1).
        let ss = incremental_realisation(&first_order()).unwrap();
        let a = [
            [1.5, -0.5, 0.0, 1.0],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.0],
        ];
        let b = [0.0, 0.0, 1.0, 1.0];
        for r in 0..4 {
            for c in 0..4 {
                assert_eq!(ss.a()[(r, c)], a[r][c], "A[{r}][{c}]");
            }
            assert_eq!(ss.b()[(r, 0)], b[r], "B[{r}]");
        }
    }

    #[test]
    fn realisation_predicts_the_manipulator_model() {
        // The state read from the histories and stepped through the realisation gives the
        // positional simulation's next output, on a coupled-free 2×2 model with dead time.
        let model = Carima::manipulator_nominal();
        let layout = StateLayout::of(&model);
        let ss = incremental_realisation(&model).unwrap();
        let mut sim = Simulator::new(model.clone());
        let mut y = IndexedRing::new(2, 64);
        let mut u = IndexedRing::new(2, 64);
        y.set(0, &[0.0, 0.0], SlotState::Measured);
        let (mut x, mut next) = (vec![0.0; layout.states()], vec![0.0; layout.states()]);
        for t in 0..40i64 {
            let ut = [0.3 * (0.7 * t as f64).sin(), -0.2 * (0.3 * t as f64).cos()];
            u.set(t, &ut, SlotState::Measured);
            state_from_history(&layout, &y, &u, t, &mut x);
            ss.step_into(&x, &ut, &mut next);
            let y_next = sim.advance(&ut).to_vec();
            y.set(t + 1, &y_next, SlotState::Measured);
            for i in 0..2 {
                assert!(
                    (next[i] - y_next[i]).abs() < 1e-12,
                    "t = {t}: {next:?} vs {y_next:?}"
                );
            }
        }
    }

    /// Closes the loop of `ctrl` on `plant` at zero delay for `steps` ticks, dropping the
    /// samples whose index `lose` returns true; the reference `r` is in physical units with a
    /// scale of 1. Returns the outputs.
    fn run(
        ctrl: &mut OutputMpc,
        plant: &mut Simulator,
        steps: u64,
        lose: impl Fn(u64) -> bool,
        mut check: impl FnMut(u64, &OutputMpc, &Simulator),
    ) -> Vec<f64> {
        let mut ys = Vec::new();
        for k in 0..steps {
            let y = plant.output().to_vec();
            ys.push(y[0]);
            if !lose(k) {
                ctrl.handle_sample(k, &y).unwrap();
            }
            let u = ctrl.tick(k).unwrap().step_inputs(0).unwrap().to_vec();
            ctrl.handle_actuator_report(k, &u, Some(TimeDelta::ZERO))
                .unwrap();
            check(k, ctrl, plant);
            plant.advance(&u);
        }
        ys
    }

    /// Unit scaling, `h1 = 1` (the models below carry their own dead time).
    fn gpc_section() -> GpcNcsConfig {
        let mut gpc = GpcNcsConfig::default();
        gpc.scaling.output = vec![1.0];
        gpc.scaling.input = vec![1.0];
        gpc.gpc.h1 = 1;
        gpc.estimator = EstimatorConfig::default();
        gpc
    }

    fn law(model: Carima, reference: Reference) -> OutputMpc {
        OutputMpc::new(&output_config(), &gpc_section(), model, vec![reference], H).unwrap()
    }

    #[test]
    fn tracks_a_step_without_offset_under_a_model_error() {
        // The plant's pole is 0.6 and its gain 0.9 where the model has 0.5 and 1 (DC gain 2.25
        // against 2): the realisation's Δ still removes the steady-state error.
        let plant_model = Carima::diagonal(&[vec![-0.6]], &[vec![0.0, 0.9]]).unwrap();
        let mut plant = Simulator::new(plant_model);
        let mut ctrl = law(
            first_order(),
            Reference::Step {
                at: 10,
                before: 0.0,
                after: 1.0,
            },
        );
        let ys = run(&mut ctrl, &mut plant, 200, |_| false, |_, _, _| {});
        assert!((ys[199] - 1.0).abs() < 1e-6, "final output {}", ys[199]);
        assert!(ys.iter().all(|y| y.abs() < 2.0), "bounded");
        assert_eq!(ctrl.counters().plans, 200);
    }

    #[test]
    fn a_lost_sample_is_predicted_through_the_held_inputs() {
        // Plant = model: with every third sample lost the estimate at those ticks is the
        // model's prediction from the previous sample through the applied input, exact.
        let path = QuinticPath::rest_to_rest(0.0, &[(5, 60, 1.0)]).unwrap();
        let mut plant = Simulator::new(first_order());
        let mut ctrl = law(first_order(), Reference::Quintic(path));
        let mut estimated = [0.0];
        let mut checked = 0;
        run(
            &mut ctrl,
            &mut plant,
            100,
            |k| k % 3 == 1,
            |k, ctrl, plant| {
                if k % 3 == 1 {
                    assert_eq!(ctrl.last_tick_info().tau_sc_steps, 1);
                    assert!(ctrl.estimated_output(k, &mut estimated));
                    assert!(
                        (estimated[0] - plant.output()[0]).abs() < 1e-12,
                        "k = {k}: {} vs {}",
                        estimated[0],
                        plant.output()[0]
                    );
                    checked += 1;
                }
            },
        );
        assert_eq!(checked, 33);
    }

    #[test]
    fn the_estimate_converges_when_the_plant_starts_away_from_rest() {
        // The plant sits at y = 2 from the start (x(0) unknown to the controller, which takes
        // the plant at rest at 0 before the first sample); samples arrive two steps late. After
        // the first samples the estimate of y(k) is the plant's, exactly.
        let mut plant = Simulator::new(Carima::diagonal(&[vec![-1.0]], &[vec![0.0, 1.0]]).unwrap());
        // An integrator holds any output: start it at 2 by one input pulse.
        plant.advance(&[2.0]);
        plant.advance(&[0.0]);
        let model = Carima::diagonal(&[vec![-1.0]], &[vec![0.0, 1.0]]).unwrap();
        let mut ctrl = law(model, Reference::Constant(2.0));
        let mut samples: Vec<(u64, f64)> = Vec::new();
        let mut errors = Vec::new();
        let mut estimated = [0.0];
        for k in 0..30u64 {
            samples.push((k, plant.output()[0]));
            if k >= 2 {
                let (s, y) = samples[(k - 2) as usize];
                ctrl.handle_sample(s, &[y]).unwrap();
            }
            let u = match ctrl.tick(k) {
                Ok(plan) => plan.step_inputs(0).unwrap()[0],
                Err(_) => 0.0,
            };
            ctrl.handle_actuator_report(k, &[u], Some(TimeDelta::ZERO))
                .unwrap();
            if ctrl.estimated_output(k, &mut estimated) && k >= 2 {
                errors.push((estimated[0] - plant.output()[0]).abs());
            }
            plant.advance(&[u]);
        }
        // The first estimates use the rest assumed before the first sample; once the samples
        // cover the model's memory (na + 1 outputs, nb moves) the error is zero.
        assert!(errors[0] > 0.1, "initial estimate error {}", errors[0]);
        assert!(errors[6..].iter().all(|e| *e < 1e-9), "errors {errors:?}");
    }

    #[test]
    fn refuses_state_bounds_and_wrong_weights() {
        let mk = |cfg: &MpcConfig| {
            OutputMpc::new(
                cfg,
                &gpc_section(),
                first_order(),
                vec![Reference::Constant(0.0)],
                H,
            )
        };
        assert!(mk(&output_config()).is_ok());
        let bounded = MpcConfig {
            state_bounds: MpcConfig::default().state_bounds,
            ..output_config()
        };
        assert!(matches!(mk(&bounded), Err(MpcConfigError::Range(_))));
        let four = MpcConfig {
            q: vec![1.0, 1.0, 1.0, 1.0],
            ..output_config()
        };
        assert!(matches!(mk(&four), Err(MpcConfigError::Channels { .. })));
    }
}
