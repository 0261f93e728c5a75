//! The probe's report: JSON for scripts, a few lines for people.
//!
//! Sign conventions (also in `--help` and `docs/clocksync.md`): the mapping is
//! `t_ref = anchor_ref + rate · (t_local − at_local)`; `offset_ns = t_ref − t_local` at
//! `at_local_ns`, positive when the reference (server) clock is ahead of the local one;
//! `rate > 1` when the reference clock runs faster than the local one.

use serde::Serialize;

use clocksync::client::ClientCounters;

use crate::probe::{ProbeOutcome, offset_at_anchor};

/// One probe's result.
#[derive(Debug, Serialize)]
pub struct ProbeReport {
    /// `m = d t_ref / d t_local`.
    pub rate: f64,
    /// `(m − 1) · 10⁶`.
    pub rate_error_ppm: f64,
    /// `t_ref − t_local` at `at_local_ns` (ns).
    pub offset_ns: i64,
    /// The local instant the offset refers to: the centroid of the samples used.
    pub at_local_ns: i64,
    /// Guaranteed bound on the error of `offset_ns` (see `docs/clocksync.md`, "Quality").
    pub uncertainty_ns: f64,
    /// Statistical uncertainty of `offset_ns` (2σ, from the residual scatter; blind to a
    /// constant path asymmetry).
    pub statistical_uncertainty_ns: f64,
    /// Statistical uncertainty of the rate (2σ), ppm.
    pub rate_uncertainty_ppm: f64,
    /// Guaranteed bound on the rate's error, ppm (the offset bound grows by this much per
    /// second away from `at_local_ns`; `docs/clocksync.md`, "Quality").
    pub rate_bound_ppm: f64,
    /// Half the smallest round trip used: bound on an undetectable path asymmetry.
    pub asymmetry_bound_ns: f64,
    /// Whether `uncertainty_ns` is within `required_uncertainty_ns`.
    pub meets_required_uncertainty: bool,
    /// The requirement.
    pub required_uncertainty_ns: f64,
    /// RMS of the fit residuals.
    pub residual_rms_ns: f64,
    /// Smallest round trip (network time, server turnaround removed).
    pub rtt_min_ns: i64,
    /// Median round trip.
    pub rtt_median_ns: i64,
    /// Samples in the final fit.
    pub samples_used: usize,
    /// Samples dropped by the round-trip gate or as outliers.
    pub samples_rejected: usize,
    /// Of which by the round-trip gate.
    pub rejected_by_round_trip: usize,
    /// Of which as residual outliers.
    pub rejected_as_outliers: usize,
    /// Local time spanned by the samples used.
    pub window_ns: i64,
    /// `"kernel"` if every accepted reply carried a kernel receive stamp, else `"user"`.
    pub rx_timestamps: &'static str,
    /// Accepted replies with kernel receive stamps.
    pub rx_kernel_stamps: u64,
    /// Accepted replies with user-space receive stamps.
    pub rx_user_stamps: u64,
    /// The client core's counters (requests, replies, drops by cause).
    pub counters: ClientCounters,
    /// Datagrams refused by the protocol codec.
    pub decode_errors: u64,
    /// With `--sim-*`: the true rate.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub true_rate: Option<f64>,
    /// With `--sim-*`: the true offset at `at_local_ns`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub true_offset_ns: Option<f64>,
    /// With `--sim-*`: `offset_ns − true_offset_ns`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offset_error_ns: Option<f64>,
    /// With `--sim-*`: `(rate − true_rate) · 10⁶`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rate_error_vs_truth_ppm: Option<f64>,
}

impl ProbeReport {
    /// Build the report; `required` is the configured uncertainty requirement.
    pub fn new(outcome: &ProbeOutcome, required_uncertainty_ns: f64) -> Self {
        let e = &outcome.estimate;
        let q = &e.quality;
        let at = e.mapping.anchor_local;
        let offset_ns = offset_at_anchor(e);
        let truth = outcome.sim.is_active().then(|| {
            let true_offset = outcome.sim.true_offset_ns(at);
            let true_rate = outcome.sim.true_rate();
            (true_rate, true_offset)
        });
        ProbeReport {
            rate: e.mapping.rate(),
            rate_error_ppm: e.mapping.rate_error * 1e6,
            offset_ns,
            at_local_ns: at.as_nanos(),
            uncertainty_ns: q.uncertainty_ns,
            statistical_uncertainty_ns: q.statistical_uncertainty_ns,
            rate_uncertainty_ppm: q.rate_uncertainty * 1e6,
            rate_bound_ppm: q.rate_bound * 1e6,
            asymmetry_bound_ns: q.asymmetry_bound_ns,
            meets_required_uncertainty: q.meets_requirement,
            required_uncertainty_ns,
            residual_rms_ns: q.residual_rms_ns,
            rtt_min_ns: q.rtt_min_ns,
            rtt_median_ns: q.rtt_median_ns,
            samples_used: q.samples_used,
            samples_rejected: q.samples_rejected(),
            rejected_by_round_trip: q.rejected_by_round_trip,
            rejected_as_outliers: q.rejected_as_outliers,
            window_ns: q.window_ns,
            rx_timestamps: if outcome.rx_user == 0 && outcome.rx_kernel > 0 {
                "kernel"
            } else {
                "user"
            },
            rx_kernel_stamps: outcome.rx_kernel,
            rx_user_stamps: outcome.rx_user,
            counters: outcome.counters.clone(),
            decode_errors: outcome.decode_errors,
            true_rate: truth.map(|t| t.0),
            true_offset_ns: truth.map(|t| t.1),
            offset_error_ns: truth.map(|t| offset_ns as f64 - t.1),
            // (m − 1) − (m_true − 1), so that the ppm difference is not lost near 1.
            rate_error_vs_truth_ppm: truth.map(|t| (e.mapping.rate_error - (t.0 - 1.0)) * 1e6),
        }
    }

    /// A short human-readable summary.
    pub fn human(&self) -> String {
        let mut out = format!(
            "offset  {:>14.3} us  (reference - local, at local {} ns)  within +/- {:.3} us (bound), +/- {:.3} us (2 sigma){}\n\
             rate    {:>14.4} ppm (reference vs local)                +/- {:.4} ppm (bound), +/- {:.4} ppm (2 sigma)\n\
             rtt     min {:.1} us, median {:.1} us; samples used {}, rejected {} ({} by rtt, {} outliers)\n\
             rx timestamps: {} ({} kernel, {} user); asymmetry bound {:.1} us\n",
            self.offset_ns as f64 / 1e3,
            self.at_local_ns,
            self.uncertainty_ns / 1e3,
            self.statistical_uncertainty_ns / 1e3,
            if self.meets_required_uncertainty {
                ""
            } else {
                "  ** requirement NOT met **"
            },
            self.rate_error_ppm,
            self.rate_bound_ppm,
            self.rate_uncertainty_ppm,
            self.rtt_min_ns as f64 / 1e3,
            self.rtt_median_ns as f64 / 1e3,
            self.samples_used,
            self.samples_rejected,
            self.rejected_by_round_trip,
            self.rejected_as_outliers,
            self.rx_timestamps,
            self.rx_kernel_stamps,
            self.rx_user_stamps,
            self.asymmetry_bound_ns / 1e3,
        );
        if let (Some(true_offset), Some(true_rate), Some(offset_error), Some(rate_error)) = (
            self.true_offset_ns,
            self.true_rate,
            self.offset_error_ns,
            self.rate_error_vs_truth_ppm,
        ) {
            out.push_str(&format!(
                "truth   {:>14.3} us, rate {:.4} ppm\n\
                 error   {:>14.3} us, rate {:.4} ppm\n",
                true_offset / 1e3,
                (true_rate - 1.0) * 1e6,
                offset_error / 1e3,
                rate_error,
            ));
        }
        out
    }
}
