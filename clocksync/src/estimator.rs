//! From a window of exchanges to a [`ClockMapping`] with an honest quality report.
//!
//! The thesis fits every sample with equal weight. On a real network, and on this virtual
//! machine, a few exchanges are delayed by queueing or by a descheduled process (50–100 ms
//! stalls here); one such sample carries an offset error of half its extra delay and drags a
//! least-squares line far more than a hundred good ones can pull it back. The best NTP and PTP
//! daemons therefore filter by round-trip time before they combine (ntpd's clock filter keeps
//! the minimum-delay sample; chrony weights by delay). We do the same, in three steps:
//!
//! 1. **Round-trip gate.** Keep the fastest `keep_fastest_fraction` of the window (and at least
//!    `min_samples`). The offset error of an exchange is bounded by half its round trip and is
//!    usually a fraction of its *excess* round trip, so the fastest exchanges are the best.
//! 2. **Least squares** of `θ = t_ref − t_local` at the exchange midpoints against local time,
//!    centred (see [`crate::fit`]). Using per-exchange midpoints, with the server's turnaround
//!    `t3 − t2` removed, is the thesis's `t_a + μ̂` with a per-sample instead of a mean `μ`.
//! 3. **Robust outlier rejection** on the residuals: drop points further than
//!    `outlier_threshold` robust standard deviations (1.4826 · MAD) from the median residual,
//!    refit, repeat while anything is dropped (bounded).
//!
//! The quality report separates what the data guarantee from what they suggest:
//! * `uncertainty_ns` is a **bound**, not a statistic: the tighter of two guarantees. (a) Half
//!   the mean round trip of the samples used: each sample's offset is wrong by half its path
//!   asymmetry, which is at most half its round trip (one-way delays are non-negative); the
//!   fitted line passes through the centroid of the samples, where its value is the *mean* of
//!   their offsets, so its error at the anchor is at most the mean of those halves, whatever
//!   the jitter and whatever the asymmetry. (NTP's "root delay / 2" is the same idea.) (b) The
//!   interval `[−V, U]` of the minimum-delay envelopes ([`crate::envelope`]), which must contain
//!   the true offset; the estimate's distance to its far end. Both assume only correct stamps
//!   and an offset linear over the window. This is the number [`Quality::meets_requirement`]
//!   compares with the configured requirement, so a clock that cannot guarantee it says so.
//! * `statistical_uncertainty_ns`: two standard errors of the fitted offset at the anchor, from
//!   the residual scatter: how repeatable the estimate is if the paths are symmetric on
//!   average. Usually far smaller than the bound, and blind to a constant asymmetry.
//! * `asymmetry_bound_ns`: half the smallest round trip used: the largest *constant* path
//!   asymmetry consistent with the data (it bounds the fastest sample's error).
//! * `rate_bound`: a **bound** on the error of the fitted rate, under the same assumptions as
//!   `uncertainty_ns`. Each sample's true offset lies within half its round trip of its
//!   measured one, so the true offset's slope between two samples is within
//!   `(r_i + r_j) / 2 / (x_j − x_i)` of their chord; the fitted rate's distance to a chord plus
//!   that margin bounds its error, and the tightest pair is kept. With it the offset bound
//!   holds away from the anchor: [`Estimate::uncertainty_at`] is `uncertainty_ns + |t −
//!   anchor| · rate_bound`. `rate_uncertainty` (2σ) is no bound: on loopback a 2 s window
//!   of 1-3 µs exchanges fitted a rate 0.28 ppm off with a 2σ of 0.06 ppm, 22 s before the end
//!   of a run whose true offset was then 6.2 µs from the mapping's.

use ncs_protocol::time::{ClockMapping, LocalTime, RefTime, TimeDelta};
use serde::{Deserialize, Serialize};

use crate::envelope::{EnvelopeLine, highest_line_below};
use crate::fit::{FitError, OffsetLine};
use crate::sample::Sample;

/// Tunables of the estimator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Fraction of the window, fastest round trips first, that enters the fit (0 < f ≤ 1).
    #[serde(default = "default_keep_fastest_fraction")]
    pub keep_fastest_fraction: f64,
    /// Residuals further than this many robust standard deviations from the median are dropped.
    #[serde(default = "default_outlier_threshold")]
    pub outlier_threshold: f64,
    /// Fewest samples a fit may use; below this the estimate fails instead of guessing.
    #[serde(default = "default_min_samples")]
    pub min_samples: usize,
    /// The guaranteed error bound the caller needs (ns); reported as met or not.
    #[serde(default = "default_required_uncertainty_ns")]
    pub required_uncertainty_ns: f64,
    /// How the offset and rate are computed from the cleaned samples.
    #[serde(default)]
    pub method: Method,
}

/// The estimator proper.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The thesis's least-squares line through the round-trip-gated, outlier-cleaned samples.
    #[default]
    LeastSquares,
    /// The offset from minimum-delay envelopes per direction ([`crate::envelope`]) through
    /// all samples but the outliers (no round-trip gate: a direction's fastest exchange may
    /// have a slow partner); the rate from the least-squares line, as above. Converges as 1/N
    /// instead of 1/√N when the delay density has a floor (uniform jitter, say); assumes
    /// equal *minimum* one-way delays, and trusts the fastest samples.
    MinimumDelay,
}

fn default_keep_fastest_fraction() -> f64 {
    0.5
}
fn default_outlier_threshold() -> f64 {
    3.5
}
fn default_min_samples() -> usize {
    5
}
fn default_required_uncertainty_ns() -> f64 {
    5_000.0
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            keep_fastest_fraction: default_keep_fastest_fraction(),
            outlier_threshold: default_outlier_threshold(),
            min_samples: default_min_samples(),
            required_uncertainty_ns: default_required_uncertainty_ns(),
            method: Method::default(),
        }
    }
}

/// Why no estimate could be made.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EstimateError {
    /// Not enough valid exchanges in the window.
    #[error("{available} samples available, at least {required} needed")]
    TooFewSamples {
        /// Samples in the window.
        available: usize,
        /// `min_samples` (at least 3, so that a scatter can be measured).
        required: usize,
    },
    /// The configuration makes no sense (e.g. a keep fraction outside (0, 1]).
    #[error("invalid estimator configuration: {0}")]
    InvalidConfig(&'static str),
    /// The line fit failed.
    #[error("fit failed: {0}")]
    Fit(#[from] FitError),
    /// The new estimate puts reference time further from the estimate in force than the two
    /// estimates' own error bounds allow, by more than the client's consistency factor: one
    /// of them is wrong, and the new one (from a single window of replies, possibly forged)
    /// is refused. Reported by the client, never by [`estimate`].
    #[error(
        "the new estimate differs from the one in force by {disagreement_ns:.0} ns, more than {allowed_ns:.0} ns ({factor} times both error bounds): kept the one in force (forged clock replies?)"
    )]
    Inconsistent {
        /// `|t_new − t_in_force|` at the instant of the new estimate.
        disagreement_ns: f64,
        /// `factor × (bound_new + bound_in_force)` there.
        allowed_ns: f64,
        /// The client's `consistency-factor`.
        factor: f64,
    },
}

/// How good an estimate is. All times in nanoseconds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Quality {
    /// Bound on the offset error at the anchor (module docs: the tighter of half the mean
    /// round trip used and the envelope interval).
    pub uncertainty_ns: f64,
    /// Two standard errors of the fitted offset at the anchor, from the residual scatter.
    pub statistical_uncertainty_ns: f64,
    /// Two standard errors of the rate `m` (dimensionless; ×10⁶ for ppm).
    pub rate_uncertainty: f64,
    /// Half the smallest round trip used: the bound on an undetectable path asymmetry.
    pub asymmetry_bound_ns: f64,
    /// Bound on the error of the rate (dimensionless; module docs): the offset bound grows by
    /// this much per nanosecond away from the anchor. Infinite without two distinct instants.
    pub rate_bound: f64,
    /// RMS of the residuals of the final fit.
    pub residual_rms_ns: f64,
    /// Samples in the final fit.
    pub samples_used: usize,
    /// Samples dropped by the round-trip gate.
    pub rejected_by_round_trip: usize,
    /// Samples dropped as residual outliers.
    pub rejected_as_outliers: usize,
    /// Smallest round trip in the window.
    pub rtt_min_ns: i64,
    /// Median round trip in the window.
    pub rtt_median_ns: i64,
    /// The round trip above which samples were gated out.
    pub rtt_gate_ns: i64,
    /// Local time spanned by the samples used.
    pub window_ns: i64,
    /// Whether `uncertainty_ns` is within the configured requirement.
    pub meets_requirement: bool,
}

impl Quality {
    /// All samples that were dropped, for whatever reason.
    pub fn samples_rejected(&self) -> usize {
        self.rejected_by_round_trip + self.rejected_as_outliers
    }
}

/// The result: the mapping (anchored at the centroid of the samples used, where its
/// uncertainty is smallest) and its quality.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Estimate {
    /// `t_ref = anchor_ref + (1 + rate_error)(t_local − anchor_local)`.
    pub mapping: ClockMapping,
    /// How much to trust it.
    pub quality: Quality,
}

impl Estimate {
    /// Bound on the error of the mapped time at `local` (ns): the bound at the anchor plus
    /// the rate bound times the distance from it (module docs). It is what the estimate still
    /// guarantees when it is old, as a periodic resync's is between estimates.
    pub fn uncertainty_at(&self, local: LocalTime) -> f64 {
        let dt = (local - self.mapping.anchor_local).as_nanos() as f64;
        self.quality.uncertainty_ns + dt.abs() * self.quality.rate_bound
    }

    /// Statistical uncertainty (2σ, ns) of the mapped time at `local`: grows with the distance
    /// from the anchor because the rate is uncertain too (so the 1 µs accuracy claimed in
    /// thesis §2.2.2 cannot hold for long extrapolations).
    pub fn statistical_uncertainty_at(&self, local: LocalTime) -> f64 {
        let dt = (local - self.mapping.anchor_local).as_nanos() as f64;
        self.quality
            .statistical_uncertainty_ns
            .hypot(dt * self.quality.rate_uncertainty)
    }
}

/// Estimate the mapping from a window of samples.
pub fn estimate(samples: &[Sample], config: &EstimatorConfig) -> Result<Estimate, EstimateError> {
    if !(config.keep_fastest_fraction > 0.0 && config.keep_fastest_fraction <= 1.0) {
        return Err(EstimateError::InvalidConfig(
            "keep-fastest-fraction must be in (0, 1]",
        ));
    }
    if config.outlier_threshold.is_nan() || config.outlier_threshold <= 0.0 {
        return Err(EstimateError::InvalidConfig(
            "outlier-threshold must be positive",
        ));
    }
    let required = config.min_samples.max(3);
    if samples.len() < required {
        return Err(EstimateError::TooFewSamples {
            available: samples.len(),
            required,
        });
    }

    // 1. Round-trip gate.
    let mut rtts: Vec<i64> = samples.iter().map(|s| s.round_trip().as_nanos()).collect();
    rtts.sort_unstable();
    let rtt_min = rtts[0];
    let rtt_median = rtts[(rtts.len() - 1) / 2];
    let keep = ((samples.len() as f64 * config.keep_fastest_fraction).ceil() as usize)
        .clamp(required, samples.len());
    let rtt_gate = rtts[keep - 1];
    let gated: Vec<&Sample> = samples
        .iter()
        .filter(|s| s.round_trip().as_nanos() <= rtt_gate)
        .collect();
    let rejected_by_round_trip = samples.len() - gated.len();

    // 2. + 3. Fit, reject outliers, refit. Coordinates relative to a time base (the first
    // sample's local midpoint) so that every f64 is small and exact.
    let base = gated[0].t1.as_nanos();
    let mut points: Vec<(f64, f64, i64, Sample)> = gated
        .iter()
        .map(|s| {
            let x = s.local_midpoint_ns() - base as f64;
            (x, s.offset_ns(), s.round_trip().as_nanos(), **s)
        })
        .collect();
    let mut line = OffsetLine::fit(points.iter().map(|p| (p.0, p.1)))?;
    let mut rejected_as_outliers = 0;
    let mut outliers: Vec<Sample> = Vec::new();
    const MAX_REJECTION_ROUNDS: usize = 4;
    for _ in 0..MAX_REJECTION_ROUNDS {
        let residuals: Vec<f64> = points.iter().map(|p| line.residual(p.0, p.1)).collect();
        let centre = median(&residuals);
        let deviations: Vec<f64> = residuals.iter().map(|r| (r - centre).abs()).collect();
        // 1.4826 · MAD estimates σ for Gaussian noise. Floor it at 1 ns: with exact data the
        // MAD is zero and only genuine nanosecond-level deviations should count.
        let robust_sigma = (1.4826 * median(&deviations)).max(1.0);
        let limit = config.outlier_threshold * robust_sigma;
        let kept: Vec<(f64, f64, i64, Sample)> = points
            .iter()
            .zip(&deviations)
            .filter(|(_, d)| **d <= limit)
            .map(|(p, _)| *p)
            .collect();
        if kept.len() == points.len() || kept.len() < required {
            break;
        }
        rejected_as_outliers += points.len() - kept.len();
        outliers.extend(
            points
                .iter()
                .zip(&deviations)
                .filter(|(_, d)| **d > limit)
                .map(|(p, _)| p.3),
        );
        points = kept;
        line = OffsetLine::fit(points.iter().map(|p| (p.0, p.1)))?;
    }

    let n = line.n as f64;
    let sigma = line.residual_sigma();
    let statistical_uncertainty_ns = 2.0 * sigma / n.sqrt();
    let uncertainty_ns = points.iter().map(|p| p.2 as f64).sum::<f64>() / n / 2.0;
    let rate_uncertainty = 2.0 * sigma / line.sxx.sqrt();
    let rtt_min_used = points.iter().map(|p| p.2).min().unwrap_or(rtt_min);
    let (x_lo, x_hi) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.0), hi.max(p.0))
        });

    // Anchor at the centroid, rounded to a whole nanosecond (the offset moves along the line).
    let anchor_x = line.x_mean.round();
    let anchor_local = LocalTime::from_nanos(base.saturating_add(anchor_x as i64));
    // The envelopes see every sample but the outliers: the gate would hide a direction's
    // fastest exchange whenever its partner direction was slow.
    let envelope_samples: Vec<Sample> = samples
        .iter()
        .filter(|s| !outliers.contains(s))
        .copied()
        .collect();
    let envelopes = Envelopes::at(&envelope_samples, base, anchor_x);
    // The rate always comes from the line: a hull edge's slope rests on two samples only.
    let rate_error = line.slope;
    let rate_bound = rate_error_bound(&envelope_samples, base, rate_error);
    let anchor_offset = match (config.method, envelopes) {
        (Method::MinimumDelay, Some(e)) => e.offset(),
        _ => line.offset_at(anchor_x),
    };
    // Either estimate lies inside the rigorous interval [−V, U]; its distance to the far end
    // bounds its error, and may be tighter than half the mean round trip.
    let uncertainty_ns = match envelopes {
        Some(e) => uncertainty_ns.min(e.error_bound(anchor_offset)),
        None => uncertainty_ns,
    };
    let anchor_ref = RefTime::from_nanos(anchor_local.as_nanos())
        + TimeDelta::from_nanos(anchor_offset.round() as i64);
    let mapping = ClockMapping {
        anchor_local,
        anchor_ref,
        rate_error,
    };
    let quality = Quality {
        uncertainty_ns,
        statistical_uncertainty_ns,
        rate_uncertainty,
        asymmetry_bound_ns: rtt_min_used as f64 / 2.0,
        rate_bound,
        residual_rms_ns: (line.residual_sum_squares / n).sqrt(),
        samples_used: line.n,
        rejected_by_round_trip,
        rejected_as_outliers,
        rtt_min_ns: rtt_min,
        rtt_median_ns: rtt_median,
        rtt_gate_ns: rtt_gate,
        window_ns: (x_hi - x_lo).round() as i64,
        meets_requirement: uncertainty_ns <= config.required_uncertainty_ns,
    };
    Ok(Estimate { mapping, quality })
}

/// The two minimum-delay envelopes at the anchor (see [`crate::envelope`]).
#[derive(Debug, Clone, Copy)]
struct Envelopes {
    /// Highest line below `(t1, t2 − t1)`: `θ + min d_up`.
    up: EnvelopeLine,
    /// Highest line below `(t4, t4 − t3)`: `min d_down − θ`.
    down: EnvelopeLine,
}

impl Envelopes {
    fn at(samples: &[Sample], base: i64, x: f64) -> Option<Envelopes> {
        // The request's delay is measured from t1, the reply's up to t4: evaluating each
        // direction at its own client stamp keeps the error at rate × minimum delay.
        let up: Vec<(f64, f64)> = samples
            .iter()
            .map(|s| {
                (
                    (s.t1.as_nanos() - base) as f64,
                    (i128::from(s.t2.as_nanos()) - i128::from(s.t1.as_nanos())) as f64,
                )
            })
            .collect();
        let down: Vec<(f64, f64)> = samples
            .iter()
            .map(|s| {
                (
                    (s.t4.as_nanos() - base) as f64,
                    (i128::from(s.t4.as_nanos()) - i128::from(s.t3.as_nanos())) as f64,
                )
            })
            .collect();
        Some(Envelopes {
            up: highest_line_below(&up, x)?,
            down: highest_line_below(&down, x)?,
        })
    }

    /// `θ(X) = (U − V) / 2`.
    fn offset(&self) -> f64 {
        (self.up.at_x - self.down.at_x) / 2.0
    }

    /// Largest error of `estimate` consistent with `θ(X) ∈ [−V, U]`.
    fn error_bound(&self, estimate: f64) -> f64 {
        (self.up.at_x - estimate)
            .max(estimate + self.down.at_x)
            .max(0.0)
    }
}

/// The bound on the error of the fitted rate `slope` (module docs, `rate_bound`): over pairs
/// of samples, the distance of `slope` to the pair's chord of measured offsets plus the slope
/// margin their round trips allow, minimised. Every pair gives a valid bound, so which pairs
/// are tried only decides how tight it is: all of them for small windows, else the fastest
/// [`RATE_BOUND_CANDIDATES`] of the first third and of the last third of the window (long
/// baselines and short round trips make the tight pairs), so that a window of 100 000
/// samples costs `O(n log n)`, not `O(n²)`.
fn rate_error_bound(samples: &[Sample], base: i64, slope: f64) -> f64 {
    let mut points: Vec<(f64, f64, f64)> = samples
        .iter()
        .map(|s| {
            (
                s.local_midpoint_ns() - base as f64,
                s.offset_ns(),
                s.round_trip().as_nanos() as f64,
            )
        })
        .collect();
    if points.len() > 4 * RATE_BOUND_CANDIDATES {
        points.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let third = points.len() / 3;
        let fastest = |part: &[(f64, f64, f64)]| {
            let mut part = part.to_vec();
            part.sort_unstable_by(|a, b| a.2.total_cmp(&b.2));
            part.truncate(RATE_BOUND_CANDIDATES);
            part
        };
        let mut candidates = fastest(&points[..third]);
        candidates.extend(fastest(&points[points.len() - third..]));
        points = candidates;
    }
    let mut best = f64::INFINITY;
    for (i, a) in points.iter().enumerate() {
        for b in &points[i + 1..] {
            let dx = (b.0 - a.0).abs();
            if dx < 1.0 {
                continue;
            }
            let chord = (b.1 - a.1) / (b.0 - a.0);
            best = best.min((slope - chord).abs() + (a.2 + b.2) / 2.0 / dx);
        }
    }
    best
}

/// Samples taken from each end of a large window for [`rate_error_bound`].
const RATE_BOUND_CANDIDATES: usize = 32;

/// Median of a non-empty slice (the mean of the two middle values for even lengths).
fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_unstable_by(f64::total_cmp);
    let n = sorted.len();
    if n == 0 {
        return 0.0;
    }
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t1: i64, t2: i64, t3: i64, t4: i64) -> Sample {
        Sample::new(
            LocalTime::from_nanos(t1),
            RefTime::from_nanos(t2),
            RefTime::from_nanos(t3),
            LocalTime::from_nanos(t4),
        )
        .unwrap()
    }

    /// CS1 through the full estimator (t2 = t3 = t_b): same line as the thesis's formula.
    #[test]
    fn cs1_through_the_estimator() {
        let t_b = [6_002_020, 7_002_040, 8_002_060, 9_002_080, 10_002_100];
        let samples: Vec<Sample> = (0..5)
            .map(|i| {
                let a = 1_000_000 * (i as i64 + 1);
                sample(a, t_b[i], t_b[i], a + 4000)
            })
            .collect();
        let config = EstimatorConfig {
            keep_fastest_fraction: 1.0,
            ..EstimatorConfig::default()
        };
        let e = estimate(&samples, &config).unwrap();
        assert!((e.mapping.rate() - 1.00002).abs() < 1e-13);
        assert_eq!(e.quality.samples_used, 5);
        assert_eq!(e.quality.samples_rejected(), 0);
        // c = 4999999.96 at local 0: the mapping anchored at 3e6 + 2000 must reproduce it.
        let c = e.mapping.anchor_ref.as_nanos() as f64
            - e.mapping.rate() * e.mapping.anchor_local.as_nanos() as f64;
        assert!((c - 4_999_999.96).abs() < 0.5, "c = {c}");
        assert_eq!(e.quality.rtt_min_ns, 4000);
        assert_eq!(e.quality.asymmetry_bound_ns, 2000.0);
        assert!(e.quality.meets_requirement);
    }

    /// A stalled exchange is gated by its round trip; a fast but wrong one (e.g. a server
    /// stamp glitch) is caught by the residual test.
    #[test]
    fn gate_and_outlier_rejection() {
        let mut samples = Vec::new();
        for i in 0..40i64 {
            let t1 = i * 10_000_000;
            // True offset 1000 ns, symmetric 100 µs paths, ±20 ns deterministic wiggle.
            let wiggle = (i % 3 - 1) * 20;
            let t2 = t1 + 1000 + 100_000 + wiggle;
            samples.push(sample(t1, t2, t2 + 5_000, t1 + 205_000));
        }
        // Stall on the way up: 60 ms late, offset error 30 ms.
        samples[7] = sample(70_000_000, 130_101_000, 130_106_000, 130_206_000);
        // Glitch: normal round trip, but the server stamp is 50 µs off.
        samples[20] = sample(200_000_000, 200_151_000, 200_156_000, 200_205_000);
        let e = estimate(&samples, &EstimatorConfig::default()).unwrap();
        let offset = e.mapping.offset_at(e.mapping.anchor_local).as_nanos();
        assert!((offset - 1000).abs() <= 20, "offset {offset}");
        assert!(e.mapping.rate_error.abs() < 1e-8);
        assert!(e.quality.rejected_by_round_trip >= 1);
        assert_eq!(e.quality.rejected_as_outliers, 1);
        assert_eq!(e.quality.samples_used + e.quality.samples_rejected(), 40);
        assert_eq!(e.quality.rtt_min_ns, 200_000);
    }

    /// Unequal jitter, equal floors: every request takes 100 µs or more, every reply too, but
    /// the requests are slower on average. Least squares inherits half the mean asymmetry; the
    /// envelopes find the floors.
    #[test]
    fn minimum_delay_finds_the_floors() {
        let offset = 7_000;
        let samples: Vec<Sample> = (0..40i64)
            .map(|i| {
                let t1 = i * 10_000_000;
                let up = 100_000 + (i % 4) * 30_000;
                let down = 100_000 + (i % 5 == 0) as i64 * 20_000;
                let t2 = t1 + offset + up;
                let t3 = t2 + 5_000;
                sample(t1, t2, t3, t3 - offset + down)
            })
            .collect();
        let config = |method| EstimatorConfig {
            keep_fastest_fraction: 1.0,
            method,
            ..EstimatorConfig::default()
        };
        let at_anchor = |e: &Estimate| e.mapping.offset_at(e.mapping.anchor_local).as_nanos();
        let ls = estimate(&samples, &config(Method::LeastSquares)).unwrap();
        let md = estimate(&samples, &config(Method::MinimumDelay)).unwrap();
        assert!(
            (at_anchor(&ls) - offset).abs() > 10_000,
            "{}",
            at_anchor(&ls)
        );
        assert_eq!(at_anchor(&md), offset);
        // Both within the bound, which the envelopes tighten to the floors: θ ∈ [−V, U].
        for e in [&ls, &md] {
            assert!((at_anchor(e) - offset).abs() as f64 <= e.quality.uncertainty_ns);
        }
        assert_eq!(md.quality.uncertainty_ns, 100_000.0);
    }

    #[test]
    fn unmet_requirement_is_flagged() {
        // ±50 µs alternating scatter: 2σ/√n is far above a 1 ns requirement.
        let samples: Vec<Sample> = (0..20i64)
            .map(|i| {
                let t1 = i * 10_000_000;
                let t2 = t1 + 100_000 + if i % 2 == 0 { 50_000 } else { -50_000 };
                sample(t1, t2, t2, t1 + 200_000)
            })
            .collect();
        let config = EstimatorConfig {
            required_uncertainty_ns: 1.0,
            keep_fastest_fraction: 1.0,
            ..EstimatorConfig::default()
        };
        let e = estimate(&samples, &config).unwrap();
        assert!(!e.quality.meets_requirement);
        assert!(e.quality.statistical_uncertainty_ns > 10_000.0);
        // Half the 200 µs round trip would allow 100 µs; the envelopes do better: no request
        // took less than 50 µs and no reply less than 50 µs, so θ ∈ [−50, 50] µs.
        assert_eq!(e.quality.uncertainty_ns, 50_000.0);
    }

    #[test]
    fn bad_configs_and_too_few_samples() {
        let s = sample(0, 10, 10, 20);
        let few = vec![s; 2];
        assert!(matches!(
            estimate(&few, &EstimatorConfig::default()),
            Err(EstimateError::TooFewSamples { available: 2, .. })
        ));
        let bad = EstimatorConfig {
            keep_fastest_fraction: 0.0,
            ..EstimatorConfig::default()
        };
        assert!(matches!(
            estimate(&vec![s; 10], &bad),
            Err(EstimateError::InvalidConfig(_))
        ));
        let nan = EstimatorConfig {
            outlier_threshold: f64::NAN,
            ..EstimatorConfig::default()
        };
        assert!(matches!(
            estimate(&vec![s; 10], &nan),
            Err(EstimateError::InvalidConfig(_))
        ));
        // Ten identical exchanges: no spread in time, no rate.
        assert!(matches!(
            estimate(&vec![s; 10], &EstimatorConfig::default()),
            Err(EstimateError::Fit(FitError::NoSpread))
        ));
    }

    /// The rate bound and the offset bound away from the anchor hold on every one of many
    /// random windows with asymmetric, jittery paths and a real rate error, where the 2σ rate
    /// uncertainty does not; and the bound is not vacuous: within a few times the round trip
    /// over the window.
    #[test]
    fn rate_bound_and_extrapolated_bound_hold_where_two_sigma_does_not() {
        use rand::{Rng, SeedableRng};
        let config = EstimatorConfig {
            keep_fastest_fraction: 1.0,
            ..EstimatorConfig::default()
        };
        let (mut beyond_two_sigma, trials) = (0, 300);
        for seed in 0..trials {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let rate = rng.random_range(-50e-6..50e-6);
            let offset0 = rng.random_range(-1e9..1e9);
            let truth = |local: f64| offset0 + rate * local; // reference − local
            let samples: Vec<Sample> = (0..40)
                .map(|i| {
                    let t1 = 1_000_000_000.0 + i as f64 * 20e6 + rng.random_range(0.0..1e6);
                    let up = 800.0 + rng.random_range(0.0..2000.0_f64).powi(2) / 2000.0;
                    let down = 500.0 + rng.random_range(0.0..2000.0_f64).powi(2) / 2000.0;
                    // The server turns round in 10 µs (reference time; its rate is 1 + 50 ppm
                    // at most, so the local span differs by well under a nanosecond).
                    let t2 = t1 + up + truth(t1 + up);
                    let t4 = t1 + up + 10_000.0 + down;
                    sample(
                        t1.round() as i64,
                        t2.round() as i64,
                        (t2 + 10_000.0).round() as i64,
                        t4.round() as i64,
                    )
                })
                .collect();
            let e = estimate(&samples, &config).unwrap();
            let rate_error = (e.mapping.rate_error - rate).abs();
            assert!(
                rate_error <= e.quality.rate_bound,
                "seed {seed}: rate off by {rate_error:e}, bound {:e}",
                e.quality.rate_bound
            );
            beyond_two_sigma += usize::from(rate_error > e.quality.rate_uncertainty);
            // Up to a minute past the window: the mapping's error stays inside the bound.
            for later_s in [0.0, 1.0, 10.0, 60.0] {
                let local = LocalTime::from_nanos(1_800_000_000 + (later_s * 1e9) as i64);
                let mapped = e.mapping.to_ref(local).as_nanos() as f64;
                let true_ref = local.as_nanos() as f64 + truth(local.as_nanos() as f64);
                let error = (mapped - true_ref).abs();
                let bound = e.uncertainty_at(local);
                assert!(
                    error <= bound + 1.0,
                    "seed {seed}, +{later_s} s: {error} > {bound}"
                );
            }
            // Not vacuous: a 0.8 s window of ~2 µs round trips bounds the rate to a few ppm.
            assert!(
                e.quality.rate_bound < 10e-6,
                "seed {seed}: {:e}",
                e.quality.rate_bound
            );
        }
        // The 2σ figure is a statistic: some windows fall outside it (about 5 % for white
        // noise; the skewed delays here make it more).
        assert!(beyond_two_sigma > 0, "{beyond_two_sigma} of {trials}");
    }

    /// A large window takes the candidate path: still a bound, close to the all-pairs one.
    #[test]
    fn rate_bound_of_a_large_window_is_still_a_bound() {
        let rate = 20e-6;
        let samples: Vec<Sample> = (0..5000i64)
            .map(|i| {
                let t1 = i * 1_000_000;
                let up = 1000 + (i * 7919) % 3000;
                let down = 700 + (i * 104_729) % 2500;
                let t2 = t1 + up + (rate * (t1 + up) as f64).round() as i64;
                sample(t1, t2, t2 + 10_000, t1 + up + 10_000 + down)
            })
            .collect();
        let slope = rate + 1e-7;
        let large = rate_error_bound(&samples, 0, slope);
        assert!((slope - rate).abs() <= large, "{large:e}");
        let small = rate_error_bound(&samples[..100], 0, slope);
        // Five seconds of baseline against a tenth of a second: far tighter, not vacuous.
        assert!(
            large < small / 10.0 && large < 1e-6,
            "{large:e} vs {small:e}"
        );
    }

    #[test]
    fn median_of_even_and_odd() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
