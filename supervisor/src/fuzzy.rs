//! Membership functions and centroid defuzzification shared by MRFC, MRAFC and the selector.
//!
//! Every set is piecewise linear or a Matlab-style polynomial spline (`zmf`, `smf`), evaluated
//! at a point. The thesis does not give the breakpoints of any set (thesis
//! Figs. 7.6–7.11); the values each core uses are this project's choice and are listed in
//! `docs/supervisor.md`.

/// One fuzzy set on the real line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Membership {
    /// Triangle with feet `a`, `c` and peak `b` (`a ≤ b ≤ c`). A foot equal to the peak makes
    /// that side a vertical edge (a shoulder when the universe ends there).
    Triangle {
        /// Left foot.
        a: f64,
        /// Peak.
        b: f64,
        /// Right foot.
        c: f64,
    },
    /// Trapezoid rising from `a` to `b`, 1 from `b` to `c`, falling to `d`.
    Trapezoid {
        /// Left foot.
        a: f64,
        /// Left shoulder.
        b: f64,
        /// Right shoulder.
        c: f64,
        /// Right foot.
        d: f64,
    },
    /// Z-shaped spline: 1 up to `a`, 0 from `b` on, quadratic pieces in between.
    Zmf {
        /// Where it starts to fall.
        a: f64,
        /// Where it reaches 0.
        b: f64,
    },
    /// S-shaped spline, the mirror image of [`Membership::Zmf`]: 0 up to `a`, 1 from `b` on.
    Smf {
        /// Where it starts to rise.
        a: f64,
        /// Where it reaches 1.
        b: f64,
    },
}

impl Membership {
    /// The triangle `tri(a, b, c)`.
    pub const fn tri(a: f64, b: f64, c: f64) -> Self {
        Membership::Triangle { a, b, c }
    }

    /// The trapezoid `trap(a, b, c, d)`.
    pub const fn trap(a: f64, b: f64, c: f64, d: f64) -> Self {
        Membership::Trapezoid { a, b, c, d }
    }

    /// The degree of membership of `x`, in `[0, 1]`.
    pub fn degree(&self, x: f64) -> f64 {
        match *self {
            Membership::Triangle { a, b, c } => {
                if x < a || x > c {
                    0.0
                } else if x <= b {
                    if b > a { (x - a) / (b - a) } else { 1.0 }
                } else if c > b {
                    (c - x) / (c - b)
                } else {
                    1.0
                }
            }
            Membership::Trapezoid { a, b, c, d } => {
                if x < a || x > d {
                    0.0
                } else if x < b {
                    (x - a) / (b - a)
                } else if x <= c {
                    1.0
                } else if d > c {
                    (d - x) / (d - c)
                } else {
                    1.0
                }
            }
            Membership::Zmf { a, b } => 1.0 - s_spline(x, a, b),
            Membership::Smf { a, b } => s_spline(x, a, b),
        }
    }
}

/// Matlab's `smf(x; a, b)`: 0 up to `a`, `2((x−a)/(b−a))²` up to the midpoint,
/// `1 − 2((x−b)/(b−a))²` up to `b`, 1 beyond.
fn s_spline(x: f64, a: f64, b: f64) -> f64 {
    if x <= a {
        0.0
    } else if x >= b {
        1.0
    } else if x <= 0.5 * (a + b) {
        2.0 * ((x - a) / (b - a)).powi(2)
    } else {
        1.0 - 2.0 * ((x - b) / (b - a)).powi(2)
    }
}

/// Intervals of the integration grid on `[−1, 1]` for centroid defuzzification. A multiple of
/// 12 and of 8 puts the breakpoints of every set used here (thirds, sixths, quarters, eighths)
/// on grid points, so the piecewise-linear membership is integrated exactly and the moment to
/// within the trapezoid rule's `O(h²)`.
const CENTROID_INTERVALS: usize = 2400;

/// The centroid on `[−1, 1]` of `x ↦ max_l min(strength[l], sets[l](x))`: max-min composition
/// with max aggregation. `None` when no set fires (the aggregated set has zero area).
pub fn clipped_centroid(sets: &[Membership], strength: &[f64]) -> Option<f64> {
    let fired: Vec<(&Membership, f64)> = sets
        .iter()
        .zip(strength.iter().copied())
        .filter(|&(_, w)| w > 0.0)
        .collect();
    let h = 2.0 / CENTROID_INTERVALS as f64;
    let mut area = 0.0;
    let mut moment = 0.0;
    for i in 0..=CENTROID_INTERVALS {
        let x = -1.0 + i as f64 * h;
        let mu = fired
            .iter()
            .map(|&(set, w)| w.min(set.degree(x)))
            .fold(0.0_f64, f64::max);
        // The trapezoid rule: the two end points weigh half.
        let weight = if i == 0 || i == CENTROID_INTERVALS {
            0.5
        } else {
            1.0
        };
        area += weight * mu;
        moment += weight * mu * x;
    }
    if area > 0.0 {
        Some(moment / area)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangle_trapezoid_and_splines_by_hand() {
        let t = Membership::tri(0.0, 0.1, 0.3);
        assert_eq!(t.degree(-0.01), 0.0);
        assert!((t.degree(0.05) - 0.5).abs() < 1e-12);
        assert!((t.degree(0.2) - 0.5).abs() < 1e-12);
        assert_eq!(t.degree(0.3), 0.0);
        // A shoulder: the foot equal to the peak.
        let s = Membership::tri(2.0 / 3.0, 1.0, 1.0);
        assert_eq!(s.degree(1.0), 1.0);
        let ld = Membership::trap(-1.0, -1.0, -0.75, -0.5);
        assert_eq!(ld.degree(-1.0), 1.0);
        assert!((ld.degree(-0.625) - 0.5).abs() < 1e-12);
        let z = Membership::Zmf { a: -0.1, b: 0.1 };
        assert_eq!(z.degree(-0.2), 1.0);
        assert!((z.degree(0.0) - 0.5).abs() < 1e-12);
        // 1 − 2((−0.05 + 0.1)/0.2)² = 1 − 2/16.
        assert!((z.degree(-0.05) - 0.875).abs() < 1e-12);
        assert_eq!(z.degree(0.1), 0.0);
        let sm = Membership::Smf { a: 0.5, b: 0.7 };
        assert!((sm.degree(0.65) - 0.875).abs() < 1e-12);
        assert_eq!(sm.degree(0.7), 1.0);
    }

    #[test]
    fn centroid_of_a_symmetric_triangle_and_of_nothing() {
        let sets = [
            Membership::tri(-0.5, 0.0, 0.5),
            Membership::tri(0.0, 0.5, 1.0),
        ];
        let c = clipped_centroid(&sets, &[1.0, 0.0]).unwrap();
        assert!(c.abs() < 1e-12);
        assert_eq!(clipped_centroid(&sets, &[0.0, 0.0]), None);
        // The shoulder triangle (2/3, 1, 1) alone: centroid (2/3 + 1 + 1)/3 = 8/9.
        let c = clipped_centroid(&[Membership::tri(2.0 / 3.0, 1.0, 1.0)], &[1.0]).unwrap();
        assert!((c - 8.0 / 9.0).abs() < 1e-5, "{c}");
    }
}
