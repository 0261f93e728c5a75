//! Dead-band compensation (thesis §3.2, (3.23)).
//!
//! Static friction makes the cylinder stick when its motion reverses, which causes limit
//! cycles. A fixed extra current in the direction that reduces the error,
//! `Δu_f = −I_f · sgn(y − r)`, overcomes the breakaway force. It is added to the transmitted
//! plan only, never to the controller's input history, so the linear model and the identifier
//! see the linear part alone. On a plant without a dead-band it only injects chatter, so it is
//! off by default.

use serde::{Deserialize, Serialize};

/// Dead-band settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct DeadbandConfig {
    /// Whether the term is added.
    #[serde(default)]
    pub enabled: bool,
    /// `I_f` per input in the input's physical unit (mA), or one value for all.
    #[serde(default = "default_i_f")]
    pub i_f: Vec<f64>,
}

fn default_i_f() -> Vec<f64> {
    vec![2.0]
}

impl Default for DeadbandConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            i_f: default_i_f(),
        }
    }
}

/// `sgn` with `sgn(0) = 0` (and 0 for NaN).
pub fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The compensation `−i_f · sgn(y − r)` for one channel.
pub fn compensation(i_f: f64, y: f64, r: f64) -> f64 {
    -i_f * sgn(y - r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pushes_towards_the_reference() {
        assert_eq!(compensation(2.0, 1.0, 0.5), -2.0);
        assert_eq!(compensation(2.0, 0.0, 0.5), 2.0);
        assert_eq!(compensation(2.0, 0.5, 0.5), 0.0);
        assert_eq!(sgn(f64::NAN), 0.0);
        assert!(!DeadbandConfig::default().enabled);
    }
}
