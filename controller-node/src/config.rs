//! The `[controller]` section of the experiment file: which strategy runs, its parameters, the
//! reference every strategy tracks, and the node's input limits.
//!
//! The strategies' own settings are ncs-control's config types, embedded as they are, so the
//! schema and the cores agree by construction:
//!
//! ```toml
//! [controller]
//! strategy = "gpc-ncs"          # or "gpc-local", "pid", "mpc", "hinf"
//! input-limit = [42.0]          # mA, per input or one for all: the node never sends more
//! tick-offset = "0us"          # tick this long after epoch + k h (see below)
//! switch-rate-limit = [0.5]     # after a law switch: input units per step (optional)
//!
//! [[controller.switch]]         # switch laws during the run (crate::switch); optional
//! at = "6s"                     # from the epoch
//! strategy = "pid"              # built from its own section below
//!
//! [controller.reference]        # shared by every strategy (mm)
//! kind = "alternating"          # or "quintic", "sine", "square", "step", "constant"
//!
//! [controller.gpc]              # ncs_control::gpc_ncs::GpcNcsConfig: gpc-ncs and gpc-local
//! input-history = "reported"
//! [controller.gpc.gpc]          # horizons and weights
//! alpha = 1
//!
//! [controller.pid]              # the pid strategy
//! channels = 2
//! [[controller.pid.gains]]      # one table for all channels, or one per channel
//! kp = 2.0
//!
//! [controller.mpc]              # ncs_control::mpc::MpcConfig: the mpc strategy (thesis Ch. 4)
//! horizon = 15
//!
//! [controller.hinf]             # the hinf strategy (the paper's controller (3))
//! gains = "case1.gains.toml"    # from `ncs design hinf`, relative to the experiment file
//! sequence-length = 1           # 1: the paper's law held at the actuator; N > 1: predicted
//! [controller.hinf.plant]       # the nominal model the gain was designed on (default:
//! a = [[0.0, 1.0], [0.0, -24.15]]  # the paper's DC motor)
//! b = [[0.0], [36.96]]
//! c = [[1.0, 0.0]]
//! [controller.hinf.reference-model]  # default: x_r' = -x_r + r, y_r = 0.5 x_r
//! a = [[-1.0]]
//! b = [[1.0]]
//! c = [[0.5]]
//! ```
//!
//! `hinf` gains are a gains file (read by the experiment loader, which replaces the path by the
//! file's contents so that a run directory's resolved config is self-contained) or the same
//! keys inline (`[controller.hinf.gains]` with `k1`, `k2`, `gamma`, …). A gain certified for
//! another period, or whose shape does not fit the plant and reference model, is refused; a
//! network whose worst-case delay exceeds the certificate's `tau2` is logged as a warning
//! (the loader bounds it from `[network]`, [`HinfSection::network`]).
//!
//! Parsing is strict (unknown keys are errors, every key has a named default). Meaning is
//! checked by [`ControllerConfig::check`], which needs the run's period: the PID's integral
//! and derivative terms, the tick offset and the switch times are only meaningful relative to
//! it. The checks live with the law builder ([`crate::strategy`]): they build every law the
//! run names, the first and each one of the switch schedule.
//!
//! Why one `reference` for all strategies rather than the one inside `GpcNcsConfig`: a
//! comparison between strategies must track the same trajectory, and the PID has no other
//! place for it. `controller.gpc.reference` is therefore refused unless left at its default.

use std::path::PathBuf;

use ncs_control::gpc::per_channel;
use ncs_control::gpc_ncs::{ControllerConfigError, GpcNcsConfig, ReferenceList};
use ncs_control::hinf::HinfGains;
use ncs_control::hinf::config::{PlantConfig, ReferenceModelConfig, Rows};
use ncs_control::hinf::feedback::{FeedbackError, FeedbackModel};
use ncs_control::mpc::{MpcConfig, MpcConfigError};
use ncs_control::pid::{AntiWindup, PidConfig, PidError};
use ncs_control::reference::{ReferenceConfig, ReferenceError};
use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Deserializer, Serialize};

pub use crate::kind::StrategyKind;
pub use crate::switch::SwitchEntry;
pub use ncs_supervisor::law::ServoSection;

/// One PID for every channel, or one per channel.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
#[serde(untagged)]
pub enum PidGains {
    /// The same settings on every channel.
    All(PidConfig),
    /// One per channel, in channel order.
    PerChannel(Vec<PidConfig>),
}

impl<'de> Deserialize<'de> for PidGains {
    /// A table is one PID for every channel, an array of tables one per channel; the error
    /// inside either names its key.
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = PidGains;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(
                    "a table of PID gains (kp, ki, kd, ...) for every channel or an array of them (one per channel)",
                )
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                map: A,
            ) -> Result<Self::Value, A::Error> {
                PidConfig::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                    .map(PidGains::All)
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                seq: A,
            ) -> Result<Self::Value, A::Error> {
                Vec::<PidConfig>::deserialize(serde::de::value::SeqAccessDeserializer::new(seq))
                    .map(PidGains::PerChannel)
            }
        }
        deserializer.deserialize_any(Visitor)
    }
}

/// `[controller.pid]`: channel `i` drives input `i` from output `i` (a square, decoupled
/// plant such as the manipulator's two axes). Gains act on the error in the output's unit and
/// give the input's; unless the file sets `gains`, the experiment loader sets their `u-min`
/// and `u-max` to the plant's input ranges (the manipulator's 42 mA; `inf` without one).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PidSection {
    /// Number of channels (outputs used = inputs driven). In an experiment file the default
    /// is the plant's number of inputs when it has as many outputs.
    #[serde(default = "default_pid_channels")]
    pub channels: usize,
    /// The PID settings.
    #[serde(default = "default_pid_gains")]
    pub gains: PidGains,
}

fn default_pid_channels() -> usize {
    2
}

/// An integral-heavy PID, tuned on the nominal manipulator model (slow poles near 0.93, two
/// steps of dead time, about 0.45 mm/mA DC gain) by a scan over gains on the default
/// reference: about 1.5 mm of lag on the default ±10 mm quintic moves with no network delay,
/// 1.1 mm with 4 steps of round trip (higher integral gains track better but go unstable
/// there).
fn default_pid_gains() -> PidGains {
    PidGains::All(PidConfig {
        kp: 4.0,
        ki: 30.0,
        kd: 0.02,
        derivative_filter: 0.02,
        u_min: -42.0,
        u_max: 42.0,
        anti_windup: AntiWindup::Clamping,
    })
}

impl Default for PidSection {
    fn default() -> Self {
        PidSection {
            channels: default_pid_channels(),
            gains: default_pid_gains(),
        }
    }
}

impl PidSection {
    /// The settings of each channel.
    pub fn per_channel(&self) -> Result<Vec<PidConfig>, ConfigError> {
        match &self.gains {
            PidGains::All(one) => Ok(vec![one.clone(); self.channels]),
            PidGains::PerChannel(list) if list.len() == self.channels => Ok(list.clone()),
            PidGains::PerChannel(list) => Err(ConfigError::Channels {
                field: "pid.gains",
                got: list.len(),
                want: self.channels,
            }),
        }
    }
}

/// The `[controller]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ControllerConfig {
    /// Which strategy runs.
    #[serde(default)]
    pub strategy: StrategyKind,
    /// The thesis's `controlMode` (Ch. 7): 0 the I-PD servo alone, 1 with MRFC, 2 with MRAFC,
    /// 3 auto-switching (these three need `strategy = "servo"`), 4 the networked GPC (needs
    /// `strategy = "gpc-ncs"`). Left out: 0 for `servo`, nothing for the other laws.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control_mode: Option<u8>,
    /// The reference every strategy tracks (mm), one for all outputs or one per output.
    #[serde(default = "default_reference")]
    pub reference: ReferenceList,
    /// The largest input magnitude ever sent, per input or one for all, in the plant's input
    /// units (`inf`: no limit). A safety net after the strategy: the GPC's own `u-limit` must
    /// not exceed it, and the dead-band term or a PID with wider limits is cut to it. Default
    /// (filled in by the experiment loader): the plant's input ranges, `inf` for an input
    /// without one (the thesis's manipulator: 42 mA).
    #[serde(default = "default_input_limit")]
    pub input_limit: Vec<f64>,
    /// Tick at `epoch + k h + offset` instead of `epoch + k h` (must be below the period;
    /// written with its unit, e.g. `tick-offset = "500us"`; kept in µs). The sensor samples at `epoch + k h` and its packet arrives a little later: with
    /// no offset, sample `k` always misses tick `k` and the loop has one step of `tau_sc` on a
    /// perfect network; an offset of a few hundred µs lets tick `k` use it.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(
        rename = "tick-offset",
        default,
        with = "ncs_protocol::unit_serde::micros_u64"
    )]
    pub tick_offset_us: u64,
    /// GPC settings for `gpc-ncs` and `gpc-local` (model, horizons, weights, estimator, RLS,
    /// dead band, scaling). Its `reference` must be left out: use `reference` above.
    #[serde(default)]
    pub gpc: GpcNcsConfig,
    /// PID settings for `pid`.
    #[serde(default)]
    pub pid: PidSection,
    /// MPC settings for `mpc` (defaults: the thesis's §4.6 design on its X-axis model).
    #[serde(default)]
    pub mpc: MpcConfig,
    /// H-infinity settings for `hinf` (the gains are required then).
    #[serde(default)]
    pub hinf: HinfSection,
    /// The thesis's Ch. 7 I-PD servo for `servo` (defaults: its good gains).
    #[serde(default)]
    pub servo: ServoSection,
    /// Law switches during the run, in time order (`[[controller.switch]]`, see
    /// [`crate::switch`]); every strategy named is built from its own section.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub switch: Vec<SwitchEntry>,
    /// After a switch, the most the applied input may move per step until the new law's plan
    /// is reached, in input units per step (per input or one for all; none: no limit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub switch_rate_limit: Option<Vec<f64>>,
}

fn default_reference() -> ReferenceList {
    ReferenceList::All(ReferenceConfig::default())
}

fn default_input_limit() -> Vec<f64> {
    vec![42.0]
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            strategy: StrategyKind::default(),
            control_mode: None,
            reference: default_reference(),
            input_limit: default_input_limit(),
            tick_offset_us: 0,
            gpc: GpcNcsConfig::default(),
            pid: PidSection::default(),
            mpc: MpcConfig::default(),
            hinf: HinfSection::default(),
            servo: ServoSection::default(),
            switch: Vec::new(),
            switch_rate_limit: None,
        }
    }
}

/// Where the `hinf` gains come from: `gains = "FILE"` or `[controller.hinf.gains]` with the
/// gains file's keys.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
#[serde(untagged)]
pub enum HinfGainsSource {
    /// A gains file written by `ncs design hinf` ([`HinfGains`]), relative to the experiment
    /// file; the experiment loader replaces it by [`HinfGainsSource::Inline`].
    File(PathBuf),
    /// The gains themselves.
    Inline(HinfGains),
}

impl<'de> Deserialize<'de> for HinfGainsSource {
    /// A string is a path, a table the gains; anything else says what is expected (serde's
    /// untagged enums only say "did not match any variant").
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = HinfGainsSource;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("the path of a gains file or a table of gains (k1, k2, gamma, ...)")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
                Ok(HinfGainsSource::File(PathBuf::from(v)))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                map: A,
            ) -> Result<Self::Value, A::Error> {
                HinfGains::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                    .map(HinfGainsSource::Inline)
            }
        }
        deserializer.deserialize_any(Visitor)
    }
}

/// The worst case of the configured network, as the experiment loader bounds it from
/// `[network]` for the `hinf` certificate check (`None`: unbounded or not bounded here).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct NetworkBound {
    /// Largest end-to-end delay (uplink plus downlink), ns.
    pub max_delay_ns: Option<i64>,
    /// Largest number of consecutive dropouts on the loop.
    pub max_consecutive_dropouts: Option<u32>,
}

/// `[controller.hinf]`: the gains, the models they were designed on, and the plan length.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct HinfSection {
    /// The gains (required by the `hinf` strategy).
    #[serde(default)]
    pub gains: Option<HinfGainsSource>,
    /// Steps per plan: 1 sends the paper's law, held at the actuator; `N > 1` also sends the
    /// law on the nominal prediction of the next `N - 1` steps.
    #[serde(default = "default_sequence_length")]
    pub sequence_length: usize,
    /// The nominal plant (`a`, `b`, `c`; `d` and `b-w` matter to the design only). Its
    /// states are the sensor packet's first values. Default: the paper's DC motor.
    #[serde(default = "default_hinf_plant")]
    pub plant: PlantConfig,
    /// The reference model. Default: the paper's `x_r' = -x_r + r`, `y_r = 0.5 x_r`.
    #[serde(default = "default_hinf_reference_model")]
    pub reference_model: ReferenceModelConfig,
    /// The gains file the inline gains were read from (set by the experiment loader, for
    /// messages).
    #[serde(skip)]
    pub gains_file: Option<PathBuf>,
    /// The configured network's worst case (set by the experiment loader).
    #[serde(skip)]
    pub network: Option<NetworkBound>,
}

fn default_sequence_length() -> usize {
    1
}

fn default_hinf_plant() -> PlantConfig {
    PlantConfig {
        a: vec![vec![0.0, 1.0], vec![0.0, -24.15]],
        b: vec![vec![0.0], vec![36.96]],
        c: vec![vec![1.0, 0.0]],
        d: None,
        b_w: None,
    }
}

fn default_hinf_reference_model() -> ReferenceModelConfig {
    ReferenceModelConfig {
        a: vec![vec![-1.0]],
        b: vec![vec![1.0]],
        c: vec![vec![0.5]],
    }
}

impl Default for HinfSection {
    fn default() -> Self {
        HinfSection {
            gains: None,
            sequence_length: default_sequence_length(),
            plant: default_hinf_plant(),
            reference_model: default_hinf_reference_model(),
            gains_file: None,
            network: None,
        }
    }
}

impl HinfSection {
    /// Where the gains came from, for messages.
    pub fn gains_origin(&self) -> String {
        match (&self.gains_file, &self.gains) {
            (Some(file), _) | (None, Some(HinfGainsSource::File(file))) => {
                format!("file {}", file.display())
            }
            _ => "inline".to_owned(),
        }
    }

    /// The gains, once read.
    pub fn resolved_gains(&self) -> Result<&HinfGains, ConfigError> {
        match &self.gains {
            None => Err(ConfigError::HinfGainsMissing),
            Some(HinfGainsSource::File(path)) => Err(ConfigError::HinfGainsNotRead(path.clone())),
            Some(HinfGainsSource::Inline(gains)) => Ok(gains),
        }
    }

    /// The law's matrices, checked against each other and the certificate against the run's
    /// period (`period_ms`).
    pub fn feedback_model(&self, period_ms: f64) -> Result<FeedbackModel, ConfigError> {
        let gains = self.resolved_gains()?;
        let origin = self.gains_origin();
        if !(gains.period_ms.is_finite()
            && (gains.period_ms - period_ms).abs() <= 1e-9 * period_ms.max(1.0))
        {
            return Err(ConfigError::HinfPeriod {
                origin,
                gains_ms: gains.period_ms,
                run_ms: period_ms,
            });
        }
        let hinf_matrix = |key: &'static str, rows: &Rows| {
            ncs_control::hinf::config::matrix(key, rows).map_err(|e| hinf_matrix_error(key, e))
        };
        let plant = &self.plant;
        let model = &self.reference_model;
        let model = FeedbackModel {
            a_p: hinf_matrix("plant.a", &plant.a)?,
            b_p: hinf_matrix("plant.b", &plant.b)?,
            c_p: hinf_matrix("plant.c", &plant.c)?,
            a_r: hinf_matrix("reference-model.a", &model.a)?,
            b_r: hinf_matrix("reference-model.b", &model.b)?,
            c_r: hinf_matrix("reference-model.c", &model.c)?,
            k1: hinf_matrix("gains.k1", &gains.k1)?,
            k2: hinf_matrix("gains.k2", &gains.k2)?,
        };
        model.check().map_err(|source| match source {
            FeedbackError::Dimension {
                what: "k1" | "k2", ..
            } => ConfigError::HinfGains {
                origin: origin.clone(),
                source,
            },
            other => ConfigError::Hinf(other),
        })?;
        Ok(model)
    }

    /// Why the configured network may lie outside the certificate: its worst-case
    /// `(d + 1) h + tau_max` against the certificate's `tau2` (`None`: within it, or no
    /// network bound given).
    pub fn network_warning(&self, period_ms: f64) -> Option<String> {
        let network = self.network?;
        let gains = self.resolved_gains().ok()?;
        let (Some(delay_ns), Some(d)) = (network.max_delay_ns, network.max_consecutive_dropouts)
        else {
            return Some(format!(
                "the configured network has no finite bound on its delay or on consecutive dropouts; the certificate ({}) covers tau <= {} ms only",
                self.gains_origin(),
                gains.tau2_ms
            ));
        };
        let tau2_ms = (f64::from(d) + 1.0) * period_ms + delay_ns as f64 * 1e-6;
        (tau2_ms > gains.tau2_ms * (1.0 + 1e-9)).then(|| {
            format!(
                "the configured network reaches tau2 = (d + 1) h + tau_max = ({d} + 1) x {period_ms} ms + {} ms = {tau2_ms} ms, beyond the certificate's tau2 = {} ms ({})",
                delay_ns as f64 * 1e-6,
                gains.tau2_ms,
                self.gains_origin()
            )
        })
    }
}

/// Why rows are not a matrix (ragged, empty or non-finite), under `controller.hinf.{key}`.
fn hinf_matrix_error(key: &'static str, error: ncs_control::hinf::HinfError) -> ConfigError {
    match error {
        ncs_control::hinf::HinfError::Config { expected, .. } => {
            ConfigError::HinfMatrix { key, expected }
        }
        other => ConfigError::HinfMatrix {
            key,
            expected: other.to_string(),
        },
    }
}

/// Why a `[controller]` section is unusable. Every message names the field (relative to
/// `controller.`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The run period is not positive.
    #[error("the control period must be positive, got {0:?}")]
    Period(TimeDelta),
    /// `tick-offset` is not below the period.
    #[error("controller.tick-offset = \"{offset_us}us\": must be below the period ({period:?})")]
    TickOffset {
        /// The offset given.
        offset_us: u64,
        /// The period.
        period: TimeDelta,
    },
    /// A per-channel list has the wrong length.
    #[error("controller.{field} has {got} values; give 1 or {want}")]
    Channels {
        /// Which setting.
        field: &'static str,
        /// Values given.
        got: usize,
        /// Channels.
        want: usize,
    },
    /// An input limit is not a positive number (`inf`: none).
    #[error(
        "controller.input-limit[{index}] = {value}: expected a positive number of input units (inf: no limit)"
    )]
    InputLimit {
        /// Which input.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The GPC's own limit exceeds the node's.
    #[error(
        "controller.gpc.gpc.u-limit[{index}] is {gpc_limit} input units (u-limit x scaling.input), above controller.input-limit[{index}] = {node_limit}"
    )]
    GpcLimitAboveInputLimit {
        /// Which input.
        index: usize,
        /// The GPC's limit in physical units.
        gpc_limit: f64,
        /// The node's limit.
        node_limit: f64,
    },
    /// `controller.gpc.reference` was set.
    #[error(
        "controller.gpc.reference is not used: give the reference as controller.reference (shared by every strategy)"
    )]
    ReferenceInGpcSection,
    /// The reference cannot be built.
    #[error("controller.reference: {0}")]
    Reference(#[from] ReferenceError),
    /// The GPC settings are unusable (the message names the key inside `controller.gpc`).
    #[error("controller.gpc.{0}")]
    Gpc(#[from] ControllerConfigError),
    /// The MPC settings are unusable.
    #[error("controller.mpc: {0}")]
    Mpc(#[source] MpcConfigError),
    /// The MPC's own input bound exceeds the node's.
    #[error(
        "controller.mpc: the input bound of input {index} is {mpc_limit} input units (max(|u-min|, |u-max|) x input-scale), above controller.input-limit[{index}] = {node_limit}"
    )]
    MpcLimitAboveInputLimit {
        /// Which input.
        index: usize,
        /// The MPC's bound in physical units.
        mpc_limit: f64,
        /// The node's limit.
        node_limit: f64,
    },
    /// The MPC plan does not fit one control packet.
    #[error(
        "controller.mpc.horizon = {horizon}: a plan of horizon steps must fit the {max} steps of one control packet"
    )]
    MpcHorizonTooLong {
        /// The configured horizon.
        horizon: usize,
        /// The protocol's bound in steps.
        max: usize,
    },
    /// A PID channel is unusable.
    #[error("controller.pid.gains (channel {channel}): {source}")]
    Pid {
        /// The channel.
        channel: usize,
        /// Why.
        #[source]
        source: PidError,
    },
    /// More channels than one packet carries, or none.
    #[error("controller.{field} = {got}: expected 1 to {max}")]
    TooManyChannels {
        /// Which count.
        field: &'static str,
        /// The count.
        got: usize,
        /// The protocol's bound.
        max: usize,
    },
    /// The `hinf` strategy has no gains.
    #[error(
        "controller.hinf.gains is missing: the hinf strategy needs a gains file from `ncs design hinf` or an inline table"
    )]
    HinfGainsMissing,
    /// The gains file was named but not read (the experiment loader reads it).
    #[error(
        "controller.hinf.gains = {0:?}: the gains file has not been read (the experiment loader reads it, relative to the experiment file)"
    )]
    HinfGainsNotRead(PathBuf),
    /// The gains file cannot be read or parsed.
    #[error("controller.hinf.gains = {path:?}: {reason}")]
    HinfGainsFile {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The gain was certified for another period.
    #[error(
        "controller.hinf.gains ({origin}): period = \"{gains_ms}ms\" but the run's period is {run_ms} ms; the certificate holds for its own period only"
    )]
    HinfPeriod {
        /// File or inline.
        origin: String,
        /// The certificate's period.
        gains_ms: f64,
        /// The run's period.
        run_ms: f64,
    },
    /// The gain does not fit the plant and reference model.
    #[error(
        "controller.hinf.gains ({origin}): {source} (from controller.hinf.plant and controller.hinf.reference-model)"
    )]
    HinfGains {
        /// File or inline.
        origin: String,
        /// Which matrix and shapes.
        #[source]
        source: FeedbackError,
    },
    /// A matrix of `[controller.hinf]` is malformed.
    #[error("controller.hinf.{key}: expected {expected}")]
    HinfMatrix {
        /// The key inside `controller.hinf`.
        key: &'static str,
        /// What was expected.
        expected: String,
    },
    /// The `hinf` law cannot be built (shapes of the models, sequence length, period).
    #[error("controller.hinf: {0}")]
    Hinf(#[source] FeedbackError),
    /// A `pid` law cannot be built.
    #[error("controller.pid: {0}")]
    PidLaw(#[source] ncs_control::pid::PidLawError),
    /// `control-mode` is not one of 0 to 4 or does not fit the strategy.
    #[error("controller.control-mode = {mode}: expected {expected}")]
    ControlMode {
        /// The mode given.
        mode: u8,
        /// What it must be.
        expected: String,
    },
    /// The `servo` law cannot be built (its message names the key).
    #[error("{0}")]
    Servo(#[source] ncs_supervisor::law::ServoLawError),
    /// A switch is not after the one before it (or not after the start).
    #[error("controller.switch[{index}].at = {at}: switches must be in time order, after {after}")]
    SwitchOrder {
        /// Which entry.
        index: usize,
        /// Its time.
        at: String,
        /// The time it must follow.
        after: String,
    },
    /// A switch names the law already running then.
    #[error(
        "controller.switch[{index}].strategy = \"{strategy}\": that law is already running then; name another strategy"
    )]
    SwitchToSameStrategy {
        /// Which entry.
        index: usize,
        /// The strategy.
        strategy: StrategyKind,
    },
    /// A switched-to law does not fit the loop the run started with.
    #[error(
        "controller.switch[{index}].strategy = \"{strategy}\": it uses {p} outputs and {m} inputs, but the run's first strategy \"{first}\" uses {want_p} and {want_m}; every law of a run must drive the same loop"
    )]
    SwitchShape {
        /// Which entry.
        index: usize,
        /// The strategy.
        strategy: StrategyKind,
        /// Its outputs.
        p: usize,
        /// Its inputs.
        m: usize,
        /// The first strategy.
        first: StrategyKind,
        /// Its outputs.
        want_p: usize,
        /// Its inputs.
        want_m: usize,
    },
    /// A switched-to law's section is unusable.
    #[error("controller.switch[{index}] (strategy \"{strategy}\"): {source}")]
    SwitchLaw {
        /// Which entry.
        index: usize,
        /// The strategy.
        strategy: StrategyKind,
        /// Why its section does not build.
        #[source]
        source: Box<ConfigError>,
    },
    /// A switch rate limit is not a positive finite number.
    #[error(
        "controller.switch-rate-limit[{index}] = {value}: expected a positive, finite number of input units per step"
    )]
    SwitchRateLimit {
        /// Which input.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The largest plan does not fit one control packet.
    #[error(
        "controller.gpc.gpc.hu-max = {hu_max}: a plan of hu-max + 1 steps must fit the {max} steps of one control packet"
    )]
    PlanTooLong {
        /// The configured `hu-max`.
        hu_max: usize,
        /// The protocol's bound in steps.
        max: usize,
    },
}

/// The loop the laws of a run drive, as built: what the experiment checks against the plant,
/// the sensor and the actuator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LoopShape {
    /// Values each law reads per sample (plant outputs, or states for `mpc` and `hinf`).
    pub outputs: usize,
    /// Inputs each law drives.
    pub inputs: usize,
    /// The longest plan any law of the run sends, in steps (`gpc-ncs`: `hu-max + 1`; `mpc`:
    /// its horizon; `hinf`: its sequence length; `pid` and `gpc-local`: 1).
    pub longest_plan: usize,
}

impl ControllerConfig {
    /// Checks every setting for a run with control period `period` (builds the strategy once,
    /// so a configuration that passes can be started).
    pub fn check(&self, period: TimeDelta) -> Result<(), ConfigError> {
        self.build(period).map(|_| ())
    }

    /// Checks every setting as [`Self::check`] does and gives the shape of the run's loop.
    pub fn loop_shape(&self, period: TimeDelta) -> Result<LoopShape, ConfigError> {
        let laws = self.build(period)?;
        let longest_plan = std::iter::once(self.strategy)
            .chain(self.switch.iter().map(|s| s.strategy))
            .map(|kind| self.plan_steps(kind))
            .max()
            .unwrap_or(1);
        Ok(LoopShape {
            outputs: laws.first.outputs(),
            inputs: laws.first.inputs(),
            longest_plan,
        })
    }

    /// The longest plan law `kind` sends, in steps.
    fn plan_steps(&self, kind: StrategyKind) -> usize {
        match kind {
            StrategyKind::GpcNcs => self.gpc.gpc.hu_max + 1,
            // With output feedback and compensation, up to H held steps before the H planned.
            StrategyKind::Mpc
                if self.mpc.feedback == ncs_control::mpc::MpcFeedback::Output
                    && self.mpc.compensation.enabled =>
            {
                2 * self.mpc.horizon
            }
            StrategyKind::Mpc => self.mpc.horizon,
            StrategyKind::Hinf => self.hinf.sequence_length,
            StrategyKind::GpcLocal | StrategyKind::Pid | StrategyKind::Servo => 1,
        }
    }

    /// The tick offset as a time.
    pub fn tick_offset(&self) -> TimeDelta {
        TimeDelta::from_micros(i64::try_from(self.tick_offset_us).unwrap_or(i64::MAX))
    }

    /// The input limits expanded to `m` inputs.
    pub(crate) fn input_limits(&self, m: usize) -> Result<Vec<f64>, ConfigError> {
        let limits = per_channel(&self.input_limit, m).ok_or(ConfigError::Channels {
            field: "input-limit",
            got: self.input_limit.len(),
            want: m,
        })?;
        if let Some((index, &value)) = limits
            .iter()
            .enumerate()
            .find(|(_, v)| v.is_nan() || **v <= 0.0)
        {
            return Err(ConfigError::InputLimit { index, value });
        }
        Ok(limits)
    }

    /// The switch rate limits expanded to `m` inputs (empty: none configured).
    pub(crate) fn switch_rate_limits(&self, m: usize) -> Result<Vec<f64>, ConfigError> {
        let Some(rates) = &self.switch_rate_limit else {
            return Ok(Vec::new());
        };
        let rates = per_channel(rates, m).ok_or(ConfigError::Channels {
            field: "switch-rate-limit",
            got: rates.len(),
            want: m,
        })?;
        if let Some((index, &value)) = rates
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v > 0.0))
        {
            return Err(ConfigError::SwitchRateLimit { index, value });
        }
        Ok(rates)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: TimeDelta = TimeDelta::from_millis(10);

    fn parse(text: &str) -> Result<ControllerConfig, toml::de::Error> {
        toml::from_str(text)
    }

    #[test]
    fn defaults_are_the_thesis_manipulator_with_gpc_ncs() {
        let c = parse("").unwrap();
        assert_eq!(c, ControllerConfig::default());
        assert_eq!(c.strategy, StrategyKind::GpcNcs);
        c.check(H).unwrap();
        let laws = c.build(H).unwrap();
        let (strategy, limits) = (laws.first, laws.limits);
        assert_eq!((strategy.outputs(), strategy.inputs()), (2, 2));
        assert_eq!(limits, vec![42.0, 42.0]);
        // The resolved form reads back to the same value.
        let text = toml::to_string(&c).unwrap();
        assert_eq!(parse(&text).unwrap(), c);
    }

    #[test]
    fn every_strategy_parses_and_checks() {
        let c = parse(
            r#"
            strategy = "pid"
            input-limit = [40.0, 30.0]
            [reference]
            kind = "sine"
            amplitude = 5.0
            period = "2s"
            [pid]
            channels = 2
            [[pid.gains]]
            kp = 1.0
            [[pid.gains]]
            kp = 2.0
            ki = 3.0
            "#,
        )
        .unwrap();
        c.check(H).unwrap();
        let c = parse("strategy = \"gpc-local\"\n[gpc.gpc]\nalpha = 2\n").unwrap();
        c.check(H).unwrap();
    }

    #[test]
    fn mpc_defaults_are_the_thesis_design_on_four_states() {
        let c = parse("strategy = \"mpc\"").unwrap();
        assert_eq!(c.strategy.as_str(), "mpc");
        assert_eq!(c.mpc, MpcConfig::default());
        let laws = c.build(H).unwrap();
        let (strategy, limits) = (laws.first, laws.limits);
        // Full state packets (mm, mm/s, psi, psi) in, one valve current out.
        assert_eq!((strategy.outputs(), strategy.inputs()), (4, 1));
        assert_eq!(limits, vec![42.0]);
        let text = toml::to_string(&c).unwrap();
        assert_eq!(parse(&text).unwrap(), c);
    }

    #[test]
    fn mpc_semantic_errors_name_the_field() {
        let check = |text: &str| parse(text).unwrap().check(H).unwrap_err().to_string();
        let mpc = "strategy = \"mpc\"\n";
        // 0.2 x 42 mA = 8.4 mA of MPC bound against a 5 mA node limit.
        let e = check(&format!("{mpc}input-limit = [5.0]"));
        assert!(e.contains("controller.mpc") && e.contains("8.4"), "{e}");
        let e = check(&format!("{mpc}[mpc]\nhorizon = 70"));
        assert!(e.contains("controller.mpc.horizon = 70"), "{e}");
        let e = check(&format!("{mpc}[mpc]\nq = [1.0, 2.0]"));
        assert!(e.starts_with("controller.mpc: "), "{e}");
        let e = check(&format!("{mpc}[mpc]\nu-max = [0.1, 0.2]"));
        assert!(e.contains("u-max"), "{e}");
    }

    const H15: TimeDelta = TimeDelta::from_millis(15);

    /// The paper's Example 1 case 1 as inline gains.
    fn hinf_text(extra: &str) -> String {
        format!(
            r#"
            strategy = "hinf"
            input-limit = [100.0]
            [reference]
            kind = "sine"
            amplitude = 5.0
            period = "6.283185307s"
            [hinf]
            {extra}
            [hinf.gains]
            k1 = [[-12.984, -0.5767]]
            k2 = [[6.3553]]
            gamma = 0.061
            source = "given"
            tau1 = "5ms"
            tau2 = "60ms"
            period = "15ms"
            max-consecutive-dropouts = 2
            robust = false
            "#
        )
    }

    #[test]
    fn hinf_inline_gains_build_on_the_default_dc_motor() {
        let c = parse(&hinf_text("sequence-length = 4")).unwrap();
        assert_eq!(c.strategy.as_str(), "hinf");
        let laws = c.build(H15).unwrap();
        let (strategy, limits) = (laws.first, laws.limits);
        // Angle and velocity in, one voltage out.
        assert_eq!((strategy.outputs(), strategy.inputs()), (2, 1));
        assert_eq!(limits, vec![100.0]);
        assert_eq!(strategy.tick_info().hu, Some(3));
        let text = toml::to_string(&c).unwrap();
        assert_eq!(parse(&text).unwrap(), c);
    }

    #[test]
    fn hinf_gains_are_a_path_or_a_table() {
        let c = parse("strategy = \"hinf\"\n[hinf]\ngains = \"case1.gains.toml\"").unwrap();
        assert_eq!(
            c.hinf.gains,
            Some(HinfGainsSource::File(PathBuf::from("case1.gains.toml")))
        );
        // Not read yet: the loader reads files; the message names the key and the file.
        let e = c.check(H15).unwrap_err().to_string();
        assert!(
            e.contains("controller.hinf.gains = \"case1.gains.toml\"")
                && e.contains("not been read"),
            "{e}"
        );
        let e = parse("[hinf]\ngains = 3").unwrap_err().to_string();
        assert!(e.contains("the path of a gains file or a table"), "{e}");
        let e = parse(&hinf_text("").replace("robust = false", "robust = false\nbogus = 1"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("bogus"), "{e}");
        let e = parse("strategy = \"hinf\"")
            .unwrap()
            .check(H15)
            .unwrap_err();
        assert_eq!(e, ConfigError::HinfGainsMissing);
    }

    #[test]
    fn hinf_refuses_another_period_and_misfit_gains() {
        let c = parse(&hinf_text("")).unwrap();
        let e = c.check(TimeDelta::from_millis(10)).unwrap_err().to_string();
        assert!(
            e.contains("controller.hinf.gains (inline): period = \"15ms\"")
                && e.contains("run's period is 10 ms"),
            "{e}"
        );
        let mut c = parse(&hinf_text("")).unwrap();
        c.hinf.gains_file = Some(PathBuf::from("configs/x.gains.toml"));
        c.hinf.plant.a = vec![
            vec![0.0, 1.0, 0.0],
            vec![0.0, -24.15, 0.0],
            vec![0.0, 0.0, -1.0],
        ];
        c.hinf.plant.b = vec![vec![0.0], vec![36.96], vec![0.0]];
        c.hinf.plant.c = vec![vec![1.0, 0.0, 0.0]];
        let e = c.check(H15).unwrap_err().to_string();
        assert!(
            e.contains(
                "controller.hinf.gains (file configs/x.gains.toml): k1 is 1×2, expected 1×3"
            ),
            "{e}"
        );
        let c = parse(&hinf_text(
            "[hinf.reference-model]\na = [[-1.0]]\nb = [[1.0]]\nc = [[0.5, 1.0]]",
        ));
        let e = c.unwrap().check(H15).unwrap_err().to_string();
        assert!(e.starts_with("controller.hinf: c-r is 1×2"), "{e}");
        let c = parse(&hinf_text(
            "[hinf.plant]\na = [[0.0, 1.0], [0.0]]\nb = [[0.0], [1.0]]\nc = [[1.0, 0.0]]",
        ));
        let e = c.unwrap().check(H15).unwrap_err().to_string();
        assert!(
            e.starts_with("controller.hinf.plant.a: expected rows of equal length"),
            "{e}"
        );
        let e = parse(&hinf_text("sequence-length = 65"))
            .unwrap()
            .check(H15)
            .unwrap_err();
        assert!(e.to_string().contains("sequence-length = 65"), "{e}");
    }

    #[test]
    fn hinf_warns_when_the_network_exceeds_the_certificate() {
        let mut c = parse(&hinf_text("")).unwrap();
        assert_eq!(c.hinf.network_warning(15.0), None);
        // The paper's network: d = 2, tau_max = 15 ms: (2 + 1) 15 + 15 = 60 ms.
        c.hinf.network = Some(NetworkBound {
            max_delay_ns: Some(15_000_000),
            max_consecutive_dropouts: Some(2),
        });
        assert_eq!(c.hinf.network_warning(15.0), None);
        c.hinf.network = Some(NetworkBound {
            max_delay_ns: Some(15_000_000),
            max_consecutive_dropouts: Some(3),
        });
        let w = c.hinf.network_warning(15.0).unwrap();
        assert!(w.contains("= 75 ms") && w.contains("tau2 = 60 ms"), "{w}");
        c.hinf.network = Some(NetworkBound {
            max_delay_ns: None,
            max_consecutive_dropouts: Some(0),
        });
        assert!(
            c.hinf
                .network_warning(15.0)
                .unwrap()
                .contains("no finite bound")
        );
        // A warning only: the strategy still builds.
        c.check(H15).unwrap();
    }

    #[test]
    fn unknown_keys_and_strategies_are_parse_errors() {
        let e = parse("strategy = \"lqr\"").unwrap_err().to_string();
        assert!(e.contains("lqr"), "{e}");
        assert!(parse("[mpc]\nhorizn = 15").is_err());
        let e = parse("bogus = 1").unwrap_err().to_string();
        assert!(e.contains("bogus"), "{e}");
        assert!(parse("[gpc.gpc]\nalfa = 1").is_err());
    }

    #[test]
    fn control_modes_fit_their_strategy() {
        let ok = |text: &str| parse(text).unwrap().check(H);
        for mode in 0..4 {
            let text = format!("strategy = \"servo\"\ncontrol-mode = {mode}");
            assert!(ok(&text).is_ok(), "{text}");
        }
        assert!(ok("control-mode = 4").is_ok());
        let e = ok("control-mode = 2").unwrap_err().to_string();
        assert_eq!(
            e,
            "controller.control-mode = 2: expected 0 to 3 with strategy = \"servo\" or 4 with strategy = \"gpc-ncs\" (strategy = \"gpc-ncs\")"
        );
        assert!(ok("strategy = \"servo\"\ncontrol-mode = 4").is_err());
        assert!(ok("strategy = \"servo\"\ncontrol-mode = 5").is_err());
        let e =
            ok("strategy = \"servo\"\n[servo.safety]\nbaseline = {kp = 0.1, ki = 0.08, kd = 30.0}")
                .unwrap_err()
                .to_string();
        assert!(e.starts_with("controller.servo.safety baseline"), "{e}");
    }

    #[test]
    fn semantic_errors_name_the_field() {
        let check = |text: &str| parse(text).unwrap().check(H).unwrap_err().to_string();
        assert!(check("input-limit = [1.0, 2.0, 3.0]").contains("controller.input-limit has 3"));
        assert!(check("input-limit = [-1.0]").contains("controller.input-limit[0] = -1"));
        assert!(check("tick-offset = \"10ms\"").contains("controller.tick-offset"));
        assert!(check("[gpc.gpc]\nq = [1.0, 2.0, 3.0]").contains("controller.gpc.gpc.q"));
        assert!(check("[gpc.gpc]\nu-limit = [2.0]").contains("controller.gpc.gpc.u-limit[0]"));
        assert!(check("[gpc.gpc]\nhu-max = 70\ngain-cache = 1").contains("hu-max = 70"));
        assert!(
            check("[gpc.reference]\nkind = \"constant\"\nvalue = 1.0")
                .contains("controller.gpc.reference is not used")
        );
        assert!(
            check("[reference]\nkind = \"sine\"\namplitude = 1.0\nperiod = \"0s\"")
                .contains("controller.reference")
        );
        assert!(
            check("strategy = \"pid\"\n[pid]\nchannels = 2\n[[pid.gains]]\nkp = 1.0")
                .contains("controller.pid.gains has 1")
        );
        assert!(
            check("strategy = \"pid\"\n[pid.gains]\nkp = 1.0\nu-min = 1.0\nu-max = 0.0")
                .contains("controller.pid.gains (channel 0)")
        );
        assert_eq!(
            ControllerConfig::default().check(TimeDelta::ZERO),
            Err(ConfigError::Period(TimeDelta::ZERO))
        );
    }
}
