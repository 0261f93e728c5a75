//! Jitter: netem's distributions sampled directly, with a real AR(1) correlation.
//!
//! netem approximates its distributions by 4096-entry inverse-CDF tables of `s16` values scaled
//! by 8192, built by iproute2 (`netem/normal.c`, `pareto.c`, `paretonormal.c`); the delay is
//! `mu + sigma * table[u] / 8192`. We compute the same standardised variables `X` exactly from
//! one uniform `u` (no table quantisation, no clipping of the tails at ±4 that the `s16` table
//! imposes), so `jitter` keeps netem's meaning:
//!
//! | distribution | `X` | mean | std of `X` |
//! |---|---|---|---|
//! | uniform | `2u - 1` | 0 | `1/√3` |
//! | normal | `Φ⁻¹(u)` | 0 | 1 |
//! | pareto | `((1-u)^(-1/3) - 1.5) · 4/3` (α = 3) | 0 | `2/√3` |
//! | paretonormal | `0.25 Φ⁻¹(u) + 0.75 · pareto(u)` (same `u`) | 0 | ≈ 1.06 |
//! | laplace | Laplace with `b = 1/√2` | 0 | 1 |
//!
//! Correlation: netem mixes the *uniforms* (`u' = (1-ρ) u + ρ u_prev`) before the table lookup,
//! which shrinks the variance and bends the distribution; it is documented as broken. We run an
//! AR(1) on the standardised jitter instead, `x' = ρ x + √(1-ρ²) e` with fresh `e ~ X`, so the
//! lag-one autocorrelation is `ρ` and the stationary mean and variance are those of `X`. (The
//! marginal *shape* of a correlated non-normal jitter drifts toward normal, as any AR(1) sum of
//! innovations does; mean and variance are exact.)

use crate::profile::Distribution;
use crate::rng::{StageRng, open_unit};

/// The inverse of the standard normal CDF (Acklam's rational approximation, relative error
/// below 1.2e-9 over (0, 1)).
pub fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p <= 0.0 {
        f64::NEG_INFINITY
    } else if p >= 1.0 {
        f64::INFINITY
    } else if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p <= 1.0 - P_LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    }
}

/// netem's standardised pareto at quantile `u`.
fn pareto_quantile(u: f64) -> f64 {
    ((1.0 - u).powf(-1.0 / 3.0) - 1.5) * (4.0 / 3.0)
}

/// The standardised variable `X` of `distribution` at quantile `u ∈ (0, 1)`.
pub fn standard_quantile(distribution: Distribution, u: f64) -> f64 {
    match distribution {
        Distribution::Uniform => 2.0 * u - 1.0,
        Distribution::Normal => inverse_normal_cdf(u),
        Distribution::Pareto => pareto_quantile(u),
        Distribution::Paretonormal => 0.25 * inverse_normal_cdf(u) + 0.75 * pareto_quantile(u),
        Distribution::Laplace => {
            let v = u - 0.5;
            -v.signum() * core::f64::consts::FRAC_1_SQRT_2 * (1.0 - 2.0 * v.abs()).ln()
        }
    }
}

/// A jitter source: `scale * X`, optionally AR(1)-correlated.
#[derive(Debug, Clone)]
pub(crate) struct Jitter {
    distribution: Distribution,
    scale_ns: f64,
    rho: f64,
    innovation_gain: f64,
    state: Option<f64>,
    rng: StageRng,
}

impl Jitter {
    pub(crate) fn new(distribution: Distribution, scale_ns: f64, rho: f64, rng: StageRng) -> Self {
        Jitter {
            distribution,
            scale_ns,
            rho,
            innovation_gain: (1.0 - rho * rho).max(0.0).sqrt(),
            state: None,
            rng,
        }
    }

    /// The next jitter in nanoseconds (zero mean).
    pub(crate) fn next_ns(&mut self) -> f64 {
        let e = standard_quantile(self.distribution, open_unit(&mut self.rng));
        let x = match self.state {
            // The first value is drawn from the stationary distribution itself.
            None => e,
            Some(previous) => self.rho * previous + self.innovation_gain * e,
        };
        if self.rho != 0.0 {
            self.state = Some(x);
        }
        x * self.scale_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};

    #[test]
    fn inverse_normal_matches_known_quantiles() {
        assert!((inverse_normal_cdf(0.5)).abs() < 1e-12);
        assert!((inverse_normal_cdf(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!((inverse_normal_cdf(0.001) + 3.090_232_306).abs() < 1e-8);
        assert!((inverse_normal_cdf(0.841_344_746) - 1.0).abs() < 1e-7);
    }

    fn moments(d: Distribution, rho: f64) -> (f64, f64, f64) {
        let mut j = Jitter::new(d, 1.0, rho, stream(3, 0, Stream::Delay));
        let xs: Vec<f64> = (0..400_000).map(|_| j.next_ns()).collect();
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let lag1 = xs
            .windows(2)
            .map(|w| (w[0] - mean) * (w[1] - mean))
            .sum::<f64>()
            / (n - 1.0)
            / var;
        (mean, var.sqrt(), lag1)
    }

    #[test]
    fn standardised_moments_are_netems() {
        let cases = [
            (Distribution::Uniform, 1.0 / 3f64.sqrt()),
            (Distribution::Normal, 1.0),
            (Distribution::Laplace, 1.0),
            (Distribution::Pareto, 2.0 / 3f64.sqrt()),
        ];
        for (d, std) in cases {
            let (m, s, _) = moments(d, 0.0);
            assert!(m.abs() < 0.01, "{d:?} mean {m}");
            // Pareto(3) has a heavy tail: its sample std converges slowly.
            let tol = if d == Distribution::Pareto {
                0.05
            } else {
                0.01
            };
            assert!((s / std - 1.0).abs() < tol, "{d:?} std {s} vs {std}");
        }
    }

    #[test]
    fn ar1_correlation_is_rho_and_keeps_the_variance() {
        for rho in [0.5, 0.9] {
            let (m, s, lag1) = moments(Distribution::Normal, rho);
            assert!(m.abs() < 0.05, "mean {m}");
            assert!((s - 1.0).abs() < 0.03, "rho {rho}: std {s}");
            assert!((lag1 - rho).abs() < 0.01, "rho {rho}: lag-1 {lag1}");
        }
    }
}
