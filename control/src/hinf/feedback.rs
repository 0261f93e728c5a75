//! The paper's controller (3) as a sans-IO core: `u = K1 x_p(i_k h) + K2 x_r(i_k h)` on the
//! newest sample only (paper §1: eq. (3), Assumptions 1–2).
//!
//! Why it looks the way it does:
//!
//! * **The newest sample only.** The certificate of Theorem 1 covers a memoryless law whose
//!   input is held until a *newer* sample's control arrives. An older packet arriving late
//!   would move `τ(t)` backwards, outside the sawtooth the LMIs assume, so it is discarded
//!   (counted as stale), as Assumption 1 says.
//! * **`x_r` at the sample's stamp.** The reference-model state is evaluated at `i_k h`, the
//!   sampling instant of the packet in use, not at the tick that runs the law (eq. (3)
//!   reads `x_r(i_k h)`). The controller integrates `x_r' = A_r x_r + B_r r` itself, exactly,
//!   step by step ([`ReferenceModel`]).
//! * **`u = 0` before the first sample** (the paper does not say; this project's choice), counted.
//! * **A short predicted sequence** (`sequence-length = N > 1`) is this project's addition: the
//!   actuator is time-triggered and buffers plans by step, so a plan `û(k), …, û(k+N−1)` lets
//!   it apply, at tick `k + j`, the law evaluated on the *predicted* state at that tick instead
//!   of holding a stale input. The prediction runs the nominal plant (zero-order hold at the
//!   period) and the reference model forward from the sample with the same law. `N = 1` is
//!   the paper's controller exactly, and what its certificate covers.
//!
//! Reference signals are step-indexed ([`Reference`]); the continuous `r(t)` the model
//! integrates is a sine's own continuation for sine references (integrated exactly through
//! an augmented matrix exponential with a harmonic oscillator that generates `r`), and the
//! zero-order hold of `r(k)` for every other kind. Both are exact for the `r(t)` they define.
//!
//! ```
//! use nalgebra::DMatrix;
//! use ncs_control::hinf::feedback::{FeedbackModel, HinfFeedback};
//! use ncs_control::reference::Reference;
//!
//! let model = FeedbackModel::example1(&[-12.9840, -0.5767], &[6.3553]);
//! let mut law = HinfFeedback::new(&model, vec![Reference::Constant(1.0)], 0.015, 1).unwrap();
//! assert_eq!(law.tick(0).unwrap(), &[0.0]); // no sample yet: u = 0
//! law.handle_sample(1, &[0.2, 0.0]).unwrap();
//! let u = law.tick(1).unwrap()[0];
//! assert!((u - (-12.9840 * 0.2 + 6.3553 * law.reference_state_at_sample()[0])).abs() < 1e-12);
//! ```

use nalgebra::{DMatrix, DVector};
use ncs_protocol::time::TimeDelta;

use crate::history::SampleError;
use crate::law::{
    ControlLaw, HandOver, HistoryEntry, LawCounters, LawTickInfo, NoPlan, ParameterError,
    ParameterInfo, checked,
};
use crate::reference::Reference;
use ncs_protocol::PlanView;

/// The longest prediction a tick runs (steps from the sample to the plan's end): beyond it the
/// sample is too old to predict from and the tick gives no plan.
pub const MAX_PREDICTION_STEPS: u64 = 10_000;

/// The longest plan, in steps.
pub const MAX_SEQUENCE_LENGTH: usize = 64;

/// The law and the continuous-time models it propagates.
#[derive(Debug, Clone, PartialEq)]
pub struct FeedbackModel {
    /// `A_p` (n_p × n_p).
    pub a_p: DMatrix<f64>,
    /// `B_p` (n_p × m).
    pub b_p: DMatrix<f64>,
    /// `C_p` (p × n_p): the tracked output, for [`HinfFeedback::tracked_output`].
    pub c_p: DMatrix<f64>,
    /// `A_r` (n_r × n_r), Hurwitz.
    pub a_r: DMatrix<f64>,
    /// `B_r` (n_r × n_ρ).
    pub b_r: DMatrix<f64>,
    /// `C_r` (p × n_r).
    pub c_r: DMatrix<f64>,
    /// `K1` (m × n_p).
    pub k1: DMatrix<f64>,
    /// `K2` (m × n_r).
    pub k2: DMatrix<f64>,
}

impl FeedbackModel {
    /// The paper's Example 1 (Quanser DC motor, reference model `ẋ_r = −x_r + r`,
    /// `y_r = 0.5 x_r`) with the gain `K1`, `K2` (one input).
    pub fn example1(k1: &[f64], k2: &[f64]) -> Self {
        FeedbackModel {
            a_p: DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, -24.15]),
            b_p: DMatrix::from_row_slice(2, 1, &[0.0, 36.96]),
            c_p: DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
            a_r: DMatrix::from_row_slice(1, 1, &[-1.0]),
            b_r: DMatrix::from_row_slice(1, 1, &[1.0]),
            c_r: DMatrix::from_row_slice(1, 1, &[0.5]),
            k1: DMatrix::from_row_slice(1, k1.len(), k1),
            k2: DMatrix::from_row_slice(1, k2.len(), k2),
        }
    }

    /// Plant states `n_p`.
    pub fn plant_states(&self) -> usize {
        self.a_p.nrows()
    }

    /// Reference-model states `n_r`.
    pub fn reference_states(&self) -> usize {
        self.a_r.nrows()
    }

    /// Inputs `m`.
    pub fn inputs(&self) -> usize {
        self.b_p.ncols()
    }

    /// Reference signals `n_ρ`.
    pub fn reference_inputs(&self) -> usize {
        self.b_r.ncols()
    }

    /// Checks that every matrix is finite and that the shapes fit together.
    pub fn check(&self) -> Result<(), FeedbackError> {
        let n_p = self.a_p.nrows();
        let n_r = self.a_r.nrows();
        let m = self.b_p.ncols();
        let p = self.c_p.nrows();
        let n_rho = self.b_r.ncols();
        let shapes: [(&'static str, &DMatrix<f64>, (usize, usize)); 8] = [
            ("a-p", &self.a_p, (n_p, n_p)),
            ("b-p", &self.b_p, (n_p, m)),
            ("c-p", &self.c_p, (p, n_p)),
            ("a-r", &self.a_r, (n_r, n_r)),
            ("b-r", &self.b_r, (n_r, n_rho)),
            ("c-r", &self.c_r, (p, n_r)),
            ("k1", &self.k1, (m, n_p)),
            ("k2", &self.k2, (m, n_r)),
        ];
        for (what, matrix, want) in shapes {
            if matrix.shape() != want || want.0 == 0 || want.1 == 0 {
                return Err(FeedbackError::Dimension {
                    what,
                    got: matrix.shape(),
                    want,
                });
            }
            if matrix.iter().any(|v| !v.is_finite()) {
                return Err(FeedbackError::NonFinite(what));
            }
        }
        Ok(())
    }
}

/// Why a law cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FeedbackError {
    /// A matrix has the wrong shape for the others (`k1` against `a-p` and `b-p`, say).
    #[error("{what} is {}×{}, expected {}×{}", got.0, got.1, want.0, want.1)]
    Dimension {
        /// Which matrix.
        what: &'static str,
        /// Its shape.
        got: (usize, usize),
        /// The shape the other matrices imply.
        want: (usize, usize),
    },
    /// A matrix has a NaN or infinite entry.
    #[error("{0} has a non-finite entry")]
    NonFinite(&'static str),
    /// The period is not a positive finite number of seconds.
    #[error("the period must be positive, got {0} s")]
    Period(f64),
    /// `sequence-length` outside `1..=MAX_SEQUENCE_LENGTH`.
    #[error("sequence-length = {0}: expected 1 to {MAX_SEQUENCE_LENGTH}")]
    SequenceLength(usize),
    /// Not one reference per reference input.
    #[error("{got} references for {want} reference-model inputs")]
    References {
        /// References given.
        got: usize,
        /// `n_ρ`.
        want: usize,
    },
    /// The matrix exponential of a model over one period is not finite.
    #[error("the {0} model cannot be discretised at this period (non-finite result)")]
    Discretisation(&'static str),
}

/// Why a tick gave no plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum TickError {
    /// The tick index did not increase.
    #[error("tick index did not increase")]
    NotMonotonic,
    /// The newest sample is more than [`MAX_PREDICTION_STEPS`] behind the plan's end.
    #[error("the newest sample is too old to predict from")]
    SampleTooOld,
    /// A value would have been NaN or infinite.
    #[error("non-finite result")]
    NonFinite,
}

pub use crate::counters::HinfCounters;

/// The signal generator behind one reference: a state `s` with `ṡ = S s`, `r = C_s s` over
/// one step.
#[derive(Debug, Clone, PartialEq)]
enum Generator {
    /// `offset + amplitude · sin(ω k + phase)`, `ω` in rad per step: `s = [sin, cos, 1]`.
    Sine {
        amplitude: f64,
        omega_per_step: f64,
        phase: f64,
        offset: f64,
    },
    /// `r(k)` held over the step: `s = [r(k)]`, `ṡ = 0`.
    Held(Reference),
}

impl Generator {
    fn new(reference: Reference) -> Self {
        match reference {
            Reference::Sine {
                amplitude,
                period,
                phase,
                offset,
            } => Generator::Sine {
                amplitude,
                omega_per_step: std::f64::consts::TAU / period,
                phase,
                offset,
            },
            other => Generator::Held(other),
        }
    }

    fn order(&self) -> usize {
        match self {
            Generator::Sine { .. } => 3,
            Generator::Held(_) => 1,
        }
    }

    /// `(S, C_s)` with time in seconds.
    fn dynamics(&self, period_s: f64) -> (DMatrix<f64>, DMatrix<f64>) {
        match self {
            Generator::Sine {
                amplitude,
                omega_per_step,
                offset,
                ..
            } => {
                let w = omega_per_step / period_s;
                (
                    DMatrix::from_row_slice(3, 3, &[0.0, w, 0.0, -w, 0.0, 0.0, 0.0, 0.0, 0.0]),
                    DMatrix::from_row_slice(1, 3, &[*amplitude, 0.0, *offset]),
                )
            }
            Generator::Held(_) => (DMatrix::zeros(1, 1), DMatrix::from_element(1, 1, 1.0)),
        }
    }

    /// The generator state at the start of step `k`, written into `out`.
    fn state_at(&self, k: u64, out: &mut [f64]) {
        let k_i = i64::try_from(k).unwrap_or(i64::MAX);
        match self {
            Generator::Sine {
                omega_per_step,
                phase,
                ..
            } => {
                // The closed form at every step: no drift from repeated propagation.
                let angle = omega_per_step * k as f64 + phase;
                out[0] = angle.sin();
                out[1] = angle.cos();
                out[2] = 1.0;
            }
            Generator::Held(reference) => out[0] = reference.value(k_i),
        }
    }

    fn value(&self, k: u64) -> f64 {
        let k_i = i64::try_from(k).unwrap_or(i64::MAX);
        match self {
            Generator::Sine { .. } => {
                let mut s = [0.0; 3];
                self.state_at(k, &mut s);
                let (_, c) = self.dynamics(1.0);
                c[(0, 0)] * s[0] + c[(0, 2)] * s[2]
            }
            Generator::Held(reference) => reference.value(k_i),
        }
    }
}

/// The reference model `ẋ_r = A_r x_r + B_r r`, `y_r = C_r x_r`, integrated exactly from
/// `x_r(0) = 0` at the run's step instants `k h`.
///
/// Over step `k` the model and the generators of `r` form one linear system
/// `[ẋ_r; ṡ] = [A_r  B_r C_s; 0  S] [x_r; s]`, so `x_r((k+1)h) = F x_r(kh) + G s(kh)` with
/// `[F G] ` the top block row of its matrix exponential over `h`. `s(kh)` is taken in closed
/// form at every step.
#[derive(Debug, Clone)]
pub struct ReferenceModel {
    generators: Vec<Generator>,
    f: DMatrix<f64>,
    g: DMatrix<f64>,
    c_r: DMatrix<f64>,
    step: u64,
    x: DVector<f64>,
    s: DVector<f64>,
    next: DVector<f64>,
}

impl ReferenceModel {
    /// The model of `design` driven by `references` (one per column of `B_r`), at step 0
    /// with `x_r = 0`.
    pub fn new(
        design: &FeedbackModel,
        references: Vec<Reference>,
        period_s: f64,
    ) -> Result<Self, FeedbackError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(FeedbackError::Period(period_s));
        }
        let n_rho = design.b_r.ncols();
        if references.len() != n_rho {
            return Err(FeedbackError::References {
                got: references.len(),
                want: n_rho,
            });
        }
        let generators: Vec<Generator> = references.into_iter().map(Generator::new).collect();
        let n_r = design.a_r.nrows();
        let n_s: usize = generators.iter().map(Generator::order).sum();
        let mut m = DMatrix::zeros(n_r + n_s, n_r + n_s);
        m.view_mut((0, 0), (n_r, n_r)).copy_from(&design.a_r);
        let mut offset = n_r;
        for (j, generator) in generators.iter().enumerate() {
            let (s, c_s) = generator.dynamics(period_s);
            let o = generator.order();
            // B_r column j drives x_r with r_j = C_s s.
            let coupling = design.b_r.column(j) * &c_s;
            m.view_mut((0, offset), (n_r, o)).copy_from(&coupling);
            m.view_mut((offset, offset), (o, o)).copy_from(&s);
            offset += o;
        }
        let e = (m * period_s).exp();
        if e.iter().any(|v| !v.is_finite()) {
            return Err(FeedbackError::Discretisation("reference"));
        }
        Ok(ReferenceModel {
            generators,
            f: e.view((0, 0), (n_r, n_r)).into_owned(),
            g: e.view((0, n_r), (n_r, n_s)).into_owned(),
            c_r: design.c_r.clone(),
            step: 0,
            x: DVector::zeros(n_r),
            s: DVector::zeros(n_s),
            next: DVector::zeros(n_r),
        })
    }

    /// The step whose state [`ReferenceModel::state`] holds.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// `x_r(step · h)`.
    pub fn state(&self) -> &[f64] {
        self.x.as_slice()
    }

    /// `y_r = C_r x_r` at the current step, into `out` (length p).
    pub fn output(&self, out: &mut [f64]) {
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.c_r.row(i).dot(&self.x.transpose());
        }
    }

    /// `r(k)` of every reference input, into `out` (length n_ρ).
    pub fn reference_values(&self, k: u64, out: &mut [f64]) {
        for (o, generator) in out.iter_mut().zip(&self.generators) {
            *o = generator.value(k);
        }
    }

    /// Moves forward to step `k` (nothing when `k` is not ahead).
    pub fn advance_to(&mut self, k: u64) {
        while self.step < k {
            self.advance_one();
        }
    }

    /// Takes `other`'s step and state (a model built from the same design and references):
    /// a prediction restarts from it without allocating.
    pub fn copy_state_from(&mut self, other: &ReferenceModel) {
        self.step = other.step;
        self.x.copy_from(&other.x);
    }

    /// One step forward.
    pub fn advance_one(&mut self) {
        let mut offset = 0;
        for generator in &self.generators {
            let o = generator.order();
            generator.state_at(self.step, &mut self.s.as_mut_slice()[offset..offset + o]);
            offset += o;
        }
        self.next.gemv(1.0, &self.f, &self.x, 0.0);
        self.next.gemv(1.0, &self.g, &self.s, 1.0);
        std::mem::swap(&mut self.x, &mut self.next);
        self.step += 1;
    }
}

/// `(i, j)` for each row `i` of `c` that is the unit row `e_j`: the outputs that are a state.
fn unit_rows(c: &DMatrix<f64>) -> Vec<(usize, usize)> {
    c.row_iter()
        .enumerate()
        .filter_map(|(i, row)| {
            let mut nonzero = row.iter().enumerate().filter(|(_, c)| **c != 0.0);
            match (nonzero.next(), nonzero.next()) {
                (Some((j, &1.0)), None) => Some((i, j)),
                _ => None,
            }
        })
        .collect()
}

/// The `hinf` controller core. See the module docs.
#[derive(Debug, Clone)]
pub struct HinfFeedback {
    k1: DMatrix<f64>,
    k2: DMatrix<f64>,
    c_p: DMatrix<f64>,
    phi: DMatrix<f64>,
    gamma: DMatrix<f64>,
    reference: ReferenceModel,
    /// A copy of `reference` run ahead for predictions.
    ahead: ReferenceModel,
    /// A copy of `reference` kept at the tick, for recording `y_r(k h)`.
    at_tick: ReferenceModel,
    y_r: Vec<f64>,
    /// `(i, j)`: row `i` of `C_p` is the unit row picking state `j` alone (a tracked state).
    tracked_states: Vec<(usize, usize)>,
    sequence_length: usize,
    newest: Option<u64>,
    newest_state: DVector<f64>,
    last_tick: Option<u64>,
    last_used: Option<u64>,
    x_hat: DVector<f64>,
    x_next: DVector<f64>,
    u: DVector<f64>,
    plan: Vec<f64>,
    counters: HinfCounters,
    /// The design and period the reference model was built from, to rebuild it for the
    /// operator's set-points.
    design: FeedbackModel,
    period_s: f64,
}

impl HinfFeedback {
    /// A law for `model`, tracking `references` (one per reference-model input), ticking
    /// every `period_s` seconds and sending plans of `sequence_length` steps.
    pub fn new(
        model: &FeedbackModel,
        references: Vec<Reference>,
        period_s: f64,
        sequence_length: usize,
    ) -> Result<Self, FeedbackError> {
        model.check()?;
        if sequence_length == 0 || sequence_length > MAX_SEQUENCE_LENGTH {
            return Err(FeedbackError::SequenceLength(sequence_length));
        }
        let reference = ReferenceModel::new(model, references, period_s)?;
        let (phi, gamma) = zero_order_hold(&model.a_p, &model.b_p, period_s)?;
        let (n_p, m) = (model.plant_states(), model.inputs());
        Ok(HinfFeedback {
            k1: model.k1.clone(),
            k2: model.k2.clone(),
            c_p: model.c_p.clone(),
            phi,
            gamma,
            ahead: reference.clone(),
            at_tick: reference.clone(),
            y_r: vec![0.0; model.c_p.nrows()],
            tracked_states: unit_rows(&model.c_p),
            reference,
            sequence_length,
            newest: None,
            newest_state: DVector::zeros(n_p),
            last_tick: None,
            last_used: None,
            x_hat: DVector::zeros(n_p),
            x_next: DVector::zeros(n_p),
            u: DVector::zeros(m),
            plan: Vec::with_capacity(sequence_length * m),
            counters: HinfCounters::default(),
            design: model.clone(),
            period_s,
        })
    }

    /// Replaces the reference signals by the constant set-points `values` (one per
    /// reference-model input) from the next tick on. The reference model keeps its state
    /// `x_r` and step: it is driven by the new constants from where it is, so the tracked
    /// `y_r` moves to each set-point along the model's own response, not in a jump.
    pub fn set_constant_references(&mut self, values: &[f64]) -> Result<(), String> {
        let references = crate::reference::set_points(values, self.design.b_r.ncols())?;
        let model = ReferenceModel::new(&self.design, references, self.period_s)
            .map_err(|e| e.to_string())?;
        for old in [&mut self.reference, &mut self.ahead, &mut self.at_tick] {
            let mut new = model.clone();
            new.copy_state_from(old);
            *old = new;
        }
        Ok(())
    }

    /// Plant states `n_p` (the values a sample carries).
    pub fn states(&self) -> usize {
        self.k1.ncols()
    }

    /// Inputs `m`.
    pub fn inputs(&self) -> usize {
        self.k1.nrows()
    }

    /// Steps per plan.
    pub fn sequence_length(&self) -> usize {
        self.sequence_length
    }

    /// The counters.
    pub fn counters(&self) -> HinfCounters {
        self.counters
    }

    /// The newest sample's index.
    pub fn newest_sample(&self) -> Option<u64> {
        self.newest
    }

    /// `x_r(i_k h)` at the newest sample used (zero before the first).
    pub fn reference_state_at_sample(&self) -> &[f64] {
        self.reference.state()
    }

    /// `y_p = C_p x_p` of the newest sample, into `out` (length p); `false` before any.
    pub fn tracked_output(&self, out: &mut [f64]) -> bool {
        if self.newest.is_none() {
            return false;
        }
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.c_p.row(i).dot(&self.newest_state.transpose());
        }
        true
    }

    /// What the law makes the plant track at step `k`, per sensed state: `y_r(k h)` (the
    /// reference model's output at the tick, not at the sample) for each state that a row of
    /// `C_p` picks out alone (a unit row), NaN for a state no such row picks (not tracked).
    /// Steps go forward only; an earlier `k` leaves the model where it is. For recording:
    /// the error the paper bounds is `y_p - y_r`, not `y_p - r`.
    pub fn tracked_reference(&mut self, k: u64, out: &mut [f64]) {
        self.at_tick.advance_to(k);
        self.at_tick.output(&mut self.y_r);
        out.fill(f64::NAN);
        for &(i, j) in &self.tracked_states {
            if let Some(o) = out.get_mut(j) {
                *o = self.y_r[i];
            }
        }
    }

    /// The full plant state `x_p(k h)` sampled at step `k`. Only a sample newer than every
    /// one before is kept; older and repeated ones are refused (and counted), as are samples
    /// for a step after the next tick.
    pub fn handle_sample(&mut self, k: u64, state: &[f64]) -> Result<(), SampleError> {
        let result = self.accept(k, state);
        let c = &mut self.counters;
        match result {
            Ok(()) => c.samples += 1,
            Err(SampleError::Stale(_)) => c.stale_discarded += 1,
            Err(SampleError::Duplicate(_)) => c.duplicates += 1,
            Err(_) => c.rejected += 1,
        }
        result
    }

    fn accept(&mut self, k: u64, state: &[f64]) -> Result<(), SampleError> {
        let n_p = self.states();
        if state.len() != n_p {
            return Err(SampleError::Width {
                got: state.len(),
                want: n_p,
            });
        }
        if state.iter().any(|v| !v.is_finite()) {
            return Err(SampleError::NonFinite);
        }
        if self
            .last_tick
            .is_some_and(|last| k > last.saturating_add(1))
        {
            return Err(SampleError::Future(k));
        }
        match self.newest {
            Some(newest) if k == newest => Err(SampleError::Duplicate(k)),
            Some(newest) if k < newest => Err(SampleError::Stale(k)),
            _ => {
                self.newest = Some(k);
                self.newest_state.copy_from_slice(state);
                Ok(())
            }
        }
    }

    /// Runs tick `k`: the plan `u(k), …, u(k+N−1)` (flat, `m` per step). Before the first
    /// sample every value is zero.
    pub fn tick(&mut self, k: u64) -> Result<&[f64], TickError> {
        if self.last_tick.is_some_and(|last| k <= last) {
            self.counters.non_monotonic_ticks += 1;
            return Err(TickError::NotMonotonic);
        }
        self.last_tick = Some(k);
        self.counters.ticks += 1;
        let m = self.inputs();
        self.plan.clear();
        let Some(i) = self.newest else {
            self.counters.ticks_without_sample += 1;
            self.plan.resize(self.sequence_length * m, 0.0);
            self.counters.plans += 1;
            return Ok(&self.plan);
        };
        let end = k + self.sequence_length as u64;
        if self.sequence_length > 1 && end.saturating_sub(i) > MAX_PREDICTION_STEPS {
            self.counters.sample_too_old += 1;
            return Err(TickError::SampleTooOld);
        }
        if self.last_used == Some(i) {
            self.counters.ticks_on_old_sample += 1;
        } else {
            self.counters.samples_used += 1;
            self.last_used = Some(i);
        }
        // Samples only get newer, so the model only moves forward.
        self.reference.advance_to(i);
        self.x_hat.copy_from(&self.newest_state);
        if self.sequence_length == 1 {
            // The paper's law (3): the value held until a newer sample's control arrives.
            law(
                &self.k1,
                &self.k2,
                &self.x_hat,
                self.reference.state(),
                &mut self.u,
            );
            self.plan.extend_from_slice(self.u.as_slice());
        } else {
            self.ahead.copy_state_from(&self.reference);
            for j in i..end {
                law(
                    &self.k1,
                    &self.k2,
                    &self.x_hat,
                    self.ahead.state(),
                    &mut self.u,
                );
                if j >= k {
                    self.plan.extend_from_slice(self.u.as_slice());
                }
                self.x_next.gemv(1.0, &self.phi, &self.x_hat, 0.0);
                self.x_next.gemv(1.0, &self.gamma, &self.u, 1.0);
                std::mem::swap(&mut self.x_hat, &mut self.x_next);
                self.ahead.advance_one();
            }
        }
        if self.plan.iter().any(|v| !v.is_finite()) {
            self.counters.non_finite += 1;
            return Err(TickError::NonFinite);
        }
        self.counters.plans += 1;
        Ok(&self.plan)
    }

    /// The last plan.
    pub fn plan(&self) -> &[f64] {
        &self.plan
    }

    fn gain_parameters(&self) -> Vec<ParameterInfo> {
        let mut list = Vec::with_capacity(self.k1.len() + self.k2.len());
        for (name, description, gain) in [
            ("k1", "plant-state feedback gain", &self.k1),
            ("k2", "reference-model-state feedforward gain", &self.k2),
        ] {
            for i in 0..gain.nrows() {
                for j in 0..gain.ncols() {
                    list.push(ParameterInfo {
                        name: format!("{name}[{i},{j}]"),
                        description,
                        value: gain[(i, j)],
                        min: -MAX_GAIN,
                        max: MAX_GAIN,
                        integer: false,
                    });
                }
            }
        }
        list
    }
}

/// The largest gain entry accepted at run time.
const MAX_GAIN: f64 = 1e9;

impl ControlLaw for HinfFeedback {
    fn name(&self) -> &'static str {
        "hinf"
    }

    fn outputs(&self) -> usize {
        self.states()
    }

    fn inputs(&self) -> usize {
        HinfFeedback::inputs(self)
    }

    fn max_plan_steps(&self) -> usize {
        self.sequence_length
    }

    fn handle_sample(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        self.handle_sample(k, outputs)
    }

    /// The law is memoryless: a report is checked for width only.
    fn handle_actuator_report(
        &mut self,
        _step: u64,
        applied: &[f64],
        _tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError> {
        let m = HinfFeedback::inputs(self);
        if applied.len() != m {
            return Err(SampleError::Width {
                got: applied.len(),
                want: m,
            });
        }
        Ok(())
    }

    fn tick_with_deadline(
        &mut self,
        k: u64,
        _deadline: &mut dyn FnMut() -> bool,
    ) -> Result<PlanView<'_>, NoPlan> {
        let m = HinfFeedback::inputs(self);
        match HinfFeedback::tick(self, k) {
            Ok(inputs) => Ok(PlanView {
                computed_at: k,
                first_step: k,
                inputs_per_step: m,
                inputs,
            }),
            Err(TickError::NotMonotonic) => Err(NoPlan::NotMonotonic),
            Err(TickError::SampleTooOld) => Err(NoPlan::SensorLinkFailed),
            Err(TickError::NonFinite) => Err(NoPlan::NonFinite),
        }
    }

    fn counters(&self) -> LawCounters {
        LawCounters::Hinf(self.counters)
    }

    /// The plan is u(k..k+N-1): a control horizon of N - 1, as for gpc-ncs.
    fn tick_info(&self) -> LawTickInfo {
        LawTickInfo {
            hu: Some(self.sequence_length - 1),
            h2: None,
            weight: None,
        }
    }

    fn tracked_reference(&mut self, k: u64, out: &mut [f64]) -> bool {
        HinfFeedback::tracked_reference(self, k, out);
        true
    }

    fn handle_set_reference(&mut self, values: &[f64]) -> Result<(), String> {
        self.set_constant_references(values)
    }

    fn parameters(&self) -> Vec<ParameterInfo> {
        self.gain_parameters()
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), ParameterError> {
        let list = self.gain_parameters();
        let info = checked("hinf", &list, name, value)?;
        let index = list.iter().position(|p| p.name == info.name).unwrap_or(0);
        let k1_len = self.k1.len();
        let (gain, i) = if index < k1_len {
            (&mut self.k1, index)
        } else {
            (&mut self.k2, index - k1_len)
        };
        let cols = gain.ncols();
        gain[(i / cols, i % cols)] = value;
        Ok(())
    }

    /// The newest sample and the last plan's first input.
    fn hand_over(&self) -> HandOver {
        let outputs = self
            .newest
            .map(|step| HistoryEntry {
                step,
                values: self.newest_state.iter().copied().collect(),
                measured: true,
            })
            .into_iter()
            .collect();
        let m = HinfFeedback::inputs(self);
        let inputs = match (self.last_tick, self.plan.get(..m)) {
            (Some(step), Some(u)) => vec![HistoryEntry {
                step,
                values: u.to_vec(),
                measured: false,
            }],
            _ => Vec::new(),
        };
        HandOver {
            last_tick: self.last_tick,
            inputs,
            outputs,
            tau_ca: None,
            last_plan: None,
        }
    }

    /// The law needs no history: it continues after the outgoing law's last tick, from its
    /// newest sample when that carries this law's states.
    fn take_over(&mut self, from: &HandOver) {
        self.last_tick = from.last_tick;
        if let Some(e) = from
            .newest_measured_output()
            .filter(|e| e.values.len() == self.states())
        {
            self.newest = Some(e.step);
            self.newest_state.copy_from_slice(&e.values);
        }
    }
}

/// `u = K1 x_p + K2 x_r`.
fn law(
    k1: &DMatrix<f64>,
    k2: &DMatrix<f64>,
    x_p: &DVector<f64>,
    x_r: &[f64],
    u: &mut DVector<f64>,
) {
    u.gemv(1.0, k1, x_p, 0.0);
    for (j, &x) in x_r.iter().enumerate() {
        u.axpy(x, &k2.column(j), 1.0);
    }
}

/// `(Φ, Γ)` of `x⁺ = Φ x + Γ u` with `u` held over `h`: the top block row of
/// `exp([A B; 0 0] h)`.
pub fn zero_order_hold(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    period_s: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>), FeedbackError> {
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(FeedbackError::Period(period_s));
    }
    let (n, m) = (a.nrows(), b.ncols());
    let mut aug = DMatrix::zeros(n + m, n + m);
    aug.view_mut((0, 0), (n, n)).copy_from(a);
    aug.view_mut((0, n), (n, m)).copy_from(b);
    let e = (aug * period_s).exp();
    if e.iter().any(|v| !v.is_finite()) {
        return Err(FeedbackError::Discretisation("plant"));
    }
    Ok((
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: f64 = 0.015;
    const CASE1: ([f64; 2], [f64; 1]) = ([-12.9840, -0.5767], [6.3553]);

    fn case1() -> FeedbackModel {
        FeedbackModel::example1(&CASE1.0, &CASE1.1)
    }

    /// `r = 5 sin t` as a step-indexed sine at h = 15 ms.
    fn five_sin_t() -> Reference {
        Reference::Sine {
            amplitude: 5.0,
            period: std::f64::consts::TAU / H,
            phase: 0.0,
            offset: 0.0,
        }
    }

    #[test]
    fn the_tracked_reference_is_y_r_at_the_tick_for_the_angle_only() {
        let mut law = HinfFeedback::new(&case1(), vec![five_sin_t()], H, 1).unwrap();
        let mut model = ReferenceModel::new(&case1(), vec![five_sin_t()], H).unwrap();
        let mut out = [0.0; 2];
        let mut y_r = [0.0];
        for k in [0, 1, 7, 100] {
            law.tracked_reference(k, &mut out);
            model.advance_to(k);
            model.output(&mut y_r);
            assert_eq!(out[0], y_r[0], "k = {k}");
            assert!(out[1].is_nan(), "the velocity is not tracked");
        }
        assert!(y_r[0].abs() > 0.1, "the reference moved: {}", y_r[0]);
    }

    #[test]
    fn a_set_point_drives_the_reference_model_from_where_it_is() {
        let mut law = HinfFeedback::new(&case1(), vec![five_sin_t()], H, 1).unwrap();
        let mut out = [0.0; 2];
        law.tracked_reference(200, &mut out);
        let before = out[0];
        assert!(law.set_constant_references(&[1.0, 2.0]).is_err());
        assert!(law.set_constant_references(&[f64::INFINITY]).is_err());
        law.set_constant_references(&[2.0]).unwrap();
        // No jump: y_r continues from its state, along the model's response.
        law.tracked_reference(201, &mut out);
        assert!((out[0] - before).abs() < 0.1, "{before} -> {}", out[0]);
        // ẋ_r = -x_r + r, y_r = 0.5 x_r: 45 s later y_r has settled at half the set-point.
        law.tracked_reference(3200, &mut out);
        assert!((out[0] - 1.0).abs() < 1e-6, "{}", out[0]);
    }

    #[test]
    fn no_sample_yet_gives_zero_and_is_counted() {
        let mut law = HinfFeedback::new(&case1(), vec![five_sin_t()], H, 3).unwrap();
        assert_eq!(law.tick(0).unwrap(), &[0.0, 0.0, 0.0]);
        assert_eq!(law.tick(1).unwrap(), &[0.0, 0.0, 0.0]);
        let c = law.counters();
        assert_eq!((c.ticks, c.plans, c.ticks_without_sample), (2, 2, 2));
        assert_eq!(law.tick(1), Err(TickError::NotMonotonic));
    }

    #[test]
    fn the_law_uses_the_reference_state_at_the_sample_stamp() {
        let mut law = HinfFeedback::new(&case1(), vec![Reference::Constant(2.0)], H, 1).unwrap();
        law.tick(0).unwrap();
        law.tick(1).unwrap();
        law.tick(2).unwrap();
        // Sample 1 arrives at tick 3: x_r must be the value at t = h, not at 3h.
        law.handle_sample(1, &[0.1, -0.2]).unwrap();
        let u = law.tick(3).unwrap()[0];
        let x_r = 2.0 * (1.0 - (-H).exp());
        let want = CASE1.0[0] * 0.1 + CASE1.0[1] * -0.2 + CASE1.1[0] * x_r;
        assert!((u - want).abs() < 1e-12, "{u} vs {want}");
        assert!((law.reference_state_at_sample()[0] - x_r).abs() < 1e-15);
    }

    #[test]
    fn older_packets_are_discarded_and_the_input_holds() {
        let mut law = HinfFeedback::new(&case1(), vec![Reference::Constant(1.0)], H, 1).unwrap();
        law.tick(0).unwrap();
        law.handle_sample(5, &[0.3, 0.0]).unwrap_err(); // beyond the next tick
        law.handle_sample(1, &[0.3, 0.0]).unwrap();
        let u1 = law.tick(1).unwrap()[0];
        // An older sample arriving late is stale; a repeat is a duplicate; neither moves u.
        assert_eq!(
            law.handle_sample(0, &[9.0, 9.0]),
            Err(SampleError::Stale(0))
        );
        assert_eq!(
            law.handle_sample(1, &[9.0, 9.0]),
            Err(SampleError::Duplicate(1))
        );
        let u2 = law.tick(2).unwrap()[0];
        assert_eq!(u1, u2);
        assert_eq!(
            law.handle_sample(2, &[0.3]),
            Err(SampleError::Width { got: 1, want: 2 })
        );
        assert_eq!(
            law.handle_sample(2, &[f64::NAN, 0.0]),
            Err(SampleError::NonFinite)
        );
        let c = law.counters();
        assert_eq!(c.samples, 1);
        assert_eq!(c.stale_discarded, 1);
        assert_eq!(c.duplicates, 1);
        assert_eq!(c.rejected, 3);
        assert_eq!(c.samples_used, 1);
        assert_eq!(c.ticks_on_old_sample, 1);
        // A newer sample moves it.
        law.handle_sample(3, &[0.0, 0.0]).unwrap();
        assert_ne!(law.tick(3).unwrap()[0], u2);
    }

    #[test]
    fn the_reference_model_matches_the_closed_form_for_a_sine() {
        // ẋ_r = −x_r + 5 sin t, x_r(0) = 0: x_r(t) = 2.5 (sin t − cos t + e^{−t}).
        let mut model = ReferenceModel::new(&case1(), vec![five_sin_t()], H).unwrap();
        let mut y = [0.0];
        for k in 1..=700u64 {
            model.advance_to(k);
            let t = k as f64 * H;
            let exact = 2.5 * (t.sin() - t.cos() + (-t).exp());
            assert!((model.state()[0] - exact).abs() < 1e-12, "k = {k}");
            model.output(&mut y);
            assert!((y[0] - 0.5 * exact).abs() < 1e-12);
        }
        let mut r = [0.0];
        model.reference_values(100, &mut r);
        assert!((r[0] - 5.0 * (100.0 * H).sin()).abs() < 1e-12);
    }

    #[test]
    fn a_held_reference_is_integrated_exactly_as_a_staircase() {
        let step = Reference::Step {
            at: 10,
            before: 0.0,
            after: 3.0,
        };
        let mut model = ReferenceModel::new(&case1(), vec![step], H).unwrap();
        model.advance_to(30);
        // 3 (1 − e^{−(30−10) h}) for a step applied from t = 10 h.
        let exact = 3.0 * (1.0 - (-(20.0 * H)).exp());
        assert!((model.state()[0] - exact).abs() < 1e-13);
    }

    #[test]
    fn the_plant_discretisation_matches_the_motor_step_response() {
        // θ(t) = (b0/a0)(t − (1 − e^{−a0 t})/a0), ω(t) = (b0/a0)(1 − e^{−a0 t}) for u = 1.
        let m = case1();
        let (phi, gamma) = zero_order_hold(&m.a_p, &m.b_p, H).unwrap();
        let (a0, b0) = (24.15, 36.96);
        let mut x = DVector::zeros(2);
        for k in 1..=100 {
            x = &phi * x + &gamma * DVector::from_element(1, 1.0);
            let t = k as f64 * H;
            let theta = b0 / a0 * (t - (1.0 - (-a0 * t).exp()) / a0);
            let omega = b0 / a0 * (1.0 - (-a0 * t).exp());
            assert!((x[0] - theta).abs() < 1e-10 * (1.0 + theta), "k = {k}");
            assert!((x[1] - omega).abs() < 1e-10);
        }
    }

    #[test]
    fn the_predicted_sequence_is_the_law_on_the_predicted_state() {
        let model = case1();
        let mut law = HinfFeedback::new(&model, vec![five_sin_t()], H, 4).unwrap();
        for k in 0..20 {
            law.tick(k).unwrap();
        }
        let x0 = [0.4, 1.5];
        law.handle_sample(18, &x0).unwrap();
        let plan = law.tick(20).unwrap().to_vec();
        assert_eq!(plan.len(), 4);
        // Independently: propagate from step 18 with the law, keep steps 20..24.
        let (phi, gamma) = zero_order_hold(&model.a_p, &model.b_p, H).unwrap();
        let mut reference = ReferenceModel::new(&model, vec![five_sin_t()], H).unwrap();
        reference.advance_to(18);
        let mut x = DVector::from_row_slice(&x0);
        let mut want = Vec::new();
        for j in 18..24 {
            let u = (&model.k1 * &x)[0] + model.k2[(0, 0)] * reference.state()[0];
            if j >= 20 {
                want.push(u);
            }
            x = &phi * x + &gamma * DVector::from_element(1, u);
            reference.advance_one();
        }
        for (a, b) in plan.iter().zip(&want) {
            assert!((a - b).abs() < 1e-12, "{plan:?} vs {want:?}");
        }
        // The first value differs from the memoryless law on the two-step-old sample.
        let mut memoryless = HinfFeedback::new(&model, vec![five_sin_t()], H, 1).unwrap();
        for k in 0..20 {
            memoryless.tick(k).unwrap();
        }
        memoryless.handle_sample(18, &x0).unwrap();
        assert!((memoryless.tick(20).unwrap()[0] - plan[0]).abs() > 1e-3);
    }

    /// The closed loop on the exact discretised motor with one step of delay: the law tracks
    /// a constant reference exactly when `C_r = K2 / (−K11)`, and misses by the ratio
    /// otherwise.
    fn steady_state_error(c_r: f64) -> f64 {
        let mut model = case1();
        model.c_r = DMatrix::from_element(1, 1, c_r);
        let mut law = HinfFeedback::new(&model, vec![Reference::Constant(1.0)], H, 1).unwrap();
        let (phi, gamma) = zero_order_hold(&model.a_p, &model.b_p, H).unwrap();
        let mut reference = ReferenceModel::new(&model, vec![Reference::Constant(1.0)], H).unwrap();
        let mut x = DVector::zeros(2);
        let mut u = 0.0;
        for k in 0..3000u64 {
            law.handle_sample(k, x.as_slice()).unwrap();
            x = &phi * x + &gamma * DVector::from_element(1, u);
            // Computed on sample k, applied from step k + 1.
            u = law.tick(k).unwrap()[0];
            reference.advance_one();
        }
        let mut y_r = [0.0];
        reference.output(&mut y_r);
        x[0] - y_r[0]
    }

    #[test]
    fn constant_references_are_tracked_exactly_with_the_matched_output_gain() {
        let matched = CASE1.1[0] / -CASE1.0[0];
        assert!(steady_state_error(matched).abs() < 1e-9);
        // With C_r = 0.5 (the paper's), the static error is (0.4895 − 0.5) x_r.
        let e = steady_state_error(0.5);
        assert!((e - (matched - 0.5)).abs() < 1e-6, "{e}");
    }

    #[test]
    fn dimensions_and_parameters_are_checked() {
        let mut model = case1();
        model.k1 = DMatrix::from_row_slice(1, 3, &[1.0, 2.0, 3.0]);
        assert_eq!(
            HinfFeedback::new(&model, vec![five_sin_t()], H, 1).unwrap_err(),
            FeedbackError::Dimension {
                what: "k1",
                got: (1, 3),
                want: (1, 2)
            }
        );
        let model = case1();
        assert!(matches!(
            HinfFeedback::new(&model, vec![], H, 1),
            Err(FeedbackError::References { got: 0, want: 1 })
        ));
        assert!(matches!(
            HinfFeedback::new(&model, vec![five_sin_t()], 0.0, 1),
            Err(FeedbackError::Period(_))
        ));
        assert!(matches!(
            HinfFeedback::new(&model, vec![five_sin_t()], H, 0),
            Err(FeedbackError::SequenceLength(0))
        ));
        let mut model = case1();
        model.k2[(0, 0)] = f64::NAN;
        assert_eq!(model.check(), Err(FeedbackError::NonFinite("k2")));
    }
}
