//! Minimum-delay envelopes: the offset from the fastest exchanges in each direction.
//!
//! Least squares averages the per-exchange asymmetry `(d_up − d_down) / 2`; when the delay
//! density is flat near its minimum (uniform jitter, say), the fastest round trips are no more
//! symmetric than the rest and the average improves only as 1/√N. The one-way delays
//! themselves, though, have a floor: `t2 − t1 = θ(t) + d_up` and `t4 − t3 = d_down − θ(t)` with
//! `d ≥ 0`. The highest line below all points `(t1, t2 − t1)` is `θ(t) + min d_up` up to the
//! sampling of the minimum, and likewise for the reply direction, so
//!
//! ```text
//! θ(X) = (U(X) − V(X)) / 2        U, V: highest lines at X below the two point sets
//! ```
//!
//! with an error of half the difference of the two *minimum* one-way delays, which converges
//! as 1/N for densities with a floor (Moon, Skelly, Towsley 1999, "Estimation and removal of
//! clock skew from network delay measurements", use the same lower-hull line for skew).
//!
//! It also gives a rigorous interval: the true `θ + min d_up` line is feasible for `U`, so
//! `U(X) ≥ θ(X)`, and likewise `V(X) ≥ −θ(X)`: `θ(X) ∈ [−V(X), U(X)]`.
//!
//! The highest line at `X` below a point set is the edge of its lower convex hull that spans
//! `X` (a linear programme in two variables whose optimum is a hull edge).

/// A line `y = at_x + slope · (x − x)` evaluated at a chosen abscissa.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeLine {
    /// The line's value at the requested abscissa.
    pub at_x: f64,
    /// Its slope.
    pub slope: f64,
}

/// The highest line below all `points` at abscissa `x` (which must lie within their range).
/// `None` for fewer than two distinct abscissae or `x` outside the range.
pub fn highest_line_below(points: &[(f64, f64)], x: f64) -> Option<EnvelopeLine> {
    let mut sorted: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .collect();
    sorted.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.total_cmp(&q.1)));
    // Of points sharing an abscissa only the lowest matters (sorted first).
    sorted.dedup_by(|later, earlier| later.0 == earlier.0);
    // Andrew's monotone chain, lower hull: keep only counter-clockwise turns.
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(sorted.len());
    for p in sorted {
        while hull.len() >= 2 {
            let (o, a) = (hull[hull.len() - 2], hull[hull.len() - 1]);
            let cross = (a.0 - o.0) * (p.1 - o.1) - (a.1 - o.1) * (p.0 - o.0);
            if cross <= 0.0 {
                hull.pop();
            } else {
                break;
            }
        }
        hull.push(p);
    }
    let edge = hull.windows(2).find(|e| e[0].0 <= x && x <= e[1].0)?;
    let (a, b) = (edge[0], edge[1]);
    let slope = (b.1 - a.1) / (b.0 - a.0);
    Some(EnvelopeLine {
        at_x: a.1 + slope * (x - a.0),
        slope,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_under_a_v_shape_and_noise() {
        // Points above y = 2x + 1, touching it at x = 0 and x = 10.
        let pts = [
            (0.0, 1.0),
            (2.0, 9.0),
            (5.0, 12.0),
            (7.0, 30.0),
            (10.0, 21.0),
            (3.0, 8.0),
        ];
        let l = highest_line_below(&pts, 5.0).unwrap();
        assert!((l.slope - 2.0).abs() < 1e-12);
        assert!((l.at_x - 11.0).abs() < 1e-12);
        // Every point is on or above it.
        for (x, y) in pts {
            assert!(y >= l.at_x + l.slope * (x - 5.0) - 1e-9);
        }
    }

    #[test]
    fn picks_the_edge_spanning_x() {
        // Lower hull 0 -> 4 -> 10 with a kink at (4, 0).
        let pts = [(0.0, 4.0), (4.0, 0.0), (10.0, 6.0), (6.0, 5.0)];
        let left = highest_line_below(&pts, 2.0).unwrap();
        assert_eq!((left.at_x, left.slope), (2.0, -1.0));
        let right = highest_line_below(&pts, 7.0).unwrap();
        assert_eq!((right.at_x, right.slope), (3.0, 1.0));
    }

    #[test]
    fn degenerate_inputs() {
        assert_eq!(highest_line_below(&[], 0.0), None);
        assert_eq!(highest_line_below(&[(1.0, 1.0), (1.0, 2.0)], 1.0), None);
        assert_eq!(highest_line_below(&[(0.0, 0.0), (1.0, 0.0)], 2.0), None);
        let l = highest_line_below(&[(0.0, 0.0), (1.0, f64::NAN), (2.0, 2.0)], 1.0).unwrap();
        assert_eq!(l.at_x, 1.0);
    }
}
