//! The intelligent selector: which adaptation to run, by zero-order Takagi–Sugeno–Kang
//! inference on the indices of deviation (thesis Ch. 7, Fig. 7.11, Table 7.6).
//!
//! The six indices, each with the five levels `OV … VP` (thesis Fig. 7.11), fire the 30 rules
//! of thesis Table 7.6 ([`RULES`]), "if index = level then SWITCH = mode", whose consequents
//! are the constants ALL-OFF = 0, MRFC = 1, MRAFC = 2. With product implication and
//! single-antecedent rules a rule's weight is its membership degree, and the output is the
//! weighted mean `s = Σ w_r c_r / Σ w_r ∈ [0, 2]`. The thesis's thresholds: `s < 0.8` →
//! ALL-OFF, `0.8 ≤ s ≤ 1.3` → MRFC, `s > 1.3` → MRAFC (thesis Ch. 7; which side the
//! boundaries fall on is this project's choice). It runs once per measured step.
//!
//! Beyond the thesis, two options against chattering between modes: a **hysteresis band** `h`
//! (to leave the current mode upward `s − h` must classify above it, downward `s + h` below
//! it), and a **minimum dwell time** (no switch until the current mode has held that long).
//! When no rule fires (every index non-finite) the mode stays.

use ncs_protocol::time::{RefTime, TimeDelta};

use crate::attributes::Attribute;
use crate::evaluator::Indices;
use crate::fuzzy::Membership;

/// What the supervisor engages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub enum Mode {
    /// Neither adapter: the servo alone.
    #[default]
    AllOff,
    /// MRFC, the signal adapter.
    Mrfc,
    /// MRAFC, the gain adapter.
    Mrafc,
}

impl Mode {
    /// The rule consequent: 0, 1, 2.
    pub fn constant(self) -> f64 {
        match self {
            Mode::AllOff => 0.0,
            Mode::Mrfc => 1.0,
            Mode::Mrafc => 2.0,
        }
    }

    /// The thesis's name.
    pub fn name(self) -> &'static str {
        match self {
            Mode::AllOff => "ALL-OFF",
            Mode::Mrfc => "MRFC",
            Mode::Mrafc => "MRAFC",
        }
    }
}

/// The selector's antecedent sets on an index, levels OV, IN, MG, PR, VP (this project's
/// breakpoints; thesis Fig. 7.11 shows an axis with ticks at −0.5, 0 and 0.5).
pub fn selector_sets() -> [Membership; 5] {
    [
        Membership::Zmf { a: -0.5, b: -0.1 },
        Membership::tri(-0.25, 0.0, 0.25),
        Membership::tri(0.0, 0.25, 0.5),
        Membership::tri(0.25, 0.5, 0.75),
        Membership::Smf { a: 0.5, b: 0.75 },
    ]
}

use Mode::{AllOff, Mrafc, Mrfc};

/// Thesis Table 7.6: `RULES[attribute][level]`, attributes in [`Attribute::ALL`] order,
/// levels OV, IN, MG, PR, VP.
pub const RULES: [[Mode; 5]; 6] = [
    [Mrafc, AllOff, Mrfc, Mrfc, Mrafc],   // RT
    [Mrfc, AllOff, Mrfc, Mrfc, Mrafc],    // ST
    [Mrfc, AllOff, Mrfc, Mrafc, Mrafc],   // OS
    [Mrafc, AllOff, Mrafc, Mrafc, Mrafc], // OF
    [Mrafc, AllOff, Mrfc, Mrafc, Mrafc],  // WD
    [Mrafc, AllOff, Mrfc, Mrafc, Mrafc],  // DR
];

/// The TSK output `s = Σ w c / Σ w` for the six indices; `None` when no rule fires.
pub fn score(indices: &Indices) -> Option<f64> {
    let sets = selector_sets();
    let (mut weight, mut sum) = (0.0, 0.0);
    for (a, _) in Attribute::ALL.iter().enumerate() {
        let di = indices.0[a];
        if !di.is_finite() {
            continue;
        }
        for (l, set) in sets.iter().enumerate() {
            let w = set.degree(di);
            weight += w;
            sum += w * RULES[a][l].constant();
        }
    }
    (weight > 0.0).then(|| sum / weight)
}

/// The selector's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SelectorConfig {
    /// Below it: ALL-OFF (thesis: 0.8).
    pub low: f64,
    /// Above it: MRAFC (thesis: 1.3).
    pub high: f64,
    /// The hysteresis band `h` (0: the thesis's plain thresholds).
    pub hysteresis: f64,
    /// The least time a mode holds before the next switch (0: none).
    pub min_dwell: TimeDelta,
}

impl Default for SelectorConfig {
    /// The thesis's 0.8 and 1.3, no hysteresis, no dwell time.
    fn default() -> Self {
        SelectorConfig {
            low: 0.8,
            high: 1.3,
            hysteresis: 0.0,
            min_dwell: TimeDelta::ZERO,
        }
    }
}

/// Why a selector setting is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SelectorError {
    /// The thresholds are not finite or `low > high`.
    #[error(
        "selector thresholds low = {low}, high = {high}: expected finite values with low <= high"
    )]
    Thresholds {
        /// The lower threshold.
        low: f64,
        /// The upper threshold.
        high: f64,
    },
    /// The hysteresis band is negative or not finite.
    #[error("selector hysteresis = {0}: expected a finite value of 0 or more")]
    Hysteresis(f64),
    /// The dwell time is negative.
    #[error("selector min-dwell = {0:?}: expected 0 s or more")]
    Dwell(TimeDelta),
}

/// The plain thresholds: `s < low` ALL-OFF, `low ≤ s ≤ high` MRFC, `s > high` MRAFC.
pub fn classify(s: f64, low: f64, high: f64) -> Mode {
    if s < low {
        AllOff
    } else if s <= high {
        Mrfc
    } else {
        Mrafc
    }
}

/// Why the selector kept its mode although the score asked for another.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Hold {
    /// The score is within the hysteresis band of a threshold.
    Hysteresis,
    /// The current mode has not held for the minimum dwell time.
    Dwell,
    /// No rule fired.
    NoRuleFired,
}

/// One decision.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// The TSK output, when a rule fired.
    pub score: Option<f64>,
    /// What the plain thresholds give.
    pub wanted: Option<Mode>,
    /// The mode from now on.
    pub mode: Mode,
    /// Whether the mode changed.
    pub switched: bool,
    /// Why the mode stayed although `wanted` differs.
    pub held: Option<Hold>,
}

/// Counts of the selector.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SelectorCounters {
    /// Decisions taken.
    pub decisions: u64,
    /// Mode changes.
    pub switches: u64,
    /// Changes held back by the hysteresis band.
    pub held_hysteresis: u64,
    /// Changes held back by the dwell time.
    pub held_dwell: u64,
    /// Decisions with no rule fired.
    pub no_rule: u64,
}

/// The selector, called once per measured step.
#[derive(Clone, Debug)]
pub struct Selector {
    config: SelectorConfig,
    mode: Mode,
    since: RefTime,
    counters: SelectorCounters,
}

impl Selector {
    /// A selector in `mode` since `now`.
    pub fn new(config: SelectorConfig, mode: Mode, now: RefTime) -> Result<Self, SelectorError> {
        if !(config.low.is_finite() && config.high.is_finite() && config.low <= config.high) {
            return Err(SelectorError::Thresholds {
                low: config.low,
                high: config.high,
            });
        }
        if !(config.hysteresis.is_finite() && config.hysteresis >= 0.0) {
            return Err(SelectorError::Hysteresis(config.hysteresis));
        }
        if config.min_dwell < TimeDelta::ZERO {
            return Err(SelectorError::Dwell(config.min_dwell));
        }
        Ok(Selector {
            config,
            mode,
            since: now,
            counters: SelectorCounters::default(),
        })
    }

    /// The mode in force.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The counts so far.
    pub fn counters(&self) -> SelectorCounters {
        self.counters
    }

    /// The operator sets the mode (a manual choice, as the thesis's operator can make); the dwell time restarts.
    pub fn set_mode(&mut self, mode: Mode, now: RefTime) {
        if mode != self.mode {
            self.mode = mode;
            self.since = now;
        }
    }

    /// One measured step's indices at `now`.
    pub fn handle_indices(&mut self, now: RefTime, indices: &Indices) -> Decision {
        self.counters.decisions += 1;
        let SelectorConfig {
            low,
            high,
            hysteresis,
            min_dwell,
        } = self.config;
        let Some(s) = score(indices) else {
            self.counters.no_rule += 1;
            return Decision {
                score: None,
                wanted: None,
                mode: self.mode,
                switched: false,
                held: Some(Hold::NoRuleFired),
            };
        };
        let wanted = classify(s, low, high);
        // With the band: up only if s − h still classifies above, down only if s + h below.
        let target = if classify(s - hysteresis, low, high) > self.mode {
            classify(s - hysteresis, low, high)
        } else if classify(s + hysteresis, low, high) < self.mode {
            classify(s + hysteresis, low, high)
        } else {
            self.mode
        };
        let mut held = None;
        if target == self.mode {
            if wanted != self.mode {
                self.counters.held_hysteresis += 1;
                held = Some(Hold::Hysteresis);
            }
        } else if now - self.since < min_dwell {
            self.counters.held_dwell += 1;
            held = Some(Hold::Dwell);
        } else {
            self.mode = target;
            self.since = now;
            self.counters.switches += 1;
            return Decision {
                score: Some(s),
                wanted: Some(wanted),
                mode: target,
                switched: true,
                held: None,
            };
        }
        Decision {
            score: Some(s),
            wanted: Some(wanted),
            mode: self.mode,
            switched: false,
            held,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(s: f64) -> RefTime {
        RefTime::from_nanos((s * 1e9) as i64)
    }

    #[test]
    fn the_rules_are_thesis_table_7_6() {
        let printed = [
            "MRAFC ALL-OFF MRFC MRFC MRAFC",
            "MRFC ALL-OFF MRFC MRFC MRAFC",
            "MRFC ALL-OFF MRFC MRAFC MRAFC",
            "MRAFC ALL-OFF MRAFC MRAFC MRAFC",
            "MRAFC ALL-OFF MRFC MRAFC MRAFC",
            "MRAFC ALL-OFF MRFC MRAFC MRAFC",
        ];
        for (a, row) in printed.iter().enumerate() {
            for (l, name) in row.split(' ').enumerate() {
                assert_eq!(RULES[a][l].name(), name);
            }
        }
    }

    #[test]
    fn scores_by_hand() {
        // All 0: only IN fires, everywhere ALL-OFF: s = 0.
        assert_eq!(score(&Indices([0.0; 6])), Some(0.0));
        // All 0.125: IN 0.5 and MG 0.5 each; MG gives MRFC except OF (MRAFC):
        // s = 0.5·(1 + 1 + 1 + 2 + 1 + 1)/(6·1) = 3.5/6.
        let s = score(&Indices([0.125; 6])).unwrap();
        assert!((s - 3.5 / 6.0).abs() < 1e-12);
        // All 0.25: MG only: s = 7/6 → MRFC.
        let s = score(&Indices([0.25; 6])).unwrap();
        assert!((s - 7.0 / 6.0).abs() < 1e-12);
        assert_eq!(classify(s, 0.8, 1.3), Mode::Mrfc);
        // All 0.5: PR only: (1 + 1 + 2 + 2 + 2 + 2)/6 = 10/6 → MRAFC.
        let s = score(&Indices([0.5; 6])).unwrap();
        assert!((s - 10.0 / 6.0).abs() < 1e-12);
        // All −0.5: OV only: (2 + 1 + 1 + 2 + 2 + 2)/6 = 10/6.
        let s = score(&Indices([-0.5; 6])).unwrap();
        assert!((s - 10.0 / 6.0).abs() < 1e-12);
        // Mixed: RT VP (0.9), the rest IN (0): s = 2/6.
        let s = score(&Indices([0.9, 0.0, 0.0, 0.0, 0.0, 0.0])).unwrap();
        assert!((s - 2.0 / 6.0).abs() < 1e-12);
        assert_eq!(score(&Indices([f64::NAN; 6])), None);
    }

    #[test]
    fn thresholds_at_0_8_and_1_3() {
        assert_eq!(classify(0.0, 0.8, 1.3), Mode::AllOff);
        assert_eq!(classify(0.799_999, 0.8, 1.3), Mode::AllOff);
        assert_eq!(classify(0.8, 0.8, 1.3), Mode::Mrfc);
        assert_eq!(classify(1.3, 0.8, 1.3), Mode::Mrfc);
        assert_eq!(classify(1.300_001, 0.8, 1.3), Mode::Mrafc);
        assert_eq!(classify(2.0, 0.8, 1.3), Mode::Mrafc);
    }

    #[test]
    fn plain_selector_follows_the_score() {
        let mut sel = Selector::new(SelectorConfig::default(), Mode::AllOff, at(0.0)).unwrap();
        let d = sel.handle_indices(at(5.0), &Indices([0.25; 6]));
        assert_eq!((d.mode, d.switched), (Mode::Mrfc, true));
        let d = sel.handle_indices(at(10.0), &Indices([0.5; 6]));
        assert_eq!((d.mode, d.switched), (Mode::Mrafc, true));
        let d = sel.handle_indices(at(15.0), &Indices([0.0; 6]));
        assert_eq!(d.mode, Mode::AllOff);
        // Nothing fires: keep the mode.
        let d = sel.handle_indices(at(20.0), &Indices([f64::NAN; 6]));
        assert_eq!((d.mode, d.held), (Mode::AllOff, Some(Hold::NoRuleFired)));
        assert_eq!(sel.counters().switches, 3);
    }

    #[test]
    fn hysteresis_band_holds_near_a_threshold() {
        let config = SelectorConfig {
            hysteresis: 0.1,
            ..SelectorConfig::default()
        };
        let mut sel = Selector::new(config, Mode::AllOff, at(0.0)).unwrap();
        // All 0.18: IN 0.28, MG 0.72, s = 0.72·7/6 = 0.84, inside the band above 0.8.
        // All 0.2: IN 0.2, MG 0.8, s = 0.8·7/6 = 0.9333, beyond it.
        let d = sel.handle_indices(at(5.0), &Indices([0.18; 6]));
        assert!((d.score.unwrap() - 0.84).abs() < 1e-9);
        assert_eq!(d.wanted, Some(Mode::Mrfc));
        assert_eq!((d.mode, d.held), (Mode::AllOff, Some(Hold::Hysteresis)));
        // s = 0.9333 > 0.8 + 0.1: up.
        let d = sel.handle_indices(at(10.0), &Indices([0.2; 6]));
        assert_eq!((d.mode, d.switched), (Mode::Mrfc, true));
        // Back to 0.84: still MRFC; down only below 0.7. All 0.15: MG 0.6, s = 0.7 exactly:
        // s + h = 0.8 is MRFC, held; all 0.1: MG 0.4, s = 0.4667: down.
        assert_eq!(
            sel.handle_indices(at(15.0), &Indices([0.18; 6])).mode,
            Mode::Mrfc
        );
        let d = sel.handle_indices(at(20.0), &Indices([0.15; 6]));
        assert!((d.score.unwrap() - 0.7).abs() < 1e-9);
        assert_eq!((d.mode, d.held), (Mode::Mrfc, Some(Hold::Hysteresis)));
        assert_eq!(
            sel.handle_indices(at(25.0), &Indices([0.1; 6])).mode,
            Mode::AllOff
        );
        assert_eq!(sel.counters().held_hysteresis, 2);
    }

    #[test]
    fn minimum_dwell_time_holds_a_new_mode() {
        let config = SelectorConfig {
            min_dwell: TimeDelta::from_millis(20_000),
            ..SelectorConfig::default()
        };
        let mut sel = Selector::new(config, Mode::AllOff, at(0.0)).unwrap();
        // The initial mode has held since 0: at 5 s the first switch is held, at 20 s allowed.
        let d = sel.handle_indices(at(5.0), &Indices([0.5; 6]));
        assert_eq!((d.mode, d.held), (Mode::AllOff, Some(Hold::Dwell)));
        assert_eq!(
            sel.handle_indices(at(20.0), &Indices([0.5; 6])).mode,
            Mode::Mrafc
        );
        // MRAFC since 20 s: held until 40 s.
        assert_eq!(
            sel.handle_indices(at(39.9), &Indices([0.0; 6])).mode,
            Mode::Mrafc
        );
        assert_eq!(
            sel.handle_indices(at(40.0), &Indices([0.0; 6])).mode,
            Mode::AllOff
        );
        assert_eq!(sel.counters().held_dwell, 2);
        // The operator's choice restarts the dwell time.
        sel.set_mode(Mode::Mrfc, at(41.0));
        assert_eq!(
            sel.handle_indices(at(50.0), &Indices([0.5; 6])).mode,
            Mode::Mrfc
        );
    }

    #[test]
    fn bad_settings_are_refused() {
        let bad = SelectorConfig {
            low: 1.5,
            ..SelectorConfig::default()
        };
        let e = Selector::new(bad, Mode::AllOff, at(0.0)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "selector thresholds low = 1.5, high = 1.3: expected finite values with low <= high"
        );
        let bad = SelectorConfig {
            hysteresis: -0.1,
            ..SelectorConfig::default()
        };
        assert!(Selector::new(bad, Mode::AllOff, at(0.0)).is_err());
    }
}
