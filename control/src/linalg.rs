//! Allocation-free Cholesky factorisation for the per-tick paths (RLS).
//!
//! nalgebra's `Cholesky` consumes and returns matrices; the identifier runs every tick, so it
//! factors into a preallocated buffer instead.

use nalgebra::DMatrix;

/// Copies the symmetric positive-definite `a` into `l` and factors it in place: on success the
/// lower triangle of `l` holds `L` with `a = L Lᵀ`, and the smallest pivot `L_ii²` is returned
/// (an upper bound of the smallest eigenvalue). `None` if `a` is not positive definite.
pub fn cholesky_into(a: &DMatrix<f64>, l: &mut DMatrix<f64>) -> Option<f64> {
    let n = a.nrows();
    l.copy_from(a);
    let mut min_pivot = f64::INFINITY;
    for j in 0..n {
        let mut d = l[(j, j)];
        for k in 0..j {
            d -= l[(j, k)] * l[(j, k)];
        }
        if d.is_nan() || d <= 0.0 || d.is_infinite() {
            return None;
        }
        min_pivot = min_pivot.min(d);
        let djj = d.sqrt();
        l[(j, j)] = djj;
        for i in j + 1..n {
            let mut s = l[(i, j)];
            for k in 0..j {
                s -= l[(i, k)] * l[(j, k)];
            }
            l[(i, j)] = s / djj;
        }
    }
    Some(min_pivot)
}

/// Solves `L Lᵀ x = b` in place with the factor from [`cholesky_into`].
pub fn cholesky_solve(l: &DMatrix<f64>, b: &mut [f64]) {
    let n = l.nrows();
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[(i, k)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[(k, i)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_spd_system() {
        let a = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0]);
        let x = [1.0, -2.0, 0.5];
        let mut b: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| a[(i, j)] * x[j]).sum())
            .collect();
        let mut l = DMatrix::zeros(3, 3);
        assert!(cholesky_into(&a, &mut l).unwrap() > 0.0);
        cholesky_solve(&l, &mut b);
        for i in 0..3 {
            assert!((b[i] - x[i]).abs() < 1e-14);
        }
        let not_pd = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(cholesky_into(&not_pd, &mut DMatrix::zeros(2, 2)).is_none());
    }
}
