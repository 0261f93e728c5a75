//! Variable horizon and delay-scheduled weights (thesis §3.1.4 and §3.1.6).
//!
//! The plan must reach past the controller-to-actuator delay, plus a margin for vacant sampling
//! and loss: `Hu = α + ⌈τ_ca/h⌉ + β`, `H2 = Hu + 1`. A shorter plan means a smaller packet and
//! less computation, so the horizon follows the latest delay the actuator reported. Delays are
//! integer nanoseconds and the ceiling is integer division: on floating-point seconds the
//! ceiling of an exact 20 ms / 10 ms flips between 2 and 3.
//!
//! The weights are scheduled from a smoothed round trip (EWMA with TCP's gain 0.125): high
//! error weight at low delay for tight tracking, low at high delay for a sluggish but stable
//! loop. The thesis's table is the default but the schedule is off by default, since its
//! printed values are far too sluggish in simulation (Q/R = 0.05 and 0.025 above 20 ms).

use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::gpc::Horizons;

/// `⌈delay/period⌉` in steps, on integer nanoseconds; negative delays (clock error) count as 0.
pub fn delay_steps(delay: TimeDelta, period: TimeDelta) -> usize {
    let (delay_ns, period_ns) = (delay.as_nanos(), period.as_nanos());
    if delay_ns <= 0 || period_ns <= 0 {
        return 0;
    }
    let steps = (delay_ns as u64).div_ceil(period_ns as u64);
    usize::try_from(steps).unwrap_or(usize::MAX)
}

/// The horizon rule `Hu = min(Hu_max, α + τ_ca + β)`, `H2 = Hu + 1`, `H1` fixed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HorizonRule {
    /// `α`, the minimum control horizon for the tracking performance.
    pub alpha: usize,
    /// `β`, the margin in steps.
    pub beta: usize,
    /// `H1`, the dead time.
    pub h1: usize,
    /// Upper bound of `Hu`.
    pub hu_max: usize,
}

impl HorizonRule {
    /// The horizons for a controller-to-actuator delay of `tau_ca_steps` whole steps. `Hu` is
    /// at least 1 and `H2 ≥ H1` is kept by raising `H2` if the rule would undercut `H1`.
    pub fn horizons(&self, tau_ca_steps: usize) -> Horizons {
        let hu = self
            .alpha
            .saturating_add(tau_ca_steps)
            .saturating_add(self.beta)
            .clamp(1, self.hu_max.max(1));
        let h2 = (hu + 1).max(self.h1.max(1));
        Horizons {
            h1: self.h1.max(1),
            h2,
            hu,
        }
    }
}

/// Exponentially weighted moving average of a delay in milliseconds (thesis §3.1.6):
/// `τ̂ ← (1 − g) τ̂ + g τ`, initialised by the first sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DelayEwma {
    gain: f64,
    estimate: Option<f64>,
}

impl DelayEwma {
    /// An estimator with gain `gain` (0.125 in the thesis).
    pub fn new(gain: f64) -> Self {
        Self {
            gain,
            estimate: None,
        }
    }

    /// Adds a sample (non-finite samples are ignored) and returns the estimate.
    pub fn update(&mut self, sample_ms: f64) -> Option<f64> {
        if sample_ms.is_finite() {
            self.estimate = Some(match self.estimate {
                None => sample_ms,
                Some(prev) => (1.0 - self.gain) * prev + self.gain * sample_ms,
            });
        }
        self.estimate
    }

    /// The current estimate.
    pub fn estimate(&self) -> Option<f64> {
        self.estimate
    }
}

/// Which weight the schedule sets.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum ScheduledWeight {
    /// The error weight `Q` (the symbol is illegible in the thesis's table; its text in §3.1.6
    /// and §3.3.4 describes `Q`).
    #[default]
    Q,
    /// The move weight `R` (not the thesis's reading; it did better in simulation).
    R,
}

/// One row of the schedule: the value used while the smoothed delay is below `below`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ScheduleStep {
    /// Upper bound (exclusive) of the delay band (`below = "10ms"`; kept in ms).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "below", with = "ncs_protocol::unit_serde::millis_f64")]
    pub below_ms: f64,
    /// Weight on every channel in this band.
    pub value: f64,
}

/// The weight schedule (thesis §3.1.6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct WeightScheduleConfig {
    /// Whether the schedule is applied (off by default: this project's choice).
    #[serde(default)]
    pub enabled: bool,
    /// EWMA gain on the round-trip sample.
    #[serde(default = "default_ewma_gain")]
    pub ewma_gain: f64,
    /// Which weight is scheduled.
    #[serde(default)]
    pub target: ScheduledWeight,
    /// Bands in increasing `below`; lower bounds are inclusive.
    #[serde(default = "default_table")]
    pub table: Vec<ScheduleStep>,
    /// Value at and above the last band's bound.
    #[serde(default = "default_above")]
    pub above: f64,
}

fn default_ewma_gain() -> f64 {
    0.125
}
fn default_table() -> Vec<ScheduleStep> {
    vec![
        ScheduleStep {
            below_ms: 10.0,
            value: 0.2,
        },
        ScheduleStep {
            below_ms: 20.0,
            value: 0.1,
        },
        ScheduleStep {
            below_ms: 25.0,
            value: 0.01,
        },
    ]
}
fn default_above() -> f64 {
    0.005
}

impl Default for WeightScheduleConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            ewma_gain: default_ewma_gain(),
            target: ScheduledWeight::default(),
            table: default_table(),
            above: default_above(),
        }
    }
}

/// Why a schedule is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ScheduleError {
    /// Bounds are not strictly increasing or not finite.
    #[error("schedule bounds must be finite and strictly increasing")]
    Bounds,
    /// A weight is not finite or negative.
    #[error("schedule weights must be finite and non-negative")]
    Weight,
    /// The EWMA gain is outside (0, 1].
    #[error("EWMA gain must be in (0, 1]")]
    Gain,
}

impl WeightScheduleConfig {
    /// Checks the table.
    pub fn check(&self) -> Result<(), ScheduleError> {
        if !(self.ewma_gain > 0.0 && self.ewma_gain <= 1.0) {
            return Err(ScheduleError::Gain);
        }
        if self.table.iter().any(|s| !s.below_ms.is_finite())
            || self
                .table
                .windows(2)
                .any(|w| w[1].below_ms <= w[0].below_ms)
        {
            return Err(ScheduleError::Bounds);
        }
        if self
            .table
            .iter()
            .map(|s| s.value)
            .chain([self.above])
            .any(|v| !v.is_finite() || v < 0.0)
        {
            return Err(ScheduleError::Weight);
        }
        Ok(())
    }

    /// The weight for a smoothed delay `tau_ms`: the first band whose bound exceeds it.
    pub fn weight(&self, tau_ms: f64) -> f64 {
        self.table
            .iter()
            .find(|s| tau_ms < s.below_ms)
            .map_or(self.above, |s| s.value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn ns(n: i64) -> TimeDelta {
        TimeDelta::from_nanos(n)
    }

    #[test]
    fn delay_steps_is_an_exact_ceiling() {
        assert_eq!(delay_steps(ns(0), ns(10 * MS)), 0);
        assert_eq!(delay_steps(ns(-5), ns(10 * MS)), 0);
        assert_eq!(delay_steps(ns(1), ns(10 * MS)), 1);
        assert_eq!(delay_steps(ns(10 * MS), ns(10 * MS)), 1);
        assert_eq!(delay_steps(ns(20 * MS), ns(10 * MS)), 2);
        assert_eq!(delay_steps(ns(20 * MS + 1), ns(10 * MS)), 3);
    }

    #[test]
    fn horizon_follows_the_rule_and_the_bound() {
        let rule = HorizonRule {
            alpha: 1,
            beta: 3,
            h1: 2,
            hu_max: 20,
        };
        assert_eq!(
            rule.horizons(0),
            Horizons {
                h1: 2,
                h2: 5,
                hu: 4
            }
        );
        assert_eq!(
            rule.horizons(2),
            Horizons {
                h1: 2,
                h2: 7,
                hu: 6
            }
        );
        assert_eq!(
            rule.horizons(16),
            Horizons {
                h1: 2,
                h2: 21,
                hu: 20
            }
        );
        assert_eq!(
            rule.horizons(17),
            Horizons {
                h1: 2,
                h2: 21,
                hu: 20
            }
        );
        // Fig. 3.2: α + β = 2 and τ_ca = 4 give a horizon of 6 and 7 vectors in the packet.
        let thesis = HorizonRule {
            alpha: 1,
            beta: 1,
            h1: 2,
            hu_max: 20,
        };
        assert_eq!(thesis.horizons(4).hu, 6);
        // Switching point: a delay one nanosecond past a whole step adds a step.
        assert_eq!(rule.horizons(delay_steps(ns(30 * MS), ns(10 * MS))).hu, 7);
        assert_eq!(
            rule.horizons(delay_steps(ns(30 * MS + 1), ns(10 * MS))).hu,
            8
        );
    }

    #[test]
    fn ewma_uses_first_sample_then_gain() {
        let mut e = DelayEwma::new(0.125);
        assert_eq!(e.estimate(), None);
        assert_eq!(e.update(40.0), Some(40.0));
        assert_eq!(e.update(48.0), Some(41.0));
        assert_eq!(e.update(f64::NAN), Some(41.0));
        // A step from 0 to 16 ms reaches within 1 ms of 16 after ceil(ln(1/16)/ln(0.875)) = 21 samples.
        let mut e = DelayEwma::new(0.125);
        e.update(0.0);
        let n = (1..100).find(|_| e.update(16.0).unwrap() > 15.0).unwrap();
        assert_eq!(n, 21);
    }

    #[test]
    fn thesis_schedule_switches_at_thresholds() {
        let s = WeightScheduleConfig::default();
        s.check().unwrap();
        assert!(!s.enabled);
        assert_eq!(s.weight(0.0), 0.2);
        assert_eq!(s.weight(9.999), 0.2);
        assert_eq!(s.weight(10.0), 0.1);
        assert_eq!(s.weight(19.999), 0.1);
        assert_eq!(s.weight(20.0), 0.01);
        assert_eq!(s.weight(24.999), 0.01);
        assert_eq!(s.weight(25.0), 0.005);
        assert_eq!(s.weight(1e6), 0.005);
    }

    #[test]
    fn schedule_config_parses_and_checks() {
        let s: WeightScheduleConfig =
            toml::from_str("enabled = true\ntarget = \"r\"\ntable = [{ below = \"15ms\", value = 0.3 }]\nabove = 0.05\n").unwrap();
        assert_eq!(
            (s.enabled, s.target, s.weight(14.0), s.weight(15.0)),
            (true, ScheduledWeight::R, 0.3, 0.05)
        );
        let bad = WeightScheduleConfig {
            table: vec![
                ScheduleStep {
                    below_ms: 5.0,
                    value: 1.0,
                },
                ScheduleStep {
                    below_ms: 5.0,
                    value: 1.0,
                },
            ],
            ..Default::default()
        };
        assert_eq!(bad.check(), Err(ScheduleError::Bounds));
        assert!(toml::from_str::<WeightScheduleConfig>("enable = true").is_err());
    }
}
