//! The performance evaluator: the indices of deviation between the plant's and the reference
//! model's step-response attributes (thesis Ch. 7, Table 7.4).
//!
//! For an attribute whose goal is to be *small* the index is `DI = 1 − X_M/X_S`; for one whose
//! goal is to be *large*, `DI = 1 − X_S/X_M` (`X_M` the model's value, `X_S` the plant's). An
//! index near 0 is agreement, a larger one is worse, and a negative one is
//! "over-specification": better than the model asks. Table 7.4's formulas are damaged in the
//! print; the forms here follow from the MRAFC rules (see `docs/supervisor.md`): rise time,
//! settling time, overshoot and offset are small-goal attributes, damped frequency and damping
//! ratio large-goal ones.
//!
//! When the denominator is zero (a plant with no overshoot, say) the thesis returns a default
//! negative, over-specified value. Not in the thesis, this project's choices: the default is
//! −0.5 (the left end of the selector's axis, thesis Fig. 7.11); when numerator and
//! denominator are both zero the two agree and the index is 0; the offset enters as its
//! magnitude, and both offsets are raised to a floor first, so that two offsets below it (a
//! model with no offset at all, the plant within noise of none) agree instead of dividing by
//! a vanishing model value.

use crate::attributes::{Attribute, StepAttributes};

/// Whether an attribute should be small or large.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Goal {
    /// `DI = 1 − X_M/X_S`.
    Small,
    /// `DI = 1 − X_S/X_M`.
    Large,
}

impl Attribute {
    /// The goal of the attribute in thesis Table 7.4.
    pub fn goal(self) -> Goal {
        match self {
            Attribute::RiseTime
            | Attribute::SettlingTime
            | Attribute::Overshoot
            | Attribute::Offset => Goal::Small,
            Attribute::DampedFrequency | Attribute::DampingRatio => Goal::Large,
        }
    }
}

/// The six indices of deviation in [`Attribute::ALL`] order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Indices(pub [f64; 6]);

impl Indices {
    /// One index.
    pub fn get(&self, attribute: Attribute) -> f64 {
        self.0[attribute as usize]
    }
}

/// The evaluator's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvaluatorConfig {
    /// The index when the denominator is zero (negative: over-specified).
    pub zero_default: f64,
    /// The smallest offset magnitude, a fraction of the step; both offsets are raised to it.
    pub offset_floor: f64,
}

impl Default for EvaluatorConfig {
    /// −0.5 and 0.1 % of the step (0.01 mm on the case study's 10 mm steps).
    fn default() -> Self {
        EvaluatorConfig {
            zero_default: -0.5,
            offset_floor: 1e-3,
        }
    }
}

/// The index of one attribute: `model` the reference model's value, `system` the plant's.
pub fn deviation(goal: Goal, model: f64, system: f64, zero_default: f64) -> f64 {
    let (numerator, denominator) = match goal {
        Goal::Small => (model, system),
        Goal::Large => (system, model),
    };
    if denominator == 0.0 {
        if numerator == 0.0 { 0.0 } else { zero_default }
    } else {
        1.0 - numerator / denominator
    }
}

/// The six indices of the plant's attributes against the model's.
pub fn evaluate(
    model: &StepAttributes,
    system: &StepAttributes,
    config: &EvaluatorConfig,
) -> Indices {
    Indices(Attribute::ALL.map(|attribute| {
        let (mut m, mut s) = (model.get(attribute), system.get(attribute));
        if attribute == Attribute::Offset {
            m = m.abs().max(config.offset_floor);
            s = s.abs().max(config.offset_floor);
        }
        deviation(attribute.goal(), m, s, config.zero_default)
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn attrs(v: [f64; 6]) -> StepAttributes {
        StepAttributes {
            rise_time: v[0],
            settling_time: v[1],
            overshoot: v[2],
            offset: v[3],
            damped_frequency: v[4],
            damping_ratio: v[5],
            peak_time: None,
            final_value: 1.0 + v[3],
        }
    }

    #[test]
    fn the_two_forms_of_table_7_4() {
        // Small goal: a plant twice as slow as the model is 1 − 1/2 = 0.5; twice as fast −1.
        assert_eq!(deviation(Goal::Small, 1.0, 2.0, -0.5), 0.5);
        assert_eq!(deviation(Goal::Small, 1.0, 0.5, -0.5), -1.0);
        // Large goal: a plant with half the model's ω_d is 1 − 1/2 = 0.5.
        assert_eq!(deviation(Goal::Large, 4.0, 2.0, -0.5), 0.5);
        assert_eq!(deviation(Goal::Large, 4.0, 8.0, -0.5), -1.0);
    }

    #[test]
    fn divide_by_zero_default() {
        // A plant with no overshoot against a model with 0.1 %: over-specified.
        assert_eq!(deviation(Goal::Small, 0.001, 0.0, -0.5), -0.5);
        // A model with no peak (ω_d = 0) against a plant with one.
        assert_eq!(deviation(Goal::Large, 0.0, 2.0, -0.3), -0.3);
        // Both zero: agreement.
        assert_eq!(deviation(Goal::Small, 0.0, 0.0, -0.5), 0.0);
    }

    #[test]
    fn evaluate_assigns_each_attribute_its_form() {
        let model = attrs([0.8, 1.0, 0.002, 0.0, 2.0, 0.9]);
        let system = attrs([1.6, 4.0, 0.02, -0.01, 1.0, 0.45]);
        let di = evaluate(&model, &system, &EvaluatorConfig::default());
        let want = [
            1.0 - 0.8 / 1.6,    // RT small: 0.5
            1.0 - 1.0 / 4.0,    // ST small: 0.75
            1.0 - 0.002 / 0.02, // OS small: 0.9
            1.0 - 0.001 / 0.01, // OF small, model raised to the floor: 0.9
            1.0 - 1.0 / 2.0,    // WD large: 0.5
            1.0 - 0.45 / 0.9,   // DR large: 0.5
        ];
        for (a, (got, want)) in Attribute::ALL.iter().zip(di.0.iter().zip(want)) {
            assert!(
                (got - want).abs() < 1e-12,
                "{}: {got} vs {want}",
                a.short_name()
            );
        }
        assert_eq!(di.get(Attribute::SettlingTime), di.0[1]);
        // Offsets both under the floor agree; the overshoot of an over-damped plant defaults.
        let system = attrs([0.8, 1.0, 0.0, 1e-5, 2.0, 0.9]);
        let di = evaluate(&model, &system, &EvaluatorConfig::default());
        assert_eq!(di.get(Attribute::Offset), 0.0);
        assert_eq!(di.get(Attribute::Overshoot), -0.5);
        assert_eq!(di.get(Attribute::RiseTime), 0.0);
    }
}
