//! The I-PD servo law of thesis (7.1) with its dead-band term.
//!
//! The thesis's velocity-feedback discrete PID acts on the error only through the integral; the
//! proportional and derivative parts act on the measured output, so a reference step does not
//! kick the valve:
//!
//! ```text
//! u(k) = u(k−1) − K_P [y(k) − y(k−1)] + K_I [r(k) − y(k)] − K_D [y(k) − 2y(k−1) + y(k−2)]
//! i(k) = u(k) − I_a sgn(y(k) − r(k))
//! ```
//!
//! `y` in mm, `u` and `i` in mA; the gains are per sample (no period in the law), so `K_I` is
//! the increment per sample per mm of error. The dead-band term `I_a` (2.0 mA in the thesis)
//! breaks the stick-slip of the valve spool; it is added to the output only, never to the
//! state `u`, so it does not wind into the integral. The thesis gives no valve range; this
//! core clamps the state `u` and the output `i` to `[u_min, u_max]` when given, which is also
//! its anti-wind-up (the velocity form stops integrating at the limit).
//!
//! The gains change from the next sample; the velocity form carries `u(k−1)`, so a change is
//! bumpless. Ranges: `K_P ∈ [0, 10]`, `K_I ∈ [0, 1]`, `K_D ∈ [0, 80]` (thesis Ch. 7), the
//! ranges MRAFC scales its corrections to.

/// The three gains of (7.1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gains {
    /// `K_P`, on the output's change (mA per mm).
    pub kp: f64,
    /// `K_I`, on the error (mA per mm per sample).
    pub ki: f64,
    /// `K_D`, on the output's second difference (mA per mm).
    pub kd: f64,
}

impl Gains {
    /// The gains as `[K_P, K_I, K_D]`.
    pub fn as_array(&self) -> [f64; 3] {
        [self.kp, self.ki, self.kd]
    }

    /// From `[K_P, K_I, K_D]`.
    pub fn from_array(k: [f64; 3]) -> Self {
        Gains {
            kp: k[0],
            ki: k[1],
            kd: k[2],
        }
    }
}

/// The gains of the thesis's case study before it is detuned (thesis Ch. 7):
/// `K_P = 4.3, K_I = 0.077, K_D = 2.2`.
pub const THESIS_GOOD_GAINS: Gains = Gains {
    kp: 4.3,
    ki: 0.077,
    kd: 2.2,
};

/// The allowed range of each gain, `[0, 10]`, `[0, 1]`, `[0, 80]` (thesis Ch. 7).
pub const GAIN_RANGES: [(f64, f64); 3] = [(0.0, 10.0), (0.0, 1.0), (0.0, 80.0)];

/// The names of the gains, in the order of [`Gains::as_array`].
pub const GAIN_NAMES: [&str; 3] = ["kp", "ki", "kd"];

/// The servo's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServoConfig {
    /// The starting gains.
    pub gains: Gains,
    /// The dead-band current `I_a` (mA); 0 turns the term off.
    pub deadband: f64,
    /// Lower limit of `u` and `i` (mA); `-inf` for none.
    pub u_min: f64,
    /// Upper limit of `u` and `i` (mA); `inf` for none.
    pub u_max: f64,
}

impl Default for ServoConfig {
    /// The thesis's good gains, `I_a = 2.0 mA`, no limits.
    fn default() -> Self {
        ServoConfig {
            gains: THESIS_GOOD_GAINS,
            deadband: 2.0,
            u_min: f64::NEG_INFINITY,
            u_max: f64::INFINITY,
        }
    }
}

/// Why a servo setting is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ServoError {
    /// A gain is outside its range or not finite.
    #[error("servo gain {name} = {value} is outside its range: expected {min} to {max}")]
    GainOutOfRange {
        /// `kp`, `ki` or `kd`.
        name: &'static str,
        /// The refused value.
        value: f64,
        /// The lower end of the range.
        min: f64,
        /// The upper end of the range.
        max: f64,
    },
    /// The dead-band current is negative or not finite.
    #[error("servo deadband = {0} mA: expected a finite value of 0 or more")]
    Deadband(f64),
    /// The limits are NaN or `u_min > u_max`.
    #[error("servo limits u-min = {u_min}, u-max = {u_max}: expected u-min <= u-max")]
    Limits {
        /// The lower limit.
        u_min: f64,
        /// The upper limit.
        u_max: f64,
    },
}

/// Checks each gain against [`GAIN_RANGES`].
pub fn check_gains(gains: &Gains) -> Result<(), ServoError> {
    for ((&value, &(min, max)), &name) in gains
        .as_array()
        .iter()
        .zip(GAIN_RANGES.iter())
        .zip(GAIN_NAMES.iter())
    {
        if !(value.is_finite() && (min..=max).contains(&value)) {
            return Err(ServoError::GainOutOfRange {
                name,
                value,
                min,
                max,
            });
        }
    }
    Ok(())
}

/// What the servo computed for one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServoOutput {
    /// The law's state `u(k)` (mA), without the dead-band term.
    pub u: f64,
    /// The valve current `i(k) = u(k) − I_a sgn(y(k) − r(k))` (mA), clamped to the limits.
    pub i: f64,
}

/// The I-PD servo of (7.1), stepped once per servo period with explicit samples.
#[derive(Clone, Debug)]
pub struct IpdServo {
    config: ServoConfig,
    /// `u(k−1)`.
    u: f64,
    /// `y(k−1)`, `y(k−2)`; `None` before the first sample.
    y_prev: Option<(f64, f64)>,
}

impl IpdServo {
    /// A servo at rest with `u = 0`.
    pub fn new(config: ServoConfig) -> Result<Self, ServoError> {
        check_gains(&config.gains)?;
        if !(config.deadband.is_finite() && config.deadband >= 0.0) {
            return Err(ServoError::Deadband(config.deadband));
        }
        if config.u_min.is_nan() || config.u_max.is_nan() || config.u_min > config.u_max {
            return Err(ServoError::Limits {
                u_min: config.u_min,
                u_max: config.u_max,
            });
        }
        Ok(IpdServo {
            config,
            u: 0.0,
            y_prev: None,
        })
    }

    /// The gains in use.
    pub fn gains(&self) -> Gains {
        self.config.gains
    }

    /// New gains from the next sample, after checking them against [`GAIN_RANGES`]; a refused
    /// set leaves the gains as they were.
    pub fn set_gains(&mut self, gains: Gains) -> Result<(), ServoError> {
        check_gains(&gains)?;
        self.config.gains = gains;
        Ok(())
    }

    /// The state `u(k−1)` (mA).
    pub fn state(&self) -> f64 {
        self.u
    }

    /// Restarts from state `u` with no output history (a hand-over from another law: the first
    /// output is then `u` plus the integral term, without a proportional or derivative kick).
    pub fn reset(&mut self, u: f64) {
        self.u = u.clamp(self.config.u_min, self.config.u_max);
        self.y_prev = None;
    }

    /// One servo period: the reference `r(k)` and the measured output `y(k)` (mm) in, the
    /// state and the valve current out. Before the first sample the missing `y(k−1)`,
    /// `y(k−2)` are taken equal to `y(k)` (no kick at start).
    pub fn handle_sample(&mut self, r: f64, y: f64) -> ServoOutput {
        let (y1, y2) = self.y_prev.unwrap_or((y, y));
        let Gains { kp, ki, kd } = self.config.gains;
        let u = self.u - kp * (y - y1) + ki * (r - y) - kd * (y - 2.0 * y1 + y2);
        let u = u.clamp(self.config.u_min, self.config.u_max);
        self.u = u;
        self.y_prev = Some((y, y1));
        let i = (u - self.config.deadband * sgn(y - r)).clamp(self.config.u_min, self.config.u_max);
        ServoOutput { u, i }
    }
}

/// `sgn` with `sgn(0) = 0`.
fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn servo(gains: Gains, deadband: f64) -> IpdServo {
        IpdServo::new(ServoConfig {
            gains,
            deadband,
            ..ServoConfig::default()
        })
        .unwrap()
    }

    #[test]
    fn difference_form_by_hand() {
        let mut s = servo(Gains::from_array([2.0, 0.1, 3.0]), 0.0);
        // k = 0: y(−1) = y(−2) = y(0) = 0, so u = 0.1 · (5 − 0) = 0.5.
        assert_eq!(s.handle_sample(5.0, 0.0).u, 0.5);
        // k = 1: u = 0.5 − 2·(1 − 0) + 0.1·(5 − 1) − 3·(1 − 0 + 0) = 0.5 − 2 + 0.4 − 3 = −4.1.
        assert!((s.handle_sample(5.0, 1.0).u + 4.1).abs() < 1e-12);
        // k = 2, y = 1.5: u = −4.1 − 2·0.5 + 0.1·3.5 − 3·(1.5 − 2 + 0) = −4.1 − 1 + 0.35 + 1.5.
        assert!((s.handle_sample(5.0, 1.5).u + 3.25).abs() < 1e-12);
    }

    #[test]
    fn deadband_term_is_on_the_output_only() {
        let mut s = servo(Gains::from_array([0.0, 0.1, 0.0]), 2.0);
        // y below r: push up by I_a.
        let out = s.handle_sample(1.0, 0.0);
        assert_eq!((out.u, out.i), (0.1, 2.1));
        // y above r: the state keeps integrating the error, the output gets −I_a.
        let out = s.handle_sample(1.0, 2.0);
        assert!((out.u - 0.0).abs() < 1e-12);
        assert!((out.i + 2.0).abs() < 1e-12);
        // y = r: no term.
        let out = s.handle_sample(1.0, 1.0);
        assert_eq!(out.i, out.u);
    }

    #[test]
    fn no_kick_from_a_reference_step() {
        // With y at rest a reference step moves u only by K_I times the step.
        let mut s = servo(THESIS_GOOD_GAINS, 0.0);
        s.handle_sample(0.0, 0.0);
        let out = s.handle_sample(5.0, 0.0);
        assert!((out.u - 0.077 * 5.0).abs() < 1e-12);
    }

    #[test]
    fn gains_outside_the_thesis_ranges_are_refused() {
        let mut s = servo(THESIS_GOOD_GAINS, 2.0);
        let e = s
            .set_gains(Gains::from_array([4.0, 1.5, 10.0]))
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "servo gain ki = 1.5 is outside its range: expected 0 to 1"
        );
        assert_eq!(s.gains(), THESIS_GOOD_GAINS);
        assert!(s.set_gains(Gains::from_array([10.0, 1.0, 80.0])).is_ok());
        assert!(s.set_gains(Gains::from_array([-0.1, 0.0, 0.0])).is_err());
        assert!(
            s.set_gains(Gains::from_array([f64::NAN, 0.0, 0.0]))
                .is_err()
        );
    }

    #[test]
    fn limits_clamp_state_and_output() {
        let mut s = IpdServo::new(ServoConfig {
            gains: Gains::from_array([0.0, 1.0, 0.0]),
            deadband: 2.0,
            u_min: -3.0,
            u_max: 3.0,
        })
        .unwrap();
        assert_eq!(s.handle_sample(10.0, 0.0), ServoOutput { u: 3.0, i: 3.0 });
        // The state did not wind up beyond the limit: one sample of opposite error brings it down.
        let out = s.handle_sample(0.0, 1.0);
        assert_eq!(out.u, 2.0);
        assert_eq!(out.i, 0.0);
        assert!(
            IpdServo::new(ServoConfig {
                u_min: 1.0,
                u_max: 0.0,
                ..ServoConfig::default()
            })
            .is_err()
        );
    }
}
