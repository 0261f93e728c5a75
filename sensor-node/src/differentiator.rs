//! The thesis's filtered differentiator for velocity (its equation (2.15)).
//!
//! Differencing a quantised position at 1 kHz amplifies the quantisation step (0.025 mm) into
//! 25 mm/s of noise, so the thesis differentiates through a first-order low-pass:
//! `s / (Tv s + 1)`, discretised by Tustin, giving
//! `v = (1 - z^-1) / ((Ts/2 + Tv) + (Ts/2 - Tv) z^-1) · y`. With `Ts = 1 ms` and `Tv = 2 ms`
//! (a corner at `1 / (2 pi Tv) ≈ 80 Hz`, matching the position filter) this is
//! `v[k] = 400 (y[k] - y[k-1]) + 0.6 v[k-1]` (thesis §2.4.2).
//!
//! A ramp of slope `r` gives exactly `v = r` once the transient has decayed, which is what a
//! velocity estimate must do.

use crate::config::ConfigError;

/// A filtered differentiator for one channel.
#[derive(Clone, Debug)]
pub struct FilteredDifferentiator {
    /// `1 / (Ts/2 + Tv)`.
    gain: f64,
    /// `-(Ts/2 - Tv) / (Ts/2 + Tv)`, the pole.
    pole: f64,
    previous_input: Option<f64>,
    output: f64,
}

impl FilteredDifferentiator {
    /// A differentiator for sample period `sample_period_s` and filter time constant
    /// `time_constant_s` (both in seconds, positive; `Tv = 0` is a pure Tustin
    /// differentiator, which rings at Nyquist and is refused).
    pub fn new(sample_period_s: f64, time_constant_s: f64) -> Result<Self, ConfigError> {
        if !(sample_period_s.is_finite() && sample_period_s > 0.0) {
            return Err(ConfigError::invalid(
                "sample period",
                sample_period_s,
                "a positive number of seconds",
            ));
        }
        if !(time_constant_s.is_finite() && time_constant_s > 0.0) {
            return Err(ConfigError::invalid(
                "velocity time-constant",
                time_constant_s * 1e3,
                "a positive number of milliseconds",
            ));
        }
        let half = sample_period_s / 2.0;
        let denominator = half + time_constant_s;
        Ok(FilteredDifferentiator {
            gain: 1.0 / denominator,
            pole: -(half - time_constant_s) / denominator,
            previous_input: None,
            output: 0.0,
        })
    }

    /// Feed one sample; returns the velocity estimate (input units per second).
    ///
    /// The first sample only primes the filter (velocity 0): there is no earlier position to
    /// difference against, and inventing one would report a huge fake velocity.
    pub fn process(&mut self, y: f64) -> f64 {
        if let Some(previous) = self.previous_input {
            self.output = self.gain * (y - previous) + self.pole * self.output;
        }
        self.previous_input = Some(y);
        self.output
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_coefficients() {
        let d = FilteredDifferentiator::new(1e-3, 2e-3).unwrap();
        assert!((d.gain - 400.0).abs() < 1e-9);
        assert!((d.pole - 0.6).abs() < 1e-12);
    }

    #[test]
    fn ramp_gives_its_slope() {
        let mut d = FilteredDifferentiator::new(1e-3, 2e-3).unwrap();
        let slope = 37.5; // mm/s
        let mut v = 0.0;
        for n in 0..200 {
            v = d.process(5.0 + slope * n as f64 * 1e-3);
        }
        // The error decays as 0.6^n: after 199 steps it is far below rounding.
        assert!((v - slope).abs() < 1e-9, "{v}");
    }

    #[test]
    fn first_sample_reports_zero_and_constants_stay_zero() {
        let mut d = FilteredDifferentiator::new(1e-3, 2e-3).unwrap();
        assert_eq!(d.process(12.0), 0.0);
        for _ in 0..10 {
            assert_eq!(d.process(12.0), 0.0);
        }
    }

    #[test]
    fn step_response_is_the_thesis_difference_equation() {
        let mut d = FilteredDifferentiator::new(1e-3, 2e-3).unwrap();
        d.process(0.0);
        // v[k] = 400 (y[k] - y[k-1]) + 0.6 v[k-1] with a unit step at k = 1.
        let expected = [400.0, 240.0, 144.0, 86.4];
        for want in expected {
            let got = d.process(1.0);
            assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        }
    }

    #[test]
    fn refuses_a_zero_time_constant() {
        assert!(FilteredDifferentiator::new(1e-3, 0.0).is_err());
        assert!(FilteredDifferentiator::new(0.0, 2e-3).is_err());
    }
}
