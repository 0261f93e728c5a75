//! Steps 1–3 of Table 5.1: the equality-constrained multi-parametric form (5.11) of the MPC
//! problem and the four constant derivatives Lemma 5.2 needs (thesis
//! §5.3).
//!
//! Why a second form of the same problem: the condensed QP of [`ncs_control::mpc::condensed`]
//! eliminates the states, which is what the online solver wants, but Lemma 5.2's sensitivity
//! constants `Z_x`, `Z_z` are defined on the *stacked* variable
//! `z = [x_k, u_k, x_{k+1}, u_{k+1}, …, x_{k+H}]` with the dynamics as equality constraints.
//!
//! The thesis's (5.11) also carries an unweighted, unconstrained `u_{k+H}` and one all-zero
//! constraint row per input slot, which make its KKT matrix singular (docs/estimation-bound.md).
//! Step 2 builds the matrices as printed ([`ThesisForm`]); [`EqualityMpc`] is that form with the
//! zero rows and `u_{k+H}` dropped (this project's choice), and everything later uses it.

use nalgebra::DMatrix;

use super::EstimationBoundError;
use ncs_control::mpc::model::StateSpace;

/// Which weights enter the Hessian `∇_z∇_z V_H` (the thesis uses the diagonals only).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum HessianKind {
    /// The full matrices `Q`, `R`, `P0` (the default: `P0 = c·U∞` is full).
    #[default]
    Full,
    /// Only their diagonal entries, as the thesis prints (§5.3).
    Diagonal,
}

/// The matrices of (5.11) exactly as printed (step 2), on
/// `z_full = [χ_k, …, χ_{k+H}] ∈ R^{(H+1)(n+m)}`, `χ_i = [x_i; u_i]`.
#[derive(Clone, Debug)]
pub struct ThesisForm {
    /// `J_e = diag(2Q, 2R, …, 2Q, 2R, 2P0, 0_m)`.
    pub j_e: DMatrix<f64>,
    /// `A_I = diag(I_n, 0_m, …, I_n, 0_m)`.
    pub a_i: DMatrix<f64>,
    /// `A_B`: `A` and `B` in the block row of `x_{i+1}`, columns of `x_i` and `u_i`.
    pub a_b: DMatrix<f64>,
}

impl ThesisForm {
    /// Step 2: `J_e`, `A_I` and `A_B` for horizon `h`.
    pub fn new(
        model: &StateSpace,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        p0: &DMatrix<f64>,
        h: usize,
    ) -> Self {
        let (n, m) = (model.states(), model.inputs());
        let w = n + m;
        let size = (h + 1) * w;
        let mut j_e = DMatrix::zeros(size, size);
        let mut a_i = DMatrix::zeros(size, size);
        let mut a_b = DMatrix::zeros(size, size);
        for i in 0..=h {
            let (xo, uo) = (i * w, i * w + n);
            let state_weight = if i == h { p0 } else { q };
            j_e.view_mut((xo, xo), (n, n))
                .copy_from(&(state_weight * 2.0));
            if i < h {
                j_e.view_mut((uo, uo), (m, m)).copy_from(&(r * 2.0));
            }
            a_i.view_mut((xo, xo), (n, n))
                .copy_from(&DMatrix::identity(n, n));
            if i < h {
                let next = (i + 1) * w;
                a_b.view_mut((next, xo), (n, n)).copy_from(model.a());
                a_b.view_mut((next, uo), (n, m)).copy_from(model.b());
            }
        }
        Self { j_e, a_i, a_b }
    }

    /// `∇_z c = A_I − A_B` as printed (square, with the all-zero `u` rows).
    pub fn constraint_jacobian(&self) -> DMatrix<f64> {
        &self.a_i - &self.a_b
    }
}

/// (5.11) with the zero rows and `u_{k+H}` dropped: `min ½ zᵀ J_e z` s.t. `C z = [x; 0; …]`,
/// `z = [x_0, u_0, x_1, …, u_{H−1}, x_H] ∈ R^{H(n+m)+n}`, `C ∈ R^{(H+1)n × (H(n+m)+n)}`.
#[derive(Clone, Debug)]
pub struct EqualityMpc {
    n: usize,
    m: usize,
    horizon: usize,
    /// The cost Hessian `J_e` (always the full weights: it defines the optimisation).
    j_e: DMatrix<f64>,
    /// `∇_z c`.
    c: DMatrix<f64>,
    /// `∇_z∇_z V_H` (full or diagonal-only).
    hess_zz: DMatrix<f64>,
}

impl EqualityMpc {
    /// Steps 2–3 for horizon `h ≥ 1`: builds [`ThesisForm`], drops the zero rows of
    /// `A_I − A_B` and the column of `u_{k+H}`, and forms the Hessian of the chosen kind.
    pub fn new(
        model: &StateSpace,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        p0: &DMatrix<f64>,
        h: usize,
        hessian: HessianKind,
    ) -> Result<Self, EstimationBoundError> {
        let (n, m) = (model.states(), model.inputs());
        if h == 0 {
            return Err(EstimationBoundError::Range("horizons must be >= 1"));
        }
        for (what, mat, size) in [("q", q, n), ("r", r, m), ("p0", p0, n)] {
            if mat.nrows() != size || mat.ncols() != size {
                return Err(EstimationBoundError::Dimension {
                    what,
                    got: mat.nrows(),
                    want: size,
                });
            }
        }
        let full = ThesisForm::new(model, q, r, p0, h);
        let w = n + m;
        // Keep every variable but u_{k+H}; keep the state rows x_0 … x_H only.
        let keep_vars: Vec<usize> = (0..h * w + n).collect();
        let keep_rows: Vec<usize> = (0..=h).flat_map(|i| i * w..i * w + n).collect();
        let c = full
            .constraint_jacobian()
            .select_rows(&keep_rows)
            .select_columns(&keep_vars);
        let j_e = full.j_e.select_rows(&keep_vars).select_columns(&keep_vars);
        let hess_zz = match hessian {
            HessianKind::Full => j_e.clone(),
            HessianKind::Diagonal => DMatrix::from_diagonal(&j_e.diagonal()),
        };
        Ok(Self {
            n,
            m,
            horizon: h,
            j_e,
            c,
            hess_zz,
        })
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
        self.horizon
    }
    /// Variables `H(n+m)+n`.
    pub fn variables(&self) -> usize {
        self.horizon * (self.n + self.m) + self.n
    }
    /// Offset of `x_i` in `z` (i = 0..=H).
    pub fn state_offset(&self, i: usize) -> usize {
        i * (self.n + self.m)
    }
    /// The cost Hessian `J_e` with the full weights: `V_H(z) = ½ zᵀ J_e z`.
    pub fn cost_hessian(&self) -> &DMatrix<f64> {
        &self.j_e
    }
    /// Step 3: `∇_z c`.
    pub fn constraint_jacobian(&self) -> &DMatrix<f64> {
        &self.c
    }
    /// Step 3: `∇_z∇_z V_H` (full or diagonal-only weights).
    pub fn hessian_zz(&self) -> &DMatrix<f64> {
        &self.hess_zz
    }
    /// Step 3: `∇_x∇_z V_H = 2·[Q; 0; …; 0]`: the `x_0` columns of `∇_z∇_z V_H`.
    pub fn hessian_xz(&self) -> DMatrix<f64> {
        self.hess_zz.columns(0, self.n).into_owned()
    }
    /// Step 3: `∇_x c = [I_n; −A; 0; …]`: the `x_0` columns of `∇_z c`.
    pub fn constraint_jacobian_x(&self) -> DMatrix<f64> {
        self.c.columns(0, self.n).into_owned()
    }

    /// The exact solution map `z*(x) = S x` of (5.11), from the KKT system
    /// `[[J_e, Cᵀ], [C, 0]] [z; λ] = [0; x; 0; …]`. The online path solves the same problem
    /// through the condensed QP; this independent route is the tests' oracle.
    pub fn kkt_solution_map(&self) -> Result<DMatrix<f64>, EstimationBoundError> {
        let (nz, nc) = (self.variables(), self.c.nrows());
        let mut kkt = DMatrix::zeros(nz + nc, nz + nc);
        kkt.view_mut((0, 0), (nz, nz)).copy_from(&self.j_e);
        kkt.view_mut((0, nz), (nz, nc))
            .copy_from(&self.c.transpose());
        kkt.view_mut((nz, 0), (nc, nz)).copy_from(&self.c);
        let mut rhs = DMatrix::zeros(nz + nc, self.n);
        rhs.view_mut((nz, 0), (self.n, self.n))
            .copy_from(&DMatrix::identity(self.n, self.n));
        let sol = kkt
            .lu()
            .solve(&rhs)
            .ok_or(EstimationBoundError::Singular("the KKT matrix of (5.11)"))?;
        Ok(sol.rows(0, nz).into_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation_bound::tests::thesis_weights;
    use nalgebra::DVector;

    #[test]
    fn printed_form_is_singular_and_the_reduced_one_is_not() {
        let model = StateSpace::thesis_x_axis();
        let (q, r, u_inf) = thesis_weights();
        let p0 = &u_inf * 0.1;
        let h = 3;
        // The printed KKT matrix: J_e and ∇_z c = A_I − A_B with its zero rows.
        let full = ThesisForm::new(&model, &q, &r, &p0, h);
        let c = full.constraint_jacobian();
        let size = c.nrows();
        let mut kkt = DMatrix::zeros(2 * size, 2 * size);
        kkt.view_mut((0, 0), (size, size)).copy_from(&full.j_e);
        kkt.view_mut((0, size), (size, size))
            .copy_from(&c.transpose());
        kkt.view_mut((size, 0), (size, size)).copy_from(&c);
        let rank = kkt.clone().svd(false, false).rank(1e-9 * kkt.norm());
        assert!(rank < 2 * size, "printed KKT has full rank {rank}");
        let reduced = EqualityMpc::new(&model, &q, &r, &p0, h, HessianKind::Full).unwrap();
        assert_eq!(reduced.variables(), h * 5 + 4);
        assert_eq!(reduced.constraint_jacobian().nrows(), (h + 1) * 4);
        assert!(reduced.kkt_solution_map().is_ok());
    }

    #[test]
    fn solution_map_satisfies_the_dynamics() {
        let model = StateSpace::thesis_x_axis();
        let (q, r, u_inf) = thesis_weights();
        let p = EqualityMpc::new(&model, &q, &r, &(&u_inf * 0.5), 4, HessianKind::Full).unwrap();
        let s = p.kkt_solution_map().unwrap();
        let x = DVector::from_vec(vec![0.3, -0.2, 0.1, 0.05]);
        let z = &s * &x;
        let residual = p.constraint_jacobian() * &z;
        // Relative to the size of the solution (J_e has entries ~1e4).
        let tol = 1e-10 * z.amax().max(1.0);
        assert!((residual.rows(0, 4) - &x).amax() < tol);
        assert!(residual.rows(4, residual.nrows() - 4).amax() < tol);
    }

    #[test]
    fn diagonal_hessian_keeps_only_the_diagonal() {
        let model = StateSpace::thesis_x_axis();
        let (q, r, u_inf) = thesis_weights();
        let p0 = &u_inf * 0.5;
        let full = EqualityMpc::new(&model, &q, &r, &p0, 2, HessianKind::Full).unwrap();
        let diag = EqualityMpc::new(&model, &q, &r, &p0, 2, HessianKind::Diagonal).unwrap();
        assert_eq!(full.hessian_zz().diagonal(), diag.hessian_zz().diagonal());
        let off = full.hessian_zz() - diag.hessian_zz();
        assert!(off.amax() > 1.0); // P0 = c·U∞ is full
        assert!(EqualityMpc::new(&model, &q, &r, &p0, 0, HessianKind::Full).is_err());
    }
}
