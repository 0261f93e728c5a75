//! The I-PD servo of thesis (7.1) behind the common control-law trait
//! ([`ncs_control::law::ControlLaw`], `docs/control-laws.md`), so the controller node can run
//! it as the strategy `servo`, with the supervision of thesis Ch. 7 above it.
//!
//! One [`IpdServo`] per channel, each tracking its channel's reference from
//! `controller.reference`, on the newest measurement; only `u(k)` is sent (like `pid`). The
//! gains are per sample, as in the thesis (whose servo ran at 200 Hz): the same gains at
//! another period give another loop. Run-time parameters `kp[i]`, `ki[i]`, `kd[i]` within the
//! thesis's ranges `[0, 10]`, `[0, 1]`, `[0, 80]` (without the index for one channel). At a
//! hand-over the servo's state is set to the input being applied, so its first output is that
//! input plus the integral term of the first error (the velocity form has no other memory).
//! The law's counters are `pid`'s.
//!
//! Per channel and servo period, in this order: the gain schedule
//! (`[[controller.servo.schedule]]`); the reference model (7.2) started at the first measured
//! output; the supervision core ([`crate::supervision::Supervision`]) fed with `r`, `y_m`, `y`
//! and the gains, whose decisions (MRAFC's gains, the selector's mode) go through the safety
//! layer ([`crate::safety`]) when `[controller.servo.safety]` is given; the safety envelope;
//! MRFC in front of the servo when its mode is in force; the servo.
//!
//! With `supervision = "remote"` the law runs no supervision decisions of its own: the
//! supervisor node ([`crate::remote`]) sends them as commands, a gain set as one change
//! (`ControlLaw::handle_set_gains`: the safety layer checks the set as a whole and applies all
//! three gains or none) and MRFC as `mrfc[i]` (1 engaged, 0 not), checked by the safety layer
//! like an operator's change. Everything else runs as above at every tick, whether or not the
//! supervisor speaks: the schedule, the reference model, the safety envelope and its fallback.

use ncs_control::history::{HandOver, SampleError};
use ncs_control::law::{
    ControlLaw, LawCounters, NoPlan, ParameterError, ParameterInfo, SupervisionTick, checked,
};
use ncs_control::one_step::OneStepLoop;
use ncs_control::reference::Reference;
use ncs_protocol::PlanView;
use ncs_protocol::duration_text::format_duration;
use ncs_protocol::time::{RefTime, TimeDelta};
use serde::{Deserialize, Serialize};

use crate::attributes::ExtractorConfig;
use crate::evaluator::EvaluatorConfig;
use crate::mrafc::MrafcConfig;
use crate::mrfc::{Mrfc, MrfcConfig, MrfcError, OutputMode, Scaling};
use crate::mrfc_scaling::ScalingAdaptConfig;
use crate::reference_model::{ReferenceModel, ReferenceModelError};
use crate::safety::{
    PlantModel, Refusal, SafetyConfig, SafetyError, SafetyLayer, closed_loop_radius_with_mrfc,
};
use crate::selector::{Mode, SelectorConfig};
use crate::servo::{GAIN_NAMES, GAIN_RANGES, Gains, IpdServo, ServoConfig, ServoError};
use crate::supervision::{ControlMode, Supervision, SupervisionConfig, SupervisionError};

/// The `[controller.servo]` section: the servo of every channel and its supervision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ServoSection {
    /// Number of channels (outputs used = inputs driven).
    #[serde(default = "default_channels")]
    pub channels: usize,
    /// `K_P` (mA per mm), `[0, 10]`.
    #[serde(default = "default_kp")]
    pub kp: f64,
    /// `K_I` (mA per mm per sample), `[0, 1]`.
    #[serde(default = "default_ki")]
    pub ki: f64,
    /// `K_D` (mA per mm), `[0, 80]`.
    #[serde(default = "default_kd")]
    pub kd: f64,
    /// The dead-band current `I_a` (mA); 0 turns the term off.
    #[serde(default = "default_deadband")]
    pub deadband: f64,
    /// The largest current magnitude the servo gives (mA).
    #[serde(default = "default_u_limit")]
    pub u_limit: f64,
    /// The reference model's `ω_n`, thesis (7.2) (`omega-n = "5rad/s"`, or in hertz; kept in
    /// rad/s).
    #[schemars(with = "ncs_protocol::unit_serde::AngularFrequencySchema")]
    #[serde(
        default = "default_omega_n",
        with = "ncs_protocol::unit_serde::rad_per_s"
    )]
    pub omega_n: f64,
    /// The reference model's `ζ`.
    #[serde(default = "default_zeta")]
    pub zeta: f64,
    /// MRFC's correction: `"additive"` (`r_c = r + 12 F`) or `"incremental"`.
    #[serde(default)]
    pub mrfc_output: MrfcOutput,
    /// The largest MRFC correction `|r_c − r|` (mm); none when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mrfc_limit: Option<f64>,
    /// MRFC's scaling gains and their adaptation.
    #[serde(default)]
    pub mrfc: MrfcSection,
    /// The selector's options against chattering (control mode 3).
    #[serde(default)]
    pub selector: SelectorSection,
    /// Gain changes during the run, in time order (the case study's detuning).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub schedule: Vec<GainChange>,
    /// The safety layer; none when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safety: Option<SafetySection>,
    /// Where the supervision of `control-mode` decides: `"local"`, in this law, or
    /// `"remote"`, in the supervisor node (`supervisor-node`, `[nodes.supervisor]`), whose
    /// decisions arrive as commands: gain sets, each applied whole through the safety layer,
    /// and `mrfc` on or off; the servo never waits for them.
    #[serde(default)]
    pub supervision: SupervisionSite,
}

/// Where the servo's supervision decides.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum SupervisionSite {
    /// In the law, sample by sample.
    #[default]
    Local,
    /// In the supervisor node, over the network.
    Remote,
}

/// MRFC's output form.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum MrfcOutput {
    /// `r_c(k) = r(k) + 12 F(k)`.
    #[default]
    Additive,
    /// `δr(k) = δr(k−1) + 12 F(k)`, `r_c = r + δr`.
    Incremental,
}

/// `[controller.servo.mrfc]`: MRFC's normalisation and scaling gains (the thesis's 1.5, 0.1
/// and 12) and, with `adapt`, their adaptation once per step recorded under MRFC
/// ([`crate::mrfc_scaling`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct MrfcSection {
    /// The normalisation gain of the model error `ε` (per mm).
    #[serde(default = "default_error_gain")]
    pub error_gain: f64,
    /// The normalisation gain of its rate `Δε` (s per mm).
    #[serde(default = "default_rate_gain")]
    pub rate_gain: f64,
    /// The output scaling gain `K_u` (mm).
    #[serde(default = "default_output_gain")]
    pub output_gain: f64,
    /// Adapt `output-gain` from the measured performance; left out: fixed.
    /// Only with the local supervision.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adapt: Option<MrfcAdaptSection>,
}

impl Default for MrfcSection {
    fn default() -> Self {
        let s = Scaling::default();
        MrfcSection {
            error_gain: s.error,
            rate_gain: s.rate,
            output_gain: s.output,
            adapt: None,
        }
    }
}

fn default_error_gain() -> f64 {
    Scaling::default().error
}
fn default_rate_gain() -> f64 {
    Scaling::default().rate
}
fn default_output_gain() -> f64 {
    Scaling::default().output
}

/// `[controller.servo.mrfc.adapt]`: [`ScalingAdaptConfig`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct MrfcAdaptSection {
    /// The largest change of the logarithm of `output-gain` per step response.
    #[serde(default = "default_adapt_step")]
    pub step: f64,
    /// Indices within this of 0 count as agreement and change nothing.
    #[serde(default = "default_adapt_dead_zone")]
    pub dead_zone: f64,
    /// No update from a step whose ITAE between model and plant is below this (mm·s²).
    #[serde(default = "default_adapt_itae_threshold")]
    pub itae_threshold: f64,
    /// `output-gain` stays within its configured value divided and multiplied by this.
    #[serde(default = "default_adapt_range")]
    pub range: f64,
}

impl Default for MrfcAdaptSection {
    fn default() -> Self {
        let c = ScalingAdaptConfig::default();
        MrfcAdaptSection {
            step: c.step,
            dead_zone: c.dead_zone,
            itae_threshold: c.itae_threshold,
            range: c.range,
        }
    }
}

fn default_adapt_step() -> f64 {
    ScalingAdaptConfig::default().step
}
fn default_adapt_dead_zone() -> f64 {
    ScalingAdaptConfig::default().dead_zone
}
fn default_adapt_itae_threshold() -> f64 {
    ScalingAdaptConfig::default().itae_threshold
}
fn default_adapt_range() -> f64 {
    ScalingAdaptConfig::default().range
}

impl MrfcSection {
    /// The configured gains.
    pub fn scaling(&self) -> Scaling {
        Scaling {
            error: self.error_gain,
            rate: self.rate_gain,
            output: self.output_gain,
        }
    }

    /// The adaptation's settings, when it is on.
    pub fn adapt_config(&self) -> Option<ScalingAdaptConfig> {
        self.adapt.map(|a| ScalingAdaptConfig {
            step: a.step,
            dead_zone: a.dead_zone,
            itae_threshold: a.itae_threshold,
            range: a.range,
        })
    }
}

/// `[controller.servo.selector]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SelectorSection {
    /// The hysteresis band around the thresholds 0.8 and 1.3 (0: the thesis's plain ones).
    #[serde(default)]
    pub hysteresis: f64,
    /// The least time a mode holds before the next switch.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default, with = "ncs_protocol::unit_serde::delta")]
    pub dwell: TimeDelta,
}

/// One `[[controller.servo.schedule]]` entry: from `at` on, these gains.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct GainChange {
    /// When, from the run's epoch (a duration with its unit); the first tick `k` with
    /// `k h >= at`.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(with = "ncs_protocol::unit_serde::delta")]
    pub at: TimeDelta,
    /// `K_P`.
    pub kp: f64,
    /// `K_I`.
    pub ki: f64,
    /// `K_D`.
    pub kd: f64,
}

impl GainChange {
    /// The first tick `k` with `k h >= at`.
    pub fn tick(&self, period: TimeDelta) -> u64 {
        let (at, h) = (self.at.as_nanos().max(0), period.as_nanos().max(1));
        u64::try_from(at.div_euclid(h) + i64::from(at.rem_euclid(h) != 0)).unwrap_or(u64::MAX)
    }

    fn gains(&self) -> Gains {
        Gains::from_array([self.kp, self.ki, self.kd])
    }
}

/// `[controller.servo.safety]`: the Simplex-style safety layer ([`crate::safety`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SafetySection {
    /// The known-good gains of the fallback; the section's `kp`, `ki`, `kd` when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub baseline: Option<BaselineGains>,
    /// Whether gain changes are checked against the closed loop with `plant`.
    #[serde(default = "default_true")]
    pub stability: bool,
    /// Whether engaging MRFC, and a gain change while it is engaged, is checked against the
    /// closed loop with MRFC linearised at zero model error. Off by default: the thesis's
    /// MRFC with its good gains is unstable in the small (a limit cycle its clamps bound), so
    /// the check refuses it (docs/supervisor.md).
    #[serde(default)]
    pub mrfc_stability: bool,
    /// The largest closed-loop eigenvalue magnitude accepted (below it).
    #[serde(default = "default_max_radius")]
    pub max_radius: f64,
    /// The envelope of `|y_m − y|` (mm); none when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_limit: Option<f64>,
    /// The envelope of the servo's output (mA); none when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_limit: Option<f64>,
    /// The least time the fallback holds before the operator can re-arm it.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_latch", with = "ncs_protocol::unit_serde::delta")]
    pub latch: TimeDelta,
    /// The linearised plant of the closed-loop check (default: the `hydraulic` X axis).
    #[serde(default)]
    pub plant: PlantSection,
}

impl Default for SafetySection {
    fn default() -> Self {
        SafetySection {
            baseline: None,
            stability: true,
            mrfc_stability: false,
            max_radius: default_max_radius(),
            error_limit: None,
            input_limit: None,
            latch: default_latch(),
            plant: PlantSection::default(),
        }
    }
}

/// `[controller.servo.safety.baseline]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct BaselineGains {
    /// `K_P`.
    pub kp: f64,
    /// `K_I`.
    pub ki: f64,
    /// `K_D`.
    pub kd: f64,
}

/// `[controller.servo.safety.plant]`: [`PlantModel`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PlantSection {
    /// Steady piston velocity per mA (mm/s per mA).
    #[serde(default = "default_velocity_gain")]
    pub velocity_gain: f64,
    /// The valve's natural frequency (`valve-frequency = "24.04Hz"`).
    #[schemars(with = "ncs_protocol::unit_serde::FrequencySchema")]
    #[serde(
        rename = "valve-frequency",
        default = "default_valve_frequency",
        with = "ncs_protocol::unit_serde::hertz"
    )]
    pub valve_frequency_hz: f64,
    /// The valve's damping ratio.
    #[serde(default = "default_valve_damping")]
    pub valve_damping: f64,
    /// The load lag.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_load_lag", with = "ncs_protocol::unit_serde::delta")]
    pub load_time_constant: TimeDelta,
    /// The loop delay from the servo's output to the measurement it sees.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_delay", with = "ncs_protocol::unit_serde::delta")]
    pub delay: TimeDelta,
}

impl Default for PlantSection {
    fn default() -> Self {
        PlantSection {
            velocity_gain: default_velocity_gain(),
            valve_frequency_hz: default_valve_frequency(),
            valve_damping: default_valve_damping(),
            load_time_constant: default_load_lag(),
            delay: default_delay(),
        }
    }
}

fn default_true() -> bool {
    true
}
fn default_max_radius() -> f64 {
    1.0
}
fn default_latch() -> TimeDelta {
    SafetyConfig::default().latch
}
fn default_velocity_gain() -> f64 {
    PlantModel::HYDRAULIC_X.velocity_gain
}
fn default_valve_frequency() -> f64 {
    PlantModel::HYDRAULIC_X.valve_frequency_hz
}
fn default_valve_damping() -> f64 {
    PlantModel::HYDRAULIC_X.valve_damping
}
fn default_load_lag() -> TimeDelta {
    PlantModel::HYDRAULIC_X.load_time_constant
}
fn default_delay() -> TimeDelta {
    PlantModel::HYDRAULIC_X.delay
}

fn default_channels() -> usize {
    2
}
fn default_kp() -> f64 {
    crate::servo::THESIS_GOOD_GAINS.kp
}
fn default_ki() -> f64 {
    crate::servo::THESIS_GOOD_GAINS.ki
}
fn default_kd() -> f64 {
    crate::servo::THESIS_GOOD_GAINS.kd
}
fn default_deadband() -> f64 {
    2.0
}
fn default_u_limit() -> f64 {
    42.0
}
fn default_omega_n() -> f64 {
    5.0
}
fn default_zeta() -> f64 {
    0.91
}

impl Default for ServoSection {
    /// Two channels, the thesis's good gains (4.3, 0.077, 2.2), `I_a = 2 mA`, ±42 mA, the
    /// reference model `ω_n = 5 rad/s`, `ζ = 0.91`, additive MRFC, no schedule, no safety
    /// layer.
    fn default() -> Self {
        ServoSection {
            channels: default_channels(),
            kp: default_kp(),
            ki: default_ki(),
            kd: default_kd(),
            deadband: default_deadband(),
            u_limit: default_u_limit(),
            omega_n: default_omega_n(),
            zeta: default_zeta(),
            mrfc_output: MrfcOutput::default(),
            mrfc_limit: None,
            mrfc: MrfcSection::default(),
            selector: SelectorSection::default(),
            schedule: Vec::new(),
            safety: None,
            supervision: SupervisionSite::Local,
        }
    }
}

impl ServoSection {
    /// The settings of the supervisory cores (the selector's from `[controller.servo.selector]`).
    pub fn supervision_config(&self) -> SupervisionConfig {
        SupervisionConfig {
            extractor: ExtractorConfig::default(),
            evaluator: EvaluatorConfig::default(),
            mrafc: MrafcConfig::default(),
            selector: SelectorConfig {
                hysteresis: self.selector.hysteresis,
                min_dwell: self.selector.dwell,
                ..SelectorConfig::default()
            },
            mrfc: self.mrfc.scaling(),
            mrfc_adapt: self.mrfc.adapt_config(),
        }
    }

    /// The starting gains.
    pub fn gains(&self) -> Gains {
        Gains::from_array([self.kp, self.ki, self.kd])
    }

    /// The safety layer's settings, when the section has one.
    pub fn safety_config(&self) -> Option<SafetyConfig> {
        let s = self.safety.as_ref()?;
        Some(SafetyConfig {
            baseline: s
                .baseline
                .map_or(self.gains(), |b| Gains::from_array([b.kp, b.ki, b.kd])),
            plant: PlantModel {
                velocity_gain: s.plant.velocity_gain,
                valve_frequency_hz: s.plant.valve_frequency_hz,
                valve_damping: s.plant.valve_damping,
                load_time_constant: s.plant.load_time_constant,
                delay: s.plant.delay,
            },
            check_stability: s.stability,
            check_mrfc: s.mrfc_stability,
            max_radius: s.max_radius,
            error_limit: s.error_limit.unwrap_or(f64::INFINITY),
            input_limit: s.input_limit.unwrap_or(f64::INFINITY),
            latch: s.latch,
        })
    }
}

/// Why the `servo` law cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ServoLawError {
    /// A setting of the servo.
    #[error("controller.servo: {0}")]
    Servo(#[from] ServoError),
    /// No channels, or not one reference per channel.
    #[error(
        "controller.servo.channels = {channels} with {references} references: expected at least one channel and one reference per channel"
    )]
    Channels {
        /// Channels configured.
        channels: usize,
        /// References given.
        references: usize,
    },
    /// The input limit is not positive.
    #[error("controller.servo.u-limit = {0} mA: expected a positive value")]
    Limit(f64),
    /// The period is not positive.
    #[error("servo period {0:?}: expected a positive period")]
    Period(TimeDelta),
    /// The reference model.
    #[error("controller.servo (omega-n, zeta): {0}")]
    Model(#[from] ReferenceModelError),
    /// MRFC.
    #[error("controller.servo: {0}")]
    Mrfc(#[from] MrfcError),
    /// The scaling adaptation asked for with the remote supervision.
    #[error(
        "controller.servo.mrfc.adapt with supervision = \"remote\": expected supervision = \"local\" (the adaptation runs in the law's own supervision)"
    )]
    AdaptRemote,
    /// The supervisory cores.
    #[error("controller.servo: {0}")]
    Supervision(#[from] SupervisionError),
    /// The safety layer.
    #[error("controller.servo.{0}")]
    Safety(#[from] SafetyError),
    /// The run starts with MRFC engaged (control mode 1), and with `mrfc-stability` its
    /// linearised closed loop with the starting gains is unstable.
    #[error(
        "controller.servo.safety.mrfc-stability = true with control mode 1: MRFC with the starting gains (kp, ki, kd) closes a loop, linearised at zero model error, with an eigenvalue of magnitude {radius:.6}: expected below {max_radius} (start with other gains, or set mrfc-stability = false)"
    )]
    MrfcUnstable {
        /// The largest eigenvalue magnitude.
        radius: f64,
        /// The limit.
        max_radius: f64,
    },
    /// A scheduled gain set.
    #[error("controller.servo.schedule[{index}]: {source}")]
    Schedule {
        /// Which entry.
        index: usize,
        /// Why.
        source: ServoError,
    },
    /// The schedule is not in time order.
    #[error(
        "controller.servo.schedule[{index}].at = {at}: entries must be in time order, after the one before"
    )]
    ScheduleOrder {
        /// Which entry.
        index: usize,
        /// Its time.
        at: String,
    },
}

/// Steps of history kept for a successor law.
const HISTORY: usize = 64;

/// What the servo law counts beyond `pid`'s counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SupervisedCounters {
    /// Steps measured, all channels.
    pub steps: u64,
    /// Gain sets put in force from MRAFC.
    pub mrafc_updates: u64,
    /// Mode switches put in force.
    pub mode_switches: u64,
    /// Scheduled gain sets put in force.
    pub scheduled: u64,
    /// MRFC scaling gains put in force from the adaptation.
    pub mrfc_scaling_updates: u64,
    /// The safety layer's counts, all channels.
    pub safety: crate::safety::SafetyCounters,
}

/// One channel: the servo, the reference model, MRFC, the supervision, the safety layer.
#[derive(Debug)]
struct Channel {
    servo: IpdServo,
    model: ReferenceModel,
    mrfc: Mrfc,
    supervision: Supervision,
    safety: Option<SafetyLayer>,
    started: bool,
    y_m: f64,
    last_i: f64,
}

/// Where a gain change comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Source {
    Schedule,
    Mrafc,
    Operator,
    Supervisor,
}

impl Channel {
    /// Puts `gains` in force if the safety layer (when there is one) accepts them.
    fn try_gains(&mut self, gains: Gains, source: Source, k: u64, c: usize) -> Result<(), Refusal> {
        let mrfc = (self.supervision.active() == Mode::Mrfc).then(|| self.mrfc.linearised());
        if let Some(safety) = &mut self.safety
            && let Err(refusal) = safety.check_gains(&gains, mrfc.as_ref())
        {
            tracing::warn!(k, channel = c, ?source, ?gains, %refusal, "Gain change refused");
            return Err(refusal);
        }
        self.servo.set_gains(gains).map_err(Refusal::Range)
    }

    /// Puts `mode` in force at `now` if the safety layer accepts it; whether it changed.
    fn try_mode(&mut self, mode: Mode, now: RefTime, k: u64, c: usize) -> bool {
        let active = self.supervision.active();
        if mode == active {
            self.supervision.set_active(mode, now);
            return false;
        }
        if let Some(safety) = &mut self.safety
            && let Err(refusal) =
                safety.check_mode(mode, &self.servo.gains(), &self.mrfc.linearised())
        {
            tracing::warn!(k, channel = c, mode = mode.name(), %refusal, "Mode switch refused");
            self.supervision.set_active(active, now);
            return false;
        }
        if mode == Mode::Mrfc {
            self.mrfc.reset();
        }
        self.supervision.set_active(mode, now);
        true
    }
}

/// The strategy `servo`: the thesis's I-PD servo per channel, with the supervision of its
/// control mode.
#[derive(Debug)]
pub struct ServoLaw {
    channels: Vec<Channel>,
    loop_: OneStepLoop,
    control: ControlMode,
    site: SupervisionSite,
    period: TimeDelta,
    schedule: Vec<(u64, Gains)>,
    next_change: usize,
    counters: SupervisedCounters,
}

impl ServoLaw {
    /// One servo per channel from `section`, tracking `references`, ticking every `period`,
    /// supervised as control mode `control`.
    pub fn new(
        section: &ServoSection,
        references: Vec<Reference>,
        period: TimeDelta,
    ) -> Result<Self, ServoLawError> {
        Self::with_mode(section, references, period, ControlMode::Pid)
    }

    /// As [`ServoLaw::new`] in control mode `control`.
    pub fn with_mode(
        section: &ServoSection,
        references: Vec<Reference>,
        period: TimeDelta,
        control: ControlMode,
    ) -> Result<Self, ServoLawError> {
        let n = section.channels;
        if n == 0 || references.len() != n {
            return Err(ServoLawError::Channels {
                channels: n,
                references: references.len(),
            });
        }
        if !(section.u_limit.is_finite() && section.u_limit > 0.0) {
            return Err(ServoLawError::Limit(section.u_limit));
        }
        if period.as_nanos() <= 0 {
            return Err(ServoLawError::Period(period));
        }
        let config = ServoConfig {
            gains: section.gains(),
            deadband: section.deadband,
            u_min: -section.u_limit,
            u_max: section.u_limit,
        };
        let mrfc = MrfcConfig {
            output: match section.mrfc_output {
                MrfcOutput::Additive => OutputMode::Additive,
                MrfcOutput::Incremental => OutputMode::Incremental,
            },
            correction_limit: section.mrfc_limit.unwrap_or(f64::INFINITY),
            error_gain: section.mrfc.error_gain,
            rate_gain: section.mrfc.rate_gain,
            output_gain: section.mrfc.output_gain,
        };
        if section.mrfc.adapt.is_some() && section.supervision == SupervisionSite::Remote {
            return Err(ServoLawError::AdaptRemote);
        }
        let supervision = section.supervision_config();
        let mut schedule = Vec::with_capacity(section.schedule.len());
        for (index, change) in section.schedule.iter().enumerate() {
            crate::servo::check_gains(&change.gains())
                .map_err(|source| ServoLawError::Schedule { index, source })?;
            let tick = change.tick(period);
            if schedule.last().is_some_and(|&(last, _)| tick <= last) {
                return Err(ServoLawError::ScheduleOrder {
                    index,
                    at: format_duration(change.at),
                });
            }
            schedule.push((tick, change.gains()));
        }
        let safety = section.safety_config();
        let lut = Mrfc::new(mrfc, period)?;
        if let Some(s) = &safety
            && s.check_mrfc
            && control.initial() == Mode::Mrfc
        {
            let radius = closed_loop_radius_with_mrfc(
                &s.plant,
                &section.gains(),
                Some(&lut.linearised()),
                period,
            )
            .unwrap_or(f64::INFINITY);
            if radius.is_nan() || radius >= s.max_radius {
                return Err(ServoLawError::MrfcUnstable {
                    radius,
                    max_radius: s.max_radius,
                });
            }
        }
        let mut channels = Vec::with_capacity(n);
        for _ in 0..n {
            channels.push(Channel {
                servo: IpdServo::new(config)?,
                model: ReferenceModel::new(section.omega_n, section.zeta, period)?,
                mrfc: lut.clone(),
                supervision: Supervision::new(
                    &supervision,
                    control,
                    period,
                    RefTime::from_nanos(0),
                )?,
                safety: safety.map(|s| SafetyLayer::new(s, period)).transpose()?,
                started: false,
                y_m: f64::NAN,
                last_i: 0.0,
            });
        }
        Ok(ServoLaw {
            channels,
            loop_: OneStepLoop::new(references, period, HISTORY),
            control,
            site: section.supervision,
            period,
            schedule,
            next_change: 0,
            counters: SupervisedCounters::default(),
        })
    }

    /// The servos, one per channel.
    pub fn servos(&self) -> impl ExactSizeIterator<Item = &IpdServo> {
        self.channels.iter().map(|c| &c.servo)
    }

    /// The control mode.
    pub fn control_mode(&self) -> ControlMode {
        self.control
    }

    /// MRFC's scaling gains in force on channel `i`.
    pub fn mrfc_scaling(&self, i: usize) -> Option<Scaling> {
        self.channels.get(i).map(|c| c.mrfc.scaling())
    }

    /// The supervisory mode in force on channel `i`.
    pub fn mode(&self, i: usize) -> Option<Mode> {
        self.channels.get(i).map(|c| c.supervision.active())
    }

    /// The counts so far.
    pub fn supervised_counters(&self) -> SupervisedCounters {
        let mut c = self.counters;
        for channel in &self.channels {
            if let Some(s) = &channel.safety {
                let s = s.counters();
                c.safety.refused_range += s.refused_range;
                c.safety.refused_unstable += s.refused_unstable;
                c.safety.refused_latched += s.refused_latched;
                c.safety.fallbacks += s.fallbacks;
                c.safety.rearms += s.rearms;
            }
        }
        c
    }

    fn gain_parameters(&self) -> Vec<ParameterInfo> {
        let n = self.channels.len();
        let descriptions = [
            "I-PD proportional gain on the output (mA per mm)",
            "I-PD integral gain on the error (mA per mm per sample)",
            "I-PD derivative gain on the output (mA per mm)",
        ];
        let mut list = Vec::with_capacity(3 * n);
        for (i, channel) in self.channels.iter().enumerate() {
            let values = channel.servo.gains().as_array();
            for g in 0..3 {
                list.push(ParameterInfo {
                    name: if n == 1 {
                        GAIN_NAMES[g].to_owned()
                    } else {
                        format!("{}[{i}]", GAIN_NAMES[g])
                    },
                    description: descriptions[g],
                    value: values[g],
                    min: GAIN_RANGES[g].0,
                    max: GAIN_RANGES[g].1,
                    integer: false,
                });
            }
        }
        if self.site == SupervisionSite::Remote {
            for (i, channel) in self.channels.iter().enumerate() {
                list.push(ParameterInfo {
                    name: if n == 1 {
                        "mrfc".to_owned()
                    } else {
                        format!("mrfc[{i}]")
                    },
                    description: "MRFC in front of the servo: 1 engaged, 0 not (the remote supervisor's mode switch)",
                    value: f64::from(u8::from(channel.supervision.active() == Mode::Mrfc)),
                    min: 0.0,
                    max: 1.0,
                    integer: true,
                });
            }
        }
        list
    }
}

impl ControlLaw for ServoLaw {
    fn name(&self) -> &'static str {
        "servo"
    }

    fn outputs(&self) -> usize {
        self.channels.len()
    }

    fn inputs(&self) -> usize {
        self.channels.len()
    }

    fn max_plan_steps(&self) -> usize {
        1
    }

    fn handle_sample(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        self.loop_.handle_sample(k, outputs)
    }

    fn handle_actuator_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError> {
        self.loop_.handle_actuator_report(step, applied, tau_ca)
    }

    fn tick_with_deadline(
        &mut self,
        k: u64,
        _deadline: &mut dyn FnMut() -> bool,
    ) -> Result<PlanView<'_>, NoPlan> {
        // Checked before the schedule is applied (the loop's tick checks it again).
        if self.loop_.last_tick().is_some_and(|last| k <= last) {
            return Err(NoPlan::NotMonotonic);
        }
        while let Some(&(at, gains)) = self.schedule.get(self.next_change)
            && at <= k
        {
            self.next_change += 1;
            for (c, channel) in self.channels.iter_mut().enumerate() {
                if channel.try_gains(gains, Source::Schedule, k, c).is_ok() {
                    self.counters.scheduled += 1;
                    tracing::info!(k, channel = c, ?gains, "Scheduled gains");
                }
            }
        }
        let now = RefTime::from_nanos(self.period.saturating_mul(k as i64).as_nanos());
        let channels = &mut self.channels;
        let counters = &mut self.counters;
        let local = self.site == SupervisionSite::Local;
        self.loop_.tick(k, |c, r, y| {
            let ch = &mut channels[c];
            if !ch.started {
                ch.model.reset(y);
                ch.started = true;
            }
            let y_m = ch.model.handle_reference(r);
            ch.y_m = y_m;
            if local
                && let Some(decision) =
                    ch.supervision
                        .handle_sample(now, r, y_m, y, ch.servo.gains())
            {
                counters.steps += 1;
                if let Some(gains) = decision.gains
                    && ch.try_gains(gains, Source::Mrafc, k, c).is_ok()
                {
                    counters.mrafc_updates += 1;
                }
                if let Some(scaling) = decision.mrfc_scaling {
                    match ch.mrfc.set_scaling(scaling) {
                        Ok(()) => {
                            counters.mrfc_scaling_updates += 1;
                            tracing::info!(k, channel = c, ?scaling, "MRFC scaling adapted");
                        }
                        Err(e) => {
                            tracing::warn!(k, channel = c, %e, "MRFC scaling refused");
                        }
                    }
                }
                if ch.try_mode(decision.mode, now, k, c) {
                    counters.mode_switches += 1;
                }
            }
            if let Some(safety) = &mut ch.safety
                && let Some(breach) = safety.handle_sample(k, y_m - y, ch.last_i)
            {
                let baseline = safety.config().baseline;
                tracing::warn!(
                    k,
                    channel = c,
                    ?breach,
                    ?baseline,
                    "Safety fallback to the baseline"
                );
                // The baseline passed the layer's own checks when it was built.
                let _ = ch.servo.set_gains(baseline);
                if ch.supervision.active() != Mode::AllOff {
                    ch.supervision.set_active(Mode::AllOff, now);
                    counters.mode_switches += 1;
                }
            }
            let command = if ch.supervision.active() == Mode::Mrfc {
                ch.mrfc.handle_sample(r, y_m, y).command
            } else {
                r
            };
            let i = ch.servo.handle_sample(command, y).i;
            ch.last_i = i;
            i
        })
    }

    fn counters(&self) -> LawCounters {
        LawCounters::Pid(self.loop_.counters())
    }

    fn handle_resume(&mut self) {
        for channel in &mut self.channels {
            channel.servo.reset(0.0);
        }
    }

    fn supervision_tick(&self, out: &mut SupervisionTick) -> bool {
        for (i, ch) in self.channels.iter().enumerate() {
            if let Some(v) = out.model.get_mut(i) {
                *v = ch.y_m;
            }
            if let Some(v) = out.mode.get_mut(i) {
                *v = ch.supervision.active() as u8 as f64;
            }
            if let Some(v) = out.gains.get_mut(i) {
                *v = ch.servo.gains().as_array();
            }
        }
        let c = self.supervised_counters();
        out.refused = c.safety.refusals();
        out.fallbacks = c.safety.fallbacks;
        out.latched = self
            .channels
            .iter()
            .any(|ch| ch.safety.as_ref().is_some_and(SafetyLayer::latched));
        true
    }

    fn handle_rearm(&mut self) -> Result<bool, String> {
        let k = self.loop_.last_tick().unwrap_or(0);
        let mut rearmed = false;
        for (c, ch) in self.channels.iter_mut().enumerate() {
            let Some(safety) = &mut ch.safety else {
                continue;
            };
            if !safety.latched() {
                continue;
            }
            safety.rearm(k).map_err(|e| format!("channel {c}: {e}"))?;
            tracing::info!(k, channel = c, "Safety fallback re-armed");
            rearmed = true;
        }
        Ok(rearmed)
    }

    fn handle_control_mode(&mut self, mode: u8) -> Result<(), String> {
        let control = ControlMode::from_code(mode).ok_or_else(|| {
            format!(
                "servo has no control mode {mode}: expected 0 to 3 (4, GPC, is a change of law)"
            )
        })?;
        let initial = control.initial();
        // Every channel's safety layer is asked first, so that a refusal changes no channel.
        for (c, ch) in self.channels.iter_mut().enumerate() {
            if ch.supervision.active() != initial
                && let Some(safety) = &mut ch.safety
            {
                safety
                    .check_mode(initial, &ch.servo.gains(), &ch.mrfc.linearised())
                    .map_err(|refusal| format!("channel {c}: {refusal}"))?;
            }
        }
        let k = self.loop_.last_tick().unwrap_or(0);
        let now = RefTime::from_nanos(self.period.saturating_mul(k as i64).as_nanos());
        for (c, ch) in self.channels.iter_mut().enumerate() {
            ch.supervision.set_control_mode(control);
            if ch.try_mode(initial, now, k, c) {
                self.counters.mode_switches += 1;
            }
        }
        self.control = control;
        tracing::info!(
            k,
            control = control.name(),
            "Control mode set by the operator"
        );
        Ok(())
    }

    fn handle_set_reference(&mut self, values: &[f64]) -> Result<(), String> {
        self.loop_.set_constant_references(values)
    }

    fn handle_set_gains(&mut self, channel: usize, gains: [f64; 3]) -> Result<(), String> {
        let n = self.channels.len();
        let k = self.loop_.last_tick().unwrap_or(0);
        let ch = self.channels.get_mut(channel).ok_or_else(|| {
            format!(
                "servo channel {channel}: expected a channel from 0 to {}",
                n - 1
            )
        })?;
        // The safety layer and the ranges judge the set as a whole: all three or none.
        ch.try_gains(Gains::from_array(gains), Source::Supervisor, k, channel)
            .map_err(|refusal| format!("gain set {gains:?} for channel {channel}: {refusal}"))
    }

    fn parameters(&self) -> Vec<ParameterInfo> {
        self.gain_parameters()
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), ParameterError> {
        let list = self.gain_parameters();
        let info = checked("servo", &list, name, value)?;
        let index = list.iter().position(|p| p.name == info.name).unwrap_or(0);
        let k = self.loop_.last_tick().unwrap_or(0);
        let gain_count = 3 * self.channels.len();
        if index >= gain_count {
            let c = index - gain_count;
            let mode = if value >= 0.5 {
                Mode::Mrfc
            } else {
                Mode::AllOff
            };
            let now = RefTime::from_nanos(self.period.saturating_mul(k as i64).as_nanos());
            let channel = &mut self.channels[c];
            if channel.supervision.active() == mode {
                return Ok(());
            }
            if let Some(safety) = &mut channel.safety
                && let Err(refusal) =
                    safety.check_mode(mode, &channel.servo.gains(), &channel.mrfc.linearised())
            {
                tracing::warn!(k, channel = c, mode = mode.name(), %refusal, "Mode switch refused");
                return Err(ParameterError::Rejected {
                    name: name.to_owned(),
                    value,
                    reason: refusal.to_string(),
                });
            }
            if channel.try_mode(mode, now, k, c) {
                self.counters.mode_switches += 1;
            }
            return Ok(());
        }
        let (c, which) = (index / 3, index % 3);
        let channel = &mut self.channels[c];
        let mut gains = channel.servo.gains().as_array();
        gains[which] = value;
        channel
            .try_gains(Gains::from_array(gains), Source::Operator, k, c)
            .map_err(|e| ParameterError::Rejected {
                name: name.to_owned(),
                value,
                reason: e.to_string(),
            })
    }

    fn hand_over(&self) -> HandOver {
        self.loop_.hand_over()
    }

    fn take_over(&mut self, from: &HandOver) {
        let Some(point) = self.loop_.take_over(from) else {
            return;
        };
        for (channel, &u) in self.channels.iter_mut().zip(point.applied) {
            channel.servo.reset(u);
            channel.started = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: TimeDelta = TimeDelta::from_millis(5);

    fn law(channels: usize, deadband: f64) -> ServoLaw {
        let section = ServoSection {
            channels,
            kp: 2.0,
            ki: 0.1,
            kd: 3.0,
            deadband,
            u_limit: 42.0,
            ..ServoSection::default()
        };
        ServoLaw::new(&section, vec![Reference::Constant(5.0); channels], H).unwrap()
    }

    #[test]
    fn ticks_the_difference_form_of_7_1() {
        let mut l = law(1, 0.0);
        assert_eq!(l.tick(0).unwrap_err(), NoPlan::NoMeasurement);
        l.handle_sample(1, &[0.0]).unwrap();
        // As in the servo's own test: u = 0.5, then −4.1.
        assert_eq!(l.tick(1).unwrap().inputs, &[0.5]);
        l.handle_sample(2, &[1.0]).unwrap();
        let u = l.tick(2).unwrap().inputs[0];
        assert!((u + 4.1).abs() < 1e-12);
        assert_eq!(l.tick(2).unwrap_err(), NoPlan::NotMonotonic);
        assert_eq!(l.handle_sample(2, &[1.0]), Err(SampleError::Duplicate(2)));
    }

    #[test]
    fn the_deadband_term_reaches_the_plan() {
        let mut l = law(2, 2.0);
        l.handle_sample(0, &[0.0, 6.0]).unwrap();
        let plan = l.tick(0).unwrap();
        // Channel 0 below its 5 mm reference: 0.1·5 + 2; channel 1 above: 0.1·(−1) − 2.
        assert!((plan.inputs[0] - 2.5).abs() < 1e-12);
        assert!((plan.inputs[1] + 2.1).abs() < 1e-12);
    }

    #[test]
    fn gains_are_parameters_within_the_thesis_ranges() {
        let mut l = law(2, 0.0);
        let names: Vec<String> = l.parameters().into_iter().map(|p| p.name).collect();
        assert_eq!(
            names,
            ["kp[0]", "ki[0]", "kd[0]", "kp[1]", "ki[1]", "kd[1]"]
        );
        l.set_parameter("kd[1]", 80.0).unwrap();
        assert_eq!(l.servos().nth(1).unwrap().gains().kd, 80.0);
        let e = l.set_parameter("ki[0]", 1.5).unwrap_err().to_string();
        assert!(e.contains("ki[0]") && e.contains("1.5"), "{e}");
        assert!(l.set_parameter("kp", 1.0).is_err());
        let one = law(1, 0.0);
        assert_eq!(one.parameters()[0].name, "kp");
    }

    #[test]
    fn takes_over_from_the_applied_input() {
        let mut from = law(1, 0.0);
        from.handle_sample(0, &[5.0]).unwrap();
        from.tick(0).unwrap();
        from.handle_actuator_report(1, &[7.0], None).unwrap();
        let mut h = from.hand_over();
        h.last_tick = Some(0);
        let mut to = law(1, 0.0);
        to.take_over(&h);
        // At the reference, the first output is the applied input: no bump.
        to.handle_sample(1, &[5.0]).unwrap();
        assert!((to.tick(1).unwrap().inputs[0] - 7.0).abs() < 1e-12);
    }

    #[test]
    fn bad_sections_are_refused() {
        let refs = vec![Reference::Constant(0.0); 2];
        let e = ServoLaw::new(
            &ServoSection {
                kp: 11.0,
                ..ServoSection::default()
            },
            refs.clone(),
            H,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "controller.servo: servo gain kp = 11 is outside its range: expected 0 to 10"
        );
        assert!(ServoLaw::new(&ServoSection::default(), refs[..1].to_vec(), H).is_err());
    }

    fn supervised(control: ControlMode, section: ServoSection) -> ServoLaw {
        let n = section.channels;
        ServoLaw::with_mode(&section, vec![Reference::Constant(5.0); n], H, control).unwrap()
    }

    fn one_channel() -> ServoSection {
        ServoSection {
            channels: 1,
            deadband: 0.0,
            ..ServoSection::default()
        }
    }

    #[test]
    fn the_schedule_changes_the_gains_at_its_tick() {
        let mut section = one_channel();
        let toml_text = "at = \"10ms\"\nkp = 4.0\nki = 0.02\nkd = 10.0\n";
        section.schedule = vec![toml::from_str::<GainChange>(toml_text).unwrap()];
        let mut l = supervised(ControlMode::Pid, section);
        for k in 0..3 {
            l.handle_sample(k, &[0.0]).unwrap();
            l.tick(k).unwrap();
            let kp = l.servos().next().unwrap().gains().kp;
            assert_eq!(kp, if k < 2 { 4.3 } else { 4.0 }, "tick {k}");
        }
        assert_eq!(l.supervised_counters().scheduled, 1);
        let mut out = SupervisionTick::new(1);
        assert!(l.supervision_tick(&mut out));
        assert_eq!(out.gains[0], [4.0, 0.02, 10.0]);
        assert_eq!(out.mode[0], 0.0);
        // The model started at the first output, 0 mm, and moves towards the 5 mm reference.
        assert!(
            out.model[0] > 0.0 && out.model[0] < 0.01,
            "{}",
            out.model[0]
        );
    }

    #[test]
    fn an_unstable_scheduled_gain_set_is_refused_and_counted() {
        let mut section = one_channel();
        section.schedule = vec![GainChange {
            at: TimeDelta::from_millis(5),
            kp: 0.1,
            ki: 0.08,
            kd: 30.0,
        }];
        section.safety = Some(SafetySection::default());
        let mut l = supervised(ControlMode::Pid, section);
        for k in 0..3 {
            l.handle_sample(k, &[0.0]).unwrap();
            l.tick(k).unwrap();
        }
        assert_eq!(l.servos().next().unwrap().gains(), THESIS);
        let c = l.supervised_counters();
        assert_eq!((c.scheduled, c.safety.refused_unstable), (0, 1));
        // The operator's change goes through the same check.
        let e = l.set_parameter("kd", 80.0).unwrap_err().to_string();
        assert!(e.contains("eigenvalue"), "{e}");
        assert_eq!(l.supervised_counters().safety.refusals(), 2);
    }

    const THESIS: Gains = crate::servo::THESIS_GOOD_GAINS;

    #[test]
    fn with_mrfc_stability_mrfc_is_engaged_only_where_its_linearised_loop_is_stable() {
        let checked = || SafetySection {
            mrfc_stability: true,
            ..SafetySection::default()
        };
        // Control mode 1 starts with MRFC: with the good gains the file is refused by name.
        let mut section = one_channel();
        section.safety = Some(checked());
        let e = ServoLaw::with_mode(
            &section,
            vec![Reference::Constant(5.0)],
            H,
            ControlMode::Mrfc,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("mrfc-stability") && e.contains("eigenvalue"),
            "{e}"
        );
        // With the over-damped gains it starts; a gain change under MRFC back to the good
        // gains is refused, the operator's switch to ALL-OFF and then the good gains go.
        section.kp = 4.0;
        section.ki = 0.02;
        section.kd = 10.0;
        // Remote supervision, whose `mrfc` parameter switches MRFC as the supervisor node does.
        section.supervision = SupervisionSite::Remote;
        let mut l = supervised(ControlMode::Mrfc, section.clone());
        let e = l.handle_set_gains(0, THESIS.as_array()).unwrap_err();
        assert!(e.contains("with MRFC"), "{e}");
        assert_eq!(l.supervised_counters().safety.refused_unstable, 1);
        l.set_parameter("mrfc", 0.0).unwrap();
        l.handle_set_gains(0, THESIS.as_array()).unwrap();
        // Now MRFC is refused until the gains allow it.
        let e = l.set_parameter("mrfc", 1.0).unwrap_err().to_string();
        assert!(e.contains("with MRFC"), "{e}");
        assert_eq!(l.supervised_counters().safety.refused_unstable, 2);
        // Without the setting, as in the thesis, MRFC goes with the good gains.
        section.safety = Some(SafetySection::default());
        section.kp = 4.3;
        section.ki = 0.077;
        section.kd = 2.2;
        let l = supervised(ControlMode::Mrfc, section);
        assert_eq!(l.supervised_counters().safety.refusals(), 0);
    }

    #[test]
    fn a_gain_set_is_applied_whole_or_not_at_all() {
        let mut section = one_channel();
        section.safety = Some(SafetySection::default());
        let mut l = supervised(ControlMode::Pid, section);
        l.handle_set_gains(0, [4.0, 0.02, 10.0]).unwrap();
        assert_eq!(
            l.servos().next().unwrap().gains().as_array(),
            [4.0, 0.02, 10.0]
        );
        // Each gain within its range, the set unstable: refused, and no gain of it is in force.
        let e = l.handle_set_gains(0, [0.1, 0.08, 30.0]).unwrap_err();
        assert!(e.contains("eigenvalue") && e.contains("channel 0"), "{e}");
        assert_eq!(
            l.servos().next().unwrap().gains().as_array(),
            [4.0, 0.02, 10.0]
        );
        // A gain outside its range, a channel that does not exist.
        let e = l.handle_set_gains(0, [11.0, 0.02, 10.0]).unwrap_err();
        assert!(e.contains("kp"), "{e}");
        let e = l.handle_set_gains(1, [4.3, 0.077, 2.2]).unwrap_err();
        assert!(e.contains("channel 1"), "{e}");
        assert_eq!(l.supervised_counters().safety.refusals(), 2);
    }

    #[test]
    fn leaving_the_envelope_falls_back_to_the_baseline_until_rearmed() {
        let mut section = one_channel();
        section.kp = 4.0;
        section.ki = 0.02;
        section.kd = 10.0;
        section.safety = Some(SafetySection {
            baseline: Some(BaselineGains {
                kp: 4.3,
                ki: 0.077,
                kd: 2.2,
            }),
            error_limit: Some(0.5),
            latch: TimeDelta::from_millis(50),
            ..SafetySection::default()
        });
        let mut l = supervised(ControlMode::Mrfc, section);
        assert_eq!(l.mode(0), Some(Mode::Mrfc));
        // The plant stays at 0 mm while the model rises towards 5 mm: |y_m − y| > 0.5 soon.
        let mut fell_back_at = None;
        for k in 0..400 {
            l.handle_sample(k, &[0.0]).unwrap();
            l.tick(k).unwrap();
            if fell_back_at.is_none() && l.supervised_counters().safety.fallbacks == 1 {
                fell_back_at = Some(k);
            }
            if k == 20 {
                assert_eq!(l.handle_rearm(), Ok(false), "nothing latched yet");
            }
        }
        let at = fell_back_at.expect("a fallback");
        assert!(at > 20 && at < 200, "{at}");
        assert_eq!(l.servos().next().unwrap().gains(), THESIS);
        assert_eq!(l.mode(0), Some(Mode::AllOff));
        let mut out = SupervisionTick::new(1);
        l.supervision_tick(&mut out);
        assert_eq!((out.fallbacks, out.latched), (1, true));
        // Latched: the operator's gain change is refused; the re-arm is allowed after 50 ms.
        assert!(l.set_parameter("kp", 4.0).is_err());
        assert_eq!(l.handle_rearm(), Ok(true));
        assert_eq!(l.handle_rearm(), Ok(false));
        assert!(l.set_parameter("kp", 4.0).is_ok());
    }

    #[test]
    fn the_operator_changes_the_control_mode_unless_the_fallback_is_latched() {
        let mut section = one_channel();
        section.safety = Some(SafetySection {
            error_limit: Some(0.5),
            latch: TimeDelta::from_millis(50),
            ..SafetySection::default()
        });
        let mut l = supervised(ControlMode::Pid, section);
        assert_eq!(l.mode(0), Some(Mode::AllOff));
        l.handle_control_mode(1).unwrap();
        assert_eq!(
            (l.control_mode(), l.mode(0)),
            (ControlMode::Mrfc, Some(Mode::Mrfc))
        );
        l.handle_control_mode(2).unwrap();
        assert_eq!(l.mode(0), Some(Mode::Mrafc));
        let e = l.handle_control_mode(4).unwrap_err();
        assert!(e.contains("control mode 4"), "{e}");
        assert_eq!(l.control_mode(), ControlMode::Mrafc);
        // The plant stays at 0 mm while the model rises: the fallback latches ALL-OFF.
        for k in 0..400 {
            l.handle_sample(k, &[0.0]).unwrap();
            l.tick(k).unwrap();
        }
        assert_eq!(l.mode(0), Some(Mode::AllOff));
        let e = l.handle_control_mode(1).unwrap_err();
        assert!(e.contains("channel 0"), "{e}");
        assert_eq!(l.mode(0), Some(Mode::AllOff));
        // ALL-OFF itself (the PID servo) is allowed while latched.
        l.handle_control_mode(0).unwrap();
        assert_eq!(l.control_mode(), ControlMode::Pid);
    }

    #[test]
    fn a_set_point_replaces_the_configured_reference() {
        let mut l = supervised(ControlMode::Pid, one_channel());
        assert!(l.handle_set_reference(&[1.0, 2.0]).is_err());
        assert!(l.handle_set_reference(&[f64::NAN]).is_err());
        l.handle_set_reference(&[-3.0]).unwrap();
        l.handle_sample(0, &[0.0]).unwrap();
        // The I-PD's integral acts on the error r - y = -3 mm: the input goes negative.
        let u = l.tick(0).unwrap().inputs[0];
        assert!(u < 0.0, "{u}");
    }

    #[test]
    fn mrfc_raises_the_command_when_the_plant_lags_the_model() {
        let mut pid = supervised(ControlMode::Pid, one_channel());
        let mut mrfc = supervised(ControlMode::Mrfc, one_channel());
        let (mut u_pid, mut u_mrfc) = (0.0, 0.0);
        for k in 0..100 {
            for (law, u) in [(&mut pid, &mut u_pid), (&mut mrfc, &mut u_mrfc)] {
                law.handle_sample(k, &[0.0]).unwrap();
                *u = law.tick(k).unwrap().inputs[0];
            }
        }
        // Both integrate the 5 mm error; MRFC adds 12 F(ε, Δε) > 0 to the command.
        assert!(u_mrfc > u_pid + 1.0, "{u_mrfc} {u_pid}");
    }

    #[test]
    fn a_remote_supervision_decides_nothing_here_and_switches_mrfc_by_parameter() {
        let section = ServoSection {
            supervision: SupervisionSite::Remote,
            safety: Some(SafetySection {
                error_limit: Some(0.5),
                latch: TimeDelta::from_millis(50),
                ..SafetySection::default()
            }),
            ..one_channel()
        };
        let mut local = supervised(ControlMode::Mrafc, one_channel());
        let mut l = supervised(ControlMode::Mrafc, section);
        let names: Vec<String> = l.parameters().into_iter().map(|p| p.name).collect();
        assert_eq!(names, ["kp", "ki", "kd", "mrfc"]);
        assert!(!local.parameters().iter().any(|p| p.name == "mrfc"));
        l.set_parameter("mrfc", 1.0).unwrap();
        assert_eq!(l.mode(0), Some(Mode::Mrfc));
        assert!(l.set_parameter("mrfc", 0.5).is_err());
        l.set_parameter("mrfc", 0.0).unwrap();
        assert_eq!(l.mode(0), Some(Mode::AllOff));
        // A plant at 80 % of the model: the local supervision measures the 30 s window, the
        // remote one's law measures none; past 0.5 mm the envelope falls back and latches.
        let mut model = ReferenceModel::new(5.0, 0.91, H).unwrap();
        model.reset(0.0);
        for k in 0..6100u64 {
            let y = 0.8 * model.handle_reference(5.0);
            for law in [&mut local, &mut l] {
                law.handle_sample(k, &[y]).unwrap();
                law.tick(k).unwrap();
            }
        }
        assert_eq!(l.supervised_counters().steps, 0);
        assert_eq!(l.supervised_counters().safety.fallbacks, 1);
        let e = l.set_parameter("mrfc", 1.0).unwrap_err().to_string();
        assert!(e.contains("mrfc"), "{e}");
        assert_eq!(l.mode(0), Some(Mode::AllOff));
        assert!(local.supervised_counters().steps >= 1);
    }

    #[test]
    fn the_mrfc_section_sets_the_gains_and_the_adaptation() {
        let text = "error-gain = 3.0\noutput-gain = 6.0\n[adapt]\nstep = 0.5\n";
        let mrfc: MrfcSection = toml::from_str(text).unwrap();
        assert_eq!(
            mrfc.scaling(),
            Scaling {
                error: 3.0,
                rate: 0.1,
                output: 6.0
            }
        );
        let adapt = mrfc.adapt_config().unwrap();
        assert_eq!(adapt.step, 0.5);
        assert_eq!(adapt.range, ScalingAdaptConfig::default().range);
        let section = ServoSection {
            mrfc,
            ..one_channel()
        };
        let l = supervised(ControlMode::Mrfc, section.clone());
        assert_eq!(l.mrfc_scaling(0).unwrap().output, 6.0);
        // The adaptation runs in the law's own supervision only.
        let remote = ServoSection {
            supervision: SupervisionSite::Remote,
            ..section.clone()
        };
        let e = ServoLaw::with_mode(
            &remote,
            vec![Reference::Constant(5.0)],
            H,
            ControlMode::Mrfc,
        )
        .unwrap_err();
        assert_eq!(e, ServoLawError::AdaptRemote);
        assert!(e.to_string().contains("controller.servo.mrfc.adapt"), "{e}");
        // A bad gain names itself.
        let bad = ServoSection {
            mrfc: MrfcSection {
                rate_gain: -1.0,
                ..MrfcSection::default()
            },
            ..one_channel()
        };
        let e = ServoLaw::new(&bad, vec![Reference::Constant(5.0)], H)
            .unwrap_err()
            .to_string();
        assert!(e.contains("rate-gain") && e.contains("-1"), "{e}");
        let bad = ServoSection {
            mrfc: MrfcSection {
                adapt: Some(MrfcAdaptSection {
                    range: 0.5,
                    ..MrfcAdaptSection::default()
                }),
                ..MrfcSection::default()
            },
            ..one_channel()
        };
        let e = ServoLaw::new(&bad, vec![Reference::Constant(5.0)], H)
            .unwrap_err()
            .to_string();
        assert!(e.contains("range") && e.contains("0.5"), "{e}");
    }
}
