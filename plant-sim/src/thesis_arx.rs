//! The two-axis electro-hydraulic manipulator as identified in the thesis (§2.4.2).
//!
//! Each axis is the ARX model (2.16) with `na = 2`, `nb = 4`, dead time `nc = 2`, at
//! `h = 10 ms`, in the thesis's normalised units (`u = i / 42 mA`, `y = position / 25 mm`):
//!
//! ```text
//! y[k] = −a1 y[k−1] − a2 y[k−2] + b0 u[k−2] + b1 u[k−3] + b2 u[k−4] + b3 u[k−5] + b4 u[k−6]
//! X: a = (−1.5620, 0.5885)  b = (0.007691, 0.01608, 0.004824, −0.006505, −0.002786)
//! Y: a = (−1.66,   0.6796)  b = (0.01153,  0.02643, 0.003392, −0.01742,  −0.005612)
//! ```
//!
//! The X-axis `b3, b4` are negative as in the Ch. 3 CARIMA matrices of thesis §3.2 (§2.4.2
//! prints them positive). The negative reading is this project's choice, for three reasons: the
//! Ch. 3 matrix listing keeps the minus signs, the Y axis has the same sign pattern, and with
//! them the ARX gain matches the thesis's independently identified state-space model (2.17) in
//! the 5-30 Hz band, where the 0.5 Hz high-pass pretreatment does not distort it (at 5 Hz: 0.162
//! against the state-space model's 0.150; 0.257 with positive signs). `b_j`
//! here is the thesis's `b_j` of (2.16), i.e. `B_{j+1}` of the CARIMA form.
//!
//! **Units.** The plant speaks physical units, like the rig's DAQ: inputs are valve currents in
//! mA (saturated at ±42 mA), outputs are piston positions in mm. Internally `b` is rescaled by
//! 25/42, so the recursion runs in mm and mA directly; the controller does the thesis's
//! normalisation (program steps 2 and 12).
//!
//! **Variants** (the thesis identified the nominal model only; the integrating one is this
//! project's):
//! * [`ArxVariant::Nominal`] is exactly the identified model: stable, poles X 0.9275 and 0.6345,
//!   DC gain 0.4336 mm/mA (X). Identified on high-pass-filtered data, it cannot hold a position
//!   without current, which the real cylinder can.
//! * [`ArxVariant::Integrating`] replaces the slow pole by the cylinder's integrator (z = 1),
//!   keeping `b` and the fast pole: `A = (1 − z⁻¹)(1 − 0.6345 z⁻¹)` for X. It matches the
//!   identified frequency response within 4 % in gain from 3 Hz up and integrates below 1 Hz.
//!
//! **Stroke.** The piston stops at ±25 mm: an output beyond the stroke is clamped, the clamped
//! value enters the recursion's history (the piston rests at the stop), and a
//! [`Fault::StrokeLimit`] is recorded at first contact.
//!
//! **Time.** The model advances on its 10 ms grid (see the `sample_clock` module): the input is
//! sampled at each grid instant and the output changes only at grid instants. Stepping at 1 kHz
//! and at 100 Hz gives the same outputs at the grid instants.

use nalgebra::Complex;
use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, finite, positive};
use crate::fault::{Fault, StrokeGuard};
use crate::plant::{Plant, Signal, StepError, check_inputs};
use crate::poles;
use crate::sample_clock::SampleClock;
use crate::uncertainty::Uncertainty;

/// Sample period of the identified models.
pub const ARX_PERIOD: TimeDelta = TimeDelta::from_millis(10);
/// Input normalisation of the thesis: `u = i / 42 mA`.
pub const CURRENT_SCALE_MA: f64 = 42.0;
/// Output normalisation of the thesis: `y = position / 25 mm`.
pub const POSITION_SCALE_MM: f64 = 25.0;

/// ARX coefficients of one axis in the thesis's normalised units.
#[derive(Clone, Debug, PartialEq)]
pub struct ArxCoefficients {
    /// `a1 .. a_na` of the monic denominator.
    pub a: Vec<f64>,
    /// `b0 .. b_nb` of the numerator.
    pub b: Vec<f64>,
    /// Dead time `nc` in samples (>= 1: the model has no direct feedthrough).
    pub delay: usize,
}

impl ArxCoefficients {
    /// The identified X axis (negative `b3`, `b4`).
    pub fn thesis_x() -> Self {
        ArxCoefficients {
            a: vec![-1.5620, 0.5885],
            b: vec![0.007691, 0.01608, 0.004824, -0.006505, -0.002786],
            delay: 2,
        }
    }

    /// The identified Y axis.
    pub fn thesis_y() -> Self {
        ArxCoefficients {
            a: vec![-1.66, 0.6796],
            b: vec![0.01153, 0.02643, 0.003392, -0.01742, -0.005612],
            delay: 2,
        }
    }

    /// The poles, roots of `z^na + a1 z^(na−1) + ...`.
    pub fn poles(&self) -> Vec<Complex<f64>> {
        poles::roots(&self.a)
    }

    /// Replace the slowest pole (largest modulus) by an integrator at z = 1.
    pub fn with_integrator(&self) -> Result<Self, ModelError> {
        let mut p = self.poles();
        let slowest = (0..p.len()).max_by(|&i, &j| p[i].norm().total_cmp(&p[j].norm()));
        if let Some(i) = slowest {
            p[i] = Complex::new(1.0, 0.0);
        }
        let a = poles::from_roots(&p).ok_or_else(|| ModelError::PoleScaling {
            scale: 1.0,
            pole: format!("{:?}", self.poles()),
        })?;
        Ok(ArxCoefficients { a, ..self.clone() })
    }

    /// Apply parameter uncertainty: every pole `p -> p^pole_scale`, `b -> gain_scale · b`.
    pub fn with_uncertainty(&self, u: &Uncertainty) -> Result<Self, ModelError> {
        u.check()?;
        let mut a = self.a.clone();
        if u.pole_scale != 1.0 {
            let mut moved = Vec::with_capacity(a.len());
            for p in self.poles() {
                moved.push(poles::scale_speed(p, u.pole_scale).ok_or_else(|| {
                    ModelError::PoleScaling {
                        scale: u.pole_scale,
                        pole: format!("{p}"),
                    }
                })?);
            }
            a = poles::from_roots(&moved).ok_or_else(|| ModelError::PoleScaling {
                scale: u.pole_scale,
                pole: format!("{moved:?}"),
            })?;
        }
        let b = self.b.iter().map(|v| v * u.gain_scale).collect();
        Ok(ArxCoefficients {
            a,
            b,
            delay: self.delay,
        })
    }

    /// Steady-state gain `B(1)/A(1)` in normalised units; `None` for an integrating model.
    pub fn dc_gain(&self) -> Option<f64> {
        let a1 = 1.0 + self.a.iter().sum::<f64>();
        if a1.abs() < 1e-12 {
            return None;
        }
        Some(self.b.iter().sum::<f64>() / a1)
    }

    /// Frequency response `G(e^{jωh})` in normalised units at `freq_hz`, for period `h`.
    pub fn frequency_response(&self, freq_hz: f64, period: TimeDelta) -> Complex<f64> {
        let w = 2.0 * core::f64::consts::PI * freq_hz * period.as_secs_f64();
        let zi = Complex::new(0.0, -w).exp(); // z^-1
        let mut num = Complex::new(0.0, 0.0);
        for (j, &bj) in self.b.iter().enumerate() {
            num += zi.powi((self.delay + j) as i32) * bj;
        }
        let mut den = Complex::new(1.0, 0.0);
        for (i, &ai) in self.a.iter().enumerate() {
            den += zi.powi(i as i32 + 1) * ai;
        }
        num / den
    }
}

/// Which of the two ARX plants (see the module documentation).
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum ArxVariant {
    /// Exactly the identified model (stable, low gain): for deterministic regression.
    Nominal,
    /// The slow pole replaced by the cylinder's integrator: for reproducing the experiments.
    #[default]
    Integrating,
}

/// The `[plant.model]` table for `kind = "thesis-arx"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ThesisArxConfig {
    /// `nominal` or `integrating`.
    #[serde(default)]
    pub variant: ArxVariant,
    /// Half-stroke in mm: the end stops are at ±this.
    #[serde(default = "default_stroke_limit_mm")]
    pub stroke_limit_mm: f64,
    /// Valve current saturation in mA: inputs are clipped to ±this.
    #[serde(default = "default_current_limit_ma")]
    pub current_limit_ma: f64,
    /// Initial piston positions `[x, y]` in mm (the thesis's Ch. 4 runs start at 5 mm).
    #[serde(default)]
    pub initial_position_mm: [f64; 2],
}

pub(crate) fn default_stroke_limit_mm() -> f64 {
    25.0
}
pub(crate) fn default_current_limit_ma() -> f64 {
    42.0
}

impl Default for ThesisArxConfig {
    fn default() -> Self {
        ThesisArxConfig {
            variant: ArxVariant::default(),
            stroke_limit_mm: default_stroke_limit_mm(),
            current_limit_ma: default_current_limit_ma(),
            initial_position_mm: [0.0; 2],
        }
    }
}

/// One axis: the recursion in mm and mA with its history.
#[derive(Clone, Debug)]
struct ArxAxis {
    a: Vec<f64>,
    /// `b` in mm per mA.
    b: Vec<f64>,
    delay: usize,
    /// `y[k], y[k−1], ..., y[k−na+1]` in mm.
    y: Vec<f64>,
    /// `u[k], u[k−1], ..., u[k−nc−nb+1]` in mA; `u[k]` is the sample latched at `k h`.
    u: Vec<f64>,
    guard: StrokeGuard,
}

impl ArxAxis {
    fn new(c: &ArxCoefficients, initial_mm: f64) -> Self {
        let scale = POSITION_SCALE_MM / CURRENT_SCALE_MA;
        ArxAxis {
            a: c.a.clone(),
            b: c.b.iter().map(|v| v * scale).collect(),
            delay: c.delay,
            y: vec![initial_mm; c.a.len().max(1)],
            u: vec![0.0; c.delay + c.b.len()],
            guard: StrokeGuard::default(),
        }
    }

    fn latch(&mut self, input_ma: f64) {
        self.u.rotate_right(1);
        self.u[0] = input_ma;
    }

    /// `y[k+1]` from the history; returns the end stop if it was reached now.
    fn update(&mut self, stroke_mm: f64) -> Option<crate::fault::StrokeEnd> {
        let mut next = 0.0;
        for (i, ai) in self.a.iter().enumerate() {
            next -= ai * self.y[i];
        }
        for (j, bj) in self.b.iter().enumerate() {
            next += bj * self.u[self.delay - 1 + j];
        }
        let (clamped, contact) = self.guard.clamp(next, stroke_mm);
        self.y.rotate_right(1);
        self.y[0] = clamped;
        contact
    }
}

/// The two-axis manipulator as two ARX models. Inputs `[i_x, i_y]` in mA, outputs
/// `[y_x, y_y]` in mm.
///
/// State layout ([`Plant::state`]): for X then Y, `y[k], y[k−1]` (mm) followed by
/// `u[k], ..., u[k−5]` (mA, the latched input history).
#[derive(Clone, Debug)]
pub struct ThesisArx {
    coefficients: [ArxCoefficients; 2],
    axes: [ArxAxis; 2],
    clock: SampleClock,
    stroke_mm: f64,
    inputs: Vec<Signal>,
    output_signals: Vec<Signal>,
    outputs: Vec<f64>,
    state: Vec<f64>,
}

impl ThesisArx {
    /// The given variant with default stroke, current limit and initial position.
    pub fn new(variant: ArxVariant) -> Self {
        let config = ThesisArxConfig {
            variant,
            ..ThesisArxConfig::default()
        };
        // The thesis coefficients with nominal uncertainty always build.
        match Self::from_config(&config, &Uncertainty::NOMINAL) {
            Ok(p) => p,
            Err(_) => unreachable!("the thesis coefficients are valid"),
        }
    }

    /// Build from the experiment file's `[plant.model]` and `[plant.uncertainty]`.
    pub fn from_config(config: &ThesisArxConfig, u: &Uncertainty) -> Result<Self, ModelError> {
        let stroke_mm = positive("stroke-limit-mm", config.stroke_limit_mm)?;
        let current = positive("current-limit-ma", config.current_limit_ma)?;
        for &p in &config.initial_position_mm {
            finite("initial-position-mm", p)?;
        }
        let mut coefficients = [ArxCoefficients::thesis_x(), ArxCoefficients::thesis_y()];
        for c in &mut coefficients {
            if config.variant == ArxVariant::Integrating {
                *c = c.with_integrator()?;
            }
            *c = c.with_uncertainty(u)?;
        }
        let axes = [
            ArxAxis::new(
                &coefficients[0],
                config.initial_position_mm[0].clamp(-stroke_mm, stroke_mm),
            ),
            ArxAxis::new(
                &coefficients[1],
                config.initial_position_mm[1].clamp(-stroke_mm, stroke_mm),
            ),
        ];
        let mut plant = ThesisArx {
            coefficients,
            axes,
            clock: SampleClock::new(ARX_PERIOD),
            stroke_mm,
            inputs: vec![
                Signal::symmetric("x-current", "mA", current),
                Signal::symmetric("y-current", "mA", current),
            ],
            output_signals: vec![
                Signal::symmetric("x-position", "mm", stroke_mm),
                Signal::symmetric("y-position", "mm", stroke_mm),
            ],
            outputs: vec![0.0; 2],
            state: Vec::new(),
        };
        plant.refresh();
        Ok(plant)
    }

    /// The coefficients in use for `axis` (0 = X, 1 = Y), normalised units, after the
    /// variant and uncertainty were applied.
    pub fn coefficients(&self, axis: usize) -> Option<&ArxCoefficients> {
        self.coefficients.get(axis)
    }

    fn refresh(&mut self) {
        self.state.clear();
        for (i, axis) in self.axes.iter().enumerate() {
            self.outputs[i] = axis.y[0];
            self.state.extend_from_slice(&axis.y);
            self.state.extend_from_slice(&axis.u);
        }
    }
}

impl Plant for ThesisArx {
    fn input_signals(&self) -> &[Signal] {
        &self.inputs
    }

    fn output_signals(&self) -> &[Signal] {
        &self.output_signals
    }

    fn step(
        &mut self,
        dt: TimeDelta,
        inputs: &[f64],
        faults: &mut Vec<Fault>,
    ) -> Result<(), StepError> {
        check_inputs(2, dt, inputs)?;
        let applied = [
            self.inputs[0].clamp(inputs[0]),
            self.inputs[1].clamp(inputs[1]),
        ];
        let span = self.clock.plan(dt);
        if span.latch_at_start {
            for (axis, &u) in self.axes.iter_mut().zip(&applied) {
                axis.latch(u);
            }
        }
        for i in 0..span.updates {
            let at = self.clock.instant(span.first_update + i as i64);
            for (index, axis) in self.axes.iter_mut().enumerate() {
                if let Some(end) = axis.update(self.stroke_mm) {
                    faults.push(Fault::StrokeLimit {
                        axis: index,
                        end,
                        at,
                    });
                }
                if span.latch_after(i) {
                    axis.latch(applied[index]);
                }
            }
        }
        self.clock.advance(dt);
        self.refresh();
        Ok(())
    }

    fn outputs(&self) -> &[f64] {
        &self.outputs
    }

    fn state(&self) -> &[f64] {
        &self.state
    }

    fn elapsed(&self) -> TimeDelta {
        self.clock.now()
    }

    fn sample_period(&self) -> Option<TimeDelta> {
        Some(ARX_PERIOD)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fault::StrokeEnd;

    fn sorted_real_poles(c: &ArxCoefficients) -> Vec<f64> {
        let mut p: Vec<f64> = c
            .poles()
            .iter()
            .map(|z| {
                assert!(z.im.abs() < 1e-12, "complex pole {z}");
                z.re
            })
            .collect();
        p.sort_by(f64::total_cmp);
        p
    }

    #[test]
    fn identified_poles_match_the_thesis() {
        let x = sorted_real_poles(&ArxCoefficients::thesis_x());
        assert!(
            (x[0] - 0.634504).abs() < 1e-6 && (x[1] - 0.927496).abs() < 1e-6,
            "{x:?}"
        );
        let y = sorted_real_poles(&ArxCoefficients::thesis_y());
        assert!(
            (y[0] - 0.733563).abs() < 1e-6 && (y[1] - 0.926437).abs() < 1e-6,
            "{y:?}"
        );
    }

    #[test]
    fn dc_gains_match_the_thesis() {
        let gx = ArxCoefficients::thesis_x().dc_gain().unwrap();
        assert!((gx - 0.728453).abs() < 1e-5, "{gx}");
        assert!((gx * POSITION_SCALE_MM / CURRENT_SCALE_MA - 0.4336).abs() < 1e-4);
        let gy = ArxCoefficients::thesis_y().dc_gain().unwrap();
        assert!((gy - 0.934694).abs() < 1e-5, "{gy}");
    }

    #[test]
    fn integrating_variant_keeps_the_fast_pole() {
        let x = ArxCoefficients::thesis_x().with_integrator().unwrap();
        assert!((x.a[0] + 1.634504).abs() < 1e-6 && (x.a[1] - 0.634504).abs() < 1e-6);
        assert_eq!(x.dc_gain(), None);
        let y = ArxCoefficients::thesis_y().with_integrator().unwrap();
        assert!((y.a[0] + 1.733563).abs() < 1e-6 && (y.a[1] - 0.733563).abs() < 1e-6);
    }

    #[test]
    fn step_response_matches_the_printed_coefficients_g_q() {
        // Regression values from an independent implementation: y(k+q+1) for a unit step in u
        // at k (normalised).
        let g = [
            0.0, 0.007691, 0.03578434, 0.07996399, 0.12593467, 0.16895514, 0.20909938, 0.24648713,
            0.28126191, 0.31357743, 0.34358931, 0.37145019,
        ];
        let mut plant = ThesisArx::new(ArxVariant::Nominal);
        let mut faults = Vec::new();
        // step k = 0 puts u[0]; after q+1 periods the output is y[q+1].
        for (q, &gq) in g.iter().enumerate() {
            plant
                .step(ARX_PERIOD, &[CURRENT_SCALE_MA, 0.0], &mut faults)
                .unwrap();
            let y = plant.outputs()[0] / POSITION_SCALE_MM;
            // printed to 8 decimals
            assert!((y - gq).abs() < 5e-9, "q = {q}: {y} vs {gq}");
            assert_eq!(plant.outputs()[1], 0.0);
        }
        assert!(faults.is_empty());
    }

    #[test]
    fn fine_steps_give_the_same_samples_as_whole_periods() {
        let mut coarse = ThesisArx::new(ArxVariant::Integrating);
        let mut fine = ThesisArx::new(ArxVariant::Integrating);
        let mut faults = Vec::new();
        for k in 0..50 {
            let u = [10.0 * ((k as f64) * 0.3).sin(), -5.0];
            coarse.step(ARX_PERIOD, &u, &mut faults).unwrap();
            for _ in 0..10 {
                fine.step(TimeDelta::from_millis(1), &u, &mut faults)
                    .unwrap();
            }
            assert_eq!(coarse.outputs(), fine.outputs());
        }
        assert_eq!(coarse.state(), fine.state());
    }

    #[test]
    fn outputs_change_only_on_the_grid() {
        let mut plant = ThesisArx::new(ArxVariant::Integrating);
        let mut faults = Vec::new();
        let mut changes = Vec::new();
        let mut last = 0.0;
        for ms in 1..=60 {
            plant
                .step(TimeDelta::from_millis(1), &[20.0, 0.0], &mut faults)
                .unwrap();
            if plant.outputs()[0] != last {
                changes.push(ms);
                last = plant.outputs()[0];
            }
        }
        // dead time of two samples: first movement at y[2], i.e. t = 20 ms.
        assert_eq!(changes, vec![20, 30, 40, 50, 60]);
    }

    #[test]
    fn input_saturates_at_42_ma() {
        let mut a = ThesisArx::new(ArxVariant::Nominal);
        let mut b = ThesisArx::new(ArxVariant::Nominal);
        let mut faults = Vec::new();
        for _ in 0..20 {
            a.step(ARX_PERIOD, &[42.0, -42.0], &mut faults).unwrap();
            b.step(ARX_PERIOD, &[500.0, -1e6], &mut faults).unwrap();
        }
        assert_eq!(a.outputs(), b.outputs());
    }

    #[test]
    fn stroke_limit_clamps_and_records_one_fault_per_contact() {
        let mut plant = ThesisArx::new(ArxVariant::Integrating);
        let mut faults = Vec::new();
        // 20 mA: ~63 mm/s, reaches 25 mm in well under a second.
        for _ in 0..200 {
            plant.step(ARX_PERIOD, &[20.0, 0.0], &mut faults).unwrap();
            assert!(plant.outputs()[0] <= 25.0);
        }
        assert_eq!(plant.outputs()[0], 25.0);
        assert_eq!(faults.len(), 1);
        let Fault::StrokeLimit { axis, end, at } = faults[0] else {
            panic!("unexpected {:?}", faults[0]);
        };
        assert_eq!((axis, end), (0, StrokeEnd::Upper));
        assert!(at > TimeDelta::from_millis(100) && at < TimeDelta::from_millis(1000));
        assert_eq!(at.as_nanos() % ARX_PERIOD.as_nanos(), 0);
        // Reverse: leaves the stop at once, no new fault until the lower stop.
        for _ in 0..400 {
            plant.step(ARX_PERIOD, &[-20.0, 0.0], &mut faults).unwrap();
        }
        assert_eq!(plant.outputs()[0], -25.0);
        assert_eq!(faults.len(), 2);
        assert!(matches!(
            faults[1],
            Fault::StrokeLimit {
                end: StrokeEnd::Lower,
                ..
            }
        ));
    }

    #[test]
    fn uncertainty_scales_gain_and_pole_speed() {
        let u = Uncertainty {
            gain_scale: 1.2,
            pole_scale: 2.0,
            ..Uncertainty::NOMINAL
        };
        let x = ArxCoefficients::thesis_x().with_uncertainty(&u).unwrap();
        let p = sorted_real_poles(&x);
        assert!((p[0] - 0.634504f64.powi(2)).abs() < 1e-6);
        assert!((p[1] - 0.927496f64.powi(2)).abs() < 1e-6);
        assert!((x.b[0] - 1.2 * 0.007691).abs() < 1e-15);
        // The integrator survives pole scaling.
        let xi = ArxCoefficients::thesis_x()
            .with_integrator()
            .unwrap()
            .with_uncertainty(&u)
            .unwrap();
        assert_eq!(xi.dc_gain(), None);
        let bad = Uncertainty {
            gain_scale: -1.0,
            pole_scale: 1.0,
            ..Uncertainty::NOMINAL
        };
        assert!(ArxCoefficients::thesis_x().with_uncertainty(&bad).is_err());
    }

    #[test]
    fn bad_inputs_are_refused_without_changing_state() {
        let mut plant = ThesisArx::new(ArxVariant::Nominal);
        let mut faults = Vec::new();
        plant.step(ARX_PERIOD, &[10.0, 1.0], &mut faults).unwrap();
        let before = plant.state().to_vec();
        assert!(
            plant
                .step(ARX_PERIOD, &[f64::NAN, 0.0], &mut faults)
                .is_err()
        );
        assert!(plant.step(ARX_PERIOD, &[1.0], &mut faults).is_err());
        assert_eq!(plant.state(), &before[..]);
        assert_eq!(plant.elapsed(), ARX_PERIOD);
    }

    #[test]
    fn initial_position_is_an_equilibrium_of_the_integrating_variant() {
        let config = ThesisArxConfig {
            initial_position_mm: [5.0, -2.0],
            ..ThesisArxConfig::default()
        };
        let mut plant = ThesisArx::from_config(&config, &Uncertainty::NOMINAL).unwrap();
        let mut faults = Vec::new();
        for _ in 0..100 {
            plant.step(ARX_PERIOD, &[0.0, 0.0], &mut faults).unwrap();
        }
        assert!((plant.outputs()[0] - 5.0).abs() < 1e-9);
        assert!((plant.outputs()[1] + 2.0).abs() < 1e-9);
    }
}
