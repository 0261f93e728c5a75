//! A small dense linear-program solver for the polyhedra of the explicit MPC: Chebyshev
//! centres, bounding boxes, redundant rows, facet points and the side of a hyperplane a
//! region lies on.
//!
//! Why in-house rather than clarabel: the exploration and the tree
//! solve tens of thousands of LPs in 4 or 5 variables with a few dozen rows, and every one of
//! them has a feasible start for free (a region's Chebyshev centre, or any point with a
//! negative radius). A primal active-set method on the inequality form (the simplex method
//! seen from the vertices) then needs no phase I, and an iteration is a projection onto the
//! null space of at most `d` rows: microseconds instead of an interior-point setup. A test
//! cross-checks it against clarabel.
//!
//! Problem: `maximise cᵀv  subject to  M v ≤ d`, from a feasible `v0`. The caller bounds the
//! problem (the state box is always part of the rows); an unbounded direction is an error.
//! Anti-cycling: Bland's rule (lowest index) for both the entering and the leaving row.

use ncs_control::mpc::explicit::rows::{Rows, dot};

/// Why an LP was not solved.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LpError {
    /// The objective grows without bound along a feasible direction.
    #[error("the LP is unbounded")]
    Unbounded,
    /// The iteration cap was reached (cycling or a badly conditioned vertex).
    #[error("the LP did not converge in {0} iterations")]
    IterationLimit(usize),
    /// The starting point violates a row by more than the tolerance.
    #[error("the LP start violates row {row} by {violation:e}")]
    InfeasibleStart {
        /// The row.
        row: usize,
        /// By how much.
        violation: f64,
    },
}

/// Feasibility tolerance of the LP (absolute, the rows are normalised to unit norm).
pub const LP_TOL: f64 = 1e-10;

/// `p = c − A_Wᵀ μ`, the projection of `c` onto the null space of the working rows, and the
/// least-squares multipliers `μ`. Gram-Schmidt with re-orthogonalisation (`A_Wᵀ = Q R`)
/// rather than the normal equations: thin regions have nearly parallel facets, and the Gram
/// matrix would square their condition number.
fn project(rows: &Rows, working: &[usize], c: &[f64], p: &mut [f64]) -> Vec<f64> {
    let k = working.len();
    let dim = rows.dim;
    let mut q: Vec<Vec<f64>> = Vec::with_capacity(k);
    let mut r = vec![0.0; k * k]; // upper triangular, row-major
    for (j, &a) in working.iter().enumerate() {
        let mut v = rows.row(a).to_vec();
        for _ in 0..2 {
            for (i, qi) in q.iter().enumerate() {
                let h = dot(qi, &v);
                r[i * k + j] += h;
                for (vx, qx) in v.iter_mut().zip(qi) {
                    *vx -= h * qx;
                }
            }
        }
        let norm = dot(&v, &v).sqrt();
        r[j * k + j] = norm;
        if norm > 0.0 {
            v.iter_mut().for_each(|x| *x /= norm);
        }
        q.push(v);
    }
    p.copy_from_slice(c);
    let mut qc = vec![0.0; k];
    for _ in 0..2 {
        for (i, qi) in q.iter().enumerate() {
            let h = dot(qi, p);
            qc[i] += h;
            for (px, qx) in p.iter_mut().zip(qi) {
                *px -= h * qx;
            }
        }
    }
    // R μ = Qᵀ c by back substitution; a (numerically) dependent row gets μ = 0.
    let mut mu = vec![0.0; k];
    for i in (0..k).rev() {
        let mut s = qc[i];
        for j in i + 1..k {
            s -= r[i * k + j] * mu[j];
        }
        let d = r[i * k + i];
        mu[i] = if d.abs() > 1e-12 { s / d } else { 0.0 };
    }
    debug_assert_eq!(p.len(), dim);
    mu
}

/// Maximises `cᵀv` over `rows` from the feasible `v` (overwritten by the optimum). Returns
/// the optimal value.
pub fn maximize(rows: &Rows, c: &[f64], v: &mut [f64]) -> Result<f64, LpError> {
    let dim = rows.dim;
    let n_rows = rows.len();
    let mut worst = (0, 0.0);
    for i in 0..n_rows {
        let r = rows.residual(i, v);
        if r > worst.1 {
            worst = (i, r);
        }
    }
    if worst.1 > 1e-7 {
        return Err(LpError::InfeasibleStart {
            row: worst.0,
            violation: worst.1,
        });
    }
    // Degenerate vertices (more than `dim` rows through one point) are the rule in these
    // polyhedra and make the simplex cycle; relaxing every row by a distinct amount far
    // below the callers' tolerances (1e-9) separates them. Relaxing keeps `v` feasible.
    let d: Vec<f64> = (0..n_rows)
        .map(|i| rows.d[i] + 1e-12 * (1.0 + ((i as f64) * 0.618_033_988_75).fract()))
        .collect();
    let residual = |i: usize, v: &[f64]| dot(rows.row(i), v) - d[i];
    let c_norm = c.iter().fold(0.0f64, |a, x| a.max(x.abs())).max(1e-300);
    let mut working: Vec<usize> = Vec::with_capacity(dim);
    let mut p = vec![0.0; dim];
    let mut just_dropped: Option<usize> = None;
    let mut stalled = 0usize;
    let max_iter = 50 * (n_rows + dim) + 100;
    for _ in 0..max_iter {
        let mu = project(rows, &working, c, &mut p);
        let p_norm = p.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        // At a vertex (`dim` independent rows) the projection is round-off; a ratio test
        // along it would take an arbitrarily long step in a random direction.
        if working.len() == dim || p_norm <= 1e-9 * c_norm {
            // c lies in the span of the working rows: optimal if every multiplier is ≥ 0.
            match mu.iter().position(|m| *m < -1e-12 * c_norm) {
                None => return Ok(dot(c, v)),
                Some(q) => {
                    // Bland: the lowest-index row among the negative multipliers.
                    let q = (0..working.len())
                        .filter(|&q| mu[q] < -1e-12 * c_norm)
                        .min_by_key(|&q| working[q])
                        .unwrap_or(q);
                    just_dropped = Some(working.remove(q));
                    continue;
                }
            }
        }
        // Ratio test along p (an ascent direction in the null space of the working rows).
        let mut step = f64::INFINITY;
        let mut block = None;
        for i in 0..n_rows {
            if working.contains(&i) {
                continue;
            }
            let a = rows.row(i);
            let ap = dot(a, &p);
            // A row in the span of the working rows has `a·p` at round-off level; letting
            // it block would make the working set dependent (and the method cycle).
            if ap > 1e-9 * p_norm * dot(a, a).sqrt() {
                let slack = (-residual(i, v)).max(0.0);
                let t = slack / ap;
                // Ties go to the lowest index (Bland).
                if t < step - 1e-15 {
                    step = t;
                    block = Some(i);
                }
            }
        }
        let Some(b) = block else {
            // Every caller's polyhedron is bounded, so a direction no row blocks is either
            // real (a caller bug: an error) or round-off at a degenerate vertex (tiny |p|).
            if p_norm <= 1e-6 * c_norm {
                return Ok(dot(c, v));
            }
            return Err(LpError::Unbounded);
        };
        if step == 0.0 && just_dropped == Some(b) {
            // The row just dropped blocks again at once: the ascent direction exists only
            // because two working rows are nearly parallel (a round-off artefact). Moving
            // along it gains at most |p| per unit length, and |p| is tiny; stop here.
            return Ok(dot(c, v));
        }
        just_dropped = None;
        // Stalling: degenerate (zero or round-off) steps at a badly conditioned vertex. The
        // perturbation rules out true cycling, so a long run without progress is
        // numerical; the point is optimal to within the stalled directions' |p|.
        if step * p_norm <= 1e-15 * (1.0 + dot(c, v).abs()) {
            stalled += 1;
            if stalled > 4 * dim + 20 {
                return Ok(dot(c, v));
            }
        } else {
            stalled = 0;
        }
        for (vi, pi) in v.iter_mut().zip(&p) {
            *vi += step * pi;
        }
        working.push(b);
        if working.len() > dim {
            // Cannot happen in exact arithmetic (p is in the null space of the working
            // rows, and the blocking row is not); drop the oldest to stay well posed.
            working.remove(0);
        }
    }
    Err(LpError::IterationLimit(max_iter))
}

/// The Chebyshev ball of `{x : A x ≤ b}` (rows of unit norm are not required): centre and
/// radius, the radius capped at `r_cap` to keep the LP bounded. A negative radius means the
/// set is empty.
pub fn chebyshev(poly: &Rows, r_cap: f64, start: &[f64]) -> Result<(Vec<f64>, f64), LpError> {
    let n = poly.dim;
    let mut lifted = Rows::new(n + 1);
    let mut row = vec![0.0; n + 1];
    for i in 0..poly.len() {
        let a = poly.row(i);
        row[..n].copy_from_slice(a);
        row[n] = dot(a, a).sqrt();
        lifted.push(&row, poly.d[i]);
    }
    row.fill(0.0);
    row[n] = 1.0;
    lifted.push(&row, r_cap);
    // Feasible start: any x, with the radius at its largest feasible value for that x.
    let mut v = start.to_vec();
    let r0 = (0..poly.len())
        .map(|i| {
            let a = poly.row(i);
            (poly.d[i] - dot(a, start)) / dot(a, a).sqrt().max(1e-300)
        })
        .fold(r_cap, f64::min);
    v.push(r0 - 1e-9 * (1.0 + r0.abs()));
    let mut c = vec![0.0; n + 1];
    c[n] = 1.0;
    let r = maximize(&lifted, &c, &mut v)?;
    v.truncate(n);
    Ok((v, r))
}

/// Most rows [`vertices`] enumerates subsets of (`C(40, 4)` ≈ 9·10⁴ small solves).
pub const VERTEX_ROWS_MAX: usize = 40;

/// The vertices of the bounded polyhedron `poly` (irredundant rows), by solving every
/// `dim`-subset of rows and keeping the feasible points (to 1e-9); `None` when the
/// polyhedron has more than [`VERTEX_ROWS_MAX`] rows or more than 8 variables. Duplicates
/// (degenerate vertices) are kept: callers only take minima and maxima over them.
///
/// Why: the tree asks, for many hyperplanes, on which sides a region lies; with the vertices
/// that is a min and a max over a few dozen points instead of two LPs.
pub fn vertices(poly: &Rows) -> Option<Vec<f64>> {
    let (n, k) = (poly.dim, poly.len());
    if k > VERTEX_ROWS_MAX || n > 8 || n == 0 || k < n {
        return None;
    }
    let mut out = Vec::new();
    let mut idx: Vec<usize> = (0..n).collect();
    let mut a = [0.0f64; 8 * 9];
    let mut x = [0.0f64; 8];
    loop {
        // Solve A_S x = b_S by Gaussian elimination with partial pivoting.
        for (r, &i) in idx.iter().enumerate() {
            a[r * (n + 1)..r * (n + 1) + n].copy_from_slice(poly.row(i));
            a[r * (n + 1) + n] = poly.d[i];
        }
        let mut regular = true;
        for c in 0..n {
            let piv = (c..n)
                .max_by(|&p, &q| {
                    a[p * (n + 1) + c]
                        .abs()
                        .total_cmp(&a[q * (n + 1) + c].abs())
                })
                .unwrap_or(c);
            if a[piv * (n + 1) + c].abs() < 1e-10 {
                regular = false;
                break;
            }
            if piv != c {
                for j in 0..=n {
                    a.swap(piv * (n + 1) + j, c * (n + 1) + j);
                }
            }
            for r in c + 1..n {
                let f = a[r * (n + 1) + c] / a[c * (n + 1) + c];
                for j in c..=n {
                    a[r * (n + 1) + j] -= f * a[c * (n + 1) + j];
                }
            }
        }
        if regular {
            for r in (0..n).rev() {
                let mut s = a[r * (n + 1) + n];
                for j in r + 1..n {
                    s -= a[r * (n + 1) + j] * x[j];
                }
                x[r] = s / a[r * (n + 1) + r];
            }
            let v = &x[..n];
            if (0..k).all(|i| poly.residual(i, v) <= 1e-9) {
                out.extend_from_slice(v);
            }
        }
        // Next n-subset in lexicographic order.
        let mut t = n;
        while t > 0 && idx[t - 1] == k - n + t - 1 {
            t -= 1;
        }
        if t == 0 {
            break;
        }
        idx[t - 1] += 1;
        for j in t..n {
            idx[j] = idx[j - 1] + 1;
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{
        DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
        SupportedConeT,
    };
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn clarabel_max(rows: &Rows, c: &[f64]) -> f64 {
        let n = rows.dim;
        let p = CscMatrix::new(n, n, vec![0; n + 1], vec![], vec![]);
        let (mut colptr, mut rowval, mut nzval) = (vec![0], vec![], vec![]);
        for col in 0..n {
            for r in 0..rows.len() {
                rowval.push(r);
                nzval.push(rows.row(r)[col]);
            }
            colptr.push(rowval.len());
        }
        let a = CscMatrix::new(rows.len(), n, colptr, rowval, nzval);
        let q: Vec<f64> = c.iter().map(|v| -v).collect();
        let cones: [SupportedConeT<f64>; 1] = [NonnegativeConeT(rows.len())];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .build()
            .unwrap();
        let mut s = DefaultSolver::new(&p, &q, &a, &rows.d, &cones, settings).unwrap();
        s.solve();
        assert_eq!(s.solution.status, SolverStatus::Solved);
        -s.solution.obj_val
    }

    #[test]
    fn matches_clarabel_on_random_bounded_lps() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for trial in 0..200 {
            let n = 2 + trial % 4;
            let mut rows = Rows::new(n);
            // A box keeps it bounded; random cuts through a neighbourhood of the origin.
            for k in 0..n {
                let mut e = vec![0.0; n];
                e[k] = 1.0;
                rows.push(&e, 1.0);
                e[k] = -1.0;
                rows.push(&e, 1.0);
            }
            for _ in 0..(3 + trial % 20) {
                let a: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let b = rng.random_range(0.05..1.0);
                rows.push(&a, b);
            }
            let c: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut v = vec![0.0; n];
            let ours = maximize(&rows, &c, &mut v).unwrap();
            let theirs = clarabel_max(&rows, &c);
            assert!(
                (ours - theirs).abs() < 1e-6 * (1.0 + theirs.abs()),
                "trial {trial}: {ours} vs {theirs}"
            );
            assert!((0..rows.len()).all(|i| rows.residual(i, &v) <= 1e-9));
        }
    }

    #[test]
    fn chebyshev_of_a_square_and_of_an_empty_set() {
        let mut sq = Rows::new(2);
        sq.push(&[1.0, 0.0], 1.0);
        sq.push(&[-1.0, 0.0], 1.0);
        sq.push(&[0.0, 1.0], 3.0);
        sq.push(&[0.0, -1.0], 1.0);
        let (c, r) = chebyshev(&sq, 10.0, &[5.0, 5.0]).unwrap();
        assert!((r - 1.0).abs() < 1e-10 && c[0].abs() < 1e-10, "{c:?} {r}");
        sq.push(&[1.0, 0.0], -2.0); // x ≤ −2 contradicts x ≥ −1
        let (_, r) = chebyshev(&sq, 10.0, &[0.0, 0.0]).unwrap();
        assert!(r < 0.0);
    }

    #[test]
    fn vertices_of_a_cube_with_a_corner_cut() {
        let mut p = Rows::new(3);
        for k in 0..3 {
            let mut e = [0.0; 3];
            e[k] = 1.0;
            p.push(&e, 1.0);
            e[k] = -1.0;
            p.push(&e, 1.0);
        }
        let s = 1.0 / 3f64.sqrt();
        p.push(&[s, s, s], 2.0 * s); // cuts the corner (1, 1, 1)
        let v = vertices(&p).unwrap();
        assert_eq!(v.len() / 3, 7 + 3); // 7 corners and the triangle's 3 points
        let top: f64 = v
            .chunks(3)
            .map(|x| x.iter().sum::<f64>())
            .fold(f64::MIN, f64::max);
        assert!((top - 2.0).abs() < 1e-12);
    }

    #[test]
    fn unbounded_and_infeasible_start_are_errors() {
        let mut half = Rows::new(2);
        half.push(&[1.0, 0.0], 1.0);
        let mut v = vec![0.0, 0.0];
        assert_eq!(
            maximize(&half, &[0.0, 1.0], &mut v),
            Err(LpError::Unbounded)
        );
        let mut v = vec![2.0, 0.0];
        assert!(matches!(
            maximize(&half, &[1.0, 0.0], &mut v),
            Err(LpError::InfeasibleStart { row: 0, .. })
        ));
    }
}
