//! A physical model of the manipulator's two hydraulic axes, whose position integrates.
//!
//! The identified ARX models are stable because they were fitted to high-pass-filtered data;
//! the real cylinder integrates the valve flow, sticks on reversal, saturates at ±42 mA and
//! stops hard at ±25 mm. This model has all of that. Per axis, from current to position:
//!
//! ```text
//! i ─ saturation ±42 mA ─ dead-band ±I_db ─ transport delay T_d ─ valve ω_v, ζ_v
//!   ─ flow gain K (mm/s per mA) ─ load lag τ_m ─ ∫ ─ end stops ±25 mm ─ y (mm)
//!
//! x_v'' = ω_v² (i_d − x_v) − 2 ζ_v ω_v x_v'     (spool, in mA-equivalent)
//! v'    = (K x_v − v) / τ_m                     (piston velocity, mm/s)
//! y'    = v                                     (piston position, mm)
//! ```
//!
//! * The two-stage servo valve is a second-order lag (its ~20-24 Hz bandwidth is the rig's
//!   "operating bandwidth ≈ 30 Hz"); the load lag stands for oil compliance and moving mass.
//! * The static-friction dead-band is a dead zone on the current: below `I_db` the piston does
//!   not move, above it moves as if driven by `|i| − I_db`. This is exactly what the thesis's
//!   compensation `Δu = I_f sgn(r − y)` with `I_f = 2.0 mA` cancels.
//! * The thesis saw more current needed to move in +y than in −y (its Ch. 4 initial-condition
//!   runs) without giving a number; `positive-gain-ratio` (default 1, symmetric) scales the
//!   flow gain for positive currents, as the unequal head and rod areas of a cylinder do.
//! * The transport delay stands for the amplifier, the pilot stage and the sensor chain whose
//!   latency the identified dead time of two samples includes.
//! * At an end stop the position is clamped, an outward velocity is zeroed, and a
//!   [`Fault::StrokeLimit`] is recorded at first contact.
//!
//! **Integration.** Between 1 kHz ticks the input is held and the dynamics are linear (all
//! nonlinearities act on the input or at the stops), so each tick is integrated *exactly* by
//! the zero-order-hold discretisation of the linear part. The model advances on its 1 ms grid
//! like the ARX models advance on theirs.
//!
//! **Calibration.** The defaults were fitted (Nelder-Mead on the exact sampled-data response,
//! transport delay on the 1 ms grid) so that, with the dead-band off, the response sampled at
//! h = 10 ms with a held input matches the identified ARX model of the same axis between 5 and
//! 30 Hz. Measured by `tests/hydraulic_frequency_response.rs` (sine runs through this very
//! simulator, 51 frequencies):
//!
//! | axis | max gain error | max phase error | (`integrating` ARX variant, for comparison) |
//! |---|---|---|---|
//! | X | 0.14 dB | 11.3° | 0.32 dB, 13.4° |
//! | Y | 0.16 dB | 15.8° | 0.32 dB, 13.6° |
//!
//! (`cargo test -p plant-sim --test hydraulic_frequency_response -- --nocapture` prints them.)
//! The phase error is largest at the band edges and comes mostly from the integrator: the
//! identified model's slow pole (1.2 Hz) leaves ~14° less lag than an integrator at 5 Hz, which
//! is also why the thesis's `integrating` ARX variant is 13.4° off the identified model there.
//! A lower Y phase error (15.0°) costs 0.25 dB of gain error; the gain was preferred. Note that the
//! identified model already contains the sensor's 80 Hz filter; a loop that filters this
//! model's output again (the sensor node does) sees that filter's ~6 ms twice.

use nalgebra::{DMatrix, Matrix4, Vector4};
use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::discretise::zero_order_hold;
use crate::error::{ModelError, finite, non_negative, positive};
use crate::fault::{Fault, StrokeEnd, StrokeGuard};
use crate::plant::{Plant, Signal, StepError, check_inputs};
use crate::sample_clock::SampleClock;
use crate::thesis_arx::{default_current_limit_ma, default_stroke_limit_mm};
use crate::uncertainty::Uncertainty;

/// The integration grid: 1 kHz, the rig's sampling rate.
pub const INTEGRATION_PERIOD: TimeDelta = TimeDelta::from_millis(1);

/// Resolved parameters of one axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HydraulicAxisParams {
    /// Flow gain: steady piston velocity per mA past the dead-band, mm/s/mA.
    pub velocity_gain: f64,
    /// Valve natural frequency, Hz.
    pub valve_frequency_hz: f64,
    /// Valve damping ratio.
    pub valve_damping: f64,
    /// Load lag time constant, ms.
    pub load_time_constant_ms: f64,
    /// Transport delay in whole ms (ticks of the 1 kHz grid).
    pub transport_delay_ms: u32,
    /// Half-width of the static-friction dead zone on the current, mA.
    pub dead_band_ma: f64,
    /// Flow gain for positive currents relative to negative ones (1 = symmetric).
    pub positive_gain_ratio: f64,
}

impl HydraulicAxisParams {
    /// X axis defaults, calibrated against the identified X model.
    pub const X: HydraulicAxisParams = HydraulicAxisParams {
        velocity_gain: 3.114,
        valve_frequency_hz: 24.04,
        valve_damping: 0.552,
        load_time_constant_ms: 10.14,
        transport_delay_ms: 6,
        dead_band_ma: 2.0,
        positive_gain_ratio: 1.0,
    };

    /// Y axis defaults, calibrated against the identified Y model.
    pub const Y: HydraulicAxisParams = HydraulicAxisParams {
        velocity_gain: 4.701,
        valve_frequency_hz: 21.38,
        valve_damping: 0.649,
        load_time_constant_ms: 3.46,
        transport_delay_ms: 8,
        dead_band_ma: 2.0,
        positive_gain_ratio: 1.0,
    };
}

/// Per-axis overrides in `[plant.model.x]` / `[plant.model.y]`; omitted fields take the
/// calibrated defaults of that axis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct HydraulicAxisConfig {
    /// See [`HydraulicAxisParams::velocity_gain`].
    pub velocity_gain: Option<f64>,
    /// See [`HydraulicAxisParams::valve_frequency_hz`] (`valve-frequency = "24Hz"`).
    #[schemars(with = "Option<ncs_protocol::unit_serde::FrequencySchema>")]
    #[serde(
        rename = "valve-frequency",
        default,
        with = "ncs_protocol::unit_serde::opt_hertz",
        skip_serializing_if = "Option::is_none"
    )]
    pub valve_frequency_hz: Option<f64>,
    /// See [`HydraulicAxisParams::valve_damping`].
    pub valve_damping: Option<f64>,
    /// See [`HydraulicAxisParams::load_time_constant_ms`] (`load-time-constant = "10ms"`).
    #[schemars(with = "Option<ncs_protocol::unit_serde::DurationSchema>")]
    #[serde(
        rename = "load-time-constant",
        default,
        with = "ncs_protocol::unit_serde::opt_millis_f64",
        skip_serializing_if = "Option::is_none"
    )]
    pub load_time_constant_ms: Option<f64>,
    /// See [`HydraulicAxisParams::transport_delay_ms`] (`transport-delay = "6ms"`, whole ms).
    #[schemars(with = "Option<ncs_protocol::unit_serde::DurationSchema>")]
    #[serde(
        rename = "transport-delay",
        default,
        with = "ncs_protocol::unit_serde::opt_millis_u32",
        skip_serializing_if = "Option::is_none"
    )]
    pub transport_delay_ms: Option<u32>,
    /// See [`HydraulicAxisParams::dead_band_ma`].
    pub dead_band_ma: Option<f64>,
    /// See [`HydraulicAxisParams::positive_gain_ratio`].
    pub positive_gain_ratio: Option<f64>,
}

impl HydraulicAxisConfig {
    /// Fill omitted fields from `defaults`.
    pub fn with_defaults(&self, defaults: HydraulicAxisParams) -> HydraulicAxisParams {
        HydraulicAxisParams {
            velocity_gain: self.velocity_gain.unwrap_or(defaults.velocity_gain),
            valve_frequency_hz: self
                .valve_frequency_hz
                .unwrap_or(defaults.valve_frequency_hz),
            valve_damping: self.valve_damping.unwrap_or(defaults.valve_damping),
            load_time_constant_ms: self
                .load_time_constant_ms
                .unwrap_or(defaults.load_time_constant_ms),
            transport_delay_ms: self
                .transport_delay_ms
                .unwrap_or(defaults.transport_delay_ms),
            dead_band_ma: self.dead_band_ma.unwrap_or(defaults.dead_band_ma),
            positive_gain_ratio: self
                .positive_gain_ratio
                .unwrap_or(defaults.positive_gain_ratio),
        }
    }
}

/// The `[plant.model]` table for `kind = "hydraulic"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct HydraulicConfig {
    /// X axis overrides.
    #[serde(default)]
    pub x: HydraulicAxisConfig,
    /// Y axis overrides.
    #[serde(default)]
    pub y: HydraulicAxisConfig,
    /// Half-stroke in mm.
    #[serde(default = "default_stroke_limit_mm")]
    pub stroke_limit_mm: f64,
    /// Valve current saturation in mA.
    #[serde(default = "default_current_limit_ma")]
    pub current_limit_ma: f64,
    /// Initial piston positions `[x, y]` in mm.
    #[serde(default)]
    pub initial_position_mm: [f64; 2],
}

impl Default for HydraulicConfig {
    fn default() -> Self {
        HydraulicConfig {
            x: HydraulicAxisConfig::default(),
            y: HydraulicAxisConfig::default(),
            stroke_limit_mm: default_stroke_limit_mm(),
            current_limit_ma: default_current_limit_ma(),
            initial_position_mm: [0.0; 2],
        }
    }
}

/// Index of the velocity and position in an axis state.
const VELOCITY: usize = 2;
const POSITION: usize = 3;

/// One axis: the exact 1 ms transition, the delay line and the state.
#[derive(Clone, Debug)]
struct Axis {
    ad: Matrix4<f64>,
    bd: Vector4<f64>,
    dead_band_ma: f64,
    positive_gain_ratio: f64,
    /// Latched effective currents, newest first; the valve sees the last entry.
    delay_line: Vec<f64>,
    /// `[spool, spool rate, velocity, position]`.
    x: Vector4<f64>,
    guard: StrokeGuard,
}

impl Axis {
    fn new(p: &HydraulicAxisParams, u: &Uncertainty, initial_mm: f64) -> Result<Self, ModelError> {
        let k = finite("velocity-gain", p.velocity_gain)? * u.gain_scale;
        let w = 2.0
            * core::f64::consts::PI
            * positive("valve-frequency", p.valve_frequency_hz)?
            * u.pole_scale;
        let zeta = positive("valve-damping", p.valve_damping)?;
        let tau = positive("load-time-constant", p.load_time_constant_ms)? * 1e-3 / u.pole_scale;
        let dead_band_ma = non_negative("dead-band-ma", p.dead_band_ma)?;
        let positive_gain_ratio = positive("positive-gain-ratio", p.positive_gain_ratio)?;
        #[rustfmt::skip]
        let a = DMatrix::from_row_slice(4, 4, &[
            0.0,      1.0,              0.0,        0.0,
            -w * w,   -2.0 * zeta * w,  0.0,        0.0,
            k / tau,  0.0,              -1.0 / tau, 0.0,
            0.0,      0.0,              1.0,        0.0,
        ]);
        let b = DMatrix::from_row_slice(4, 1, &[0.0, w * w, 0.0, 0.0]);
        let (ad, bd) = zero_order_hold(&a, &b, INTEGRATION_PERIOD.as_secs_f64())?;
        let mut x = Vector4::zeros();
        x[POSITION] = initial_mm;
        // Both are column-major, so the iterators line up.
        Ok(Axis {
            ad: Matrix4::from_iterator(ad.iter().copied()),
            bd: Vector4::from_iterator(bd.iter().copied()),
            dead_band_ma,
            positive_gain_ratio,
            delay_line: vec![0.0; p.transport_delay_ms as usize + 1],
            x,
            guard: StrokeGuard::default(),
        })
    }

    fn latch(&mut self, current_ma: f64) {
        let mut effective = current_ma.signum() * (current_ma.abs() - self.dead_band_ma).max(0.0);
        if effective > 0.0 {
            effective *= self.positive_gain_ratio;
        }
        self.delay_line.rotate_right(1);
        self.delay_line[0] = effective;
    }

    fn update(&mut self, stroke_mm: f64) -> Option<StrokeEnd> {
        let valve_input = self.delay_line[self.delay_line.len() - 1];
        self.x = self.ad * self.x + self.bd * valve_input;
        let (clamped, contact) = self.guard.clamp(self.x[POSITION], stroke_mm);
        self.x[POSITION] = clamped;
        match self.guard.resting_at() {
            Some(StrokeEnd::Upper) if self.x[VELOCITY] > 0.0 => self.x[VELOCITY] = 0.0,
            Some(StrokeEnd::Lower) if self.x[VELOCITY] < 0.0 => self.x[VELOCITY] = 0.0,
            _ => {}
        }
        contact
    }
}

/// The two-axis hydraulic manipulator. Inputs `[i_x, i_y]` in mA, outputs `[y_x, y_y]` in mm.
///
/// State layout: for X then Y, `[spool (mA-equivalent), spool rate (mA/s), velocity (mm/s),
/// position (mm)]`.
#[derive(Clone, Debug)]
pub struct Hydraulic {
    axes: [Axis; 2],
    params: [HydraulicAxisParams; 2],
    clock: SampleClock,
    stroke_mm: f64,
    inputs: Vec<Signal>,
    output_signals: Vec<Signal>,
    outputs: Vec<f64>,
    state: Vec<f64>,
}

impl Hydraulic {
    /// Build from the experiment file's `[plant.model]` and `[plant.uncertainty]`.
    pub fn from_config(config: &HydraulicConfig, u: &Uncertainty) -> Result<Self, ModelError> {
        u.check()?;
        let stroke_mm = positive("stroke-limit-mm", config.stroke_limit_mm)?;
        let current = positive("current-limit-ma", config.current_limit_ma)?;
        for &p in &config.initial_position_mm {
            finite("initial-position-mm", p)?;
        }
        let params = [
            config.x.with_defaults(HydraulicAxisParams::X),
            config.y.with_defaults(HydraulicAxisParams::Y),
        ];
        let initial = config
            .initial_position_mm
            .map(|p| p.clamp(-stroke_mm, stroke_mm));
        let axes = [
            Axis::new(&params[0], u, initial[0])?,
            Axis::new(&params[1], u, initial[1])?,
        ];
        let mut plant = Hydraulic {
            axes,
            params,
            clock: SampleClock::new(INTEGRATION_PERIOD),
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
            state: Vec::with_capacity(8),
        };
        plant.refresh();
        Ok(plant)
    }

    /// The resolved parameters of `axis` (before uncertainty).
    pub fn params(&self, axis: usize) -> Option<&HydraulicAxisParams> {
        self.params.get(axis)
    }

    fn refresh(&mut self) {
        self.state.clear();
        for (i, axis) in self.axes.iter().enumerate() {
            self.outputs[i] = axis.x[POSITION];
            self.state.extend(axis.x.iter());
        }
    }
}

impl Plant for Hydraulic {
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
        Some(INTEGRATION_PERIOD)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plant(config: HydraulicConfig) -> Hydraulic {
        Hydraulic::from_config(&config, &Uncertainty::NOMINAL).unwrap()
    }

    fn run(p: &mut Hydraulic, inputs: [f64; 2], ms: u32, faults: &mut Vec<Fault>) {
        for _ in 0..ms {
            p.step(INTEGRATION_PERIOD, &inputs, faults).unwrap();
        }
    }

    #[test]
    fn position_integrates_at_the_velocity_gain() {
        let mut p = plant(HydraulicConfig::default());
        let mut faults = Vec::new();
        run(&mut p, [12.0, -7.0], 500, &mut faults);
        let v0 = p.state()[VELOCITY];
        let y0 = p.outputs()[0];
        run(&mut p, [12.0, -7.0], 100, &mut faults);
        // Past the dead-band (2 mA) the steady velocity is K (|i| - 2).
        let expected = HydraulicAxisParams::X.velocity_gain * 10.0;
        assert!(
            (v0 - expected).abs() < 1e-6 * expected,
            "{v0} vs {expected}"
        );
        assert!((p.outputs()[0] - y0 - 0.1 * expected).abs() < 1e-6);
        let vy = p.state()[4 + VELOCITY];
        assert!((vy + HydraulicAxisParams::Y.velocity_gain * 5.0).abs() < 1e-6);
        assert!(faults.is_empty());
    }

    #[test]
    fn current_inside_the_dead_band_does_not_move_the_piston() {
        let mut p = plant(HydraulicConfig::default());
        let mut faults = Vec::new();
        run(&mut p, [1.99, -2.0], 1000, &mut faults);
        assert_eq!(p.outputs(), &[0.0, 0.0]);
    }

    #[test]
    fn current_saturates_at_42_ma() {
        let mut a = plant(HydraulicConfig::default());
        let mut b = plant(HydraulicConfig::default());
        let mut faults = Vec::new();
        run(&mut a, [42.0, -42.0], 50, &mut faults);
        run(&mut b, [400.0, -4e3], 50, &mut faults);
        assert_eq!(a.state(), b.state());
    }

    #[test]
    fn transport_delay_holds_the_piston_still() {
        let mut p = plant(HydraulicConfig::default());
        let mut faults = Vec::new();
        run(&mut p, [30.0, 30.0], 6, &mut faults);
        assert_eq!(p.state()[0], 0.0, "X valve moved before its 6 ms delay");
        run(&mut p, [30.0, 30.0], 1, &mut faults);
        assert!(p.state()[0] > 0.0);
        assert_eq!(p.state()[4], 0.0, "Y valve moved before its 8 ms delay");
    }

    #[test]
    fn end_stop_clamps_zeroes_velocity_and_records_a_fault() {
        let mut p = plant(HydraulicConfig::default());
        let mut faults = Vec::new();
        run(&mut p, [40.0, 0.0], 1000, &mut faults); // ~118 mm/s: hits 25 mm within 0.3 s
        assert_eq!(p.outputs()[0], 25.0);
        assert_eq!(p.state()[VELOCITY], 0.0);
        assert_eq!(faults.len(), 1);
        let Fault::StrokeLimit { axis, end, at } = faults[0] else {
            panic!("{:?}", faults[0]);
        };
        assert_eq!((axis, end), (0, StrokeEnd::Upper));
        assert!(
            at > TimeDelta::from_millis(150) && at < TimeDelta::from_millis(300),
            "{at:?}"
        );
        // Back off and return: one more contact.
        run(&mut p, [-40.0, 0.0], 200, &mut faults);
        assert!(p.outputs()[0] < 25.0);
        run(&mut p, [40.0, 0.0], 500, &mut faults);
        assert_eq!(faults.len(), 2);
    }

    #[test]
    fn overrides_apply_per_axis() {
        let config = HydraulicConfig {
            x: HydraulicAxisConfig {
                dead_band_ma: Some(0.0),
                ..HydraulicAxisConfig::default()
            },
            ..HydraulicConfig::default()
        };
        let p = plant(config);
        assert_eq!(p.params(0).unwrap().dead_band_ma, 0.0);
        assert_eq!(
            p.params(0).unwrap().velocity_gain,
            HydraulicAxisParams::X.velocity_gain
        );
        assert_eq!(p.params(1).unwrap().dead_band_ma, 2.0);
        let bad = HydraulicConfig {
            y: HydraulicAxisConfig {
                valve_damping: Some(-1.0),
                ..HydraulicAxisConfig::default()
            },
            ..HydraulicConfig::default()
        };
        assert!(matches!(
            Hydraulic::from_config(&bad, &Uncertainty::NOMINAL),
            Err(ModelError::InvalidParameter {
                name: "valve-damping",
                ..
            })
        ));
    }

    #[test]
    fn pole_scale_speeds_up_the_valve_and_load() {
        // Time for the X velocity to reach half its final value after a current step.
        let half_time = |scale: f64| {
            let u = Uncertainty {
                gain_scale: 1.0,
                pole_scale: scale,
                ..Uncertainty::NOMINAL
            };
            let mut p = Hydraulic::from_config(&HydraulicConfig::default(), &u).unwrap();
            let mut faults = Vec::new();
            let target = 0.5 * HydraulicAxisParams::X.velocity_gain * 10.0;
            (1..200)
                .find(|_| {
                    p.step(INTEGRATION_PERIOD, &[12.0, 0.0], &mut faults)
                        .unwrap();
                    p.state()[VELOCITY] >= target
                })
                .unwrap()
        };
        let (nominal, fast) = (half_time(1.0), half_time(2.0));
        // The 6 ms transport delay does not scale; the dynamics after it halve.
        let delay = 6;
        let ratio = (fast - delay) as f64 / (nominal - delay) as f64;
        assert!((ratio - 0.5).abs() < 0.15, "{nominal} ms vs {fast} ms");
    }

    #[test]
    fn positive_gain_ratio_makes_extension_slower() {
        let config = HydraulicConfig {
            x: HydraulicAxisConfig {
                positive_gain_ratio: Some(0.8),
                ..HydraulicAxisConfig::default()
            },
            ..HydraulicConfig::default()
        };
        let mut out = plant(config.clone());
        let mut back = plant(config);
        let mut faults = Vec::new();
        run(&mut out, [12.0, 0.0], 500, &mut faults);
        run(&mut back, [-12.0, 0.0], 500, &mut faults);
        let ratio = out.state()[VELOCITY] / -back.state()[VELOCITY];
        assert!((ratio - 0.8).abs() < 1e-9, "{ratio}");
    }

    #[test]
    fn gain_scale_scales_the_velocity() {
        let u = Uncertainty {
            gain_scale: 1.5,
            pole_scale: 1.0,
            ..Uncertainty::NOMINAL
        };
        let mut p = Hydraulic::from_config(&HydraulicConfig::default(), &u).unwrap();
        let mut faults = Vec::new();
        run(&mut p, [12.0, 0.0], 500, &mut faults);
        let expected = 1.5 * HydraulicAxisParams::X.velocity_gain * 10.0;
        assert!((p.state()[VELOCITY] - expected).abs() < 1e-6 * expected);
    }
}
