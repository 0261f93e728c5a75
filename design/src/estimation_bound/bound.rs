//! Step 20 of Table 5.1 and the whole algorithm for one `(H, P0)`: Theorem 5.3's bound
//!
//! ```text
//! (5.24)  K_e,max = K_B,max / ( 2(‖M_P0‖ + c_H‖M_QR‖) · Z_x · Z_z · K_z,max ),
//! M_P0 = diag(P0, 0_m),  M_QR = diag(Q, R),  c_H = 2H as printed (5.28), H if `tight`
//! ```
//!
//! on the one-step estimation error `‖x̂_{k+1} − x_{k+1}‖ ≤ K_e‖x_k‖` (5.7) under which the
//! cost at the estimate, `V_H(x̂_k)`, still decreases (Lemma 5.1). The printed `2H` is valid
//! but loose: substituting (5.22)–(5.23) into (5.26) gives `H` (the `tight` option).
//!
//! Also here: the terminal-weight basis. `P0 = c·U∞` needs `U∞ = Q + AᵀU∞A`, which has no
//! positive solution for an unstable `A` such as the thesis's reduced 2-state model;
//! this project's default there is the LQ (Riccati) cost-to-go instead.

use nalgebra::DMatrix;

use super::EstimationBoundError;
use super::gains::{PairSearch, SolutionMap, StateGrid, kb_search, kz_search};
use super::problem::{EqualityMpc, HessianKind};
use super::sensitivity::{NormKind, sensitivity};
use ncs_control::mpc::condensed::{CondensedMpc, MpcDesign};
use ncs_control::mpc::model::{StateSpace, discrete_lyapunov, riccati_step};

/// The matrix `P0` is a fraction of.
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
pub enum TerminalBasis {
    /// `open-loop` when `A` is Schur stable, else `riccati` (this project's default).
    #[default]
    Auto,
    /// The open-loop cost `U∞ = Q + AᵀU∞A` (the thesis's; needs a stable `A`).
    OpenLoop,
    /// The infinite-horizon LQ cost-to-go (the fixed point of the Riccati recursion).
    Riccati,
    /// The solution of `U = Q + AᵀUA` even when `A` is unstable, where it is indefinite and
    /// not a valid terminal weight: what the thesis's `P0 = c·U∞` on its unstable reduced
    /// model must have been. For reproducing Fig. 5.4 only.
    OpenLoopAsPrinted,
}

impl TerminalBasis {
    /// Name in the CSV and the configuration.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::OpenLoop => "open-loop",
            Self::Riccati => "riccati",
            Self::OpenLoopAsPrinted => "open-loop-as-printed",
        }
    }
}

/// The basis matrix and which basis it is (`Auto` resolved).
pub fn terminal_basis(
    model: &StateSpace,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    basis: TerminalBasis,
) -> Result<(DMatrix<f64>, TerminalBasis), EstimationBoundError> {
    let resolved = match basis {
        TerminalBasis::Auto if model.spectral_radius() < 1.0 => TerminalBasis::OpenLoop,
        TerminalBasis::Auto => TerminalBasis::Riccati,
        other => other,
    };
    let matrix = match resolved {
        TerminalBasis::OpenLoop => discrete_lyapunov(model.a(), q)?,
        TerminalBasis::OpenLoopAsPrinted => lyapunov_any(model.a(), q)?,
        _ => {
            // Iterate the Riccati difference equation from Q to its fixed point.
            let mut p = q.clone();
            let mut converged = false;
            for _ in 0..100_000 {
                let next = riccati_step(model, q, r, &p)?.0;
                let change = (&next - &p).amax();
                p = next;
                if change <= 1e-12 * p.amax() {
                    converged = true;
                    break;
                }
            }
            if !converged {
                return Err(EstimationBoundError::Singular(
                    "the Riccati recursion did not converge (is (A, B) stabilisable?)",
                ));
            }
            p
        }
    };
    Ok((matrix, resolved))
}

/// `U = Q + AᵀUA` through its Kronecker form without the stability check of
/// [`discrete_lyapunov`]: solvable whenever no two eigenvalues of `A` multiply to 1.
fn lyapunov_any(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, EstimationBoundError> {
    let n = a.nrows();
    let at = a.transpose();
    let system = DMatrix::<f64>::identity(n * n, n * n) - at.kronecker(&at);
    let rhs = nalgebra::DVector::from_iterator(n * n, q.iter().copied());
    let sol = system
        .lu()
        .solve(&rhs)
        .ok_or(EstimationBoundError::Singular("U = Q + AᵀUA"))?;
    let u = DMatrix::from_column_slice(n, n, sol.as_slice());
    Ok((&u + u.transpose()) * 0.5)
}

/// The algorithm's options (this project's; the thesis gives none).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoundSettings {
    /// Norm of `Z_x`, `Z_z` and the weights.
    pub norm: NormKind,
    /// Weights in `∇_z∇_z V_H`.
    pub hessian: HessianKind,
    /// Step 17's reading and the pair restriction.
    pub pairs: PairSearch,
    /// `c_H = H` instead of the printed `2H`.
    pub tight: bool,
}

/// Table 5.1's outputs for one `(H, P0)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Bound {
    /// Horizon `H`.
    pub horizon: usize,
    /// `Z_x` (step 4).
    pub z_x: f64,
    /// `Z_z` (step 4).
    pub z_z: f64,
    /// `K_z,max` on the grid (steps 5–9).
    pub kz_max: f64,
    /// `max_i ‖S_i‖₂`: `K_z` over all of `Rⁿ` (not part of the algorithm; a reference value).
    pub kz_sup: f64,
    /// `K_B,max` (steps 10–19).
    pub kb_max: f64,
    /// `‖M_P0‖ + c_H‖M_QR‖`.
    pub weight_factor: f64,
    /// `K_e,max` (step 20).
    pub ke_max: f64,
}

/// The grid surfaces of Figs. 5.1 and 5.2, in the order of [`StateGrid::points`].
#[derive(Clone, Debug, PartialEq)]
pub struct Surfaces {
    /// `max_i ‖χ*_{k+i}‖/‖x̂‖` at each estimate `x̂`.
    pub kz: Vec<f64>,
    /// The largest stable `K_B` at each actual state `x`.
    pub kb: Vec<f64>,
}

/// Steps 1–20 for the model, weights `Q`, `R`, terminal weight `p0` and horizon `h`.
pub fn estimation_bound(
    model: &StateSpace,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p0: &DMatrix<f64>,
    h: usize,
    grid: &StateGrid,
    settings: BoundSettings,
) -> Result<(Bound, Surfaces), EstimationBoundError> {
    // Step 1 is the caller's choice of Q, R, P0, H; steps 2–3.
    let problem = EqualityMpc::new(model, q, r, p0, h, settings.hessian)?;
    // Step 4.
    let z = sensitivity(&problem, settings.norm)?;
    // The online MPC's condensed QP, equality constraints only (no bounds: (5.11)).
    let m = model.inputs();
    let design = MpcDesign {
        horizon: h,
        q: q.clone(),
        r: r.clone(),
        p0: p0.clone(),
        u_min: vec![-1.0; m],
        u_max: vec![1.0; m],
        du_max: None,
        state_bounds: Vec::new(),
        slack_linear: 0.0,
        slack_quadratic: 1.0,
    };
    let qp = CondensedMpc::new(model, &design)?;
    let map = SolutionMap::from_condensed(model, &qp, &problem)?;
    // Steps 5–9 and 10–19.
    let (kz_max, kz_surface) = kz_search(&map, grid);
    let (kb_max, kb_surface) = kb_search(&map, grid, q, settings.pairs);
    // Step 20.
    let (n, w) = (model.states(), model.states() + m);
    let mut m_p0 = DMatrix::zeros(w, w);
    m_p0.view_mut((0, 0), (n, n)).copy_from(p0);
    let mut m_qr = DMatrix::zeros(w, w);
    m_qr.view_mut((0, 0), (n, n)).copy_from(q);
    m_qr.view_mut((n, n), (m, m)).copy_from(r);
    let c_h = if settings.tight { h } else { 2 * h } as f64;
    let weight_factor = settings.norm.of(&m_p0) + c_h * settings.norm.of(&m_qr);
    let ke_max = kb_max / (2.0 * weight_factor * z.z_x * z.z_z * kz_max);
    Ok((
        Bound {
            horizon: h,
            z_x: z.z_x,
            z_z: z.z_z,
            kz_max,
            kz_sup: map.kz_supremum(),
            kb_max,
            weight_factor,
            ke_max,
        },
        Surfaces {
            kz: kz_surface,
            kb: kb_surface,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation_bound::gains::KbMode;
    use crate::estimation_bound::tests::{reduced_model, thesis_weights};
    use nalgebra::DVector;

    pub(crate) fn thesis_settings() -> BoundSettings {
        BoundSettings {
            norm: NormKind::Frobenius,
            hessian: HessianKind::Full,
            pairs: PairSearch {
                mode: KbMode::Uniform,
                ratio: None,
            },
            tight: false,
        }
    }

    #[test]
    fn printed_formula_gives_the_reference_4e_5() {
        // An independent prototype gives this too: with the printed formulas (Frobenius, ‖M_QR‖_F =
        // 100.5, K_B = 1) K_e ≈ 4×10⁻⁵ at H = 1, P0 = 0.01·U∞ (the thesis prints 0.012).
        let model = StateSpace::thesis_x_axis();
        let (q, r, u_inf) = thesis_weights();
        let grid = StateGrid::new(4, &[0, 1], 41, 1.0).unwrap();
        let (b, _) = estimation_bound(
            &model,
            &q,
            &r,
            &(&u_inf * 0.01),
            1,
            &grid,
            thesis_settings(),
        )
        .unwrap();
        assert!((b.kb_max - 1.0).abs() < 1e-12);
        let m_qr = (1.0f64 + 100.0 + 2e-6 + 10_000.0).sqrt();
        assert!((b.weight_factor - (0.01 * u_inf.norm() + 2.0 * m_qr)).abs() < 1e-6);
        assert!(b.ke_max > 3.8e-5 && b.ke_max < 4.4e-5, "{}", b.ke_max);
        // The thesis's 0.012 matches K_B / (2 Z_x Z_z K_z) with the weight factor ≈ 1.
        let unweighted = b.kb_max / (2.0 * b.z_x * b.z_z * b.kz_max);
        assert!(unweighted > 0.03 && unweighted < 0.04, "{unweighted}");
        // tight = true halves c_H.
        let tight = BoundSettings {
            tight: true,
            ..thesis_settings()
        };
        let (bt, _) = estimation_bound(&model, &q, &r, &(&u_inf * 0.01), 1, &grid, tight).unwrap();
        assert!(bt.ke_max > b.ke_max);
        assert!((bt.weight_factor - (0.01 * u_inf.norm() + m_qr)).abs() < 1e-6);
    }

    #[test]
    fn terminal_basis_falls_back_to_riccati_for_the_unstable_reduced_model() {
        let model = reduced_model();
        let q = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 10.0]));
        let r = DMatrix::from_element(1, 1, 100.0);
        assert!(terminal_basis(&model, &q, &r, TerminalBasis::OpenLoop).is_err());
        let (p, used) = terminal_basis(&model, &q, &r, TerminalBasis::Auto).unwrap();
        assert_eq!(used, TerminalBasis::Riccati);
        // The DARE fixed point: P = AᵀPA − AᵀPB(BᵀPB + R)⁻¹BᵀPA + Q.
        let next = riccati_step(&model, &q, &r, &p).unwrap().0;
        assert!((&next - &p).amax() < 1e-9 * p.amax());
        assert!(p.clone().cholesky().is_some());
        // As printed: the indefinite solution, eigenvalues −9.28 and 53.47.
        let (u, _) = terminal_basis(&model, &q, &r, TerminalBasis::OpenLoopAsPrinted).unwrap();
        let mut eig: Vec<f64> = u.symmetric_eigen().eigenvalues.iter().copied().collect();
        eig.sort_by(f64::total_cmp);
        assert!(
            (eig[0] + 9.28).abs() < 0.01 && (eig[1] - 53.47).abs() < 0.01,
            "{eig:?}"
        );
        let thesis = StateSpace::thesis_x_axis();
        let (q4, r4, u_inf) = thesis_weights();
        let (p4, used) = terminal_basis(&thesis, &q4, &r4, TerminalBasis::Auto).unwrap();
        assert_eq!(used, TerminalBasis::OpenLoop);
        assert!((p4 - u_inf).amax() < 1e-9);
    }
}
