//! Model-referenced fuzzy control, MRFC: the signal adapter in front of the servo
//! (thesis Ch. 7, an extension of Lian's MRFC).
//!
//! MRFC corrects the reference command the servo sees so that the plant follows the
//! reference model, whatever the servo law:
//!
//! * the inputs are the model error `ε(k) = y_m(k) − y(k)` (thesis (7.3)) and its rate
//!   `Δε(k) = (ε(k) − ε(k−1))/T` (thesis (7.4)), scaled by the normalisation gains 1.5 and 0.1
//!   and saturated to `[−1, 1]`;
//! * each has seven triangular sets `NH, NM, NL, ZE, PL, PM, PH` on `[−1, 1]` (thesis Figs.
//!   7.6–7.7), and so has the output;
//! * the 49 rules of thesis Table 7.3 ([`RULE_TABLE`]) give the output set; in indices
//!   `−3 … 3` the table is `clamp(i_ε + i_Δε, −3, 3)`;
//! * the normalised output `F` is scaled by 12.
//!
//! For real time the thesis evaluates the rule base once, into a look-up table of the
//! antecedents at resolution 0.05 (a 41 × 41 grid on `[−1, 1]²`), found by bisection and
//! interpolated bilinearly between cells ([`LookupTable`]).
//!
//! Not in the thesis, this project's choices: the sets' breakpoints (peaks at `−1, −2/3, …, 1`,
//! half-width 1/3, the end sets shoulders), the inference (Mamdani max-min, max aggregation,
//! centroid over `[−1, 1]`, so the largest output is the centroid of the `PH` shoulder, 8/9),
//! and how the correction is applied ([`OutputMode`]): the thesis's print allows both
//! `r_c(k) = r(k) + 12 F(k)` and an accumulated correction.
//!
//! The three gains ([`Scaling`]) can be changed between samples ([`Mrfc::set_scaling`]); the
//! online adaptation of the output gain ([`crate::mrfc_scaling`]) does so once per step.

use ncs_protocol::time::TimeDelta;

use crate::fuzzy::{Membership, clipped_centroid};

/// The rule base of thesis Table 7.3: `RULE_TABLE[e][Δe]` is the output set's index
/// (`0 = NH … 3 = ZE … 6 = PH`), rows the error, columns its change.
pub const RULE_TABLE: [[usize; 7]; 7] = [
    // NH  NM  NL  ZE  PL  PM  PH   (Δe)
    [0, 0, 0, 0, 1, 2, 3], // e = NH
    [0, 0, 0, 1, 2, 3, 4], // e = NM
    [0, 0, 1, 2, 3, 4, 5], // e = NL
    [0, 1, 2, 3, 4, 5, 6], // e = ZE
    [1, 2, 3, 4, 5, 6, 6], // e = PL
    [2, 3, 4, 5, 6, 6, 6], // e = PM
    [3, 4, 5, 6, 6, 6, 6], // e = PH
];

/// The names of the seven sets, in index order.
pub const TERM_NAMES: [&str; 7] = ["NH", "NM", "NL", "ZE", "PL", "PM", "PH"];

/// The seven sets on `[−1, 1]` used for both inputs and the output.
pub fn terms() -> [Membership; 7] {
    let third = 1.0 / 3.0;
    std::array::from_fn(|i| {
        let peak = -1.0 + i as f64 * third;
        let left = if i == 0 { peak } else { peak - third };
        let right = if i == 6 { peak } else { peak + third };
        Membership::tri(left, peak, right)
    })
}

/// The rule base evaluated at one point of the normalised inputs (each in `[−1, 1]`): the
/// normalised output `F`, by max-min inference and centroid defuzzification.
pub fn infer(e: f64, de: f64) -> f64 {
    let sets = terms();
    let mut strength = [0.0_f64; 7];
    for (i, row) in RULE_TABLE.iter().enumerate() {
        let mu_e = sets[i].degree(e);
        if mu_e == 0.0 {
            continue;
        }
        for (j, &out) in row.iter().enumerate() {
            let w = mu_e.min(sets[j].degree(de));
            strength[out] = strength[out].max(w);
        }
    }
    // Every point of [−1, 1]² fires at least one rule: the sets cover the universe.
    clipped_centroid(&sets, &strength).unwrap_or(0.0)
}

/// Points per axis of the look-up table: `[−1, 1]` at resolution 0.05.
pub const TABLE_POINTS: usize = 41;

/// The rule base precomputed on the 41 × 41 grid of `[−1, 1]²`.
#[derive(Clone, Debug)]
pub struct LookupTable {
    grid: [f64; TABLE_POINTS],
    /// `values[i * TABLE_POINTS + j]` is `F(grid[i], grid[j])`.
    values: Vec<f64>,
}

impl Default for LookupTable {
    fn default() -> Self {
        Self::build()
    }
}

impl LookupTable {
    /// Evaluates [`infer`] at every grid point.
    pub fn build() -> Self {
        let grid: [f64; TABLE_POINTS] =
            std::array::from_fn(|i| -1.0 + 2.0 * i as f64 / (TABLE_POINTS - 1) as f64);
        let mut values = Vec::with_capacity(TABLE_POINTS * TABLE_POINTS);
        for &e in &grid {
            for &de in &grid {
                values.push(infer(e, de));
            }
        }
        LookupTable { grid, values }
    }

    /// The grid of each axis, `−1, −0.95, …, 1`.
    pub fn grid(&self) -> &[f64; TABLE_POINTS] {
        &self.grid
    }

    /// The table's value at grid point `(i, j)` (error index, rate index).
    pub fn cell(&self, i: usize, j: usize) -> f64 {
        self.values[i * TABLE_POINTS + j]
    }

    /// The cell `i` with `grid[i] ≤ x ≤ grid[i + 1]` by bisection, and where `x` lies in it
    /// (0 to 1). `x` is clamped to `[−1, 1]` first.
    fn locate(&self, x: f64) -> (usize, f64) {
        let x = if x.is_nan() { 0.0 } else { x.clamp(-1.0, 1.0) };
        let (mut lo, mut hi) = (0, TABLE_POINTS - 1);
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if self.grid[mid] <= x {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let t = (x - self.grid[lo]) / (self.grid[hi] - self.grid[lo]);
        (lo, t.clamp(0.0, 1.0))
    }

    /// `F(e, Δe)` by bilinear interpolation between the four grid points around it; the inputs
    /// are clamped to `[−1, 1]` (NaN reads as 0).
    pub fn lookup(&self, e: f64, de: f64) -> f64 {
        let (i, s) = self.locate(e);
        let (j, t) = self.locate(de);
        let f00 = self.cell(i, j);
        let f01 = self.cell(i, j + 1);
        let f10 = self.cell(i + 1, j);
        let f11 = self.cell(i + 1, j + 1);
        (1.0 - s) * ((1.0 - t) * f00 + t * f01) + s * ((1.0 - t) * f10 + t * f11)
    }
}

/// How MRFC's output enters the servo's reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum OutputMode {
    /// `r_c(k) = r(k) + K_u F(k)`.
    #[default]
    Additive,
    /// `δr(k) = δr(k−1) + K_u F(k)`, `r_c(k) = r(k) + δr(k)`.
    Incremental,
}

/// MRFC's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MrfcConfig {
    /// The normalisation gain of `ε` (thesis: 1.5 per mm).
    pub error_gain: f64,
    /// The normalisation gain of `Δε` (thesis: 0.1 s per mm).
    pub rate_gain: f64,
    /// The output scaling gain `K_u` (thesis: 12 mm).
    pub output_gain: f64,
    /// Additive or incremental correction.
    pub output: OutputMode,
    /// The largest correction `|r_c − r|` (mm); infinite for none. Bounds the accumulated
    /// correction of [`OutputMode::Incremental`].
    pub correction_limit: f64,
}

impl Default for MrfcConfig {
    /// The thesis's gains 1.5, 0.1 and 12, additive, no limit.
    fn default() -> Self {
        MrfcConfig {
            error_gain: 1.5,
            rate_gain: 0.1,
            output_gain: 12.0,
            output: OutputMode::Additive,
            correction_limit: f64::INFINITY,
        }
    }
}

/// MRFC linearised at zero model error, for the safety layer's closed-loop check: near
/// `ε = Δε = 0` the correction is `error · ε + rate · Δε` (additive), or that added to the
/// previous correction every period (incremental). The slopes are the look-up table's over its
/// cells at the origin (bilinear there, so exact for `|e|, |Δe|` under one cell, 0.05 in
/// normalised units) times the normalisation and output gains. The clamps of the inputs, the
/// output and the correction only lower the gain, so they are left out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MrfcLinear {
    /// `∂(r_c − r)/∂ε` (mm per mm).
    pub error: f64,
    /// `∂(r_c − r)/∂Δε` (mm per mm/s).
    pub rate: f64,
    /// The correction accumulates ([`OutputMode::Incremental`]).
    pub incremental: bool,
}

/// MRFC's three scaling gains: the normalisation gains of its two inputs and the scaling gain
/// of its output (the thesis's 1.5, 0.1 and 12).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scaling {
    /// The normalisation gain of `ε` (per mm).
    pub error: f64,
    /// The normalisation gain of `Δε` (s per mm).
    pub rate: f64,
    /// The output scaling gain `K_u` (mm).
    pub output: f64,
}

impl Default for Scaling {
    /// The thesis's 1.5, 0.1 and 12.
    fn default() -> Self {
        Scaling::of(&MrfcConfig::default())
    }
}

impl Scaling {
    /// The gains of `config`.
    pub fn of(config: &MrfcConfig) -> Scaling {
        Scaling {
            error: config.error_gain,
            rate: config.rate_gain,
            output: config.output_gain,
        }
    }

    /// `[error, rate, output]`.
    pub fn as_array(&self) -> [f64; 3] {
        [self.error, self.rate, self.output]
    }

    /// From `[error, rate, output]`.
    pub fn from_array(v: [f64; 3]) -> Scaling {
        Scaling {
            error: v[0],
            rate: v[1],
            output: v[2],
        }
    }

    /// The names of the three gains, in [`Scaling::as_array`] order.
    pub const NAMES: [&'static str; 3] = ["error-gain", "rate-gain", "output-gain"];

    /// Each gain finite and 0 or more.
    pub fn check(&self) -> Result<(), MrfcError> {
        for (name, value) in Scaling::NAMES.into_iter().zip(self.as_array()) {
            if !(value.is_finite() && value >= 0.0) {
                return Err(MrfcError::Gain { name, value });
            }
        }
        Ok(())
    }
}

/// Why an MRFC setting is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MrfcError {
    /// A gain is negative or not finite.
    #[error("mrfc {name} = {value}: expected a finite value of 0 or more")]
    Gain {
        /// `error-gain`, `rate-gain` or `output-gain`.
        name: &'static str,
        /// The refused value.
        value: f64,
    },
    /// The correction limit is not positive.
    #[error("mrfc correction-limit = {0}: expected a positive value (inf for none)")]
    Limit(f64),
    /// The period is not positive.
    #[error("mrfc period = {0:?}: expected a positive period")]
    Period(TimeDelta),
}

/// What MRFC computed for one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MrfcOutput {
    /// `ε(k) = y_m(k) − y(k)`.
    pub error: f64,
    /// `Δε(k)`, per second.
    pub rate: f64,
    /// The table's normalised output `F(k)`.
    pub fuzzy: f64,
    /// The corrected command `r_c(k)` for the servo.
    pub command: f64,
}

/// MRFC as a signal adapter, stepped once per servo period.
#[derive(Clone, Debug)]
pub struct Mrfc {
    config: MrfcConfig,
    period: f64,
    table: LookupTable,
    previous_error: Option<f64>,
    correction: f64,
}

impl Mrfc {
    /// Builds the look-up table and checks the settings.
    pub fn new(config: MrfcConfig, period: TimeDelta) -> Result<Self, MrfcError> {
        Scaling::of(&config).check()?;
        if config.correction_limit.is_nan() || config.correction_limit <= 0.0 {
            return Err(MrfcError::Limit(config.correction_limit));
        }
        if period.as_nanos() <= 0 {
            return Err(MrfcError::Period(period));
        }
        Ok(Mrfc {
            config,
            period: period.as_secs_f64(),
            table: LookupTable::build(),
            previous_error: None,
            correction: 0.0,
        })
    }

    /// The settings in force.
    pub fn config(&self) -> &MrfcConfig {
        &self.config
    }

    /// Puts new scaling gains in force from the next sample on (the adaptation of
    /// [`crate::mrfc_scaling`]); the previous error and the accumulated correction stay.
    /// Refused, changing nothing, when a gain is negative or not finite.
    pub fn set_scaling(&mut self, scaling: Scaling) -> Result<(), MrfcError> {
        scaling.check()?;
        self.config.error_gain = scaling.error;
        self.config.rate_gain = scaling.rate;
        self.config.output_gain = scaling.output;
        Ok(())
    }

    /// The scaling gains in force.
    pub fn scaling(&self) -> Scaling {
        Scaling::of(&self.config)
    }

    /// The look-up table in use.
    pub fn table(&self) -> &LookupTable {
        &self.table
    }

    /// Forgets the previous error and the accumulated correction (MRFC switched on afresh).
    pub fn reset(&mut self) {
        self.previous_error = None;
        self.correction = 0.0;
    }

    /// The correction's slopes at zero model error with the gains in force ([`MrfcLinear`]).
    pub fn linearised(&self) -> MrfcLinear {
        let h = self.table.grid[TABLE_POINTS / 2 + 1];
        let slope_e = (self.table.lookup(h, 0.0) - self.table.lookup(-h, 0.0)) / (2.0 * h);
        let slope_de = (self.table.lookup(0.0, h) - self.table.lookup(0.0, -h)) / (2.0 * h);
        MrfcLinear {
            error: self.config.output_gain * self.config.error_gain * slope_e,
            rate: self.config.output_gain * self.config.rate_gain * slope_de,
            incremental: self.config.output == OutputMode::Incremental,
        }
    }

    /// One servo period: the reference `r(k)`, the model's output `y_m(k)` and the measured
    /// `y(k)` in; the command for the servo out. On the first sample after a reset `Δε = 0`.
    pub fn handle_sample(&mut self, r: f64, y_m: f64, y: f64) -> MrfcOutput {
        let error = y_m - y;
        let rate = self
            .previous_error
            .map_or(0.0, |previous| (error - previous) / self.period);
        self.previous_error = Some(error);
        let fuzzy = self.table.lookup(
            (self.config.error_gain * error).clamp(-1.0, 1.0),
            (self.config.rate_gain * rate).clamp(-1.0, 1.0),
        );
        let step = self.config.output_gain * fuzzy;
        let limit = self.config.correction_limit;
        let correction = match self.config.output {
            OutputMode::Additive => step.clamp(-limit, limit),
            OutputMode::Incremental => {
                self.correction = (self.correction + step).clamp(-limit, limit);
                self.correction
            }
        };
        MrfcOutput {
            error,
            rate,
            fuzzy,
            command: r + correction,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn index(x: f64) -> usize {
        ((x + 1.0) / 0.05).round() as usize
    }

    #[test]
    fn the_table_is_the_thesis_table_and_its_closed_form() {
        // Table 7.3 spelled out, row e, column Δe.
        let printed = [
            "NH NH NH NH NM NL ZE",
            "NH NH NH NM NL ZE PL",
            "NH NH NM NL ZE PL PM",
            "NH NM NL ZE PL PM PH",
            "NM NL ZE PL PM PH PH",
            "NL ZE PL PM PH PH PH",
            "ZE PL PM PH PH PH PH",
        ];
        for (i, row) in printed.iter().enumerate() {
            for (j, name) in row.split(' ').enumerate() {
                assert_eq!(TERM_NAMES[RULE_TABLE[i][j]], name, "rule ({i}, {j})");
                let closed = (i as i32 - 3 + j as i32 - 3).clamp(-3, 3) + 3;
                assert_eq!(RULE_TABLE[i][j] as i32, closed);
            }
        }
    }

    #[test]
    fn table_cells_by_hand() {
        let t = LookupTable::build();
        let cell = |e: f64, de: f64| t.cell(index(e), index(de));
        // (0, 0): only ZE ∧ ZE fires, fully; the ZE triangle's centroid is 0.
        assert!(cell(0.0, 0.0).abs() < 1e-9);
        // (1, 1) and (−1, −1): only PH (NH) fires; the shoulder (2/3, 1, 1) has centroid 8/9.
        assert!((cell(1.0, 1.0) - 8.0 / 9.0).abs() < 1e-5);
        assert!((cell(-1.0, -1.0) + 8.0 / 9.0).abs() < 1e-5);
        // (1, −1): PH ∧ NH → ZE.
        assert!(cell(1.0, -1.0).abs() < 1e-9);
        // (0.5, 0): e is PL and PM at 0.5 each, Δe is ZE; PL and PM clipped at 0.5 make a
        // shape symmetric about 0.5.
        assert!((cell(0.5, 0.0) - 0.5).abs() < 1e-6);
        // (0.5, 0.1): e PL 0.5, PM 0.5; Δe ZE 0.7, PL 0.3. Rules PL∧ZE→PL 0.5, PL∧PL→PM 0.3,
        // PM∧ZE→PM 0.5, PM∧PL→PH 0.3: the aggregate rises 3x on [0, 1/6], is 0.5 to 5/6,
        // falls 3x to 0.3 at 0.9 and stays 0.3 to 1. Area 259/600, moment 1337/6000:
        // centroid 191/370.
        assert!(
            (cell(0.5, 0.1) - 191.0 / 370.0).abs() < 1e-5,
            "{}",
            cell(0.5, 0.1)
        );
        // Odd symmetry of the whole table.
        for i in 0..TABLE_POINTS {
            for j in 0..TABLE_POINTS {
                let a = t.cell(i, j);
                let b = t.cell(TABLE_POINTS - 1 - i, TABLE_POINTS - 1 - j);
                assert!((a + b).abs() < 1e-9, "({i}, {j})");
            }
        }
    }

    #[test]
    fn bisection_and_bilinear_interpolation() {
        let t = LookupTable::build();
        let (i, j) = (index(0.5), index(0.1));
        // On grid points the lookup is the cell.
        assert_eq!(t.lookup(0.5, 0.1), t.cell(i, j));
        // Half-way along e: the mean of the two cells.
        let want = 0.5 * (t.cell(i, j) + t.cell(i + 1, j));
        assert!((t.lookup(0.525, 0.1) - want).abs() < 1e-12);
        // A point inside the cell, at (s, t) = (0.2, 0.6) of the way.
        let (e, de) = (0.5 + 0.2 * 0.05, 0.1 + 0.6 * 0.05);
        let want = 0.8 * (0.4 * t.cell(i, j) + 0.6 * t.cell(i, j + 1))
            + 0.2 * (0.4 * t.cell(i + 1, j) + 0.6 * t.cell(i + 1, j + 1));
        assert!((t.lookup(e, de) - want).abs() < 1e-12);
        // And close to the rule base itself there.
        assert!((t.lookup(e, de) - infer(e, de)).abs() < 0.02);
    }

    #[test]
    fn edges_and_inputs_beyond_the_universe() {
        let t = LookupTable::build();
        let last = TABLE_POINTS - 1;
        assert_eq!(t.lookup(1.0, 1.0), t.cell(last, last));
        assert_eq!(t.lookup(-1.0, -1.0), t.cell(0, 0));
        assert_eq!(t.lookup(7.0, 3.0), t.cell(last, last));
        assert_eq!(t.lookup(-7.0, 1.0), t.cell(0, last));
        assert_eq!(t.lookup(f64::NAN, 0.0), t.cell(20, 20));
        assert_eq!(t.grid()[0], -1.0);
        assert_eq!(t.grid()[last], 1.0);
    }

    #[test]
    fn additive_and_incremental_correction() {
        let h = TimeDelta::from_millis(5);
        let mut additive = Mrfc::new(MrfcConfig::default(), h).unwrap();
        // ε = 1/3 mm: 1.5 ε = 0.5; Δε = 0 on the first sample and while ε stays. F = 0.5.
        for _ in 0..3 {
            let out = additive.handle_sample(5.0, 1.0 / 3.0, 0.0);
            assert!((out.fuzzy - 0.5).abs() < 1e-6);
            assert!((out.command - 11.0).abs() < 1e-4);
        }
        let mut incremental = Mrfc::new(
            MrfcConfig {
                output: OutputMode::Incremental,
                correction_limit: 15.0,
                ..MrfcConfig::default()
            },
            h,
        )
        .unwrap();
        let c1 = incremental.handle_sample(5.0, 1.0 / 3.0, 0.0).command;
        let c2 = incremental.handle_sample(5.0, 1.0 / 3.0, 0.0).command;
        let c3 = incremental.handle_sample(5.0, 1.0 / 3.0, 0.0).command;
        assert!((c1 - 11.0).abs() < 1e-4);
        assert!((c2 - 17.0).abs() < 1e-4);
        assert!((c3 - 20.0).abs() < 1e-12, "limited at 15: {c3}");
        incremental.reset();
        assert!((incremental.handle_sample(5.0, 1.0 / 3.0, 0.0).command - 11.0).abs() < 1e-4);
    }

    #[test]
    fn error_rate_uses_the_period() {
        let mut m = Mrfc::new(MrfcConfig::default(), TimeDelta::from_millis(5)).unwrap();
        m.handle_sample(0.0, 0.0, 0.0);
        // ε from 0 to 0.01 mm in 5 ms: Δε = 2 mm/s, scaled 0.2.
        let out = m.handle_sample(0.0, 0.01, 0.0);
        assert!((out.rate - 2.0).abs() < 1e-9);
        assert!((out.fuzzy - m.table().lookup(0.015, 0.2)).abs() < 1e-12);
        assert!(Mrfc::new(MrfcConfig::default(), TimeDelta::ZERO).is_err());
    }
}
