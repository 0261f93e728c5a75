//! Input disturbances: what pushes the plant besides the controller.
//!
//! Both references test disturbance rejection at the input: the thesis (Ch. 4, Fig. 4.8) adds
//! pulses of 10 mA for 0.1 s every 6 s from t = 8 s, alternating in sign; the paper adds
//! `w = 0.1 sin 5t` through `B_w`, which is an input disturbance when `B_w` is a multiple of
//! `B` (the DC motor's case). A disturbance is added to the commanded input before saturation,
//! so a plant at its current limit cannot be pushed further.
//!
//! The disturbance is evaluated at the start of each step and held over it, like the input.
//! Pulse edges are therefore exact when the simulator's step divides the pulse times (1 ms does
//! for the thesis's pulses).

use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, finite, non_negative, positive};

/// One `[[plant.disturbances]]` entry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Disturbance {
    /// `offset + amplitude · sin(angular-frequency · t + phase)` for `t >= start-s`.
    Sine(SineDisturbance),
    /// Rectangular pulses.
    PulseTrain(PulseTrain),
}

/// A sinusoidal input disturbance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SineDisturbance {
    /// Index of the input it is added to.
    pub input: usize,
    /// Amplitude, in the input's unit.
    pub amplitude: f64,
    /// Angular frequency in rad/s (the paper's `sin 5t` is 5).
    pub angular_frequency: f64,
    /// Phase in rad.
    #[serde(default)]
    pub phase: f64,
    /// Constant offset, in the input's unit.
    #[serde(default)]
    pub offset: f64,
    /// Start time in s; zero before it.
    #[serde(default)]
    pub start_s: f64,
}

/// Pulses of `amplitude` lasting `width-s`, every `period-s` from `start-s`; with
/// `alternate` the sign flips from one pulse to the next; `count` limits the number.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PulseTrain {
    /// Index of the input it is added to.
    pub input: usize,
    /// Height of the first pulse, in the input's unit.
    pub amplitude: f64,
    /// Pulse length in s.
    pub width_s: f64,
    /// Time between pulse starts in s.
    pub period_s: f64,
    /// Start of the first pulse in s.
    #[serde(default)]
    pub start_s: f64,
    /// Flip the sign of every other pulse.
    #[serde(default)]
    pub alternate: bool,
    /// Number of pulses; omitted means unlimited.
    #[serde(default)]
    pub count: Option<u64>,
}

impl PulseTrain {
    /// The thesis's Fig. 4.8 disturbance on `input`: ±10 mA for 0.1 s every 6 s from 8 s.
    pub fn thesis(input: usize) -> Self {
        PulseTrain {
            input,
            amplitude: 10.0,
            width_s: 0.1,
            period_s: 6.0,
            start_s: 8.0,
            alternate: true,
            count: None,
        }
    }

    fn value_at(&self, t: TimeDelta) -> f64 {
        // Integer nanoseconds keep the edges exact however long the run.
        let start = TimeDelta::from_secs_f64(self.start_s).as_nanos();
        let period = TimeDelta::from_secs_f64(self.period_s).as_nanos().max(1);
        let width = TimeDelta::from_secs_f64(self.width_s).as_nanos();
        let since = t.as_nanos() - start;
        if since < 0 {
            return 0.0;
        }
        let n = since / period;
        if self.count.is_some_and(|c| n as u64 >= c) || since % period >= width {
            return 0.0;
        }
        if self.alternate && n % 2 == 1 {
            -self.amplitude
        } else {
            self.amplitude
        }
    }
}

impl Disturbance {
    /// The input it acts on.
    pub fn input(&self) -> usize {
        match self {
            Disturbance::Sine(s) => s.input,
            Disturbance::PulseTrain(p) => p.input,
        }
    }

    /// Its value at time `t` since the plant started.
    pub fn value_at(&self, t: TimeDelta) -> f64 {
        match self {
            Disturbance::Sine(s) => {
                let t = t.as_secs_f64();
                if t < s.start_s {
                    0.0
                } else {
                    s.offset + s.amplitude * (s.angular_frequency * t + s.phase).sin()
                }
            }
            Disturbance::PulseTrain(p) => p.value_at(t),
        }
    }

    /// Check the parameters against a plant with `n_inputs` inputs.
    pub fn check(&self, n_inputs: usize) -> Result<(), ModelError> {
        if self.input() >= n_inputs {
            return Err(ModelError::InvalidParameter {
                name: "input",
                value: self.input() as f64,
                expected: "the index of one of the plant's inputs",
            });
        }
        match self {
            Disturbance::Sine(s) => {
                finite("amplitude", s.amplitude)?;
                finite("angular-frequency", s.angular_frequency)?;
                finite("phase", s.phase)?;
                finite("offset", s.offset)?;
                non_negative("start-s", s.start_s)?;
            }
            Disturbance::PulseTrain(p) => {
                finite("amplitude", p.amplitude)?;
                positive("width-s", p.width_s)?;
                positive("period-s", p.period_s)?;
                non_negative("start-s", p.start_s)?;
                if p.width_s > p.period_s {
                    return Err(ModelError::InvalidParameter {
                        name: "width-s",
                        value: p.width_s,
                        expected: "at most period-s",
                    });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(ms: i64) -> TimeDelta {
        TimeDelta::from_millis(ms)
    }

    #[test]
    fn thesis_pulses_alternate_every_six_seconds_from_eight() {
        let d = Disturbance::PulseTrain(PulseTrain::thesis(0));
        assert_eq!(d.value_at(at(7_999)), 0.0);
        assert_eq!(d.value_at(at(8_000)), 10.0);
        assert_eq!(d.value_at(at(8_099)), 10.0);
        assert_eq!(d.value_at(at(8_100)), 0.0);
        assert_eq!(d.value_at(at(13_999)), 0.0);
        assert_eq!(d.value_at(at(14_000)), -10.0);
        assert_eq!(d.value_at(at(14_099)), -10.0);
        assert_eq!(d.value_at(at(14_100)), 0.0);
        assert_eq!(d.value_at(at(20_050)), 10.0);
        // a day later the edges are still exact
        let n = 14_400; // pulse number, even
        assert_eq!(d.value_at(at(8_000 + n * 6_000)), 10.0);
        assert_eq!(d.value_at(at(8_100 + n * 6_000)), 0.0);
    }

    #[test]
    fn count_limits_the_pulses() {
        let d = Disturbance::PulseTrain(PulseTrain {
            count: Some(2),
            ..PulseTrain::thesis(1)
        });
        assert_eq!(d.value_at(at(14_000)), -10.0);
        assert_eq!(d.value_at(at(20_000)), 0.0);
    }

    #[test]
    fn sine_is_the_papers_w() {
        let d = Disturbance::Sine(SineDisturbance {
            input: 0,
            amplitude: 0.1,
            angular_frequency: 5.0,
            phase: 0.0,
            offset: 0.0,
            start_s: 0.0,
        });
        for ms in [0, 123, 1000, 7777] {
            let t = ms as f64 * 1e-3;
            assert!((d.value_at(at(ms)) - 0.1 * (5.0 * t).sin()).abs() < 1e-15);
        }
    }

    #[test]
    fn check_rejects_bad_parameters() {
        let mut p = PulseTrain::thesis(0);
        assert!(Disturbance::PulseTrain(p.clone()).check(2).is_ok());
        assert!(Disturbance::PulseTrain(p.clone()).check(0).is_err());
        p.width_s = 7.0;
        assert!(Disturbance::PulseTrain(p.clone()).check(2).is_err());
        p.width_s = 0.1;
        p.period_s = f64::NAN;
        assert!(Disturbance::PulseTrain(p).check(2).is_err());
    }
}
