//! Step 4 of Table 5.1: the null-space basis `η` of `∇_z c` and Lemma 5.2's sensitivity
//! constants (thesis §5.3):
//!
//! ```text
//! ‖ẑ_{k+1} − z_{k+1}‖ ≤ Z_x·Z_z·‖x̂_{k+1} − x_{k+1}‖,
//! Z_z = ‖[ηᵀ∇_z∇_z V_H; ∇_z c]⁻¹‖,   Z_x = ‖[ηᵀ∇_x∇_z V_H; ∇_x c]‖
//! ```
//!
//! Why orthonormal `η`: the thesis says any basis gives the same constants (§5.3); that
//! is only true for orthonormal ones, so `η` comes from an SVD. The null space has no `x_k`
//! component (the first constraint row pins it), so `ηᵀ∇_x∇_z V_H = 0` and
//! `Z_x = ‖[I_n; −A]‖`: 3.341 in the Frobenius norm on the thesis model, the thesis's 3.34.
//! The thesis evidently used Frobenius norms; [`NormKind`] keeps the spectral norm as an option.

use nalgebra::DMatrix;

use super::EstimationBoundError;
use super::problem::EqualityMpc;

/// The matrix norm used for `Z_x`, `Z_z` and the weight norms of (5.24).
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
pub enum NormKind {
    /// `‖M‖_F`: reproduces the thesis's `Z_x = 3.34` (§5.5).
    #[default]
    Frobenius,
    /// `‖M‖₂`, the largest singular value.
    Spectral,
}

impl NormKind {
    /// The norm of `m`.
    pub fn of(self, m: &DMatrix<f64>) -> f64 {
        match self {
            Self::Frobenius => m.norm(),
            Self::Spectral => {
                if m.is_empty() {
                    0.0
                } else {
                    m.clone().svd(false, false).singular_values.max()
                }
            }
        }
    }

    /// Name in the CSV and the configuration.
    pub fn name(self) -> &'static str {
        match self {
            Self::Frobenius => "frobenius",
            Self::Spectral => "spectral",
        }
    }
}

/// An orthonormal basis (columns) of the null space of `c`, from the SVD of `c` padded with
/// zero rows to a square matrix (so the SVD returns the full right singular basis).
pub fn null_space(c: &DMatrix<f64>) -> Result<DMatrix<f64>, EstimationBoundError> {
    let (rows, cols) = c.shape();
    let size = rows.max(cols);
    let mut padded = DMatrix::zeros(size, cols);
    padded.view_mut((0, 0), (rows, cols)).copy_from(c);
    let svd = padded.svd(false, true);
    let v_t = svd
        .v_t
        .ok_or(EstimationBoundError::Singular("the SVD of ∇_z c"))?;
    let largest = svd.singular_values.max();
    let tol = largest * 1e-10 * size as f64;
    let null: Vec<usize> = (0..svd.singular_values.len())
        .filter(|&i| svd.singular_values[i] <= tol)
        .collect();
    let expected = cols.saturating_sub(rows);
    if null.len() != expected {
        return Err(EstimationBoundError::NullSpace {
            found: null.len(),
            expected,
        });
    }
    Ok(v_t.select_rows(&null).transpose())
}

/// Step 4's results.
#[derive(Clone, Debug, PartialEq)]
pub struct Sensitivity {
    /// `Z_x`.
    pub z_x: f64,
    /// `Z_z`.
    pub z_z: f64,
}

/// Step 4: `η`, then `Z_x` and `Z_z` in the norm `norm`.
pub fn sensitivity(
    problem: &EqualityMpc,
    norm: NormKind,
) -> Result<Sensitivity, EstimationBoundError> {
    let c = problem.constraint_jacobian();
    let eta = null_space(c)?;
    let eta_t = eta.transpose();
    let stack = |top: DMatrix<f64>, bottom: &DMatrix<f64>| {
        let mut out = DMatrix::zeros(top.nrows() + bottom.nrows(), top.ncols());
        out.rows_mut(0, top.nrows()).copy_from(&top);
        out.rows_mut(top.nrows(), bottom.nrows()).copy_from(bottom);
        out
    };
    let x_part = stack(
        &eta_t * problem.hessian_xz(),
        &problem.constraint_jacobian_x(),
    );
    let z_part = stack(&eta_t * problem.hessian_zz(), c);
    let z_inv = z_part
        .lu()
        .try_inverse()
        .ok_or(EstimationBoundError::Singular(
            "[ηᵀ∇_z∇_z V; ∇_z c] of Lemma 5.2",
        ))?;
    Ok(Sensitivity {
        z_x: norm.of(&x_part),
        z_z: norm.of(&z_inv),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation_bound::problem::HessianKind;
    use crate::estimation_bound::tests::{reduced_model, thesis_weights};
    use ncs_control::mpc::model::StateSpace;

    fn constants(h: usize, fraction: f64, hess: HessianKind, norm: NormKind) -> Sensitivity {
        let model = StateSpace::thesis_x_axis();
        let (q, r, u_inf) = thesis_weights();
        let p = EqualityMpc::new(&model, &q, &r, &(&u_inf * fraction), h, hess).unwrap();
        sensitivity(&p, norm).unwrap()
    }

    #[test]
    fn null_space_is_orthonormal_and_annihilated() {
        let model = StateSpace::thesis_x_axis();
        let (q, r, u_inf) = thesis_weights();
        let p = EqualityMpc::new(&model, &q, &r, &u_inf, 5, HessianKind::Full).unwrap();
        let eta = null_space(p.constraint_jacobian()).unwrap();
        assert_eq!(eta.ncols(), 5); // H·m
        assert!((p.constraint_jacobian() * &eta).amax() < 1e-12);
        let gram = eta.transpose() * &eta - DMatrix::<f64>::identity(5, 5);
        assert!(gram.amax() < 1e-12);
        // No x_k component: why Z_x = ‖[I; −A]‖.
        assert!(eta.rows(0, 4).amax() < 1e-12);
    }

    #[test]
    fn z_x_reproduces_the_thesis_and_the_reduced_model_value() {
        // Thesis §5.5: Z_x = 3.34 (Frobenius); 2.414 in the 2-norm.
        for h in [1, 3, 10] {
            let z = constants(h, 0.5, HessianKind::Full, NormKind::Frobenius);
            assert!((z.z_x - 3.3414).abs() < 5e-4, "H = {h}: {}", z.z_x);
        }
        let z = constants(2, 0.5, HessianKind::Full, NormKind::Spectral);
        assert!((z.z_x - 2.414).abs() < 1e-3, "{}", z.z_x);
        // Reduced 2-state model: √(2 + ‖A₂‖²_F) = 1.987.
        let model = reduced_model();
        let q = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1.0, 10.0]));
        let r = DMatrix::from_element(1, 1, 100.0);
        let p = EqualityMpc::new(&model, &q, &r, &q, 3, HessianKind::Full).unwrap();
        let z = sensitivity(&p, NormKind::Frobenius).unwrap();
        assert!((z.z_x - 1.987).abs() < 1e-3, "{}", z.z_x);
    }

    #[test]
    fn lemma_5_2_bounds_the_solution_sensitivity() {
        // p(z, x) = [ηᵀ J_e z; C z − [x; 0]] = 0 (5.16): by the implicit function theorem
        // dz*/dx = T⁻¹ [0; I; 0], T = [ηᵀ J_e; C], which must equal the KKT solution map, and
        // Lemma 5.2's ‖ẑ − z‖ ≤ Z_x Z_z ‖x̂ − x‖ must hold for it.
        let model = StateSpace::thesis_x_axis();
        let (q, r, u_inf) = thesis_weights();
        for (h, f) in [(1, 0.01), (3, 0.5), (10, 1.0)] {
            let p = EqualityMpc::new(&model, &q, &r, &(&u_inf * f), h, HessianKind::Full).unwrap();
            let c = p.constraint_jacobian();
            let eta = null_space(c).unwrap();
            let nz = p.variables();
            let mut t = DMatrix::zeros(nz, nz);
            let top = eta.transpose() * p.cost_hessian();
            t.rows_mut(0, top.nrows()).copy_from(&top);
            t.rows_mut(top.nrows(), c.nrows()).copy_from(c);
            let mut rhs = DMatrix::zeros(nz, 4);
            rhs.view_mut((top.nrows(), 0), (4, 4))
                .copy_from(&DMatrix::identity(4, 4));
            let s_ift = t.lu().solve(&rhs).unwrap();
            let s = p.kkt_solution_map().unwrap();
            assert!((&s_ift - &s).amax() < 1e-8 * s.amax(), "H={h} c={f}");
            let z = sensitivity(&p, NormKind::Frobenius).unwrap();
            assert!(
                s.norm() <= z.z_x * z.z_z,
                "H={h} c={f}: {} > {}",
                s.norm(),
                z.z_x * z.z_z
            );
        }
    }

    #[test]
    fn z_z_matches_the_reference_regression_values() {
        // Regression values from an independent prototype (full P0): (H, fraction, Z_z Frobenius,
        // Z_z 2-norm).
        let table = [
            (1, 0.01, 3.894, 2.585),
            (1, 1.0, 4.935, 3.624),
            (2, 0.01, 6.651, 5.151),
            (5, 0.01, 20.048, 17.250),
            (5, 0.25, 20.153, 17.167),
            (10, 0.01, 54.189, 45.454),
            (10, 1.0, 58.175, 46.807),
        ];
        for (h, f, fro, two) in table {
            let zf = constants(h, f, HessianKind::Full, NormKind::Frobenius).z_z;
            let z2 = constants(h, f, HessianKind::Full, NormKind::Spectral).z_z;
            assert!((zf - fro).abs() < 2e-3 * fro, "H={h} c={f}: {zf} vs {fro}");
            assert!((z2 - two).abs() < 2e-3 * two, "H={h} c={f}: {z2} vs {two}");
        }
        // Diagonal-only Hessian, the thesis's reading.
        let diag = [
            (1, 0.01, 3.89),
            (1, 1.0, 5.32),
            (3, 0.1, 10.84),
            (3, 0.5, 17.40),
            (5, 0.5, 31.25),
            (10, 1.0, 85.73),
        ];
        for (h, f, want) in diag {
            let z = constants(h, f, HessianKind::Diagonal, NormKind::Frobenius).z_z;
            assert!(
                (z - want).abs() < 0.006 * want,
                "H={h} c={f}: {z} vs {want}"
            );
        }
    }
}
