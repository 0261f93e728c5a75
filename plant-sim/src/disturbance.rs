//! Input disturbances: what pushes the plant besides the controller.
//!
//! Both references test disturbance rejection at the input: the thesis (Ch. 4, Fig. 4.8) adds
//! pulses of 10 mA for 0.1 s every 6 s from t = 8 s, alternating in sign; the paper adds
//! `w = 0.1 sin 5t` through `B_w`, which is an input disturbance when `B_w` is a multiple of
//! `B` (the DC motor's case). A disturbance is added to the commanded input before saturation,
//! so a plant at its current limit cannot be pushed further.
//!
//! Chirps and seeded noise are here for measuring gains (the testbed's L2-gain check of the
//! paper's controller drives its loop with them): a linear frequency sweep, and uniform noise
//! held piecewise constant, drawn from a hash of the seed and the hold interval's index, so
//! its value is a pure function of time (no RNG state, the same at any step length).
//!
//! The disturbance is evaluated at the start of each step and held over it, like the input.
//! Pulse edges are therefore exact when the simulator's step divides the pulse times (1 ms does
//! for the thesis's pulses).

use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, finite, non_negative, positive};

/// One `[[plant.disturbances]]` entry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Disturbance {
    /// `offset + amplitude · sin(angular-frequency · t + phase)` for `t >= start`.
    Sine(SineDisturbance),
    /// Rectangular pulses.
    PulseTrain(PulseTrain),
    /// A linear frequency sweep.
    Chirp(ChirpDisturbance),
    /// Seeded uniform noise, piecewise constant.
    Noise(NoiseDisturbance),
}

/// `amplitude · sin(ω0 τ + (ω1 − ω0) τ² / (2 T))` for `τ = t − start` in `[0, T)`, zero
/// outside: the instantaneous frequency sweeps linearly from `ω0` to `ω1` over `T`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ChirpDisturbance {
    /// Index of the input it is added to.
    pub input: usize,
    /// Amplitude, in the input's unit.
    pub amplitude: f64,
    /// `ω0` (`from-angular-frequency = "1rad/s"`, or in hertz; kept in rad/s).
    #[schemars(with = "ncs_protocol::unit_serde::AngularFrequencySchema")]
    #[serde(with = "ncs_protocol::unit_serde::rad_per_s")]
    pub from_angular_frequency: f64,
    /// `ω1` (`to-angular-frequency = "21rad/s"`, or in hertz; kept in rad/s).
    #[schemars(with = "ncs_protocol::unit_serde::AngularFrequencySchema")]
    #[serde(with = "ncs_protocol::unit_serde::rad_per_s")]
    pub to_angular_frequency: f64,
    /// `T` (`duration = "4s"`; kept in s).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "duration", with = "ncs_protocol::unit_serde::secs_f64")]
    pub duration_s: f64,
    /// Start time (`start = "1s"`; kept in s).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "start", default, with = "ncs_protocol::unit_serde::secs_f64")]
    pub start_s: f64,
}

/// Uniform noise on `[−amplitude, amplitude]`, a new value every `hold` from `start`
/// (zero before), drawn from `seed` and the interval's index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct NoiseDisturbance {
    /// Index of the input it is added to.
    pub input: usize,
    /// Largest magnitude, in the input's unit.
    pub amplitude: f64,
    /// Time each value is held (`hold = "10ms"`; kept in s).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "hold", with = "ncs_protocol::unit_serde::secs_f64")]
    pub hold_s: f64,
    /// The stream's seed.
    #[serde(default)]
    pub seed: u64,
    /// Start time (`start = "1s"`; kept in s).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "start", default, with = "ncs_protocol::unit_serde::secs_f64")]
    pub start_s: f64,
}

/// SplitMix64's finaliser: a bijective mix of 64 bits, enough to decorrelate successive
/// indices (Steele, Lea and Flood 2014).
fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl NoiseDisturbance {
    fn value_at(&self, t: TimeDelta) -> f64 {
        let start = TimeDelta::from_secs_f64(self.start_s).as_nanos();
        let hold = TimeDelta::from_secs_f64(self.hold_s).as_nanos().max(1);
        let since = t.as_nanos() - start;
        if since < 0 {
            return 0.0;
        }
        let index = (since / hold) as u64;
        let bits = mix64(self.seed ^ mix64(index));
        // The top 53 bits as a uniform number in [0, 1).
        let unit = (bits >> 11) as f64 / (1u64 << 53) as f64;
        self.amplitude * (2.0 * unit - 1.0)
    }
}

impl ChirpDisturbance {
    fn value_at(&self, t: TimeDelta) -> f64 {
        let tau = t.as_secs_f64() - self.start_s;
        if tau < 0.0 || tau >= self.duration_s {
            return 0.0;
        }
        let (w0, w1) = (self.from_angular_frequency, self.to_angular_frequency);
        self.amplitude * (w0 * tau + (w1 - w0) * tau * tau / (2.0 * self.duration_s)).sin()
    }
}

/// A sinusoidal input disturbance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SineDisturbance {
    /// Index of the input it is added to.
    pub input: usize,
    /// Amplitude, in the input's unit.
    pub amplitude: f64,
    /// Angular frequency (the paper's `sin 5t` is `"5rad/s"`; `"0.8Hz"` is `2π · 0.8` rad/s;
    /// kept in rad/s).
    #[schemars(with = "ncs_protocol::unit_serde::AngularFrequencySchema")]
    #[serde(with = "ncs_protocol::unit_serde::rad_per_s")]
    pub angular_frequency: f64,
    /// Phase in rad.
    #[serde(default)]
    pub phase: f64,
    /// Constant offset, in the input's unit.
    #[serde(default)]
    pub offset: f64,
    /// Start time (`start = "1s"`; kept in s); zero before it.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "start", default, with = "ncs_protocol::unit_serde::secs_f64")]
    pub start_s: f64,
}

/// Pulses of `amplitude` lasting `width`, every `period` from `start`; with
/// `alternate` the sign flips from one pulse to the next; `count` limits the number.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PulseTrain {
    /// Index of the input it is added to.
    pub input: usize,
    /// Height of the first pulse, in the input's unit.
    pub amplitude: f64,
    /// Pulse length (`width = "100ms"`; kept in s).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "width", with = "ncs_protocol::unit_serde::secs_f64")]
    pub width_s: f64,
    /// Time between pulse starts (`period = "6s"`; kept in s).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "period", with = "ncs_protocol::unit_serde::secs_f64")]
    pub period_s: f64,
    /// Start of the first pulse (`start = "8s"`; kept in s).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "start", default, with = "ncs_protocol::unit_serde::secs_f64")]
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
            Disturbance::Chirp(c) => c.input,
            Disturbance::Noise(n) => n.input,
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
            Disturbance::Chirp(c) => c.value_at(t),
            Disturbance::Noise(n) => n.value_at(t),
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
                non_negative("start", s.start_s)?;
            }
            Disturbance::PulseTrain(p) => {
                finite("amplitude", p.amplitude)?;
                positive("width", p.width_s)?;
                positive("period", p.period_s)?;
                non_negative("start", p.start_s)?;
                if p.width_s > p.period_s {
                    return Err(ModelError::InvalidParameter {
                        name: "width",
                        value: p.width_s,
                        expected: "at most period",
                    });
                }
            }
            Disturbance::Chirp(c) => {
                finite("amplitude", c.amplitude)?;
                finite("from-angular-frequency", c.from_angular_frequency)?;
                finite("to-angular-frequency", c.to_angular_frequency)?;
                positive("duration", c.duration_s)?;
                non_negative("start", c.start_s)?;
            }
            Disturbance::Noise(n) => {
                finite("amplitude", n.amplitude)?;
                positive("hold", n.hold_s)?;
                non_negative("start", n.start_s)?;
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
    fn chirp_sweeps_its_frequency_linearly() {
        let d = Disturbance::Chirp(ChirpDisturbance {
            input: 0,
            amplitude: 2.0,
            from_angular_frequency: 1.0,
            to_angular_frequency: 21.0,
            duration_s: 4.0,
            start_s: 1.0,
        });
        assert_eq!(d.value_at(at(999)), 0.0);
        assert_eq!(d.value_at(at(5_000)), 0.0);
        for ms in [1_000, 1_250, 3_000, 4_999] {
            let tau = (ms - 1_000) as f64 * 1e-3;
            let want = 2.0 * (tau + 20.0 * tau * tau / 8.0).sin();
            assert!((d.value_at(at(ms)) - want).abs() < 1e-12, "{ms}");
        }
        // Instantaneous frequency ω0 + (ω1 − ω0) τ / T: zero crossings get closer together.
        let crossings = |from: i64, to: i64| {
            (from..to)
                .filter(|&ms| d.value_at(at(ms)).signum() != d.value_at(at(ms + 1)).signum())
                .count()
        };
        assert!(crossings(1_000, 2_000) < crossings(4_000, 4_999));
    }

    #[test]
    fn noise_is_seeded_bounded_and_held() {
        let noise = |seed| {
            Disturbance::Noise(NoiseDisturbance {
                input: 0,
                amplitude: 0.5,
                hold_s: 0.01,
                seed,
                start_s: 0.1,
            })
        };
        let (a, b) = (noise(7), noise(8));
        assert_eq!(a.value_at(at(99)), 0.0);
        let values: Vec<f64> = (0..1000).map(|i| a.value_at(at(100 + 10 * i))).collect();
        assert!(values.iter().all(|v| v.abs() <= 0.5));
        // Held over each 10 ms interval, repeatable, and different for another seed.
        assert_eq!(a.value_at(at(105)), a.value_at(at(100)));
        assert_eq!(a.value_at(at(12_345)), noise(7).value_at(at(12_345)));
        assert_ne!(a.value_at(at(12_345)), b.value_at(at(12_345)));
        // Roughly uniform: mean near 0, variance near a²/3.
        let mean = values.iter().sum::<f64>() / 1000.0;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 1000.0;
        assert!(mean.abs() < 0.05, "{mean}");
        assert!((var - 0.25 / 3.0).abs() < 0.015, "{var}");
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
