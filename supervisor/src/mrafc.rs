//! Model-referenced adaptive fuzzy control, MRAFC: retuning the servo's gains once per full
//! step response (thesis Ch. 7, Figs. 7.8–7.9, Table 7.5).
//!
//! The six indices of deviation are the antecedents, each with five sets `OV`
//! (over-specified), `IN` (in spec), `MG` (marginal), `PR` (poor), `VP` (very poor) (thesis
//! Fig. 7.8). The 30 single-antecedent rules of thesis Table 7.5 ([`RULES`]) each set a change
//! of `K_P`, `K_I` and `K_D` among `LD` (large decrease), `SD`, `NC` (no change), `SI`, `LI`
//! (thesis Fig. 7.9); the settling time and the offset have no rule for `K_P` (no clear
//! polarity, says the thesis) and the offset none for `K_D`. The inference is the composition
//! rule (de Silva): here max-min, max aggregation per output, centroid on `[−1, 1]`.
//!
//! The update law (thesis Ch. 7): `K_j ← clamp(K_j + g S_j out_j, range_j)` with `S_j` the
//! width of the gain's range (10, 1, 80) and `g` linearly proportional to the ITAE between
//! the model's and the plant's step responses, so a badly detuned loop is corrected by more;
//! a neutral zone applies no update when the deviation is negligible. Not in the thesis, this
//! project's choices: the sets' breakpoints, `g = min(1, κ·ITAE)` with `κ` a setting, and the
//! neutral zone as an ITAE threshold. A step recorded while MRFC was correcting the reference
//! is never used: its attributes are those of the adapted loop, not of the servo's gains
//! (the thesis says so where it discusses the experiments).

use crate::attributes::Attribute;
use crate::evaluator::Indices;
use crate::fuzzy::{Membership, clipped_centroid};
use crate::servo::{GAIN_RANGES, Gains};

/// The five levels of an index, in order from over-specified to very poor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Level {
    /// Over-specified (better than the model).
    Ov,
    /// In spec.
    In,
    /// Marginal.
    Mg,
    /// Poor.
    Pr,
    /// Very poor.
    Vp,
}

impl Level {
    /// All five, in the order of [`index_sets`].
    pub const ALL: [Level; 5] = [Level::Ov, Level::In, Level::Mg, Level::Pr, Level::Vp];

    /// The thesis's name.
    pub fn name(self) -> &'static str {
        ["OV", "IN", "MG", "PR", "VP"][self as usize]
    }
}

/// The five consequent sets of a gain change.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Change {
    /// Large decrease.
    Ld,
    /// Small decrease.
    Sd,
    /// No change.
    Nc,
    /// Small increase.
    Si,
    /// Large increase.
    Li,
}

impl Change {
    /// The thesis's name.
    pub fn name(self) -> &'static str {
        ["LD", "SD", "NC", "SI", "LI"][self as usize]
    }
}

/// The antecedent sets on an index (this project's breakpoints; thesis Fig. 7.8 gives only
/// their shapes on an axis 0 … 1), in [`Level::ALL`] order.
pub fn index_sets() -> [Membership; 5] {
    [
        Membership::Zmf { a: -0.1, b: 0.1 },
        Membership::tri(0.0, 0.1, 0.3),
        Membership::tri(0.1, 0.3, 0.5),
        Membership::tri(0.3, 0.5, 0.7),
        Membership::Smf { a: 0.5, b: 0.7 },
    ]
}

/// The consequent sets on `[−1, 1]` (this project's breakpoints after thesis Fig. 7.9), in
/// [`Change`] order.
pub fn change_sets() -> [Membership; 5] {
    [
        Membership::trap(-1.0, -1.0, -0.75, -0.5),
        Membership::tri(-1.0, -0.5, 0.0),
        Membership::tri(-0.5, 0.0, 0.5),
        Membership::tri(0.0, 0.5, 1.0),
        Membership::trap(0.5, 0.75, 1.0, 1.0),
    ]
}

use Change::{Ld, Li, Nc, Sd, Si};

/// Thesis Table 7.5: `RULES[attribute][level]` is the rule "if the attribute's index is at
/// that level then (ΔK_P, ΔK_I, ΔK_D)", `None` where the table has no rule for a gain.
/// Attributes in [`Attribute::ALL`] order, levels in [`Level::ALL`] order (OV … VP).
pub const RULES: [[[Option<Change>; 3]; 5]; 6] = [
    // RT
    [
        [Some(Si), Some(Ld), Some(Ld)],
        [Some(Nc), Some(Nc), Some(Nc)],
        [Some(Nc), Some(Si), Some(Si)],
        [Some(Sd), Some(Li), Some(Si)],
        [Some(Ld), Some(Li), Some(Li)],
    ],
    // ST
    [
        [None, Some(Sd), Some(Ld)],
        [None, Some(Nc), Some(Nc)],
        [None, Some(Si), Some(Si)],
        [None, Some(Si), Some(Si)],
        [None, Some(Li), Some(Li)],
    ],
    // OS
    [
        [Some(Sd), Some(Si), Some(Si)],
        [Some(Nc), Some(Nc), Some(Nc)],
        [Some(Nc), Some(Nc), Some(Sd)],
        [Some(Si), Some(Nc), Some(Ld)],
        [Some(Li), Some(Sd), Some(Ld)],
    ],
    // OF
    [
        [Some(Nc), Some(Sd), None],
        [Some(Nc), Some(Nc), None],
        [Some(Nc), Some(Nc), None],
        [Some(Nc), Some(Si), None],
        [Some(Si), Some(Li), None],
    ],
    // WD
    [
        [Some(Li), Some(Si), Some(Ld)],
        [Some(Nc), Some(Nc), Some(Nc)],
        [Some(Sd), Some(Sd), Some(Si)],
        [Some(Ld), Some(Sd), Some(Si)],
        [Some(Ld), Some(Sd), Some(Si)],
    ],
    // DR
    [
        [Some(Ld), Some(Si), Some(Ld)],
        [Some(Nc), Some(Nc), Some(Nc)],
        [Some(Nc), Some(Sd), Some(Si)],
        [Some(Si), Some(Sd), Some(Si)],
        [Some(Li), Some(Ld), Some(Li)],
    ],
];

/// One rule that fired.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Firing {
    /// The rule's index.
    pub attribute: Attribute,
    /// The rule's level.
    pub level: Level,
    /// Its degree of fulfilment.
    pub strength: f64,
}

/// What the rule base concluded for one index vector.
#[derive(Clone, Debug, PartialEq)]
pub struct Inference {
    /// The rules with a non-zero strength, in table order.
    pub fired: Vec<Firing>,
    /// The normalised changes `(ΔK_P, ΔK_I, ΔK_D)`, each in `[−1, 1]`; 0 where no rule for
    /// that gain fired.
    pub changes: [f64; 3],
}

/// The rule base applied to the six indices. A non-finite index fires no rule.
pub fn infer(indices: &Indices) -> Inference {
    let antecedents = index_sets();
    let consequents = change_sets();
    let mut fired = Vec::new();
    let mut strength = [[0.0_f64; 5]; 3];
    for (a, attribute) in Attribute::ALL.iter().enumerate() {
        let di = indices.0[a];
        if !di.is_finite() {
            continue;
        }
        for (l, level) in Level::ALL.iter().enumerate() {
            let w = antecedents[l].degree(di);
            if w <= 0.0 {
                continue;
            }
            fired.push(Firing {
                attribute: *attribute,
                level: *level,
                strength: w,
            });
            for (gain, change) in RULES[a][l].iter().enumerate() {
                if let Some(c) = change {
                    let s = &mut strength[gain][*c as usize];
                    *s = s.max(w);
                }
            }
        }
    }
    let changes =
        std::array::from_fn(|gain| clipped_centroid(&consequents, &strength[gain]).unwrap_or(0.0));
    Inference { fired, changes }
}

/// MRAFC's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MrafcConfig {
    /// `κ` of `g = min(1, κ·ITAE)`, per unit of ITAE (per mm·s²).
    pub itae_gain: f64,
    /// The neutral zone: no update while the ITAE is below it (mm·s²).
    pub itae_threshold: f64,
    /// `S_j`, the scale of each gain's change: the width of its range.
    pub scale: [f64; 3],
}

impl Default for MrafcConfig {
    /// `κ = 0.1` per mm·s², neutral below 0.05 mm·s², scales 10, 1, 80.
    fn default() -> Self {
        MrafcConfig {
            itae_gain: 0.1,
            itae_threshold: 0.05,
            scale: [10.0, 1.0, 80.0],
        }
    }
}

/// Why an MRAFC setting is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MrafcError {
    /// A setting is negative or not finite.
    #[error("mrafc {name} = {value}: expected a finite value of 0 or more")]
    Value {
        /// The setting.
        name: &'static str,
        /// The refused value.
        value: f64,
    },
}

/// Why a step changed no gain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Skip {
    /// The step was recorded while MRFC was on.
    RecordedUnderMrfc,
    /// The ITAE is in the neutral zone.
    NeutralZone {
        /// The step's ITAE.
        itae: f64,
    },
    /// The ITAE is not finite.
    NonFinite,
}

/// The outcome of one step.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// New gains.
    Updated {
        /// The gains before.
        previous: Gains,
        /// The gains after, within their ranges.
        gains: Gains,
        /// `g`.
        factor: f64,
        /// The rule base's conclusion.
        inference: Inference,
    },
    /// No change, and why.
    Skipped(Skip),
}

/// Counts of MRAFC.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MrafcCounters {
    /// Steps that changed the gains.
    pub updates: u64,
    /// Steps refused because MRFC was on.
    pub under_mrfc: u64,
    /// Steps in the neutral zone.
    pub neutral: u64,
}

/// The gain adapter, called once per measured step response.
#[derive(Clone, Debug)]
pub struct Mrafc {
    config: MrafcConfig,
    counters: MrafcCounters,
}

impl Mrafc {
    /// Checks the settings.
    pub fn new(config: MrafcConfig) -> Result<Self, MrafcError> {
        let named = [
            ("itae-gain", config.itae_gain),
            ("itae-threshold", config.itae_threshold),
            ("scale[0]", config.scale[0]),
            ("scale[1]", config.scale[1]),
            ("scale[2]", config.scale[2]),
        ];
        for (name, value) in named {
            if !(value.is_finite() && value >= 0.0) {
                return Err(MrafcError::Value { name, value });
            }
        }
        Ok(Mrafc {
            config,
            counters: MrafcCounters::default(),
        })
    }

    /// The counts so far.
    pub fn counters(&self) -> MrafcCounters {
        self.counters
    }

    /// One full step response: the servo's gains while it was recorded, its indices and ITAE,
    /// and whether MRFC was on at any time during it.
    pub fn handle_step(
        &mut self,
        gains: Gains,
        indices: &Indices,
        itae: f64,
        recorded_under_mrfc: bool,
    ) -> Outcome {
        if recorded_under_mrfc {
            self.counters.under_mrfc += 1;
            return Outcome::Skipped(Skip::RecordedUnderMrfc);
        }
        if !itae.is_finite() {
            return Outcome::Skipped(Skip::NonFinite);
        }
        if itae < self.config.itae_threshold {
            self.counters.neutral += 1;
            return Outcome::Skipped(Skip::NeutralZone { itae });
        }
        let factor = (self.config.itae_gain * itae).min(1.0);
        let inference = infer(indices);
        let k = gains.as_array();
        let updated: [f64; 3] = std::array::from_fn(|j| {
            let (lo, hi) = GAIN_RANGES[j];
            (k[j] + factor * self.config.scale[j] * inference.changes[j]).clamp(lo, hi)
        });
        self.counters.updates += 1;
        Outcome::Updated {
            previous: gains,
            gains: Gains::from_array(updated),
            factor,
            inference,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::servo::THESIS_GOOD_GAINS;

    #[test]
    fn the_rules_are_thesis_table_7_5() {
        // Table 7.5 as printed, levels VP, PR, MG, IN, OV per index, "-" no rule.
        let printed = [
            ["LD LI LI", "SD LI SI", "NC SI SI", "NC NC NC", "SI LD LD"],
            ["- LI LI", "- SI SI", "- SI SI", "- NC NC", "- SD LD"],
            ["LI SD LD", "SI NC LD", "NC NC SD", "NC NC NC", "SD SI SI"],
            ["SI LI -", "NC SI -", "NC NC -", "NC NC -", "NC SD -"],
            ["LD SD SI", "LD SD SI", "SD SD SI", "NC NC NC", "LI SI LD"],
            ["LI LD LI", "SI SD SI", "NC SD SI", "NC NC NC", "LD SI LD"],
        ];
        let mut rules = 0;
        for (a, row) in printed.iter().enumerate() {
            for (p, cell) in row.iter().enumerate() {
                let level = 4 - p;
                for (gain, name) in cell.split(' ').enumerate() {
                    let got = RULES[a][level][gain].map_or("-", Change::name);
                    assert_eq!(got, name, "{} {}", Attribute::ALL[a].short_name(), gain);
                }
                rules += 1;
            }
        }
        assert_eq!(rules, 30);
    }

    #[test]
    fn firing_for_a_known_index_vector() {
        // RT = 0.8 is VP (smf(0.5, 0.7) = 1) and nothing else; 0.1 is IN (peak) and nothing
        // else for the other five.
        let di = Indices([0.8, 0.1, 0.1, 0.1, 0.1, 0.1]);
        let inf = infer(&di);
        let fired: Vec<(&str, &str, f64)> = inf
            .fired
            .iter()
            .map(|f| (f.attribute.short_name(), f.level.name(), f.strength))
            .collect();
        assert_eq!(
            fired,
            vec![
                ("RT", "VP", 1.0),
                ("ST", "IN", 1.0),
                ("OS", "IN", 1.0),
                ("OF", "IN", 1.0),
                ("WD", "IN", 1.0),
                ("DR", "IN", 1.0),
            ]
        );
        // ΔK_P: LD (RT=VP) with NC (the IN rules), which do not overlap. LD: the flat part on
        // [−1, −0.75] (area 1/4, moment −7/32) and the ramp to −0.5 (area 1/8, centroid −2/3,
        // moment −1/12); NC: area 1/2, moment 0. Centroid (−29/96)/(7/8) = −29/84.
        let c = 29.0 / 84.0;
        assert!((inf.changes[0] + c).abs() < 1e-5, "{}", inf.changes[0]);
        // ΔK_I and ΔK_D: LI with NC, the mirror image.
        assert!((inf.changes[1] - c).abs() < 1e-5);
        assert!((inf.changes[2] - c).abs() < 1e-5);
    }

    #[test]
    fn partial_firing_by_hand() {
        // RT = 0.6: PR (tri 0.3, 0.5, 0.7) 0.5 and VP (smf 0.5, 0.7) 0.5.
        let di = Indices([0.6, 0.1, 0.1, 0.1, 0.1, 0.1]);
        let inf = infer(&di);
        assert_eq!(inf.fired[0].level, Level::Pr);
        assert!((inf.fired[0].strength - 0.5).abs() < 1e-12);
        assert_eq!(inf.fired[1].level, Level::Vp);
        assert!((inf.fired[1].strength - 0.5).abs() < 1e-12);
        // ΔK_P: LD ∧ 0.5 (VP), SD ∧ 0.5 (PR), NC ∧ 1. The aggregate is 0.5 on [−1, −0.25],
        // then NC: area 3/8 + 3/16 + 1/4 = 13/16, moment −15/64 − 1/48 + 1/24 = −41/192,
        // centroid −41/156.
        assert!(
            (inf.changes[0] + 41.0 / 156.0).abs() < 1e-5,
            "{}",
            inf.changes[0]
        );
        // ΔK_I: LI ∧ 0.5 (both RT rules), NC ∧ 1: positive.
        assert!(inf.changes[1] > 0.0);
    }

    #[test]
    fn update_law_scales_by_itae_and_clamps() {
        let mut m = Mrafc::new(MrafcConfig::default()).unwrap();
        let di = Indices([0.8, 0.1, 0.1, 0.1, 0.1, 0.1]);
        // ITAE 5 mm·s²: g = 0.5. ΔK_P = 0.5·10·(−29/84), ΔK_I = 0.5·1·(29/84),
        // ΔK_D = 0.5·80·(29/84).
        let Outcome::Updated { gains, factor, .. } =
            m.handle_step(THESIS_GOOD_GAINS, &di, 5.0, false)
        else {
            panic!("no update");
        };
        let c = 29.0 / 84.0;
        assert_eq!(factor, 0.5);
        assert!((gains.kp - (4.3 - 5.0 * c)).abs() < 1e-4);
        assert!((gains.ki - (0.077 + 0.5 * c)).abs() < 1e-5);
        assert!((gains.kd - (2.2 + 40.0 * c)).abs() < 1e-3);
        // ITAE 100: g = 1, and K_P would go below 0 from 1.0: clamped.
        let start = Gains::from_array([1.0, 0.9, 79.0]);
        let Outcome::Updated { gains, .. } = m.handle_step(start, &di, 100.0, false) else {
            panic!("no update");
        };
        assert_eq!(gains.as_array(), [0.0, 1.0, 80.0]);
        assert_eq!(m.counters().updates, 2);
    }

    #[test]
    fn neutral_zone_and_steps_under_mrfc_change_nothing() {
        let mut m = Mrafc::new(MrafcConfig::default()).unwrap();
        let di = Indices([0.8; 6]);
        assert_eq!(
            m.handle_step(THESIS_GOOD_GAINS, &di, 5.0, true),
            Outcome::Skipped(Skip::RecordedUnderMrfc)
        );
        assert_eq!(
            m.handle_step(THESIS_GOOD_GAINS, &di, 0.01, false),
            Outcome::Skipped(Skip::NeutralZone { itae: 0.01 })
        );
        assert_eq!(
            m.handle_step(THESIS_GOOD_GAINS, &di, f64::NAN, false),
            Outcome::Skipped(Skip::NonFinite)
        );
        let c = m.counters();
        assert_eq!((c.updates, c.under_mrfc, c.neutral), (0, 1, 1));
        assert!(
            Mrafc::new(MrafcConfig {
                itae_gain: -1.0,
                ..MrafcConfig::default()
            })
            .is_err()
        );
    }

    #[test]
    fn all_in_spec_changes_nothing() {
        let inf = infer(&Indices([0.1; 6]));
        assert!(inf.changes.iter().all(|c| c.abs() < 1e-9));
    }
}
