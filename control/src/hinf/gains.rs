//! The design's outputs: the gains file the `hinf` strategy reads, and nothing else.
//!
//! The file carries the delay interval and the period the certificate was computed for, so a
//! strategy can refuse a gain that was certified for a different network.

use serde::{Deserialize, Serialize};

use super::config::Rows;

/// Where a gain came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum GainSource {
    /// Theorem 2 + CCL.
    Designed,
    /// Given in `[hinf.analysis]` (e.g. a paper's printed gain).
    Given,
}

/// `u = K1 x_p(i_k h) + K2 x_r(i_k h)` with its certified γ (the gains TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct HinfGains {
    /// `K1` (m × n_p), on the plant state.
    pub k1: Rows,
    /// `K2` (m × n_r), on the reference-model state.
    pub k2: Rows,
    /// The H∞ tracking level certified by Theorem 1.
    pub gamma: f64,
    /// Where the gain came from.
    pub source: GainSource,
    /// `τ1` of the certificate (`tau1 = "5ms"`; kept in ms).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "tau1", with = "ncs_protocol::unit_serde::millis_f64")]
    pub tau1_ms: f64,
    /// `τ2 = (d+1)h + τ_max` of the certificate (`tau2 = "60ms"`; kept in ms).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "tau2", with = "ncs_protocol::unit_serde::millis_f64")]
    pub tau2_ms: f64,
    /// Sampling period `h` (`period = "15ms"`; kept in ms).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "period", with = "ncs_protocol::unit_serde::millis_f64")]
    pub period_ms: f64,
    /// Largest number of consecutive dropouts `d` covered.
    pub max_consecutive_dropouts: u32,
    /// Whether the model had parameter uncertainty (γ is then robust).
    pub robust: bool,
}

impl HinfGains {
    /// Splits `K = [K1 K2]` after the first `n_plant` columns.
    pub fn split(k: &Rows, n_plant: usize) -> (Rows, Rows) {
        let k1 = k.iter().map(|r| r[..n_plant].to_vec()).collect();
        let k2 = k.iter().map(|r| r[n_plant..].to_vec()).collect();
        (k1, k2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gains_round_trip_through_toml() {
        let (k1, k2) = HinfGains::split(&vec![vec![-12.984, -0.5767, 6.3553]], 2);
        let g = HinfGains {
            k1,
            k2,
            gamma: 0.058,
            source: GainSource::Designed,
            tau1_ms: 5.0,
            tau2_ms: 60.0,
            period_ms: 15.0,
            max_consecutive_dropouts: 2,
            robust: false,
        };
        let text = toml::to_string(&g).unwrap();
        assert!(text.contains("k1 = [[-12.984, -0.5767]]"), "{text}");
        assert!(text.contains("source = \"designed\""), "{text}");
        assert_eq!(toml::from_str::<HinfGains>(&text).unwrap(), g);
    }
}
