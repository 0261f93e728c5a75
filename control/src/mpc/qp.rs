//! A primal active-set solver for the small dense, strictly convex QPs of the online MPC:
//!
//! ```text
//! minimise ½ zᵀ H z + fᵀ z   subject to   G z ≤ w
//! ```
//!
//! Why primal active set (Nocedal & Wright, Alg. 16.3) rather than ADMM or an interior point:
//! every iterate is feasible and the objective never increases, so when the caller's time
//! budget runs out the current iterate *is* the best feasible plan so far, which is exactly
//! what an actuator-side buffer needs (issue 8: a plan is always sent, never a partial one).
//! A warm start from the previous tick's shifted plan usually leaves only a few working-set
//! changes per tick.
//!
//! `H` and `G` are fixed at construction (for the MPC they depend only on the model, weights
//! and horizon); `f` and `w` change every tick. The constructor factors `H = L Lᵀ` and stores
//! `G̃ = G L⁻ᵀ` and its Gram matrix `G̃ G̃ᵀ`, so an iteration is a few triangular solves plus
//! one ratio test over the rows; the working set's Schur complement is updated by one
//! Cholesky row when a constraint enters and refactored when one leaves. After construction a
//! solve allocates nothing.
//!
//! The solver never reads a clock: the caller passes `deadline`, a callback polled once per
//! iteration (`true` = stop now), plus an iteration cap in [`QpSettings`].

use nalgebra::DMatrix;

/// Iteration cap and tolerances.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QpSettings {
    /// Maximum working-set iterations per solve.
    pub max_iterations: usize,
    /// A row counts as violated beyond `tol·(1 + |w_i|)` (start check) and as active within it.
    pub feasibility_tol: f64,
    /// A step is zero when `|p|∞ ≤ tol·(1 + |z|∞)`; a multiplier is negative below
    /// `−tol·(1 + |∇|∞)`.
    pub optimality_tol: f64,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            feasibility_tol: 1e-9,
            optimality_tol: 1e-10,
        }
    }
}

/// How a solve ended (both carry a feasible `z`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpStatus {
    /// KKT conditions met.
    Optimal,
    /// The iteration cap or the deadline stopped it; `z` is the best feasible iterate.
    BudgetExhausted,
}

/// Result of a solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QpOutcome {
    /// How it ended.
    pub status: QpStatus,
    /// Iterations used.
    pub iterations: usize,
    /// `½ zᵀHz + fᵀz` at the returned `z`.
    pub objective: f64,
    /// Constraints in the final working set.
    pub active: usize,
}

/// Why a QP could not be built or solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum QpError {
    /// A vector or matrix has the wrong size.
    #[error("{what} has {got} entries, expected {want}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// Size given.
        got: usize,
        /// Size expected.
        want: usize,
    },
    /// `H` is not positive definite.
    #[error("the Hessian is not positive definite")]
    NotConvex,
    /// The starting point violates a constraint.
    #[error("the starting point violates row {row} by {violation:e}")]
    InfeasibleStart {
        /// The most violated row.
        row: usize,
        /// By how much.
        violation: f64,
    },
    /// A value is NaN or infinite (input or iterate).
    #[error("non-finite value")]
    NonFinite,
}

/// The solver with its fixed `H`, `G` and preallocated workspace.
#[derive(Clone, Debug)]
pub struct DenseQp {
    n: usize,
    rows: usize,
    hess: Vec<f64>,
    chol: Vec<f64>,
    g: Vec<f64>,
    gt: Vec<f64>,
    gram: Vec<f64>,
    working: Vec<usize>,
    in_working: Vec<bool>,
    /// Rows that blocked a step but are dependent on the working set: until the working set
    /// changes, the ratio test lets them move within the feasibility tolerance.
    dependent: Vec<bool>,
    any_dependent: bool,
    s_fact: Vec<f64>,
    lambda: Vec<f64>,
    grad: Vec<f64>,
    d: Vec<f64>,
    p: Vec<f64>,
    multipliers: Vec<f64>,
}

/// Factors the row-major `n×n` `a` into its lower Cholesky factor (in place). False if not
/// positive definite (pivot not above `floor`).
fn cholesky_in_place(a: &mut [f64], n: usize, floor: f64) -> bool {
    for j in 0..n {
        let mut dj = a[j * n + j];
        for k in 0..j {
            dj -= a[j * n + k] * a[j * n + k];
        }
        if dj.is_nan() || dj <= floor || dj.is_infinite() {
            return false;
        }
        let djj = dj.sqrt();
        a[j * n + j] = djj;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / djj;
        }
        for k in j + 1..n {
            a[j * n + k] = 0.0;
        }
    }
    true
}

/// `x ← L⁻¹ x` for a row-major lower factor with leading dimension `ld`, size `n`.
fn forward(l: &[f64], ld: usize, n: usize, x: &mut [f64]) {
    for i in 0..n {
        let mut s = x[i];
        for k in 0..i {
            s -= l[i * ld + k] * x[k];
        }
        x[i] = s / l[i * ld + i];
    }
}

/// `x ← L⁻ᵀ x`.
fn backward(l: &[f64], ld: usize, n: usize, x: &mut [f64]) {
    for i in (0..n).rev() {
        let mut s = x[i];
        for k in i + 1..n {
            s -= l[k * ld + i] * x[k];
        }
        x[i] = s / l[i * ld + i];
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl DenseQp {
    /// A solver for `H` (n×n, symmetric positive definite) and `G` (rows×n).
    pub fn new(hess: &DMatrix<f64>, g: &DMatrix<f64>) -> Result<Self, QpError> {
        let n = hess.nrows();
        if hess.ncols() != n || n == 0 {
            return Err(QpError::Dimension {
                what: "H columns",
                got: hess.ncols(),
                want: n.max(1),
            });
        }
        if g.ncols() != n {
            return Err(QpError::Dimension {
                what: "G columns",
                got: g.ncols(),
                want: n,
            });
        }
        if hess.iter().chain(g.iter()).any(|v| !v.is_finite()) {
            return Err(QpError::NonFinite);
        }
        let rows = g.nrows();
        let hess_rm: Vec<f64> = (0..n * n)
            .map(|i| 0.5 * (hess[(i / n, i % n)] + hess[(i % n, i / n)]))
            .collect();
        let mut chol = hess_rm.clone();
        if !cholesky_in_place(&mut chol, n, 0.0) {
            return Err(QpError::NotConvex);
        }
        let g_rm: Vec<f64> = (0..rows * n).map(|i| g[(i / n, i % n)]).collect();
        let mut gt = g_rm.clone();
        for r in 0..rows {
            forward(&chol, n, n, &mut gt[r * n..(r + 1) * n]);
        }
        let mut gram = vec![0.0; rows * rows];
        for i in 0..rows {
            for j in 0..=i {
                let v = dot(&gt[i * n..(i + 1) * n], &gt[j * n..(j + 1) * n]);
                gram[i * rows + j] = v;
                gram[j * rows + i] = v;
            }
        }
        Ok(Self {
            n,
            rows,
            hess: hess_rm,
            chol,
            g: g_rm,
            gt,
            gram,
            working: Vec::with_capacity(n),
            in_working: vec![false; rows],
            dependent: vec![false; rows],
            any_dependent: false,
            s_fact: vec![0.0; n * n],
            lambda: vec![0.0; n],
            grad: vec![0.0; n],
            d: vec![0.0; n],
            p: vec![0.0; n],
            multipliers: vec![0.0; rows],
        })
    }

    /// Variables `n`.
    pub fn variables(&self) -> usize {
        self.n
    }
    /// Constraint rows.
    pub fn constraints(&self) -> usize {
        self.rows
    }
    /// The multipliers `λ ≥ 0` of the last optimal solve (`H z + f + Gᵀλ = 0`); zeros after a
    /// solve stopped by the budget.
    pub fn multipliers(&self) -> &[f64] {
        &self.multipliers
    }

    fn row(&self, i: usize) -> &[f64] {
        &self.g[i * self.n..(i + 1) * self.n]
    }

    /// Appends row `c` to the working set if it is linearly independent of it (one new row
    /// of the Schur complement's Cholesky factor). Returns whether it was added.
    fn try_add(&mut self, c: usize) -> bool {
        let (n, na) = (self.n, self.working.len());
        if na >= n {
            return false;
        }
        let base = na * n;
        for (q, &a) in self.working.iter().enumerate() {
            self.s_fact[base + q] = self.gram[c * self.rows + a];
        }
        // Solve L_s y = S[W, c] in the new row, in place.
        for i in 0..na {
            let mut s = self.s_fact[base + i];
            for k in 0..i {
                s -= self.s_fact[i * n + k] * self.s_fact[base + k];
            }
            self.s_fact[base + i] = s / self.s_fact[i * n + i];
        }
        let yy: f64 = (0..na).map(|i| self.s_fact[base + i].powi(2)).sum();
        let diag = self.gram[c * self.rows + c];
        let pivot = diag - yy;
        if pivot.is_nan() || pivot <= 1e-12 * diag.max(f64::MIN_POSITIVE) {
            return false;
        }
        self.s_fact[base + na] = pivot.sqrt();
        self.working.push(c);
        self.in_working[c] = true;
        true
    }

    fn clear_dependent(&mut self) {
        if self.any_dependent {
            self.dependent.fill(false);
            self.any_dependent = false;
        }
    }

    /// Drops working-set entry `q` and refactors the Schur complement.
    fn remove(&mut self, q: usize) {
        let c = self.working.remove(q);
        self.in_working[c] = false;
        let (n, na) = (self.n, self.working.len());
        for i in 0..na {
            for j in 0..na {
                self.s_fact[i * n + j] = self.gram[self.working[i] * self.rows + self.working[j]];
            }
        }
        // The remaining rows were independent, so this cannot fail short of round-off; if it
        // does, restart from an empty working set (still feasible, just slower).
        if !Self::factor_strided(&mut self.s_fact, n, na) {
            for &a in &self.working {
                self.in_working[a] = false;
            }
            self.working.clear();
        }
    }

    fn factor_strided(a: &mut [f64], ld: usize, na: usize) -> bool {
        for j in 0..na {
            let mut dj = a[j * ld + j];
            for k in 0..j {
                dj -= a[j * ld + k] * a[j * ld + k];
            }
            if dj.is_nan() || dj <= 0.0 {
                return false;
            }
            let djj = dj.sqrt();
            a[j * ld + j] = djj;
            for i in j + 1..na {
                let mut s = a[i * ld + j];
                for k in 0..j {
                    s -= a[i * ld + k] * a[j * ld + k];
                }
                a[i * ld + j] = s / djj;
            }
        }
        true
    }

    /// `½ zᵀHz + fᵀz`.
    pub fn objective(&self, f: &[f64], z: &[f64]) -> f64 {
        let n = self.n;
        let mut v = 0.0;
        for i in 0..n {
            v += z[i] * (0.5 * dot(&self.hess[i * n..(i + 1) * n], z) + f[i]);
        }
        v
    }

    /// Largest `G z − w` over the rows (−∞ without rows).
    pub fn max_violation(&self, w: &[f64], z: &[f64]) -> (usize, f64) {
        (0..self.rows)
            .map(|i| (i, dot(self.row(i), z) - w[i]))
            .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a })
    }

    /// Solves from the feasible start `z` (overwritten by the solution). `deadline` is polled
    /// once per iteration; returning `true` stops the solve with the current (feasible)
    /// iterate.
    pub fn solve(
        &mut self,
        f: &[f64],
        w: &[f64],
        z: &mut [f64],
        settings: &QpSettings,
        mut deadline: impl FnMut() -> bool,
    ) -> Result<QpOutcome, QpError> {
        let (n, rows) = (self.n, self.rows);
        for (what, got, want) in [("f", f.len(), n), ("w", w.len(), rows), ("z", z.len(), n)] {
            if got != want {
                return Err(QpError::Dimension { what, got, want });
            }
        }
        if f.iter()
            .chain(w.iter())
            .chain(z.iter())
            .any(|v| !v.is_finite())
        {
            return Err(QpError::NonFinite);
        }
        self.multipliers.fill(0.0);
        for &a in &self.working {
            self.in_working[a] = false;
        }
        self.working.clear();
        self.clear_dependent();
        let tol_f = settings.feasibility_tol;
        let mut worst = (0, 0.0);
        for i in 0..rows {
            let r = dot(self.row(i), z) - w[i];
            let excess = r - tol_f * (1.0 + w[i].abs());
            if excess > worst.1 {
                worst = (i, r);
            }
        }
        if worst.1 > 0.0 {
            return Err(QpError::InfeasibleStart {
                row: worst.0,
                violation: worst.1,
            });
        }
        // Warm start: the rows active at the start enter the working set (independent ones).
        for i in 0..rows {
            let r = dot(self.row(i), z) - w[i];
            if r >= -tol_f * (1.0 + w[i].abs()) {
                self.try_add(i);
            }
        }
        let tol_o = settings.optimality_tol;
        let mut iterations = 0;
        let mut on_subspace_minimum = false;
        let status = loop {
            if iterations >= settings.max_iterations || deadline() {
                break QpStatus::BudgetExhausted;
            }
            iterations += 1;
            // grad = H z + f;  d = L⁻¹ grad.
            for i in 0..n {
                self.grad[i] = dot(&self.hess[i * n..(i + 1) * n], z) + f[i];
            }
            self.d.copy_from_slice(&self.grad);
            forward(&self.chol, n, n, &mut self.d);
            // S λ = −G̃_W d.
            let na = self.working.len();
            for q in 0..na {
                let a = self.working[q];
                self.lambda[q] = -dot(&self.gt[a * n..(a + 1) * n], &self.d);
            }
            forward(&self.s_fact, n, na, &mut self.lambda[..na]);
            backward(&self.s_fact, n, na, &mut self.lambda[..na]);
            // p = −L⁻ᵀ (d + G̃_Wᵀ λ).
            self.p.copy_from_slice(&self.d);
            for q in 0..na {
                let a = self.working[q];
                let l = self.lambda[q];
                for i in 0..n {
                    self.p[i] += l * self.gt[a * n + i];
                }
            }
            backward(&self.chol, n, n, &mut self.p);
            for v in self.p.iter_mut() {
                *v = -*v;
            }
            let p_norm = self.p.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            let z_norm = z.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            if !p_norm.is_finite() {
                return Err(QpError::NonFinite);
            }
            // After a full step the iterate minimises the objective on the working set by
            // construction; the recomputed step is then round-off (it can sit above any fixed
            // tolerance when the gradient is large, e.g. an exact-penalty weight), so go to
            // the multiplier test directly.
            if on_subspace_minimum || p_norm <= tol_o * (1.0 + z_norm) {
                let g_norm = self.grad.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                let (q_min, l_min) = self.lambda[..na].iter().enumerate().fold(
                    (usize::MAX, f64::INFINITY),
                    |acc, (q, &l)| {
                        if l < acc.1 { (q, l) } else { acc }
                    },
                );
                if q_min == usize::MAX || l_min >= -1e2 * tol_o * (1.0 + g_norm) {
                    for q in 0..na {
                        self.multipliers[self.working[q]] = self.lambda[q].max(0.0);
                    }
                    break QpStatus::Optimal;
                }
                self.remove(q_min);
                self.clear_dependent();
                on_subspace_minimum = false;
                continue;
            }
            // Ratio test over the rows outside the working set.
            let mut alpha = 1.0;
            let mut block = None;
            for i in 0..rows {
                if self.in_working[i] {
                    continue;
                }
                let row = &self.g[i * n..(i + 1) * n];
                let gp = dot(row, &self.p);
                if gp > 1e-14 * (1.0 + p_norm) {
                    let mut room = w[i] - dot(row, z);
                    if self.dependent[i] {
                        // It may move only by round-off: let it use the feasibility
                        // tolerance, which keeps every iterate within it.
                        room += tol_f * (1.0 + w[i].abs());
                    }
                    let t = room.max(0.0) / gp;
                    if t < alpha {
                        alpha = t;
                        block = Some(i);
                    }
                }
            }
            for i in 0..n {
                z[i] += alpha * self.p[i];
            }
            on_subspace_minimum = match block {
                Some(c) => {
                    if self.try_add(c) {
                        self.clear_dependent();
                    } else {
                        // A row (numerically) in the span of the working set: the step keeps
                        // its value up to round-off, which alone made it block. Without the
                        // tolerance the same zero step would block on it again and again
                        // (measured: a degenerate MPC state cycled to the cap on a slack row).
                        self.dependent[c] = true;
                        self.any_dependent = true;
                    }
                    false
                }
                None => true,
            };
        };
        if z.iter().any(|v| !v.is_finite()) {
            return Err(QpError::NonFinite);
        }
        Ok(QpOutcome {
            status,
            iterations,
            objective: self.objective(f, z),
            active: self.working.len(),
        })
    }
}

/// KKT residuals of `(z, λ)` for `min ½zᵀHz + fᵀz s.t. Gz ≤ w`: stationarity
/// `|Hz + f + Gᵀλ|∞`, primal infeasibility `max(0, Gz − w)`, dual infeasibility `max(0, −λ)`
/// and complementarity `max |λ_i (Gz − w)_i|`.
pub fn kkt_residuals(
    hess: &DMatrix<f64>,
    g: &DMatrix<f64>,
    f: &[f64],
    w: &[f64],
    z: &[f64],
    lambda: &[f64],
) -> [f64; 4] {
    let zv = nalgebra::DVector::from_column_slice(z);
    let lv = nalgebra::DVector::from_column_slice(lambda);
    let stat = hess * &zv + nalgebra::DVector::from_column_slice(f) + g.transpose() * &lv;
    let r = g * &zv - nalgebra::DVector::from_column_slice(w);
    [
        stat.amax(),
        r.iter().fold(0.0f64, |a, v| a.max(*v)),
        lambda.iter().fold(0.0f64, |a, v| a.max(-*v)),
        r.iter()
            .zip(lambda)
            .fold(0.0f64, |a, (ri, li)| a.max((ri * li).abs())),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn never() -> bool {
        false
    }

    #[test]
    fn textbook_example_16_4() {
        // Nocedal & Wright Example 16.4: min (z1−1)² + (z2−2.5)² s.t. five half-planes,
        // solution (1.4, 1.7).
        let h = DMatrix::from_row_slice(2, 2, &[2.0, 0.0, 0.0, 2.0]);
        let f = [-2.0, -5.0];
        let g = DMatrix::from_row_slice(
            5,
            2,
            &[-1.0, 2.0, 1.0, 2.0, 1.0, -2.0, -1.0, 0.0, 0.0, -1.0],
        );
        let w = [2.0, 6.0, 2.0, 0.0, 0.0];
        let mut qp = DenseQp::new(&h, &g).unwrap();
        let mut z = [2.0, 0.0];
        let out = qp
            .solve(&f, &w, &mut z, &QpSettings::default(), never)
            .unwrap();
        assert_eq!(out.status, QpStatus::Optimal);
        assert!(
            (z[0] - 1.4).abs() < 1e-12 && (z[1] - 1.7).abs() < 1e-12,
            "{z:?}"
        );
        let kkt = kkt_residuals(&h, &g, &f, &w, &z, qp.multipliers());
        assert!(kkt.iter().all(|r| *r < 1e-10), "{kkt:?}");
        // Only the first constraint is active, with λ = 0.8.
        assert!((qp.multipliers()[0] - 0.8).abs() < 1e-12);
        assert!(qp.multipliers()[1..].iter().all(|l| *l == 0.0));
    }

    #[test]
    fn unconstrained_minimum_inside_the_box() {
        let h = DMatrix::from_row_slice(2, 2, &[4.0, 1.0, 1.0, 3.0]);
        let f = [-1.0, -2.0];
        let g = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0, -1.0]);
        let w = [10.0; 4];
        let mut qp = DenseQp::new(&h, &g).unwrap();
        let mut z = [0.0, 0.0];
        qp.solve(&f, &w, &mut z, &QpSettings::default(), never)
            .unwrap();
        // H z = −f: z = (1/11, 7/11).
        assert!((z[0] - 1.0 / 11.0).abs() < 1e-13 && (z[1] - 7.0 / 11.0).abs() < 1e-13);
    }

    #[test]
    fn deadline_returns_the_feasible_iterate_and_infeasible_start_is_an_error() {
        let h = DMatrix::identity(3, 3);
        let f = [-5.0, -5.0, -5.0];
        let g = DMatrix::identity(3, 3);
        let w = [1.0, 1.0, 1.0];
        let mut qp = DenseQp::new(&h, &g).unwrap();
        let mut z = [0.0; 3];
        let mut polls = 0;
        let out = qp
            .solve(&f, &w, &mut z, &QpSettings::default(), || {
                polls += 1;
                polls > 1
            })
            .unwrap();
        assert_eq!(out.status, QpStatus::BudgetExhausted);
        assert_eq!(out.iterations, 1);
        assert!(qp.max_violation(&w, &z).1 <= 1e-12);
        assert!(out.objective < 0.0); // it made progress from z = 0 (objective 0)
        let mut bad = [2.0, 0.0, 0.0];
        assert!(matches!(
            qp.solve(&f, &w, &mut bad, &QpSettings::default(), never),
            Err(QpError::InfeasibleStart { row: 0, .. })
        ));
        let mut nan = [f64::NAN, 0.0, 0.0];
        assert_eq!(
            qp.solve(&f, &w, &mut nan, &QpSettings::default(), never),
            Err(QpError::NonFinite)
        );
        assert!(matches!(
            DenseQp::new(
                &DMatrix::from_row_slice(1, 1, &[-1.0]),
                &DMatrix::zeros(0, 1)
            ),
            Err(QpError::NotConvex)
        ));
    }
}
