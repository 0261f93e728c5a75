//! Poles of ARX denominators, and moving them.
//!
//! The ARX variants of the thesis plant are defined by their poles: `integrating` replaces the
//! slow pole of the identified model by the cylinder's integrator at `z = 1`, and parameter
//! uncertainty speeds up or slows down the dynamics. Both work on the roots of
//! `z^na + a1 z^(na-1) + ... + a_na` rather than on the coefficients, which have no physical
//! meaning one by one.

use nalgebra::{Complex, DMatrix};

/// Roots closer than this to `z = 1` count as integrators.
const INTEGRATOR_TOL: f64 = 1e-9;

/// The roots of `z^n + a[0] z^(n-1) + ... + a[n-1]`, from the companion matrix.
pub fn roots(a: &[f64]) -> Vec<Complex<f64>> {
    let n = a.len();
    if n == 0 {
        return Vec::new();
    }
    let mut companion = DMatrix::<f64>::zeros(n, n);
    for (j, &aj) in a.iter().enumerate() {
        companion[(0, j)] = -aj;
    }
    for i in 1..n {
        companion[(i, i - 1)] = 1.0;
    }
    companion.complex_eigenvalues().iter().copied().collect()
}

/// The monic polynomial with these roots, as `[a1, ..., a_n]`. `None` if the roots are not
/// closed under conjugation (the coefficients would be complex).
pub fn from_roots(roots: &[Complex<f64>]) -> Option<Vec<f64>> {
    // coefficients of prod (z - r), highest power first
    let mut c = vec![Complex::new(1.0, 0.0)];
    for &r in roots {
        let mut next = vec![Complex::new(0.0, 0.0); c.len() + 1];
        for (i, &ci) in c.iter().enumerate() {
            next[i] += ci;
            next[i + 1] -= ci * r;
        }
        c = next;
    }
    let scale = 1.0 + roots.iter().map(|r| r.norm()).fold(0.0, f64::max);
    if c.iter()
        .any(|v| v.im.abs() > 1e-9 * scale.powi(roots.len() as i32))
    {
        return None;
    }
    Some(c.iter().skip(1).map(|v| v.re).collect())
}

/// Whether a root is an integrator (`z = 1`).
pub fn is_integrator(root: Complex<f64>) -> bool {
    (root - Complex::new(1.0, 0.0)).norm() < INTEGRATOR_TOL
}

/// Scale the speed of a discrete pole: `p -> p^s`, i.e. the continuous-time pole
/// `ln(p)/h` is multiplied by `s`. Integrators stay at 1; `s > 1` makes the mode faster.
/// `None` for a pole at 0 or on the negative real axis, which has no continuous equivalent.
pub fn scale_speed(root: Complex<f64>, s: f64) -> Option<Complex<f64>> {
    if is_integrator(root) {
        return Some(Complex::new(1.0, 0.0));
    }
    if root.norm() == 0.0 || (root.im == 0.0 && root.re < 0.0) {
        return None;
    }
    Some((root.ln() * s).exp())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roots_of_a_quadratic() {
        // (z - 0.5)(z - 0.25) = z^2 - 0.75 z + 0.125
        let mut r: Vec<f64> = roots(&[-0.75, 0.125]).iter().map(|c| c.re).collect();
        r.sort_by(f64::total_cmp);
        assert!((r[0] - 0.25).abs() < 1e-12 && (r[1] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn from_roots_inverts_roots() {
        let a = [-1.5620, 0.5885];
        let back = from_roots(&roots(&a)).unwrap();
        assert!((back[0] - a[0]).abs() < 1e-12 && (back[1] - a[1]).abs() < 1e-12);
        let pair = [Complex::new(0.5, 0.3), Complex::new(0.5, -0.3)];
        let c = from_roots(&pair).unwrap();
        assert!((c[0] + 1.0).abs() < 1e-12 && (c[1] - 0.34).abs() < 1e-12);
        assert_eq!(from_roots(&[Complex::new(0.5, 0.3)]), None);
    }

    #[test]
    fn speed_scaling_is_a_power() {
        let p = Complex::new(0.81, 0.0);
        let fast = scale_speed(p, 2.0).unwrap();
        assert!((fast.re - 0.6561).abs() < 1e-12);
        assert_eq!(
            scale_speed(Complex::new(1.0, 0.0), 3.0),
            Some(Complex::new(1.0, 0.0))
        );
        assert_eq!(scale_speed(Complex::new(-0.3, 0.0), 2.0), None);
    }
}
