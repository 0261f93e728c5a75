//! The stability test of Theorem 4.3 for buffered predicted inputs (reference §3.7), with the
//! unconstrained bounds (Riccati recursions; the constrained LMI bounds are not done here).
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
//! `U_i = L_i^{P0}` (exact without constraints, reference §3.7), and `K` the recursion of
//! Definition 4.6. The *corrected* mode replaces `U_τ^{P0}` in `c_τ` by the exact tail weight
//! `M_τ = Σ_{i<τ}(Aⁱ)ᵀQAⁱ + (A^τ)ᵀP0A^τ` (the reference's fix of the proof's logic gap).
//! `λ̄(XY⁻¹)` is the largest generalised eigenvalue, computed through the Cholesky factor of
//! `Y`. The bounds depend on `H` only through their index, so one table per terminal fraction
//! serves a whole grid.

use std::fmt::Write;

use nalgebra::{DMatrix, SymmetricEigen};

use super::model::{ModelError, StateSpace, discrete_lyapunov, riccati_step};

/// Which `c_τ` Theorem 4.3 uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StabilityMode {
    /// As printed: `λ̄(U_τ^{P0} P0⁻¹)`.
    Thesis,
    /// With the exact tail weight `M_τ` in place of `U_τ^{P0}`.
    Corrected,
}

impl StabilityMode {
    /// Name in the CSV.
    pub fn name(self) -> &'static str {
        match self {
            Self::Thesis => "thesis",
            Self::Corrected => "corrected",
        }
    }
}

/// One grid point's verdict.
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
    /// Some `j` satisfies (4.54).
    pub stable: bool,
    /// `#{j ∈ 1..H−1 satisfying (4.54)} / (H − 1)` (reference's reading of "relative degree").
    pub relative: f64,
    /// The smallest `j` satisfying it, if any.
    pub first_j: Option<usize>,
    /// `max_j λ_min((1−μ)Δ − Ψ_j)`: positive iff stable.
    pub margin: f64,
    /// `c_τ`.
    pub c_tau: f64,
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
    /// `L_i^{P0}` = `U_i^{P0}` (unconstrained), i = 0..=h_max.
    lp: Vec<DMatrix<f64>>,
    /// `M_τ`, τ = 0..=h_max.
    tail: Vec<DMatrix<f64>>,
    /// `K_Hp(Hp)`, Hp = 0..=h_max.
    k_diag: Vec<f64>,
}

impl StabilityBounds {
    /// Riccati tables and Definition 4.6's `K_Hp(Hp)` for `P0` (must be positive definite).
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
        let mut bounds = Self {
            p0: p0.clone(),
            lq,
            lp,
            tail,
            k_diag: Vec::new(),
        };
        bounds.k_diag = (0..=h_max)
            .map(|hp| bounds.k_recursion(hp))
            .collect::<Result<_, _>>()?;
        Ok(bounds)
    }

    /// `K_Hp(Hp)` by Definition 4.6: `K(0) = 1`,
    /// `K(j) = min_{0≤i<j} K(i)·(1 − 1/λ̄(U_{Hp−i} (L^Q_{j−i−1})⁻¹))`, each factor clamped to
    /// `[0, 1]` (a factor outside it would not be a contraction bound).
    fn k_recursion(&self, hp: usize) -> Result<f64, ModelError> {
        let mut k = vec![1.0; hp + 1];
        for j in 1..=hp {
            let mut best = f64::INFINITY;
            for i in 0..j {
                let lam = max_generalized_eigenvalue(&self.lp[hp - i], &self.lq[j - i - 1])
                    .ok_or(ModelError::Singular("λ̄(U L⁻¹) in Definition 4.6"))?;
                let factor = (1.0 - 1.0 / lam).clamp(0.0, 1.0);
                best = best.min(k[i] * factor);
            }
            k[j] = best;
        }
        Ok(k[hp])
    }

    /// Theorem 4.3 at horizon `h` and delay `tau` (1 ≤ τ ≤ H−1, H ≤ h_max).
    pub fn check(
        &self,
        h: usize,
        tau: usize,
        mu: f64,
        mode: StabilityMode,
    ) -> Result<(bool, f64, Option<usize>, f64, f64), ModelError> {
        if tau == 0 || tau >= h || h >= self.lp.len() {
            return Err(ModelError::Singular("need 1 <= tau <= H-1 <= h_max-1"));
        }
        let u_tau = match mode {
            StabilityMode::Thesis => &self.lp[tau],
            StabilityMode::Corrected => &self.tail[tau],
        };
        let c = (max_generalized_eigenvalue(u_tau, &self.p0)
            .ok_or(ModelError::Singular("λ̄(U_τ P0⁻¹)"))?
            - 1.0)
            .max(0.0);
        let u_h = &self.lp[h];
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
        Ok((first.is_some(), relative, first, margin, c))
    }
}

/// The `ncs analyze stability` settings (kebab-case; the model, `Q` and `R` come from the
/// `mpc` controller configuration).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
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

impl Default for StabilityConfig {
    fn default() -> Self {
        Self {
            horizons: default_horizons(),
            fractions: default_fractions(),
            mu: default_mu(),
            thesis: true,
            corrected: true,
        }
    }
}

impl StabilityConfig {
    /// Runs the grid for the model and weights of `mpc` and returns the CSV.
    pub fn run(&self, mpc: &super::MpcConfig) -> Result<String, StabilityError> {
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
        let mut modes = Vec::new();
        if self.thesis {
            modes.push(StabilityMode::Thesis);
        }
        if self.corrected {
            modes.push(StabilityMode::Corrected);
        }
        let (model, design) = mpc
            .design()
            .map_err(|e| StabilityError::Config(e.to_string()))?;
        let points = stability_grid(
            &model,
            &design.q,
            &design.r,
            self.mu,
            &self.horizons,
            &self.fractions,
            &modes,
        )?;
        Ok(stability_csv(&points))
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
}

/// Theorem 4.3 over a grid: every horizon in `horizons`, every `τ` in `1..H`, every terminal
/// fraction (`P0 = fraction·U∞`) and mode.
pub fn stability_grid(
    model: &StateSpace,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    mu: f64,
    horizons: &[usize],
    fractions: &[f64],
    modes: &[StabilityMode],
) -> Result<Vec<StabilityPoint>, ModelError> {
    let u_inf = discrete_lyapunov(model.a(), q)?;
    let h_max = horizons.iter().copied().max().unwrap_or(0);
    let mut out = Vec::new();
    for &fraction in fractions {
        let bounds = StabilityBounds::new(model, q, r, &(&u_inf * fraction), h_max)?;
        for &mode in modes {
            for &h in horizons {
                for tau in 1..h {
                    let (stable, relative, first_j, margin, c_tau) =
                        bounds.check(h, tau, mu, mode)?;
                    out.push(StabilityPoint {
                        horizon: h,
                        tau,
                        fraction,
                        mode,
                        stable,
                        relative,
                        first_j,
                        margin,
                        c_tau,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// The grid as CSV (`mode,fraction,horizon,tau,stable,relative,first_j,margin,c_tau`).
pub fn stability_csv(points: &[StabilityPoint]) -> String {
    let mut s = String::from("mode,fraction,horizon,tau,stable,relative,first_j,margin,c_tau\n");
    for p in points {
        let first = p.first_j.map(|j| j.to_string()).unwrap_or_default();
        // Writing to a String cannot fail.
        let _ = writeln!(
            s,
            "{},{},{},{},{},{:.6},{},{:.6e},{:.6e}",
            p.mode.name(),
            p.fraction,
            p.horizon,
            p.tau,
            p.stable,
            p.relative,
            first,
            p.margin,
            p.c_tau
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;

    fn thesis() -> (StateSpace, DMatrix<f64>, DMatrix<f64>) {
        (
            StateSpace::thesis_x_axis(),
            DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 10.0, 0.001, 0.001])),
            DMatrix::from_element(1, 1, 100.0),
        )
    }

    #[test]
    fn generalized_eigenvalue_of_scaled_matrix() {
        let y = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        assert!((max_generalized_eigenvalue(&(&y * 3.0), &y).unwrap() - 3.0).abs() < 1e-12);
    }

    #[test]
    fn full_open_loop_terminal_weight_is_stable_for_every_delay() {
        // P0 = U∞: λ̄(L_τ^{U∞} U∞⁻¹) ≤ 1, so Ψ = 0 and (4.54) holds for every τ ≤ H−1
        // (reference §3.7, numerical check).
        let (model, q, r) = thesis();
        let points =
            stability_grid(&model, &q, &r, 0.9, &[15], &[1.0], &[StabilityMode::Thesis]).unwrap();
        assert_eq!(points.len(), 14);
        for p in &points {
            assert!(p.stable && p.c_tau < 1e-9, "{p:?}");
            assert_eq!(p.first_j, Some(0));
        }
    }

    #[test]
    fn half_open_loop_weight_fails_up_to_h25_as_the_reference_computed() {
        // Reference §3.7: with unconstrained bounds, P0 = 0.25·U∞ or 0.5·U∞ never satisfies
        // (4.54) for H ≤ 25 (the thesis's surfaces do not reproduce; reported honestly).
        let (model, q, r) = thesis();
        let horizons: Vec<usize> = (2..=25).collect();
        let points = stability_grid(
            &model,
            &q,
            &r,
            0.9,
            &horizons,
            &[0.25, 0.5],
            &[StabilityMode::Thesis],
        )
        .unwrap();
        assert!(points.iter().all(|p| !p.stable));
        let csv = stability_csv(&points[..2]);
        assert!(csv.starts_with("mode,fraction,horizon,tau,"));
        assert_eq!(csv.lines().count(), 3);
    }

    #[test]
    fn corrected_mode_uses_the_larger_zero_input_tail() {
        // M_τ ⪰ L_τ^{P0} (the optimal tail costs no more than u ≡ 0), so c_τ grows.
        let (model, q, r) = thesis();
        let u_inf = discrete_lyapunov(model.a(), &q).unwrap();
        let b = StabilityBounds::new(&model, &q, &r, &(&u_inf * 0.5), 20).unwrap();
        for tau in [1, 5, 15] {
            let thesis = b.check(20, tau, 0.9, StabilityMode::Thesis).unwrap().4;
            let corrected = b.check(20, tau, 0.9, StabilityMode::Corrected).unwrap().4;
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
        let cfg: StabilityConfig =
            toml::from_str("horizons = [4, 5]\nfractions = [1.0]\ncorrected = false\n").unwrap();
        let csv = cfg.run(&crate::mpc::MpcConfig::default()).unwrap();
        assert_eq!(csv.lines().count(), 1 + 3 + 4);
        assert!(
            csv.lines()
                .skip(1)
                .all(|l| l.starts_with("thesis,1,") && l.contains(",true,"))
        );
        assert!(toml::from_str::<StabilityConfig>("horizon = [4]\n").is_err());
        let bad = StabilityConfig {
            mu: 0.0,
            ..StabilityConfig::default()
        };
        assert!(bad.run(&crate::mpc::MpcConfig::default()).is_err());
    }

    #[test]
    fn bad_arguments_are_errors() {
        let (model, q, r) = thesis();
        let b = StabilityBounds::new(&model, &q, &r, &q, 10).unwrap();
        assert!(b.check(10, 0, 0.9, StabilityMode::Thesis).is_err());
        assert!(b.check(10, 10, 0.9, StabilityMode::Thesis).is_err());
        assert!(b.check(11, 3, 0.9, StabilityMode::Thesis).is_err());
        assert!(b.check(10, 3, 0.9, StabilityMode::Corrected).is_ok());
    }
}
