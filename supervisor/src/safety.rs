//! A Simplex-style safety layer for the servo, beyond the thesis: it sits on the controller
//! node beside the servo, so it works whatever happens to the supervision.
//!
//! * **Before a gain change is accepted** (from MRAFC, the gain schedule or an operator's
//!   parameter change), [`SafetyLayer::check_gains`] checks it against the thesis's ranges
//!   (`K_P ∈ [0, 10]`, `K_I ∈ [0, 1]`, `K_D ∈ [0, 80]`) and then the closed loop of the I-PD servo
//!   (thesis (7.1)) with the linearised plant model ([`PlantModel`], the hydraulic axis without
//!   its dead-band, saturation and end stops), discretised at the servo period: a change whose
//!   closed loop has an eigenvalue on or outside `max-radius` (1 by default) is refused.
//! * **Before a mode switch is accepted** ([`SafetyLayer::check_mode`]) the latch is checked:
//!   while the fallback is latched every mode but ALL-OFF is refused. With `check_mrfc`, MRFC
//!   is also checked before it is engaged, and every gain change while it is engaged: the
//!   closed loop of the servo with MRFC linearised at zero model error ([`MrfcLinear`],
//!   [`closed_loop_radius_with_mrfc`]). Off by default: the thesis's MRFC is unstable in the
//!   small (a radius of 1.084 with the good gains at 200 Hz on the hydraulic X axis) and works
//!   as a limit cycle its clamps bound, so the check would refuse the thesis's own case study.
//! * **The envelope**: every servo period [`SafetyLayer::handle_sample`] compares the model
//!   error `|y_m − y|` and the servo's output `|i|` with their limits; when one is left, the
//!   layer falls back to the known-good baseline gains with ALL-OFF (the caller applies them)
//!   and latches. Latched, it refuses every other gain and mode; it re-arms only when asked
//!   ([`SafetyLayer::rearm`], by the operator) and not before the minimum latch time.
//!
//! Every refusal and fallback is counted ([`SafetyCounters`]).

use nalgebra::DMatrix;
use ncs_protocol::time::TimeDelta;

use crate::mrfc::MrfcLinear;
use crate::selector::Mode;
use crate::servo::{Gains, ServoError, check_gains};

/// The linearised plant of the stability check: the hydraulic axis from valve current to
/// position, `i → delay → valve (ω_v, ζ_v) → flow gain K → load lag τ_m → ∫ → y`, without
/// its dead-band, saturation and end stops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantModel {
    /// `K`, steady piston velocity per mA (mm/s per mA).
    pub velocity_gain: f64,
    /// `ω_v / 2π`, the valve's natural frequency (Hz).
    pub valve_frequency_hz: f64,
    /// `ζ_v`, the valve's damping ratio.
    pub valve_damping: f64,
    /// `τ_m`, the load lag.
    pub load_time_constant: TimeDelta,
    /// Everything between the servo's output and the measurement it sees (transport delay,
    /// sensor to tick, tick to actuator), rounded up to whole servo periods.
    pub delay: TimeDelta,
}

impl PlantModel {
    /// The X axis of `plant-sim`'s `hydraulic` model (its calibrated defaults), with the loop
    /// delay of its 6 ms transport delay plus one servo period of 5 ms (a sample reaches the
    /// tick after the one at its own instant): 11 ms, three periods at 200 Hz.
    pub const HYDRAULIC_X: PlantModel = PlantModel {
        velocity_gain: 3.114,
        valve_frequency_hz: 24.04,
        valve_damping: 0.552,
        load_time_constant: TimeDelta::from_micros(10_140),
        delay: TimeDelta::from_millis(11),
    };
}

impl Default for PlantModel {
    fn default() -> Self {
        PlantModel::HYDRAULIC_X
    }
}

/// The safety layer's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyConfig {
    /// The known-good gains it falls back to.
    pub baseline: Gains,
    /// The plant of the closed-loop check.
    pub plant: PlantModel,
    /// Whether gain changes are checked against the closed loop (the ranges always are).
    pub check_stability: bool,
    /// Whether engaging MRFC, and a gain change while it is engaged, is checked against the
    /// closed loop with MRFC linearised at zero model error.
    pub check_mrfc: bool,
    /// A gain set whose closed loop has an eigenvalue of this magnitude or more is refused.
    pub max_radius: f64,
    /// The envelope of `|y_m − y|` (plant units); infinite for none.
    pub error_limit: f64,
    /// The envelope of the servo's output `|i|` (mA); infinite for none.
    pub input_limit: f64,
    /// The least time the fallback holds before it can be re-armed.
    pub latch: TimeDelta,
}

impl Default for SafetyConfig {
    /// The thesis's good gains as the baseline, the hydraulic X axis, stability checked with
    /// `max-radius = 1`, no envelope, a 5 s latch.
    fn default() -> Self {
        SafetyConfig {
            baseline: crate::servo::THESIS_GOOD_GAINS,
            plant: PlantModel::HYDRAULIC_X,
            check_stability: true,
            check_mrfc: false,
            max_radius: 1.0,
            error_limit: f64::INFINITY,
            input_limit: f64::INFINITY,
            latch: TimeDelta::from_millis(5_000),
        }
    }
}

/// Why the safety layer cannot be built or a model not checked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SafetyError {
    /// A setting is out of its domain.
    #[error("safety {name} = {value}: expected {expected}")]
    Value {
        /// The setting's key.
        name: &'static str,
        /// Its value, as text.
        value: String,
        /// What it must be.
        expected: &'static str,
    },
    /// The baseline itself is refused.
    #[error("safety baseline {gains:?}: {refusal}")]
    Baseline {
        /// The baseline gains.
        gains: Gains,
        /// Why.
        refusal: Refusal,
    },
}

/// Why a gain change or a mode switch is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Refusal {
    /// A gain is outside its range.
    #[error("{0}")]
    Range(ServoError),
    /// The closed loop with the plant model would be unstable.
    #[error(
        "closed loop with the plant model has an eigenvalue of magnitude {radius:.6}: expected below {max_radius}"
    )]
    Unstable {
        /// The largest eigenvalue magnitude.
        radius: f64,
        /// The limit.
        max_radius: f64,
    },
    /// The closed loop with MRFC engaged, linearised at zero model error, would be unstable.
    #[error(
        "closed loop with MRFC (linearised at zero model error) and the plant model has an eigenvalue of magnitude {radius:.6}: expected below {max_radius}"
    )]
    UnstableWithMrfc {
        /// The largest eigenvalue magnitude.
        radius: f64,
        /// The limit.
        max_radius: f64,
    },
    /// The fallback is latched.
    #[error("the safety fallback is latched: only the baseline with ALL-OFF runs until re-armed")]
    Latched,
}

/// Why the envelope was left.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Breach {
    /// `|y_m − y|` beyond the error limit.
    Error(f64),
    /// `|i|` beyond the input limit.
    Input(f64),
}

/// Why a re-arm was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum RearmError {
    /// Nothing is latched.
    #[error("the safety fallback is not latched")]
    NotLatched,
    /// The minimum latch time has not passed.
    #[error("the safety fallback holds for {remaining} more servo periods")]
    TooEarly {
        /// Servo periods left.
        remaining: u64,
    },
}

/// What the safety layer counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SafetyCounters {
    /// Gain changes refused for a gain outside its range.
    pub refused_range: u64,
    /// Gain changes and MRFC engagements refused for an unstable closed loop.
    pub refused_unstable: u64,
    /// Gain changes and mode switches refused while latched.
    pub refused_latched: u64,
    /// Fallbacks to the baseline.
    pub fallbacks: u64,
    /// Re-arms.
    pub rearms: u64,
}

impl SafetyCounters {
    /// All refusals.
    pub fn refusals(&self) -> u64 {
        self.refused_range + self.refused_unstable + self.refused_latched
    }
}

/// The largest eigenvalue magnitude of the closed loop of the I-PD servo with `gains` around
/// `plant`, both at `period`. The loop's state: the plant's four (spool position and rate,
/// piston velocity, position), the servo's last `max(d, 1)` outputs (the delay line of the
/// `d`-period delay, whose first is the velocity form's `u(k−1)`), and `y(k−1)`, `y(k−2)`.
pub fn closed_loop_radius(
    plant: &PlantModel,
    gains: &Gains,
    period: TimeDelta,
) -> Result<f64, SafetyError> {
    closed_loop_radius_with_mrfc(plant, gains, None, period)
}

/// [`closed_loop_radius`] with MRFC engaged in front of the servo, linearised at zero model
/// error ([`MrfcLinear`]): its correction enters the servo's integral term, `K_I r_c`, and
/// depends on `y` through `ε = y_m − y` (the model's output is the loop's input). Incremental
/// MRFC adds its accumulated correction as one more state.
pub fn closed_loop_radius_with_mrfc(
    plant: &PlantModel,
    gains: &Gains,
    mrfc: Option<&MrfcLinear>,
    period: TimeDelta,
) -> Result<f64, SafetyError> {
    let t = period.as_secs_f64();
    let tau = plant.load_time_constant.as_secs_f64();
    let w = 2.0 * std::f64::consts::PI * plant.valve_frequency_hz;
    let checks = [
        ("period", t, t > 0.0),
        (
            "plant.velocity-gain",
            plant.velocity_gain,
            plant.velocity_gain.is_finite(),
        ),
        (
            "plant.valve-frequency",
            plant.valve_frequency_hz,
            w > 0.0 && w.is_finite(),
        ),
        (
            "plant.valve-damping",
            plant.valve_damping,
            plant.valve_damping >= 0.0,
        ),
        ("plant.load-time-constant", tau, tau > 0.0),
    ];
    for (name, value, ok) in checks {
        if !(ok && value.is_finite()) {
            return Err(SafetyError::Value {
                name,
                value: value.to_string(),
                expected: "a positive finite value",
            });
        }
    }
    let d_nanos = plant.delay.as_nanos();
    if d_nanos < 0 {
        return Err(SafetyError::Value {
            name: "plant.delay",
            value: format!("{d_nanos} ns"),
            expected: "a delay of 0 or more",
        });
    }
    let p = period.as_nanos();
    let d = usize::try_from((d_nanos + p - 1) / p)
        .unwrap_or(usize::MAX)
        .min(1000);
    // Continuous model and its zero-order hold.
    let mut a = DMatrix::<f64>::zeros(4, 4);
    a[(0, 1)] = 1.0;
    a[(1, 0)] = -w * w;
    a[(1, 1)] = -2.0 * plant.valve_damping * w;
    a[(2, 0)] = plant.velocity_gain / tau;
    a[(2, 2)] = -1.0 / tau;
    a[(3, 2)] = 1.0;
    let mut aug = DMatrix::<f64>::zeros(5, 5);
    aug.view_mut((0, 0), (4, 4)).copy_from(&(a * t));
    aug[(1, 4)] = w * w * t;
    let e = aug.exp();
    let phi = e.view((0, 0), (4, 4)).into_owned();
    let gamma = e.view((0, 4), (4, 1)).into_owned();

    let l = d.max(1);
    let incremental = mrfc.is_some_and(|m| m.incremental);
    let n = 4 + l + 2 + usize::from(incremental);
    let (b1, yp1, yp2, acc) = (4, 4 + l, 5 + l, 6 + l);
    let Gains { kp, ki, kd } = *gains;
    // u(k) = u(k−1) − (K_P + K_I + K_D) y(k) + (K_P + 2 K_D) y(k−1) − K_D y(k−2) (+ K_I r_c).
    let mut u = vec![0.0; n];
    u[b1] = 1.0;
    u[3] = -(kp + ki + kd);
    u[yp1] = kp + 2.0 * kd;
    u[yp2] = -kd;
    // MRFC's correction, in y: −(a + b/T) y(k) + (b/T) y(k−1), plus δr(k−1) if incremental.
    let mut correction = vec![0.0; n];
    if let Some(m) = mrfc {
        correction[3] = -(m.error + m.rate / t);
        correction[yp1] = m.rate / t;
        if incremental {
            correction[acc] = 1.0;
        }
        for (uj, cj) in u.iter_mut().zip(&correction) {
            *uj += ki * cj;
        }
    }
    let mut m = DMatrix::<f64>::zeros(n, n);
    for i in 0..4 {
        for j in 0..4 {
            m[(i, j)] = phi[(i, j)];
        }
        if d == 0 {
            for (j, uj) in u.iter().enumerate() {
                m[(i, j)] += gamma[(i, 0)] * uj;
            }
        } else {
            m[(i, 4 + d - 1)] += gamma[(i, 0)];
        }
    }
    for (j, uj) in u.iter().enumerate() {
        m[(b1, j)] = *uj;
    }
    for j in 1..l {
        m[(4 + j, 4 + j - 1)] = 1.0;
    }
    m[(yp1, 3)] = 1.0;
    m[(yp2, yp1)] = 1.0;
    if incremental {
        for (j, cj) in correction.iter().enumerate() {
            m[(acc, j)] = *cj;
        }
    }
    let radius = m
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max);
    Ok(radius)
}

/// The safety layer of one servo channel. See the module docs.
#[derive(Clone, Debug)]
pub struct SafetyLayer {
    config: SafetyConfig,
    period: TimeDelta,
    latch_periods: u64,
    latched_at: Option<u64>,
    counters: SafetyCounters,
}

impl SafetyLayer {
    /// Checks the settings and the baseline (it must pass its own checks).
    pub fn new(config: SafetyConfig, period: TimeDelta) -> Result<Self, SafetyError> {
        let positive = |name, v: f64| {
            if v.is_nan() || v <= 0.0 {
                Err(SafetyError::Value {
                    name,
                    value: v.to_string(),
                    expected: "a positive value (inf: no limit)",
                })
            } else {
                Ok(())
            }
        };
        positive("error-limit", config.error_limit)?;
        positive("input-limit", config.input_limit)?;
        positive("max-radius", config.max_radius)?;
        if config.latch < TimeDelta::ZERO {
            return Err(SafetyError::Value {
                name: "latch",
                value: format!("{} ns", config.latch.as_nanos()),
                expected: "a duration of 0 or more",
            });
        }
        let p = period.as_nanos().max(1);
        let latch_periods = u64::try_from((config.latch.as_nanos() + p - 1) / p).unwrap_or(0);
        let mut layer = SafetyLayer {
            config,
            period,
            latch_periods,
            latched_at: None,
            counters: SafetyCounters::default(),
        };
        layer
            .judge(&config.baseline, None)
            .map_err(|refusal| SafetyError::Baseline {
                gains: config.baseline,
                refusal,
            })?;
        Ok(layer)
    }

    /// The settings.
    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    /// The counts so far.
    pub fn counters(&self) -> SafetyCounters {
        self.counters
    }

    /// Whether the fallback is latched.
    pub fn latched(&self) -> bool {
        self.latched_at.is_some()
    }

    /// The closed loop's largest eigenvalue magnitude with `gains`.
    pub fn radius(&self, gains: &Gains) -> Result<f64, SafetyError> {
        closed_loop_radius(&self.config.plant, gains, self.period)
    }

    fn judge(&mut self, gains: &Gains, mrfc: Option<&MrfcLinear>) -> Result<(), Refusal> {
        check_gains(gains).map_err(Refusal::Range)?;
        if self.config.check_stability {
            let radius = self.radius(gains).unwrap_or(f64::INFINITY);
            if radius.is_nan() || radius >= self.config.max_radius {
                return Err(Refusal::Unstable {
                    radius,
                    max_radius: self.config.max_radius,
                });
            }
        }
        if let Some(mrfc) = mrfc.filter(|_| self.config.check_mrfc) {
            self.judge_mrfc(gains, mrfc)?;
        }
        Ok(())
    }

    fn judge_mrfc(&self, gains: &Gains, mrfc: &MrfcLinear) -> Result<(), Refusal> {
        let radius =
            closed_loop_radius_with_mrfc(&self.config.plant, gains, Some(mrfc), self.period)
                .unwrap_or(f64::INFINITY);
        if radius.is_nan() || radius >= self.config.max_radius {
            return Err(Refusal::UnstableWithMrfc {
                radius,
                max_radius: self.config.max_radius,
            });
        }
        Ok(())
    }

    /// May the servo take `gains`? `mrfc` is MRFC's linearisation when it is engaged (checked
    /// with `check_mrfc` only). Counted when refused.
    pub fn check_gains(&mut self, gains: &Gains, mrfc: Option<&MrfcLinear>) -> Result<(), Refusal> {
        if self.latched() {
            self.counters.refused_latched += 1;
            return Err(Refusal::Latched);
        }
        let result = self.judge(gains, mrfc);
        match result {
            Err(Refusal::Range(_)) => self.counters.refused_range += 1,
            Err(Refusal::Unstable { .. } | Refusal::UnstableWithMrfc { .. }) => {
                self.counters.refused_unstable += 1
            }
            _ => {}
        }
        result
    }

    /// May the supervision switch to `mode`, with the servo's `gains` in force and MRFC as
    /// `mrfc` (its linearisation; checked when the mode is MRFC and `check_mrfc` is set)?
    /// Counted when refused.
    pub fn check_mode(
        &mut self,
        mode: Mode,
        gains: &Gains,
        mrfc: &MrfcLinear,
    ) -> Result<(), Refusal> {
        if self.latched() && mode != Mode::AllOff {
            self.counters.refused_latched += 1;
            return Err(Refusal::Latched);
        }
        if mode == Mode::Mrfc && self.config.check_mrfc {
            self.judge_mrfc(gains, mrfc).inspect_err(|_| {
                self.counters.refused_unstable += 1;
            })?;
        }
        Ok(())
    }

    /// Servo period `k`: the model error `y_m − y` and the servo's output `i`. When the
    /// envelope is left (and nothing is latched yet) the breach: the caller then puts the
    /// baseline gains ([`SafetyConfig::baseline`]) and ALL-OFF in force.
    pub fn handle_sample(&mut self, k: u64, model_error: f64, input: f64) -> Option<Breach> {
        if self.latched() {
            return None;
        }
        let beyond = |v: f64, limit: f64| v.is_nan() || v.abs() > limit;
        let breach = if beyond(model_error, self.config.error_limit) {
            Breach::Error(model_error)
        } else if beyond(input, self.config.input_limit) {
            Breach::Input(input)
        } else {
            return None;
        };
        self.latched_at = Some(k);
        self.counters.fallbacks += 1;
        Some(breach)
    }

    /// The operator re-arms at servo period `k`: allowed once the latch time has passed.
    pub fn rearm(&mut self, k: u64) -> Result<(), RearmError> {
        let since = self.latched_at.ok_or(RearmError::NotLatched)?;
        let due = since.saturating_add(self.latch_periods);
        if k < due {
            return Err(RearmError::TooEarly { remaining: due - k });
        }
        self.latched_at = None;
        self.counters.rearms += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: TimeDelta = TimeDelta::from_millis(5);

    fn radius(k: [f64; 3], delay_ms: i64) -> f64 {
        let plant = PlantModel {
            delay: TimeDelta::from_millis(delay_ms),
            ..PlantModel::HYDRAULIC_X
        };
        closed_loop_radius(&plant, &Gains::from_array(k), H).unwrap()
    }

    #[test]
    fn the_open_loop_has_the_integrator_on_the_unit_circle() {
        // No gains: the servo's u(k-1) and the integrator both sit at 1, the rest inside.
        assert!((radius([0.0, 0.0, 0.0], 11) - 1.0).abs() < 1e-9);
        // K_I = 0: the velocity form keeps a pole at 1 (no integral action): refused.
        assert!((radius([4.3, 0.0, 2.2], 11) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn the_thesis_gain_sets_on_the_hydraulic_x_axis() {
        // Good and over-damped: stable; the oscillatory set of the case study is just unstable
        // in the linear model (the dead-band and saturation bound its oscillation on the plant).
        assert!(radius([4.3, 0.077, 2.2], 11) < 0.98);
        assert!(radius([4.0, 0.02, 10.0], 11) < 1.0);
        let r = radius([0.1, 0.08, 30.0], 11);
        assert!(r > 1.0 && r < 1.01, "{r}");
        // The top of every range is stable without delay and unstable with the 11 ms.
        assert!(radius([10.0, 1.0, 80.0], 0) < 1.0);
        assert!(radius([10.0, 1.0, 80.0], 11) > 1.0);
        // 5 ms is one period, 6 ms and 10 ms two: rounded up.
        assert_eq!(radius([10.0, 1.0, 80.0], 6), radius([10.0, 1.0, 80.0], 10));
        assert_ne!(radius([10.0, 1.0, 80.0], 5), radius([10.0, 1.0, 80.0], 6));
    }

    fn layer(error_limit: f64) -> SafetyLayer {
        let config = SafetyConfig {
            error_limit,
            input_limit: 40.0,
            latch: TimeDelta::from_millis(1_000),
            ..SafetyConfig::default()
        };
        SafetyLayer::new(config, H).unwrap()
    }

    #[test]
    fn refuses_out_of_range_and_unstable_gains_and_counts_them() {
        let mut s = layer(2.0);
        assert_eq!(
            s.check_gains(&Gains::from_array([4.0, 0.02, 10.0]), None),
            Ok(())
        );
        let e = s
            .check_gains(&Gains::from_array([4.0, 1.5, 10.0]), None)
            .unwrap_err();
        assert!(e.to_string().contains("ki = 1.5"), "{e}");
        let e = s
            .check_gains(&Gains::from_array([0.1, 0.08, 30.0]), None)
            .unwrap_err();
        assert!(
            matches!(e, Refusal::Unstable { radius, .. } if radius > 1.0),
            "{e}"
        );
        let c = s.counters();
        assert_eq!(
            (c.refused_range, c.refused_unstable, c.refusals()),
            (1, 1, 2)
        );
        // Without `check_mrfc` MRFC is not checked, and a gain set is checked without it.
        let good = crate::servo::THESIS_GOOD_GAINS;
        assert_eq!(s.check_mode(Mode::Mrfc, &good, &thesis_mrfc(false)), Ok(()));
        assert_eq!(s.check_gains(&good, Some(&thesis_mrfc(false))), Ok(()));
    }

    fn thesis_mrfc(incremental: bool) -> MrfcLinear {
        let config = crate::mrfc::MrfcConfig {
            output: if incremental {
                crate::mrfc::OutputMode::Incremental
            } else {
                crate::mrfc::OutputMode::Additive
            },
            ..Default::default()
        };
        crate::mrfc::Mrfc::new(config, H).unwrap().linearised()
    }

    fn radius_with(k: [f64; 3], mrfc: &MrfcLinear) -> f64 {
        closed_loop_radius_with_mrfc(
            &PlantModel::HYDRAULIC_X,
            &Gains::from_array(k),
            Some(mrfc),
            H,
        )
        .unwrap()
    }

    #[test]
    fn mrfc_linearised_acts_as_more_integral_and_more_proportional_gain() {
        // Additive MRFC enters as K_I r_c with r_c − r = a ε + b Δε, ε = y_m − y: the slope a
        // on ε adds K_I a to the integral gain's y(k) term, exactly as K_I (1 + a) would; the
        // slope b on Δε adds K_I b / T to y(k) and takes it from y(k − 1), as K_P + K_I b / T.
        let k = [4.3, 0.077, 2.2];
        let a = MrfcLinear {
            error: 2.0,
            rate: 0.0,
            incremental: false,
        };
        assert!((radius_with(k, &a) - radius([4.3, 0.077 * 3.0, 2.2], 11)).abs() < 1e-12);
        let b = MrfcLinear {
            error: 0.0,
            rate: 0.01,
            incremental: false,
        };
        let kp = 4.3 + 0.077 * 0.01 / 0.005;
        assert!((radius_with(k, &b) - radius([kp, 0.077, 2.2], 11)).abs() < 1e-12);
        // No MRFC at all: the servo's loop.
        let none = MrfcLinear {
            error: 0.0,
            rate: 0.0,
            incremental: false,
        };
        assert!((radius_with(k, &none) - radius(k, 11)).abs() < 1e-12);
    }

    #[test]
    fn the_thesis_mrfc_is_unstable_in_the_small_with_the_good_gains() {
        // The table's slope at the origin is 1.2639 in normalised units on both inputs (the
        // rule base is symmetric in ε and Δε): with the gains 1.5, 0.1 and 12, a = 22.75 and
        // b = 1.517 s.
        let lin = thesis_mrfc(false);
        assert!((lin.error - 12.0 * 1.5 * 1.26386).abs() < 1e-3, "{lin:?}");
        assert!((lin.rate - 12.0 * 0.1 * 1.26386).abs() < 1e-4, "{lin:?}");
        let good = radius_with([4.3, 0.077, 2.2], &lin);
        assert!(good > 1.08 && good < 1.09, "{good}");
        let over_damped = radius_with([4.0, 0.02, 10.0], &lin);
        assert!(over_damped < 0.97, "{over_damped}");
        // Incremental adds the accumulator: less stable still.
        assert!(radius_with([4.3, 0.077, 2.2], &thesis_mrfc(true)) > good);
    }

    #[test]
    fn with_check_mrfc_engaging_mrfc_and_gains_under_it_are_checked() {
        let config = SafetyConfig {
            check_mrfc: true,
            ..SafetyConfig::default()
        };
        let mut s = SafetyLayer::new(config, H).unwrap();
        let lin = thesis_mrfc(false);
        let good = crate::servo::THESIS_GOOD_GAINS;
        let over_damped = Gains::from_array([4.0, 0.02, 10.0]);
        let e = s.check_mode(Mode::Mrfc, &good, &lin).unwrap_err();
        assert!(
            matches!(e, Refusal::UnstableWithMrfc { radius, .. } if radius > 1.08),
            "{e}"
        );
        assert!(e.to_string().contains("with MRFC"), "{e}");
        assert_eq!(s.check_mode(Mode::Mrfc, &over_damped, &lin), Ok(()));
        assert_eq!(s.check_mode(Mode::Mrafc, &good, &lin), Ok(()));
        // A gain change while MRFC is engaged is checked with it, without it only alone.
        assert!(matches!(
            s.check_gains(&good, Some(&lin)),
            Err(Refusal::UnstableWithMrfc { .. })
        ));
        assert_eq!(s.check_gains(&good, None), Ok(()));
        assert_eq!(s.counters().refused_unstable, 2);
    }

    #[test]
    fn leaving_the_envelope_latches_the_fallback_until_rearmed() {
        let mut s = layer(2.0);
        assert_eq!(s.handle_sample(10, 1.99, 39.0), None);
        assert_eq!(s.handle_sample(11, -2.5, 0.0), Some(Breach::Error(-2.5)));
        assert!(s.latched());
        // Latched: no second fallback, every change and mode but ALL-OFF refused.
        assert_eq!(s.handle_sample(12, 9.0, 99.0), None);
        let good = crate::servo::THESIS_GOOD_GAINS;
        assert_eq!(s.check_gains(&good, None), Err(Refusal::Latched));
        let lin = thesis_mrfc(false);
        assert_eq!(
            s.check_mode(Mode::Mrafc, &good, &lin),
            Err(Refusal::Latched)
        );
        assert_eq!(s.check_mode(Mode::AllOff, &good, &lin), Ok(()));
        // 1 s is 200 periods: not before period 211.
        assert_eq!(s.rearm(210), Err(RearmError::TooEarly { remaining: 1 }));
        assert_eq!(s.rearm(211), Ok(()));
        assert_eq!(s.rearm(212), Err(RearmError::NotLatched));
        assert_eq!(s.handle_sample(300, 0.0, -41.0), Some(Breach::Input(-41.0)));
        let c = s.counters();
        assert_eq!((c.fallbacks, c.rearms, c.refused_latched), (2, 1, 2));
        // NaN leaves the envelope too.
        let mut s = layer(f64::INFINITY);
        assert!(matches!(
            s.handle_sample(0, f64::NAN, 0.0),
            Some(Breach::Error(_))
        ));
    }

    #[test]
    fn a_bad_baseline_or_setting_is_refused_by_name() {
        let config = SafetyConfig {
            baseline: Gains::from_array([0.1, 0.08, 30.0]),
            ..SafetyConfig::default()
        };
        let e = SafetyLayer::new(config, H).unwrap_err().to_string();
        assert!(
            e.starts_with("safety baseline") && e.contains("eigenvalue"),
            "{e}"
        );
        let config = SafetyConfig {
            error_limit: 0.0,
            ..SafetyConfig::default()
        };
        let e = SafetyLayer::new(config, H).unwrap_err().to_string();
        assert_eq!(
            e,
            "safety error-limit = 0: expected a positive value (inf: no limit)"
        );
    }

    #[test]
    fn the_default_plant_is_plant_sims_hydraulic_x_axis() {
        let x = plant_sim::hydraulic::HydraulicAxisParams::X;
        let p = PlantModel::HYDRAULIC_X;
        assert_eq!(p.velocity_gain, x.velocity_gain);
        assert_eq!(p.valve_frequency_hz, x.valve_frequency_hz);
        assert_eq!(p.valve_damping, x.valve_damping);
        assert_eq!(
            p.load_time_constant.as_secs_f64() * 1e3,
            x.load_time_constant_ms
        );
        assert_eq!(
            p.delay,
            TimeDelta::from_millis(i64::from(x.transport_delay_ms) + 5)
        );
    }
}
