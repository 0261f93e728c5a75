//! The autonomous adaptation of MRFC's output scaling gain from the measured performance
//! (thesis Ch. 8's future work: in the thesis the normalisation and scaling gains of MRFC are
//! set by the human expert, and no autonomous tuner is used).
//!
//! It is built the way MRAFC is (thesis Ch. 7): once per full step response, from the
//! performance evaluator's indices of deviation, a bounded rule-based update; but it adapts
//! the signal adapter in front of the servo, not the servo, so it learns only from a response
//! recorded with MRFC engaged for the whole window (the response of the adapted loop), the
//! opposite of MRAFC's condition.
//!
//! MRFC's correction is a feedback of the model error `ε` into the servo's reference: too
//! weak, the plant keeps the speed of its own servo (faster or slower than the model, the
//! rise-time index away from 0 in either direction); too strong, it reaches the model's speed
//! but does not settle (the correction chatters on the noise: the settling-time index large
//! while the rise-time index is not). With `dz` the dead zone (`|x| ≤ d` reads 0, beyond it
//! `x` moved towards 0 by `d`) on indices clamped to `[−1, 1]`:
//!
//! ```text
//! off_speed = dz(|DI_RT|)                     the plant misses the model's speed
//! unsettled = max(dz(DI_ST − |DI_RT|), 0)     on speed, not settled
//! ln K_u ← ln K_u + η clamp(off_speed − unsettled, −1, 1)
//! ```
//!
//! then clamped to `[K_u₀/ρ, K_u₀ ρ]` around the configured `K_u₀`. The two normalisation
//! gains stay as configured: near zero the table is close to linear, so the correction's gain
//! on `ε` is the product `K_u K_ε`, which `K_u` already adapts, and the rate term's
//! normalisation changes the error the case study measures less than `K_u` does
//! (`docs/supervisor.md`). No update while the step's ITAE is below a neutral zone, from a
//! response with a non-finite index or ITAE, from a window MRFC was not engaged for
//! throughout, or (the caller's part, [`crate::supervision::Supervision`]) from a broken
//! window. The overshoot, damped-frequency and damping indices are not used: against the
//! reference model's 0.1 % overshoot a plant's overshoot index swings between −4 and +0.7
//! from noise alone, and without a peak they take the evaluator's defaults.

use crate::attributes::Attribute;
use crate::evaluator::Indices;
use crate::mrfc::Scaling;

/// The adaptation's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScalingAdaptConfig {
    /// `η`: the largest change of `ln K_u` per step (1: a factor of e).
    pub step: f64,
    /// `d`: indices within `±d` of 0 count as agreement.
    pub dead_zone: f64,
    /// No update while the step's ITAE is below it (mm·s²).
    pub itae_threshold: f64,
    /// `ρ`: `K_u` stays within `[K_u₀/ρ, K_u₀ ρ]` of its configured value (1 or more).
    pub range: f64,
}

impl Default for ScalingAdaptConfig {
    /// `η = 1`, a dead zone of 0.1, neutral below 0.05 mm·s² (MRAFC's), `ρ = 4`.
    fn default() -> Self {
        ScalingAdaptConfig {
            step: 1.0,
            dead_zone: 0.1,
            itae_threshold: 0.05,
            range: 4.0,
        }
    }
}

/// Why an adaptation setting is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ScalingAdaptError {
    /// A setting is negative or not finite.
    #[error("mrfc.adapt {name} = {value}: expected a finite value of 0 or more")]
    Value {
        /// The setting.
        name: &'static str,
        /// The refused value.
        value: f64,
    },
    /// The range is below 1.
    #[error("mrfc.adapt range = {0}: expected a finite factor of 1 or more")]
    Range(f64),
}

/// Why a step changed no scaling gain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ScalingSkip {
    /// MRFC was not engaged for the whole window.
    NotUnderMrfc,
    /// The ITAE is in the neutral zone.
    NeutralZone {
        /// The step's ITAE.
        itae: f64,
    },
    /// An index or the ITAE is not finite.
    NonFinite,
    /// Every rule's input is within the dead zone.
    DeadZone,
}

/// The outcome of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ScalingOutcome {
    /// New gains.
    Updated {
        /// The gains before.
        previous: Scaling,
        /// The gains after, within their bounds.
        scaling: Scaling,
        /// `off_speed` of the rule.
        off_speed: f64,
        /// `unsettled` of the rule.
        unsettled: f64,
    },
    /// No change, and why.
    Skipped(ScalingSkip),
}

/// Counts of the adaptation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ScalingCounters {
    /// Steps that changed the gains.
    pub updates: u64,
    /// Steps not recorded under MRFC throughout.
    pub not_under_mrfc: u64,
    /// Steps in the neutral zone or the dead zone.
    pub neutral: u64,
}

/// `x` moved towards 0 by `d`, 0 within `±d`.
fn dead_zone(x: f64, d: f64) -> f64 {
    x.signum() * (x.abs() - d).max(0.0)
}

/// The adapter of one channel's MRFC scaling gains, called once per measured step response.
#[derive(Clone, Debug)]
pub struct ScalingAdapter {
    config: ScalingAdaptConfig,
    configured: Scaling,
    current: Scaling,
    counters: ScalingCounters,
}

impl ScalingAdapter {
    /// Checks the settings; `configured` are the gains MRFC starts with, the centre of the
    /// bounds.
    pub fn new(config: ScalingAdaptConfig, configured: Scaling) -> Result<Self, ScalingAdaptError> {
        for (name, value) in [
            ("step", config.step),
            ("dead-zone", config.dead_zone),
            ("itae-threshold", config.itae_threshold),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ScalingAdaptError::Value { name, value });
            }
        }
        if !(config.range.is_finite() && config.range >= 1.0) {
            return Err(ScalingAdaptError::Range(config.range));
        }
        Ok(ScalingAdapter {
            config,
            configured,
            current: configured,
            counters: ScalingCounters::default(),
        })
    }

    /// The gains the adapter last proposed (the configured ones before the first update).
    pub fn scaling(&self) -> Scaling {
        self.current
    }

    /// The counts so far.
    pub fn counters(&self) -> ScalingCounters {
        self.counters
    }

    /// The bounds of `K_u`, `[K_u₀/ρ, K_u₀ ρ]`.
    pub fn bounds(&self) -> (f64, f64) {
        let (k, rho) = (self.configured.output, self.config.range);
        (k / rho, k * rho)
    }

    /// One full step response: its indices, its ITAE, and whether MRFC was engaged for the
    /// whole window.
    pub fn handle_step(
        &mut self,
        indices: &Indices,
        itae: f64,
        under_mrfc_throughout: bool,
    ) -> ScalingOutcome {
        if !under_mrfc_throughout {
            self.counters.not_under_mrfc += 1;
            return ScalingOutcome::Skipped(ScalingSkip::NotUnderMrfc);
        }
        let rise = indices.get(Attribute::RiseTime);
        let settle = indices.get(Attribute::SettlingTime);
        if !(itae.is_finite() && rise.is_finite() && settle.is_finite()) {
            return ScalingOutcome::Skipped(ScalingSkip::NonFinite);
        }
        if itae < self.config.itae_threshold {
            self.counters.neutral += 1;
            return ScalingOutcome::Skipped(ScalingSkip::NeutralZone { itae });
        }
        let d = self.config.dead_zone;
        let (rise, settle) = (rise.clamp(-1.0, 1.0), settle.clamp(-1.0, 1.0));
        let off_speed = dead_zone(rise.abs(), d);
        let unsettled = dead_zone(settle - rise.abs(), d).max(0.0);
        if off_speed == 0.0 && unsettled == 0.0 {
            self.counters.neutral += 1;
            return ScalingOutcome::Skipped(ScalingSkip::DeadZone);
        }
        let change = self.config.step * (off_speed - unsettled).clamp(-1.0, 1.0);
        let previous = self.current;
        let (lo, hi) = self.bounds();
        self.current.output = (previous.output * change.exp()).clamp(lo, hi);
        self.counters.updates += 1;
        ScalingOutcome::Updated {
            previous,
            scaling: self.current,
            off_speed,
            unsettled,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn indices(rise: f64, settle: f64) -> Indices {
        // The other four at values that would move a rule on them: they must not matter.
        Indices([rise, settle, -4.0, 0.9, 1.0, 0.3])
    }

    fn adapter() -> ScalingAdapter {
        ScalingAdapter::new(ScalingAdaptConfig::default(), Scaling::default()).unwrap()
    }

    fn updated(outcome: ScalingOutcome) -> (Scaling, f64, f64) {
        match outcome {
            ScalingOutcome::Updated {
                scaling,
                off_speed,
                unsettled,
                ..
            } => (scaling, off_speed, unsettled),
            ScalingOutcome::Skipped(why) => panic!("skipped: {why:?}"),
        }
    }

    #[test]
    fn a_plant_off_the_model_speed_raises_the_output_gain_by_hand() {
        let mut a = adapter();
        // Slower: RT = 0.5, ST = 0.3. off_speed = 0.5 − 0.1 = 0.4; ST − |RT| = −0.2, so
        // unsettled = 0. ln K_u += η · 0.4, η = 1.
        let (s, off, un) = updated(a.handle_step(&indices(0.5, 0.3), 1.0, true));
        assert!((off - 0.4).abs() < 1e-12 && un == 0.0);
        assert!((s.output - 12.0 * 0.4_f64.exp()).abs() < 1e-12, "{s:?}");
        assert_eq!((s.error, s.rate), (1.5, 0.1));
        assert_eq!(a.scaling(), s);
        // Faster: RT = −0.6, ST = 0: off_speed 0.5, ln K_u += 0.5 more.
        let (s, off, _) = updated(a.handle_step(&indices(-0.6, 0.0), 1.0, true));
        assert!((off - 0.5).abs() < 1e-12);
        assert!((s.output - 12.0 * 0.9_f64.exp()).abs() < 1e-12, "{s:?}");
        // An index below −1 reads as −1: off_speed 0.9, ln K_u += 0.9.
        let mut a = adapter();
        let (s, off, _) = updated(a.handle_step(&indices(-3.0, 0.0), 1.0, true));
        assert!((off - 0.9).abs() < 1e-12);
        assert!((s.output - 12.0 * 0.9_f64.exp()).abs() < 1e-12);
        assert_eq!(a.counters().updates, 1);
    }

    #[test]
    fn an_unsettled_response_on_speed_lowers_the_output_gain_by_hand() {
        let mut a = adapter();
        // RT = −0.1: off_speed 0; ST = 0.8: unsettled = 0.8 − 0.1 − 0.1 = 0.6.
        // ln K_u −= 0.6.
        let (s, off, un) = updated(a.handle_step(&indices(-0.1, 0.8), 6.0, true));
        assert_eq!(off, 0.0);
        assert!((un - 0.6).abs() < 1e-12);
        assert!((s.output - 12.0 * (-0.6_f64).exp()).abs() < 1e-12, "{s:?}");
        // Both at once: RT = 0.3, ST = 0.9: off_speed 0.2, unsettled 0.5, ln K_u −= 0.3.
        let mut a = adapter();
        let (s, _, _) = updated(a.handle_step(&indices(0.3, 0.9), 6.0, true));
        assert!((s.output - 12.0 * (-0.3_f64).exp()).abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn the_gain_stays_within_its_bounds() {
        let mut a = adapter();
        assert_eq!(a.bounds(), (3.0, 48.0));
        // Each step far off speed multiplies K_u by e^0.9: past 48 after two.
        for _ in 0..10 {
            a.handle_step(&indices(1.0, 0.0), 1.0, true);
        }
        assert_eq!(a.scaling().output, 48.0);
        for _ in 0..20 {
            a.handle_step(&indices(0.0, 1.0), 1.0, true);
        }
        assert_eq!(a.scaling().output, 3.0);
        assert_eq!((a.scaling().error, a.scaling().rate), (1.5, 0.1));
    }

    #[test]
    fn good_responses_and_other_windows_change_nothing() {
        let mut a = adapter();
        let skip = |o: ScalingOutcome| match o {
            ScalingOutcome::Skipped(why) => why,
            other => panic!("updated: {other:?}"),
        };
        // Within the dead zone: |RT| 0.05 ≤ 0.1, ST − |RT| = 0.07 ≤ 0.1.
        assert_eq!(
            skip(a.handle_step(&indices(0.05, 0.12), 1.0, true)),
            ScalingSkip::DeadZone
        );
        // Below the ITAE's neutral zone.
        assert_eq!(
            skip(a.handle_step(&indices(0.8, 0.0), 0.01, true)),
            ScalingSkip::NeutralZone { itae: 0.01 }
        );
        // Not under MRFC for the whole window.
        assert_eq!(
            skip(a.handle_step(&indices(0.8, 0.0), 1.0, false)),
            ScalingSkip::NotUnderMrfc
        );
        assert_eq!(
            skip(a.handle_step(&indices(f64::NAN, 0.0), 1.0, true)),
            ScalingSkip::NonFinite
        );
        assert_eq!(a.scaling(), Scaling::default());
        let c = a.counters();
        assert_eq!((c.updates, c.neutral, c.not_under_mrfc), (0, 2, 1));
    }

    #[test]
    fn settings_are_checked() {
        let bad = |config| ScalingAdapter::new(config, Scaling::default()).is_err();
        let base = ScalingAdaptConfig::default();
        assert!(bad(ScalingAdaptConfig { step: -0.1, ..base }));
        assert!(bad(ScalingAdaptConfig {
            dead_zone: f64::NAN,
            ..base
        }));
        assert!(bad(ScalingAdaptConfig { range: 0.5, ..base }));
        assert!(!bad(ScalingAdaptConfig { range: 1.0, ..base }));
    }
}
