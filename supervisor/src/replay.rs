//! A direct-loop replay of the case study of thesis Ch. 7: the servo, the reference model and
//! the supervisory layer around one plant, in one process, stepped sample by sample.
//!
//! It wires the cores of this crate the way the thesis's Fig. 7.3 does, without the network
//! between the controller and the supervisor: at every servo period the reference model, MRFC
//! (when engaged) and the servo; at every measured step the supervision core (the evaluator,
//! the selector and MRAFC).
//! The plant is a closure (the current applied over one period in, the next measured position
//! out), so the replay stays free of I/O and of any plant model; the tests and the example
//! `ch7_replay` drive `plant-sim`'s hydraulic X axis with it.
//!
//! The supervisory layer is the same [`crate::supervision::Supervision`] core the controller
//! node's `servo` law runs; the replay leaves out the node, the sensor and the network, and
//! measures what the cores do together around the plant alone, with the two energies of thesis
//! Table 7.8 (`configs/thesis-ch7-*.toml` are the same case study through the nodes).

use ncs_protocol::time::{RefTime, TimeDelta};

use crate::attributes::{ExtractorConfig, StepRecord};
use crate::evaluator::{EvaluatorConfig, Indices};
use crate::mrafc::MrafcConfig;
use crate::mrfc::{Mrfc, MrfcConfig, MrfcError, Scaling};
use crate::mrfc_scaling::ScalingAdaptConfig;
use crate::reference_model::{ReferenceModel, ReferenceModelError};
use crate::selector::{Mode, SelectorConfig};
use crate::servo::{Gains, IpdServo, ServoConfig, ServoError};
use crate::supervision::{ControlMode, Supervision as Core, SupervisionConfig, SupervisionError};

/// Which supervision runs: the four runs of the thesis's case study.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Supervision {
    /// The servo alone (thesis Fig. 7.12).
    PidOnly,
    /// MRAFC after every step (Fig. 7.13).
    AlwaysMrafc,
    /// MRFC all the time (Fig. 7.14).
    AlwaysMrfc,
    /// The selector chooses after every step (Fig. 7.15).
    Auto,
}

impl Supervision {
    /// All four, in the order of thesis Table 7.8.
    pub const ALL: [Supervision; 4] = [
        Supervision::PidOnly,
        Supervision::AlwaysMrafc,
        Supervision::AlwaysMrfc,
        Supervision::Auto,
    ];

    /// A short name: `pid`, `mrafc`, `mrfc`, `auto`.
    pub fn name(self) -> &'static str {
        match self {
            Supervision::PidOnly => "pid",
            Supervision::AlwaysMrafc => "mrafc",
            Supervision::AlwaysMrfc => "mrfc",
            Supervision::Auto => "auto",
        }
    }

    /// The controller node's control mode that runs the same supervision.
    pub fn control_mode(self) -> ControlMode {
        match self {
            Supervision::PidOnly => ControlMode::Pid,
            Supervision::AlwaysMrafc => ControlMode::Mrafc,
            Supervision::AlwaysMrfc => ControlMode::Mrfc,
            Supervision::Auto => ControlMode::Auto,
        }
    }
}

/// The replay's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayConfig {
    /// The servo period (the thesis's 200 Hz: 5 ms).
    pub period: TimeDelta,
    /// Servo periods to run.
    pub steps: u64,
    /// The square wave's amplitude (mm): `+a` for the first half-period, then `−a`.
    pub amplitude: f64,
    /// The square wave's period (s).
    pub square_period: f64,
    /// The reference model's `ω_n` (rad/s).
    pub omega_n: f64,
    /// The reference model's `ζ`.
    pub zeta: f64,
    /// Gain changes of the servo: at servo period `k`, these gains (the thesis's detuning).
    pub schedule: Vec<(u64, Gains)>,
    /// The servo (its gains are the starting gains).
    pub servo: ServoConfig,
    /// MRFC.
    pub mrfc: MrfcConfig,
    /// The adaptation of MRFC's scaling gains; none when `None`.
    pub mrfc_adapt: Option<ScalingAdaptConfig>,
    /// The attribute extractor.
    pub extractor: ExtractorConfig,
    /// The evaluator.
    pub evaluator: EvaluatorConfig,
    /// MRAFC.
    pub mrafc: MrafcConfig,
    /// The selector.
    pub selector: SelectorConfig,
}

impl ReplayConfig {
    /// The case study of thesis Ch. 7: a 5 mm square wave of period 10 s, `ω_n = 5 rad/s`,
    /// `ζ = 0.91`, the gains (4.3, 0.077, 2.2), then (0.1, 0.08, 30.0) from step 7,500, then
    /// (4.0, 0.02, 10.0) from step 16,500, steps of the 200 Hz servo (37.5 s and 82.5 s), for
    /// 120 s.
    pub fn thesis() -> Self {
        ReplayConfig {
            period: TimeDelta::from_millis(5),
            steps: 24_000,
            amplitude: 5.0,
            square_period: 10.0,
            omega_n: 5.0,
            zeta: 0.91,
            schedule: vec![
                (7_500, Gains::from_array([0.1, 0.08, 30.0])),
                (16_500, Gains::from_array([4.0, 0.02, 10.0])),
            ],
            servo: ServoConfig::default(),
            mrfc: MrfcConfig::default(),
            mrfc_adapt: None,
            extractor: ExtractorConfig::default(),
            evaluator: EvaluatorConfig::default(),
            mrafc: MrafcConfig::default(),
            selector: SelectorConfig::default(),
        }
    }

    /// The reference at servo period `k`.
    pub fn reference(&self, k: u64) -> f64 {
        let t = k as f64 * self.period.as_secs_f64();
        if (t / (0.5 * self.square_period)).floor() as i64 % 2 == 0 {
            self.amplitude
        } else {
            -self.amplitude
        }
    }
}

/// Why a replay could not start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ReplayError {
    /// The servo's settings or a scheduled gain set.
    #[error(transparent)]
    Servo(#[from] ServoError),
    /// The reference model's.
    #[error(transparent)]
    Model(#[from] ReferenceModelError),
    /// MRFC's.
    #[error(transparent)]
    Mrfc(#[from] MrfcError),
    /// The supervisory cores' (extractor, MRAFC, selector).
    #[error(transparent)]
    Supervision(#[from] SupervisionError),
}

/// One measured step of the replay.
#[derive(Clone, Debug, PartialEq)]
pub struct StepEvent {
    /// The servo period at which the step was measured.
    pub at: u64,
    /// What the extractor measured.
    pub record: StepRecord,
    /// The indices of deviation.
    pub indices: Indices,
    /// The mode during the step's window.
    pub mode_during: Mode,
    /// The mode from here on.
    pub mode_after: Mode,
    /// The gains from here on.
    pub gains_after: Gains,
    /// MRFC's scaling gains from here on.
    pub mrfc_scaling_after: Scaling,
}

/// What a replay measured.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplaySummary {
    /// `Σ (Δi)²` of the valve current (mA²), thesis Table 7.8's first column.
    pub control_energy: f64,
    /// `Σ (y_m − y)²` (mm²), its second column.
    pub model_error_energy: f64,
    /// `Σ (r − y)²` (mm²).
    pub tracking_error_energy: f64,
    /// Seconds spent in ALL-OFF, MRFC and MRAFC.
    pub time_in_mode: [f64; 3],
    /// Every measured step.
    pub events: Vec<StepEvent>,
    /// Per servo period: `[r, y_m, y, i]`.
    pub trace: Vec<[f64; 4]>,
}

/// Runs one supervision. `plant(i)` applies the current `i` (mA) for one servo period and
/// returns the position measured at the end of it (mm); `y0` is the position at the start.
pub fn run(
    config: &ReplayConfig,
    supervision: Supervision,
    y0: f64,
    mut plant: impl FnMut(f64) -> f64,
) -> Result<ReplaySummary, ReplayError> {
    let h = config.period;
    let mut servo = IpdServo::new(config.servo)?;
    for (_, gains) in &config.schedule {
        crate::servo::check_gains(gains)?;
    }
    let mut model = ReferenceModel::new(config.omega_n, config.zeta, h)?;
    model.reset(y0);
    let mut mrfc = Mrfc::new(config.mrfc, h)?;
    let supervision_config = SupervisionConfig {
        extractor: config.extractor,
        evaluator: config.evaluator,
        mrafc: config.mrafc,
        selector: config.selector,
        mrfc: Scaling::of(&config.mrfc),
        mrfc_adapt: config.mrfc_adapt,
    };
    let mut core = Core::new(
        &supervision_config,
        supervision.control_mode(),
        h,
        RefTime::from_nanos(0),
    )?;

    let mut summary = ReplaySummary {
        control_energy: 0.0,
        model_error_energy: 0.0,
        tracking_error_energy: 0.0,
        time_in_mode: [0.0; 3],
        events: Vec::new(),
        trace: Vec::with_capacity(config.steps as usize),
    };
    let mut y = y0;
    let mut previous_i: Option<f64> = None;
    let mut schedule = config.schedule.iter().peekable();
    let hs = h.as_secs_f64();
    for k in 0..config.steps {
        while let Some((_, gains)) = schedule.next_if(|(at, _)| *at <= k) {
            servo.set_gains(*gains)?;
        }
        let r = config.reference(k);
        let y_m = model.handle_reference(r);
        // The supervisory layer first, so that a new step's window is recorded from its first
        // sample under the mode chosen at its start.
        let now = RefTime::from_nanos(h.saturating_mul(k as i64).as_nanos());
        if let Some(decision) = core.handle_sample(now, r, y_m, y, servo.gains()) {
            if let Some(gains) = decision.gains {
                servo.set_gains(gains)?;
            }
            if let Some(scaling) = decision.mrfc_scaling {
                mrfc.set_scaling(scaling)?;
            }
            if decision.mode == Mode::Mrfc && core.active() != Mode::Mrfc {
                mrfc.reset();
            }
            core.set_active(decision.mode, now);
            summary.events.push(StepEvent {
                at: k,
                record: decision.record,
                indices: decision.indices,
                mode_during: decision.mode_during,
                mode_after: decision.mode,
                gains_after: servo.gains(),
                mrfc_scaling_after: mrfc.scaling(),
            });
        }
        let mode = core.active();

        let command = if mode == Mode::Mrfc {
            mrfc.handle_sample(r, y_m, y).command
        } else {
            r
        };
        let i = servo.handle_sample(command, y).i;
        summary.control_energy += previous_i.map_or(0.0, |p| (i - p).powi(2));
        previous_i = Some(i);
        summary.model_error_energy += (y_m - y).powi(2);
        summary.tracking_error_energy += (r - y).powi(2);
        summary.time_in_mode[mode as usize] += hs;
        summary.trace.push([r, y_m, y, i]);
        y = plant(i);
    }
    Ok(summary)
}
