//! Exact zero-order-hold discretisation of continuous linear models.
//!
//! A DAC holds its output between writes, so over a step of length `T` with input `u` held,
//! `x' = A x + B u` has the exact solution `x(T) = Ad x(0) + Bd u` with
//! `Ad = e^{A T}` and `Bd = ∫_0^T e^{A s} ds B`. Both come out of one matrix exponential of
//! the augmented matrix (Van Loan's trick):
//!
//! ```text
//! exp([[A B], [0 0]] T) = [[Ad Bd], [0 I]]
//! ```
//!
//! which needs no inverse of `A` and so works for integrators (the DC motor, the satellite, a
//! double integrator) where `A` is singular. The exponential is nalgebra's
//! scaling-and-squaring Padé approximant (`Matrix::exp`, Higham 2005). That routine panics on a
//! singular Padé denominator and loops for very long on an infinite norm, so inputs are checked
//! first: finite entries and a bounded norm; the result is checked to be finite.

use nalgebra::DMatrix;

/// Largest 1-norm of `[[A B],[0 0]] T` accepted. `e^{A T}` for a norm of 1e6 needs about 20
/// squarings; anything larger is a model or step size error, not a plant.
const MAX_NORM: f64 = 1e6;

/// Why a discretisation could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DiscretisationError {
    /// A matrix entry or the step is NaN or infinite.
    #[error("non-finite matrix entry or step")]
    NonFinite,
    /// `‖[A B] T‖₁` is too large for a reliable exponential.
    #[error("norm of the scaled model {norm:e} exceeds {MAX_NORM:e}")]
    TooStiff {
        /// The 1-norm found.
        norm: f64,
    },
    /// The exponential overflowed.
    #[error("matrix exponential overflowed")]
    Overflow,
}

/// The exact discrete equivalent `(Ad, Bd)` of `(A, B)` for a hold of `period` seconds.
///
/// `a` must be square `n×n` and `b` `n×m`; callers validate shapes.
pub fn zero_order_hold(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    period: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>), DiscretisationError> {
    let n = a.nrows();
    let m = b.ncols();
    if !period.is_finite() || a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return Err(DiscretisationError::NonFinite);
    }
    let mut aug = DMatrix::<f64>::zeros(n + m, n + m);
    aug.view_mut((0, 0), (n, n)).copy_from(&(a * period));
    aug.view_mut((0, n), (n, m)).copy_from(&(b * period));
    let norm = one_norm(&aug);
    if norm > MAX_NORM {
        return Err(DiscretisationError::TooStiff { norm });
    }
    let e = aug.exp();
    if e.iter().any(|v| !v.is_finite()) {
        return Err(DiscretisationError::Overflow);
    }
    let ad = e.view((0, 0), (n, n)).into_owned();
    let bd = e.view((0, n), (n, m)).into_owned();
    Ok((ad, bd))
}

/// Maximum absolute column sum.
fn one_norm(m: &DMatrix<f64>) -> f64 {
    m.column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    #[test]
    fn double_integrator_matches_hand_formula() {
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let t = 0.015;
        let (ad, bd) = zero_order_hold(&a, &b, t).unwrap();
        assert!(close(ad[(0, 0)], 1.0, 1e-14));
        assert!(close(ad[(0, 1)], t, 1e-14));
        assert!(close(ad[(1, 0)], 0.0, 1e-14));
        assert!(close(ad[(1, 1)], 1.0, 1e-14));
        assert!(close(bd[(0, 0)], t * t / 2.0, 1e-14));
        assert!(close(bd[(1, 0)], t, 1e-14));
    }

    #[test]
    fn first_order_matches_hand_formula() {
        // x' = -a x + b u  =>  Ad = e^{-aT}, Bd = b (1 - e^{-aT}) / a
        let (alpha, beta, t) = (24.15, 36.96, 0.01);
        let a = DMatrix::from_element(1, 1, -alpha);
        let b = DMatrix::from_element(1, 1, beta);
        let (ad, bd) = zero_order_hold(&a, &b, t).unwrap();
        let e = (-alpha * t).exp();
        assert!(close(ad[(0, 0)], e, 1e-13));
        assert!(close(bd[(0, 0)], beta * (1.0 - e) / alpha, 1e-13));
    }

    #[test]
    fn long_step_of_a_fast_mode_is_still_accurate() {
        // Scaling and squaring kicks in: aT = 50.
        let a = DMatrix::from_element(1, 1, -500.0);
        let b = DMatrix::from_element(1, 1, 500.0);
        let (ad, bd) = zero_order_hold(&a, &b, 0.1).unwrap();
        assert!(ad[(0, 0)].abs() < 1e-20);
        assert!(close(bd[(0, 0)], 1.0, 1e-12));
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let a = DMatrix::from_element(1, 1, f64::NAN);
        let b = DMatrix::from_element(1, 1, 1.0);
        assert_eq!(
            zero_order_hold(&a, &b, 0.01),
            Err(DiscretisationError::NonFinite)
        );
        let a = DMatrix::from_element(1, 1, 1e9);
        assert!(matches!(
            zero_order_hold(&a, &b, 1.0),
            Err(DiscretisationError::TooStiff { .. })
        ));
        let a = DMatrix::from_element(1, 1, 1000.0);
        assert_eq!(
            zero_order_hold(&a, &b, 1.0),
            Err(DiscretisationError::Overflow)
        );
    }
}
