//! The parametric form of the online MPC's condensed QP: `min_z ½ zᵀ J z + (F x + f)ᵀ z` subject
//! to `G z ≤ w + W x`, affine in the state `x`.
//!
//! Online because the `mpc` strategy checks, with its [`ParametricQp::fingerprint`], that an
//! explicit tree it is given was built for its own design; the exploration that builds trees
//! (`ncs-design`) reads the same data through the accessors.

use nalgebra::{DMatrix, DVector};

use crate::mpc::condensed::{CondensedMpc, DesignError, MpcDesign};
use crate::mpc::model::StateSpace;

/// Why a design has no parametric form for the explicit MPC.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ParametricQpError {
    /// The design itself.
    #[error("design: {0}")]
    Design(#[from] DesignError),
    /// The design has rate bounds (the previous input would be a parameter).
    #[error("rate bounds (du-max) are not supported by the explicit MPC")]
    RateBounds,
}

/// The parametric form of the condensed QP of one design.
#[derive(Clone, Debug)]
pub struct ParametricQp {
    n: usize,
    nz: usize,
    plan_len: usize,
    problem: CondensedMpc,
    hess: DMatrix<f64>,
    hinv: DMatrix<f64>,
    g: DMatrix<f64>,
    f_c: DVector<f64>,
    f_x: DMatrix<f64>,
    w_c: DVector<f64>,
    w_x: DMatrix<f64>,
}

impl ParametricQp {
    /// The parametric QP of `design` on `model`: the same [`CondensedMpc`] the online `mpc`
    /// builds.
    pub fn new(model: &StateSpace, design: &MpcDesign) -> Result<Self, ParametricQpError> {
        if design.du_max.is_some() {
            return Err(ParametricQpError::RateBounds);
        }
        let problem = CondensedMpc::new(model, design)?;
        let (n, nz, rows) = (model.states(), problem.variables(), problem.constraints());
        // `fill` is affine in x (no rate rows): read f and w at 0 and at the unit vectors.
        let u0 = vec![0.0; model.inputs()];
        let (mut f, mut w) = (vec![0.0; nz], vec![0.0; rows]);
        let mut x = vec![0.0; n];
        problem.fill(&x, &u0, &mut f, &mut w);
        let f_c = DVector::from_column_slice(&f);
        let w_c = DVector::from_column_slice(&w);
        let mut f_x = DMatrix::zeros(nz, n);
        let mut w_x = DMatrix::zeros(rows, n);
        for c in 0..n {
            x.fill(0.0);
            x[c] = 1.0;
            problem.fill(&x, &u0, &mut f, &mut w);
            for i in 0..nz {
                f_x[(i, c)] = f[i] - f_c[i];
            }
            for i in 0..rows {
                w_x[(i, c)] = w[i] - w_c[i];
            }
        }
        let hess = problem.hessian().clone();
        let hinv = hess
            .clone()
            .cholesky()
            .ok_or(ParametricQpError::Design(DesignError::NotConvex))?
            .inverse();
        Ok(Self {
            n,
            nz,
            plan_len: problem.plan_len(),
            g: problem.constraint_matrix().clone(),
            problem,
            hess,
            hinv,
            f_c,
            f_x,
            w_c,
            w_x,
        })
    }

    /// States `n` (the parameter dimension).
    pub fn states(&self) -> usize {
        self.n
    }
    /// Decision variables.
    pub fn variables(&self) -> usize {
        self.nz
    }
    /// Plan entries `H·m` (the first decision variables).
    pub fn plan_len(&self) -> usize {
        self.plan_len
    }
    /// The condensed QP.
    pub fn problem(&self) -> &CondensedMpc {
        &self.problem
    }

    /// A 64-bit fingerprint of the QP data (`J`, `G`, `F`, `f`, `W`, `w`), each value rounded
    /// to `f32` so that the last bits of a Lyapunov solve do not matter. A stored tree is
    /// only valid for the QP it was built from; the fingerprint lets a reader check that.
    pub fn fingerprint(&self) -> u64 {
        // FNV-1a over the f32 bit patterns, with the sizes first.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: [u8; 4]| {
            for b in bytes {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        };
        for v in [self.n, self.nz, self.plan_len, self.g.nrows()] {
            eat((v as u32).to_le_bytes());
        }
        for m in [
            &self.hess,
            &self.g,
            &self.f_x,
            &DMatrix::from_column_slice(self.nz, 1, self.f_c.as_slice()),
            &self.w_x,
            &DMatrix::from_column_slice(self.w_c.len(), 1, self.w_c.as_slice()),
        ] {
            for v in m.iter() {
                // −0.0 and 0.0 hash alike.
                let v = if *v == 0.0 { 0.0f32 } else { *v as f32 };
                eat(v.to_bits().to_le_bytes());
            }
        }
        h
    }

    /// `J`, the Hessian.
    pub fn hessian(&self) -> &DMatrix<f64> {
        &self.hess
    }
    /// `J⁻¹`.
    pub fn hessian_inverse(&self) -> &DMatrix<f64> {
        &self.hinv
    }
    /// `G`.
    pub fn constraint_matrix(&self) -> &DMatrix<f64> {
        &self.g
    }
    /// `f` and `F` of the linear term `F x + f`.
    pub fn linear_term(&self) -> (&DVector<f64>, &DMatrix<f64>) {
        (&self.f_c, &self.f_x)
    }
    /// `w` and `W` of the constraint offset `w + W x`.
    pub fn constraint_offset(&self) -> (&DVector<f64>, &DMatrix<f64>) {
        (&self.w_c, &self.w_x)
    }

    /// `f(x)` and `w(x)`.
    pub fn data_at(&self, x: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let xv = DVector::from_column_slice(x);
        let f = &self.f_c + &self.f_x * &xv;
        let w = &self.w_c + &self.w_x * &xv;
        (f.iter().copied().collect(), w.iter().copied().collect())
    }
}
