//! The stability test of Theorem 4.3 for buffered predicted inputs (thesis §4.3.5),
//! with the unconstrained bounds (Riccati recursions) and the constrained upper bounds (the
//! LMIs of thesis §4.3.4 and §4.4.1, solved with clarabel: [`lmi`], with the `sdp` feature).
//!
//! For horizon `H`, terminal weight `P0`, design delay `τ` (1 ≤ τ ≤ H−1) and `μ ∈ (0, 1]`,
//! the closed loop that applies the stored plan up to `τ` steps late is asymptotically stable
//! if some `j ∈ {0, …, H−1}` gives
//!
//! ```text
//! (1 − μ) Δ − Ψ_j ≻ 0,   Δ = L_H^{P0} − U_H^{P0} + L_{τ−1}^Q,
//! Ψ_j = c_τ · K_{H−j−1}(H−j−1) · (U_H^{P0} − L_j^Q),   c_τ = max{0, λ̄(U_τ^{P0} P0⁻¹) − 1}
//! ```
//!
//! with the lower bounds `L_j` from the Riccati difference equation (4.41), the upper bounds
//! `U_i` and `K` the recursion of Definition 4.6. Four modes:
//!
//! | mode | `U` | `c_τ` from |
//! |---|---|---|
//! | `thesis` | `L^{P0}` (exact without constraints) | `U_τ^{P0}` as printed |
//! | `corrected` | `L^{P0}` | the exact tail `M_τ = Σ_{i<τ}(Aⁱ)ᵀQAⁱ + (A^τ)ᵀP0A^τ` |
//! | `constrained` | the input-limited LMI bounds of one SDP per `H` | `U_τ^{P0}` |
//! | `constrained-corrected` | the LMI bounds | `M_τ` |
//!
//! The corrected modes are this project's fix of a gap in the proof: (4.57) gives a lower
//! bound where (4.59) uses an upper one (docs/mpc-stability.md). The lower bounds are
//! the Riccati ones in every mode (constraints only raise the cost), so the constrained bounds
//! bracket the unconstrained ones from above: `U^{constrained} ⪰ U^{Riccati} = L^{P0}`.
//! `λ̄(XY⁻¹)` is the largest generalised eigenvalue, computed through the Cholesky factor of
//! `Y`. The Riccati bounds depend on `H` only through their index, so one table per terminal
//! fraction serves a whole grid; the LMI bounds are coupled across the horizon by the input
//! limit and are solved per `H`. A point whose SDP gave no certified solution gets no verdict.

use std::fmt::Write;

use nalgebra::{DMatrix, DVector, SymmetricEigen};

use crate::solve_status::SolveStatus;
use ncs_control::mpc::model::{ModelError, StateSpace, discrete_lyapunov, riccati_step};

pub mod lmi;
#[cfg(feature = "sdp")]
mod lmi_solve;

use lmi::{BoundConstraints, BoundError, BoundOutcome, BoundSolverSettings};

#[cfg(feature = "sdp")]
pub use lmi_solve::constrained_upper_bounds;

/// Without the SDP solver no LMI bound is ever asked for: [`stability_grid`] refuses the
/// constrained modes first.
#[cfg(not(feature = "sdp"))]
fn constrained_upper_bounds(
    _: &StateSpace,
    _: &DMatrix<f64>,
    _: &DMatrix<f64>,
    _: &[DMatrix<f64>],
    _: &[DMatrix<f64>],
    _: &BoundConstraints,
    _: &BoundSolverSettings,
) -> Result<BoundOutcome, StabilityError> {
    Err(StabilityError::SdpUnavailable)
}

/// Which bounds and which `c_τ` Theorem 4.3 uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StabilityMode {
    /// As printed: `λ̄(U_τ^{P0} P0⁻¹)`, Riccati bounds.
    Thesis,
    /// With the exact tail weight `M_τ` in place of `U_τ^{P0}`, Riccati bounds.
    Corrected,
    /// As printed, with the constrained upper bounds `U` of the LMIs (thesis §4.4.1).
    Constrained,
    /// The exact tail `M_τ`, with the constrained upper bounds.
    ConstrainedCorrected,
}

impl StabilityMode {
    /// Name in the CSV.
    pub fn name(self) -> &'static str {
        match self {
            Self::Thesis => "thesis",
            Self::Corrected => "corrected",
            Self::Constrained => "constrained",
            Self::ConstrainedCorrected => "constrained-corrected",
        }
    }

    /// Whether the upper bounds come from the constrained LMIs.
    pub fn uses_lmi(self) -> bool {
        matches!(self, Self::Constrained | Self::ConstrainedCorrected)
    }

    fn exact_tail(self) -> bool {
        matches!(self, Self::Corrected | Self::ConstrainedCorrected)
    }
}

/// Where a grid point's upper bounds came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BoundSource {
    /// The Riccati recursion (exact without constraints).
    Riccati,
    /// The constrained LMIs of one horizon and fraction (shared by that horizon's `τ` rows).
    Lmi {
        /// The last solve's status.
        status: SolveStatus,
        /// The point was certified by eigenvalues (only then is there a verdict).
        certified: bool,
        /// Interior-point iterations over all linearisations.
        iterations: u32,
        /// SDPs solved (linearisations of (4.64) and margin widenings).
        solves: usize,
        /// The LMI margin of the last solve (scaled coordinates).
        margin: f64,
        /// clarabel's status word of the last solve.
        solver_status: &'static str,
        /// `max_j λ_j` (NaN when not certified).
        max_lambda: f64,
        /// Wall time of the SDP solves, when the caller measured it.
        solve_seconds: Option<f64>,
    },
}

impl BoundSource {
    /// The CSV's `bounds` column: `riccati`, `certified`, or why there is no verdict.
    pub fn label(&self) -> &'static str {
        match self {
            Self::Riccati => "riccati",
            Self::Lmi {
                certified: true, ..
            } => "certified",
            Self::Lmi { status, .. } => match status {
                SolveStatus::Solved => "uncertified-solved",
                SolveStatus::AlmostSolved => "uncertified-almost-solved",
                SolveStatus::Infeasible => "infeasible",
                SolveStatus::Unbounded => "unbounded",
                SolveStatus::Failed => "failed",
            },
        }
    }
}

/// Theorem 4.3's verdict at one grid point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Verdict {
    /// Some `j` satisfies (4.54).
    pub stable: bool,
    /// `#{j ∈ 1..H−1 satisfying (4.54)} / (H − 1)` (this project's reading of the thesis's
    /// "relative degree of stability", §4.4.2).
    pub relative: f64,
    /// The smallest `j` satisfying it, if any.
    pub first_j: Option<usize>,
    /// `max_j λ_min((1−μ)Δ − Ψ_j)`: positive iff stable.
    pub margin: f64,
    /// `c_τ`.
    pub c_tau: f64,
}

/// One grid point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StabilityPoint {
    /// Horizon `H`.
    pub horizon: usize,
    /// Design delay `τ` in steps.
    pub tau: usize,
    /// `P0 = fraction·U∞`.
    pub fraction: f64,
    /// The mode.
    pub mode: StabilityMode,
    /// Where the upper bounds came from.
    pub bounds: BoundSource,
    /// The verdict; `None` when the bound SDP did not give a certified point (never a verdict
    /// from an unconverged solve).
    pub verdict: Option<Verdict>,
}

/// Largest generalised eigenvalue of `x v = λ y v` (`y ≻ 0`).
pub fn max_generalized_eigenvalue(x: &DMatrix<f64>, y: &DMatrix<f64>) -> Option<f64> {
    let l = y.clone().cholesky()?.l();
    let linv = l.try_inverse()?;
    let s = &linv * x * linv.transpose();
    let s = (&s + s.transpose()) * 0.5;
    Some(SymmetricEigen::new(s).eigenvalues.max())
}

fn min_eigenvalue(x: &DMatrix<f64>) -> f64 {
    let s = (x + x.transpose()) * 0.5;
    SymmetricEigen::new(s).eigenvalues.min()
}

/// The bound tables for one `P0`, up to horizon `h_max`.
#[derive(Clone, Debug)]
pub struct StabilityBounds {
    p0: DMatrix<f64>,
    /// `L_j^Q`, j = 0..=h_max.
    lq: Vec<DMatrix<f64>>,
    /// `L_i^{P0}`, i = 0..=h_max.
    lp: Vec<DMatrix<f64>>,
    /// Upper bounds `U_i^{P0}`, i = 0..=len−1 (`L^{P0}` without constraints).
    up: Vec<DMatrix<f64>>,
    /// `M_τ`, τ = 0..=h_max.
    tail: Vec<DMatrix<f64>>,
    /// `K_Hp(Hp)`, Hp = 0..up.len().
    k_diag: Vec<f64>,
}

impl StabilityBounds {
    /// Riccati tables and Definition 4.6's `K_Hp(Hp)` for `P0` (must be positive definite),
    /// with the unconstrained upper bounds `U = L^{P0}`.
    pub fn new(
        model: &StateSpace,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        p0: &DMatrix<f64>,
        h_max: usize,
    ) -> Result<Self, ModelError> {
        let mut lq = vec![q.clone()];
        let mut lp = vec![p0.clone()];
        for _ in 0..h_max {
            let next_q = riccati_step(model, q, r, lq.last().unwrap_or(q))?.0;
            let next_p = riccati_step(model, q, r, lp.last().unwrap_or(p0))?.0;
            lq.push(next_q);
            lp.push(next_p);
        }
        // M_τ = Σ_{i<τ} (Aⁱ)ᵀ Q Aⁱ + (A^τ)ᵀ P0 A^τ.
        let a = model.a();
        let mut tail = Vec::with_capacity(h_max + 1);
        let mut sum_q = DMatrix::zeros(q.nrows(), q.ncols());
        let mut ai = DMatrix::identity(a.nrows(), a.ncols());
        for _ in 0..=h_max {
            tail.push(&sum_q + ai.transpose() * p0 * &ai);
            sum_q += ai.transpose() * q * &ai;
            ai = a * &ai;
        }
        let up = lp.clone();
        let mut bounds = Self {
            p0: p0.clone(),
            lq,
            lp,
            up,
            tail,
            k_diag: Vec::new(),
        };
        bounds.k_diag = bounds.k_table()?;
        Ok(bounds)
    }

    /// The same lower bounds with other upper bounds `upper[i] = U_i` (i = 0..=H, H ≤ h_max,
    /// `upper[0] = P0`): the constrained case.
    pub fn with_upper(&self, upper: Vec<DMatrix<f64>>) -> Result<Self, ModelError> {
        if upper.is_empty() || upper.len() > self.lp.len() {
            return Err(ModelError::Singular(
                "upper bounds: need 1..=h_max+1 of them",
            ));
        }
        let mut bounds = Self {
            p0: self.p0.clone(),
            lq: self.lq.clone(),
            lp: self.lp.clone(),
            up: upper,
            tail: self.tail.clone(),
            k_diag: Vec::new(),
        };
        bounds.k_diag = bounds.k_table()?;
        Ok(bounds)
    }

    /// `L_j^Q`, j = 0..=h_max.
    pub fn lower_q(&self) -> &[DMatrix<f64>] {
        &self.lq
    }

    /// `L_i^{P0}`, i = 0..=h_max.
    pub fn lower_p0(&self) -> &[DMatrix<f64>] {
        &self.lp
    }

    /// `U_i^{P0}`.
    pub fn upper(&self) -> &[DMatrix<f64>] {
        &self.up
    }

    fn k_table(&self) -> Result<Vec<f64>, ModelError> {
        (0..self.up.len()).map(|hp| self.k_recursion(hp)).collect()
    }

    /// `K_Hp(Hp)` by Definition 4.6: `K(0) = 1`,
    /// `K(j) = min_{0≤i<j} K(i)·(1 − 1/λ̄(U_{Hp−i} (L^Q_{j−i−1})⁻¹))`, each factor clamped to
    /// `[0, 1]` (a factor outside it would not be a contraction bound).
    fn k_recursion(&self, hp: usize) -> Result<f64, ModelError> {
        let mut k = vec![1.0; hp + 1];
        for j in 1..=hp {
            let mut best = f64::INFINITY;
            for i in 0..j {
                let lam = max_generalized_eigenvalue(&self.up[hp - i], &self.lq[j - i - 1])
                    .ok_or(ModelError::Singular("λ̄(U L⁻¹) in Definition 4.6"))?;
                let factor = (1.0 - 1.0 / lam).clamp(0.0, 1.0);
                best = best.min(k[i] * factor);
            }
            k[j] = best;
        }
        Ok(k[hp])
    }

    /// Theorem 4.3 at horizon `h` and delay `tau` (1 ≤ τ ≤ H−1, `U_H` known). `exact_tail`
    /// selects the corrected `c_τ`.
    pub fn check(
        &self,
        h: usize,
        tau: usize,
        mu: f64,
        exact_tail: bool,
    ) -> Result<Verdict, ModelError> {
        if tau == 0 || tau >= h || h >= self.up.len() {
            return Err(ModelError::Singular("need 1 <= tau <= H-1 and U_H known"));
        }
        let u_tau = if exact_tail {
            &self.tail[tau]
        } else {
            &self.up[tau]
        };
        let c = (max_generalized_eigenvalue(u_tau, &self.p0)
            .ok_or(ModelError::Singular("λ̄(U_τ P0⁻¹)"))?
            - 1.0)
            .max(0.0);
        let u_h = &self.up[h];
        let delta = &self.lp[h] - u_h + &self.lq[tau - 1];
        let mut margin = f64::NEG_INFINITY;
        let mut first = None;
        let mut count = 0;
        for j in 0..h {
            let psi = (u_h - &self.lq[j]) * (c * self.k_diag[h - j - 1]);
            let m = min_eigenvalue(&(&delta * (1.0 - mu) - psi));
            margin = margin.max(m);
            if m > 0.0 {
                first.get_or_insert(j);
                if j >= 1 {
                    count += 1;
                }
            }
        }
        let relative = if h > 1 {
            count as f64 / (h - 1) as f64
        } else {
            0.0
        };
        Ok(Verdict {
            stable: first.is_some(),
            relative,
            first_j: first,
            margin,
            c_tau: c,
        })
    }
}

/// The `ncs analyze stability` settings (kebab-case; the model, `Q`, `R` and, by default, the
/// input limit come from the `mpc` controller configuration).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct StabilityConfig {
    /// Horizons `H` to test (each ≥ 2).
    #[serde(default = "default_horizons")]
    pub horizons: Vec<usize>,
    /// Terminal-weight fractions `P0 = c·U∞` (each > 0).
    #[serde(default = "default_fractions")]
    pub fractions: Vec<f64>,
    /// `μ ∈ (0, 1]` of (4.34).
    #[serde(default = "default_mu")]
    pub mu: f64,
    /// Run the thesis mode.
    #[serde(default = "default_true")]
    pub thesis: bool,
    /// Run the corrected mode.
    #[serde(default = "default_true")]
    pub corrected: bool,
    /// Run the constrained mode (LMI upper bounds, thesis `c_τ`).
    #[serde(default = "default_true")]
    pub constrained: bool,
    /// Run the constrained mode with the exact tail `M_τ`.
    #[serde(default)]
    pub constrained_corrected: bool,
    /// Input limit `|u_i| ≤ u_lim` of the bound LMIs (one per input or one for all; default:
    /// the `mpc` bounds, `min(−u_min, u_max)`). An empty list means no input limit.
    #[serde(default)]
    pub input_limit: Option<Vec<f64>>,
    /// Diagonal of the region weight `T` of `‖x‖²_T ≤ η` (one per state or one for all;
    /// thesis: `I`).
    #[serde(default = "default_region_weight")]
    pub region_weight: Vec<f64>,
    /// `η` (thesis: 1).
    #[serde(default = "default_region_level")]
    pub region_level: f64,
    /// Decay rate `ρ ∈ (0, 1)` of (4.69) (thesis Fig. 4.4: 0.99); none by default.
    #[serde(default)]
    pub decay_rate: Option<f64>,
    /// Margin of each bound LMI in its scaled coordinates.
    #[serde(default = "default_sdp_margin")]
    pub sdp_margin: f64,
    /// Most linearisations of the input limit (4.64).
    #[serde(default = "default_linearizations")]
    pub linearizations: usize,
}

fn default_horizons() -> Vec<usize> {
    (2..=40).collect()
}
fn default_fractions() -> Vec<f64> {
    vec![0.25, 0.5, 0.75, 1.0]
}
fn default_mu() -> f64 {
    0.9
}
fn default_true() -> bool {
    true
}
fn default_region_weight() -> Vec<f64> {
    vec![1.0]
}
fn default_region_level() -> f64 {
    1.0
}
fn default_sdp_margin() -> f64 {
    BoundSolverSettings::default().margin
}
fn default_linearizations() -> usize {
    BoundSolverSettings::default().max_linearizations
}

impl Default for StabilityConfig {
    fn default() -> Self {
        Self {
            horizons: default_horizons(),
            fractions: default_fractions(),
            mu: default_mu(),
            thesis: true,
            corrected: true,
            constrained: true,
            constrained_corrected: false,
            input_limit: None,
            region_weight: default_region_weight(),
            region_level: default_region_level(),
            decay_rate: None,
            sdp_margin: default_sdp_margin(),
            linearizations: default_linearizations(),
        }
    }
}

fn per_channel(values: &[f64], n: usize, what: &'static str) -> Result<Vec<f64>, StabilityError> {
    match values.len() {
        1 => Ok(vec![values[0]; n]),
        l if l == n => Ok(values.to_vec()),
        _ => Err(StabilityError::Range(what)),
    }
}

impl StabilityConfig {
    /// Runs the grid for the model and weights of `mpc` and returns the CSV (no solve times).
    pub fn run(&self, mpc: &ncs_control::mpc::MpcConfig) -> Result<String, StabilityError> {
        Ok(stability_csv(&self.evaluate(mpc, None)?))
    }

    /// Runs the grid; `stopwatch` (seconds since any fixed instant), when given, times each
    /// horizon's bound SDP.
    pub fn evaluate(
        &self,
        mpc: &ncs_control::mpc::MpcConfig,
        stopwatch: Option<&dyn Fn() -> f64>,
    ) -> Result<Vec<StabilityPoint>, StabilityError> {
        if self.horizons.iter().any(|h| *h < 2) || self.horizons.is_empty() {
            return Err(StabilityError::Range(
                "horizons must be >= 2 (and at least one)",
            ));
        }
        if self.fractions.iter().any(|c| !(c.is_finite() && *c > 0.0)) {
            return Err(StabilityError::Range("fractions must be positive"));
        }
        if !(self.mu > 0.0 && self.mu <= 1.0) {
            return Err(StabilityError::Range("mu must be in (0, 1]"));
        }
        if !(self.sdp_margin.is_finite() && self.sdp_margin > 0.0) || self.linearizations == 0 {
            return Err(StabilityError::Range(
                "sdp-margin must be > 0 and linearizations >= 1",
            ));
        }
        let mut modes = Vec::new();
        for (on, mode) in [
            (self.thesis, StabilityMode::Thesis),
            (self.corrected, StabilityMode::Corrected),
            (self.constrained, StabilityMode::Constrained),
            (
                self.constrained_corrected,
                StabilityMode::ConstrainedCorrected,
            ),
        ] {
            if on {
                modes.push(mode);
            }
        }
        let (model, design) = mpc
            .design()
            .map_err(|e| StabilityError::Config(e.to_string()))?;
        let (n, m) = (model.states(), model.inputs());
        let input_limit = match &self.input_limit {
            Some(l) if l.is_empty() => None,
            Some(l) => Some(per_channel(
                l,
                m,
                "input-limit: give 1 value or one per input",
            )?),
            None => Some(
                design
                    .u_min
                    .iter()
                    .zip(&design.u_max)
                    .map(|(lo, hi)| (-lo).min(*hi))
                    .collect(),
            ),
        };
        if input_limit
            .as_ref()
            .is_some_and(|l| l.iter().any(|u| !(u.is_finite() && *u > 0.0)))
        {
            return Err(StabilityError::Range(
                "the input limit must be positive (u-min < 0 < u-max)",
            ));
        }
        let region = per_channel(
            &self.region_weight,
            n,
            "region-weight: give 1 value or one per state",
        )?;
        if region.iter().any(|t| !(t.is_finite() && *t > 0.0)) {
            return Err(StabilityError::Range("region-weight must be positive"));
        }
        let grid = Grid {
            horizons: self.horizons.clone(),
            fractions: self.fractions.clone(),
            mu: self.mu,
            modes,
            constraints: BoundConstraints {
                input_limit,
                region_weight: DMatrix::from_diagonal(&DVector::from_vec(region)),
                region_level: self.region_level,
                decay_rate: self.decay_rate,
            },
            solver: BoundSolverSettings {
                margin: self.sdp_margin,
                max_linearizations: self.linearizations,
                ..BoundSolverSettings::default()
            },
        };
        stability_grid(&model, &design.q, &design.r, &grid, stopwatch)
    }
}

/// Why the stability grid could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum StabilityError {
    /// A grid setting is out of range.
    #[error("{0}")]
    Range(&'static str),
    /// The `mpc` configuration is unusable.
    #[error("mpc configuration: {0}")]
    Config(String),
    /// A matrix computation failed.
    #[error("{0}")]
    Model(#[from] ModelError),
    /// The bound LMIs could not be set up.
    #[error("bound LMIs: {0}")]
    Bounds(#[from] BoundError),
    /// A constrained mode was asked for, and this build has no SDP solver.
    #[error("{}", crate::SDP_UNAVAILABLE)]
    SdpUnavailable,
}

/// A grid of Theorem 4.3 evaluations.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    /// Horizons (each ≥ 2).
    pub horizons: Vec<usize>,
    /// Terminal fractions `P0 = c·U∞`.
    pub fractions: Vec<f64>,
    /// `μ`.
    pub mu: f64,
    /// Modes.
    pub modes: Vec<StabilityMode>,
    /// Constraints of the LMI modes.
    pub constraints: BoundConstraints,
    /// Solver settings of the LMI modes.
    pub solver: BoundSolverSettings,
}

/// Theorem 4.3 over a grid: every horizon, every `τ` in `1..H`, every terminal fraction and
/// mode. The LMI modes solve one bound SDP per horizon and fraction (shared by their `τ`
/// rows and by both LMI modes); `stopwatch` times it.
pub fn stability_grid(
    model: &StateSpace,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    grid: &Grid,
    stopwatch: Option<&dyn Fn() -> f64>,
) -> Result<Vec<StabilityPoint>, StabilityError> {
    let u_inf = discrete_lyapunov(model.a(), q)?;
    let h_max = grid.horizons.iter().copied().max().unwrap_or(0);
    let any_lmi = grid.modes.iter().any(|m| m.uses_lmi());
    if any_lmi && !crate::SDP_AVAILABLE {
        return Err(StabilityError::SdpUnavailable);
    }
    let mut out = Vec::new();
    for &fraction in &grid.fractions {
        let bounds = StabilityBounds::new(model, q, r, &(&u_inf * fraction), h_max)?;
        // Per horizon: the LMI outcome, its time, and the bounds it gives.
        let mut lmi_results: Vec<(BoundOutcome, Option<f64>, Option<StabilityBounds>)> = Vec::new();
        if any_lmi {
            for &h in &grid.horizons {
                let start = stopwatch.map(|s| s());
                let outcome = constrained_upper_bounds(
                    model,
                    q,
                    r,
                    &bounds.lp[..=h],
                    &bounds.lq[..h],
                    &grid.constraints,
                    &grid.solver,
                )?;
                let seconds = stopwatch.zip(start).map(|(s, t0)| s() - t0);
                let with = match &outcome.bounds {
                    Some(b) => Some(bounds.with_upper(b.upper.clone())?),
                    None => None,
                };
                lmi_results.push((outcome, seconds, with));
            }
        }
        for &mode in &grid.modes {
            for (hi, &h) in grid.horizons.iter().enumerate() {
                let (source, table) = if mode.uses_lmi() {
                    let (outcome, seconds, with) = &lmi_results[hi];
                    (
                        BoundSource::Lmi {
                            status: outcome.status,
                            certified: with.is_some(),
                            iterations: outcome.iterations,
                            solves: outcome.solves,
                            margin: outcome.margin,
                            solver_status: outcome.solver_status_name(),
                            max_lambda: outcome.max_lambda().unwrap_or(f64::NAN),
                            solve_seconds: *seconds,
                        },
                        with.as_ref(),
                    )
                } else {
                    (BoundSource::Riccati, Some(&bounds))
                };
                for tau in 1..h {
                    let verdict = match table {
                        Some(t) => Some(t.check(h, tau, grid.mu, mode.exact_tail())?),
                        None => None,
                    };
                    out.push(StabilityPoint {
                        horizon: h,
                        tau,
                        fraction,
                        mode,
                        bounds: source,
                        verdict,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// The CSV header of [`stability_csv`]: the verdict columns first (as before the LMI modes
/// existed), then where the bounds came from and the SDP's figures.
pub const STABILITY_CSV_HEADER: &str = "mode,fraction,horizon,tau,stable,relative,first_j,margin,c_tau,bounds,max_lambda,sdp_iterations,sdp_solves,solve_ms,sdp_margin,solver_status";

/// The grid as CSV ([`STABILITY_CSV_HEADER`]). A point without a verdict (its bound SDP gave
/// no certified point) has empty verdict columns and says why in `bounds`; the SDP columns
/// are empty for Riccati rows, `solve_ms` also when unmeasured. `solve_ms` is the time of the
/// horizon's whole SDP (all linearisations), repeated on each of its `τ` rows.
pub fn stability_csv(points: &[StabilityPoint]) -> String {
    let mut s = String::from(STABILITY_CSV_HEADER);
    s.push('\n');
    for p in points {
        // Writing to a String cannot fail.
        let _ = write!(
            s,
            "{},{},{},{},",
            p.mode.name(),
            p.fraction,
            p.horizon,
            p.tau,
        );
        match &p.verdict {
            Some(v) => {
                let first = v.first_j.map(|j| j.to_string()).unwrap_or_default();
                let _ = write!(
                    s,
                    "{},{:.6},{},{:.6e},{:.6e},",
                    v.stable, v.relative, first, v.margin, v.c_tau
                );
            }
            None => s.push_str(",,,,,"),
        }
        s.push_str(p.bounds.label());
        match p.bounds {
            BoundSource::Riccati => s.push_str(",,,,,,"),
            BoundSource::Lmi {
                iterations,
                solves,
                max_lambda,
                solve_seconds,
                margin,
                solver_status,
                ..
            } => {
                s.push(',');
                if max_lambda.is_finite() {
                    let _ = write!(s, "{max_lambda:.6}");
                }
                let _ = write!(s, ",{iterations},{solves},");
                if let Some(t) = solve_seconds {
                    let _ = write!(s, "{:.1}", t * 1e3);
                }
                let _ = write!(s, ",{margin:e},{solver_status}");
            }
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn thesis() -> (StateSpace, DMatrix<f64>, DMatrix<f64>) {
        (
            StateSpace::thesis_x_axis(),
            DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 10.0, 0.001, 0.001])),
            DMatrix::from_element(1, 1, 100.0),
        )
    }

    /// The thesis's §4.4.2 constraints: |u| ≤ 0.2 on the unit ball of the normalised state.
    fn thesis_constraints() -> BoundConstraints {
        BoundConstraints {
            input_limit: Some(vec![0.2]),
            region_weight: DMatrix::identity(4, 4),
            region_level: 1.0,
            decay_rate: None,
        }
    }

    fn grid(horizons: &[usize], fractions: &[f64], modes: &[StabilityMode]) -> Grid {
        Grid {
            horizons: horizons.to_vec(),
            fractions: fractions.to_vec(),
            mu: 0.9,
            modes: modes.to_vec(),
            constraints: thesis_constraints(),
            solver: BoundSolverSettings::default(),
        }
    }

    fn verdict(p: &StabilityPoint) -> Verdict {
        p.verdict.expect("a verdict")
    }

    #[test]
    fn generalized_eigenvalue_of_scaled_matrix() {
        let y = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        assert!((max_generalized_eigenvalue(&(&y * 3.0), &y).unwrap() - 3.0).abs() < 1e-12);
    }

    #[test]
    fn full_open_loop_terminal_weight_is_stable_for_every_delay() {
        // P0 = U∞: λ̄(L_τ^{U∞} U∞⁻¹) ≤ 1, so Ψ = 0 and (4.54) holds for every τ ≤ H−1.
        let (model, q, r) = thesis();
        let g = grid(&[15], &[1.0], &[StabilityMode::Thesis]);
        let points = stability_grid(&model, &q, &r, &g, None).unwrap();
        assert_eq!(points.len(), 14);
        for p in &points {
            let v = verdict(p);
            assert!(v.stable && v.c_tau < 1e-9, "{p:?}");
            assert_eq!(v.first_j, Some(0));
            assert_eq!(p.bounds, BoundSource::Riccati);
        }
    }

    #[test]
    fn half_open_loop_weight_fails_up_to_h25_as_the_reference_computed() {
        // With unconstrained bounds, P0 = 0.25·U∞ or 0.5·U∞ never satisfies (4.54) for H ≤ 25,
        // as an independent prototype computed too (the thesis's surfaces do not reproduce).
        let (model, q, r) = thesis();
        let horizons: Vec<usize> = (2..=25).collect();
        let g = grid(&horizons, &[0.25, 0.5], &[StabilityMode::Thesis]);
        let points = stability_grid(&model, &q, &r, &g, None).unwrap();
        assert!(points.iter().all(|p| !verdict(p).stable));
        let csv = stability_csv(&points[..2]);
        assert!(csv.starts_with("mode,fraction,horizon,tau,stable,"));
        assert_eq!(csv.lines().count(), 3);
        let fields: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
        assert_eq!(fields.len(), STABILITY_CSV_HEADER.split(',').count());
        assert_eq!(fields[9], "riccati");
    }

    #[test]
    fn corrected_mode_uses_the_larger_zero_input_tail() {
        // M_τ ⪰ L_τ^{P0} (the optimal tail costs no more than u ≡ 0), so c_τ grows.
        let (model, q, r) = thesis();
        let u_inf = discrete_lyapunov(model.a(), &q).unwrap();
        let b = StabilityBounds::new(&model, &q, &r, &(&u_inf * 0.5), 20).unwrap();
        for tau in [1, 5, 15] {
            let thesis = b.check(20, tau, 0.9, false).unwrap().c_tau;
            let corrected = b.check(20, tau, 0.9, true).unwrap().c_tau;
            assert!(
                corrected >= thesis - 1e-12 && thesis > 0.0,
                "{tau}: {corrected} {thesis}"
            );
            // With P0 = c·U∞ the zero-input tail tends to U∞: c_τ → 1/c − 1 = 1.
            assert!(corrected <= 1.0 + 1e-9);
        }
    }

    #[test]
    fn config_runs_the_grid_and_rejects_bad_settings() {
        let cfg: StabilityConfig = toml::from_str(
            "horizons = [4, 5]\nfractions = [1.0]\ncorrected = false\nconstrained = false\n",
        )
        .unwrap();
        let csv = cfg.run(&ncs_control::mpc::MpcConfig::default()).unwrap();
        assert_eq!(csv.lines().count(), 1 + 3 + 4);
        assert!(csv.lines().skip(1).all(|l| l.starts_with("thesis,1,")
            && l.contains(",true,")
            && l.ends_with(",riccati,,,,,,")));
        assert!(toml::from_str::<StabilityConfig>("horizon = [4]\n").is_err());
        for bad in [
            StabilityConfig {
                mu: 0.0,
                ..StabilityConfig::default()
            },
            StabilityConfig {
                region_weight: vec![1.0, 2.0],
                ..StabilityConfig::default()
            },
            StabilityConfig {
                input_limit: Some(vec![-1.0]),
                ..StabilityConfig::default()
            },
            StabilityConfig {
                horizons: vec![3],
                decay_rate: Some(1.5),
                ..StabilityConfig::default()
            },
        ] {
            assert!(
                bad.run(&ncs_control::mpc::MpcConfig::default()).is_err(),
                "{bad:?}"
            );
        }
    }

    #[cfg(feature = "sdp")]
    #[test]
    fn constrained_bounds_only_tighten_the_theorem() {
        // U^{LMI} ⪰ L^{P0} = U^{Riccati}: Δ shrinks, c_τ, K and Ψ grow, so every constrained
        // margin is at most the thesis-mode one and constrained stability implies it there.
        let (model, q, r) = thesis();
        let modes = [StabilityMode::Thesis, StabilityMode::Constrained];
        let g = grid(&[4, 7], &[0.5, 1.0], &modes);
        let points = stability_grid(&model, &q, &r, &g, None).unwrap();
        let (thesis, constrained): (Vec<&StabilityPoint>, Vec<&StabilityPoint>) =
            points.iter().partition(|p| p.mode == StabilityMode::Thesis);
        assert_eq!(thesis.len(), constrained.len());
        for (t, c) in thesis.iter().zip(&constrained) {
            assert_eq!(
                (t.horizon, t.tau, t.fraction),
                (c.horizon, c.tau, c.fraction)
            );
            assert_eq!(c.bounds.label(), "certified", "{c:?}");
            let (vt, vc) = (verdict(t), verdict(c));
            let scale = vt.margin.abs().max(1.0);
            assert!(vc.margin <= vt.margin + 1e-6 * scale, "{t:?} {c:?}");
            assert!(vc.c_tau >= vt.c_tau - 1e-6, "{t:?} {c:?}");
            assert!(!vc.stable || vt.stable);
        }
        // P0 = U∞ is no longer free of Ψ: the input-limited U_τ exceeds P0 somewhere.
        assert!(
            constrained
                .iter()
                .any(|p| p.fraction == 1.0 && verdict(p).c_tau > 1e-6)
        );
    }

    #[cfg(feature = "sdp")]
    #[test]
    fn an_infeasible_bound_sdp_yields_no_verdict_in_the_csv() {
        let (model, q, r) = thesis();
        let mut g = grid(&[3], &[1.0], &[StabilityMode::Constrained]);
        g.constraints.decay_rate = Some(0.05);
        let points = stability_grid(&model, &q, &r, &g, Some(&|| 0.0)).unwrap();
        assert_eq!(points.len(), 2);
        assert!(points.iter().all(|p| p.verdict.is_none()));
        let csv = stability_csv(&points);
        for line in csv.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            assert_eq!(f.len(), STABILITY_CSV_HEADER.split(',').count());
            assert!(f[4..9].iter().all(|v| v.is_empty()), "{line}");
            assert!(["infeasible", "failed"].contains(&f[9]), "{line}");
            assert_eq!(f[13], "0.0", "{line}");
            assert!(
                [
                    "PrimalInfeasible",
                    "AlmostPrimalInfeasible",
                    "NumericalError",
                    "InsufficientProgress"
                ]
                .contains(&f[15]),
                "{line}"
            );
        }
    }

    #[cfg(not(feature = "sdp"))]
    #[test]
    fn without_the_solver_a_constrained_mode_says_what_to_install() {
        let cfg = StabilityConfig {
            horizons: vec![2, 3],
            ..StabilityConfig::default()
        };
        let err = cfg
            .run(&ncs_control::mpc::MpcConfig::default())
            .unwrap_err();
        assert_eq!(err, StabilityError::SdpUnavailable);
        assert!(err.to_string().contains("libopenblas-dev"), "{err}");
        assert!(err.to_string().contains("--features sdp"), "{err}");
        let riccati_only = StabilityConfig {
            constrained: false,
            ..cfg
        };
        assert!(
            riccati_only
                .run(&ncs_control::mpc::MpcConfig::default())
                .is_ok()
        );
    }

    #[test]
    fn bad_arguments_are_errors() {
        let (model, q, r) = thesis();
        let b = StabilityBounds::new(&model, &q, &r, &q, 10).unwrap();
        assert!(b.check(10, 0, 0.9, false).is_err());
        assert!(b.check(10, 10, 0.9, false).is_err());
        assert!(b.check(11, 3, 0.9, false).is_err());
        assert!(b.check(10, 3, 0.9, true).is_ok());
        assert!(b.with_upper(Vec::new()).is_err());
        // A shorter upper table limits the horizons that can be checked.
        let short = b.with_upper(b.upper()[..6].to_vec()).unwrap();
        assert!(short.check(5, 2, 0.9, false).is_ok());
        assert!(short.check(6, 2, 0.9, false).is_err());
    }
}
