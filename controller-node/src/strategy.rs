//! Building the configured control law: one `[controller]` strategy name and its section in,
//! a [`ControlLaw`] trait object out.
//!
//! The laws differ in what they use (`gpc-ncs` and `mpc` use the actuator's reports and
//! estimate missing data) and in what they send (`gpc-ncs` the whole sequence `u(k..k+Hu)`,
//! `mpc` its whole plan `u(k..k+H-1)`, `hinf` `u` alone or a short predicted plan, the
//! baselines only `u(k)`), but the node drives them all through [`ControlLaw`]: samples and
//! reports in any order, then one tick per step, and a typed [`NoPlan`] when a tick has
//! nothing to send.
//!
//! `mpc` and `hinf` are fed full state packets, so their "outputs" are the plant states.
//! `mpc`'s QP is bounded by its iteration cap (`max-iterations`): the sans-IO node reads no
//! clock, so a wall-clock budget is the caller's to add
//! ([`crate::ControllerNode::handle_tick_with_deadline`]).

pub use ncs_control::law::LawTickInfo as StrategyInfo;
pub use ncs_control::law::{ControlLaw, LawCounters as StrategyCounters, NoPlan};
pub use ncs_control::pid::PidCounters;

use ncs_control::gpc_local::GpcLocal;
use ncs_control::gpc_ncs::{ControllerConfigError, GpcNcs};
use ncs_control::hinf::feedback::HinfFeedback;
use ncs_control::mpc::{Mpc, MpcFeedback, OutputMpc};
use ncs_control::pid::{PidLaw, PidLawError};
use ncs_protocol::time::TimeDelta;
use ncs_supervisor::law::ServoLaw;
use ncs_supervisor::supervision::ControlMode;

use ncs_control::gpc::per_channel;
use ncs_control::gpc_ncs::ReferenceList;
use ncs_control::hinf::feedback::FeedbackError;
use ncs_protocol::messages::limits::{MAX_INPUTS_PER_STEP, MAX_OUTPUTS, MAX_STEPS};

use crate::config::{ConfigError, ControllerConfig, StrategyKind};
use ncs_protocol::duration_text::format_duration;

/// A switch of the schedule, its law built before the run.
#[derive(Debug)]
pub(crate) struct ScheduledSwitch {
    /// The first tick the law runs.
    pub(crate) tick: u64,
    /// Its strategy.
    pub(crate) strategy: StrategyKind,
    /// The law.
    pub(crate) law: Box<dyn ControlLaw>,
}

/// Everything a run needs from `[controller]`, built and checked.
#[derive(Debug)]
pub(crate) struct RunLaws {
    /// The law the run starts with.
    pub(crate) first: Box<dyn ControlLaw>,
    /// The node's input limits.
    pub(crate) limits: Vec<f64>,
    /// The hand-over rate limit per input (empty: none).
    pub(crate) rates: Vec<f64>,
    /// The switches, in tick order.
    pub(crate) switches: Vec<ScheduledSwitch>,
}

/// The GPC cores build the reference from `controller.reference` (copied into their config):
/// report its problems under that name, not under `controller.gpc`.
fn gpc_error(error: ControllerConfigError) -> ConfigError {
    match error {
        ControllerConfigError::Reference(e) => ConfigError::Reference(e),
        other => ConfigError::Gpc(other),
    }
}

/// Builds law `kind` from its section of `config` for a run with period `period` (positive).
pub(crate) fn build_law(
    config: &ControllerConfig,
    kind: StrategyKind,
    period: TimeDelta,
) -> Result<Box<dyn ControlLaw>, ConfigError> {
    let mut gpc = config.gpc.clone();
    gpc.reference = config.reference.clone();
    Ok(match kind {
        StrategyKind::GpcNcs => Box::new(GpcNcs::new(&gpc, period).map_err(gpc_error)?),
        StrategyKind::GpcLocal => Box::new(GpcLocal::new(&gpc, period).map_err(gpc_error)?),
        StrategyKind::Pid => {
            let channels = config.pid.per_channel()?;
            if channels.is_empty() {
                return Err(ConfigError::TooManyChannels {
                    field: "pid.channels",
                    got: 0,
                    max: ncs_protocol::messages::limits::MAX_INPUTS_PER_STEP,
                });
            }
            let references = config.reference.build(channels.len(), period)?;
            Box::new(
                PidLaw::new(channels, references, period.as_secs_f64()).map_err(|e| match e {
                    PidLawError::Channel { channel, source } => {
                        ConfigError::Pid { channel, source }
                    }
                    PidLawError::Channels {
                        channels,
                        references,
                    } => ConfigError::Channels {
                        field: "reference",
                        got: references,
                        want: channels,
                    },
                    other => ConfigError::PidLaw(other),
                })?,
            )
        }
        StrategyKind::Mpc if config.mpc.feedback == MpcFeedback::Output => {
            // The outputs only: the CARIMA model and scaling gpc-ncs uses.
            let model = gpc
                .model
                .build()
                .map_err(|e| ConfigError::Gpc(ControllerConfigError::Model(e)))?;
            let references = config.reference.build(model.outputs(), period)?;
            Box::new(
                OutputMpc::new(&config.mpc, &gpc, model, references, period)
                    .map_err(ConfigError::Mpc)?,
            )
        }
        StrategyKind::Mpc => Box::new(Mpc::new(&config.mpc, period).map_err(ConfigError::Mpc)?),
        StrategyKind::Hinf => Box::new(hinf_core(config, period)?),
        StrategyKind::Servo => {
            let references = config.reference.build(config.servo.channels, period)?;
            let mode = config.servo_control_mode()?;
            Box::new(
                ServoLaw::with_mode(&config.servo, references, period, mode)
                    .map_err(ConfigError::Servo)?,
            )
        }
    })
}

/// The `hinf` law: gains checked against the run's period and the models, the reference model
/// driven by `controller.reference` (one per reference-model input), and a warning when the
/// configured network exceeds the certificate's `tau2`.
fn hinf_core(config: &ControllerConfig, period: TimeDelta) -> Result<HinfFeedback, ConfigError> {
    let hinf = &config.hinf;
    let period_ms = period.as_nanos() as f64 * 1e-6;
    let model = hinf.feedback_model(period_ms)?;
    let references = config.reference.build(model.reference_inputs(), period)?;
    let core = HinfFeedback::new(
        &model,
        references,
        period.as_secs_f64(),
        hinf.sequence_length,
    )
    .map_err(ConfigError::Hinf)?;
    if let Some(warning) = hinf.network_warning(period_ms) {
        tracing::warn!(%warning, "hinf gain not certified for this network");
    }
    Ok(core)
}

impl ControllerConfig {
    /// The servo's supervision from `control-mode` (0 when left out); an error for 4 (the
    /// GPC is not a servo mode) and for anything above.
    pub fn servo_control_mode(&self) -> Result<ControlMode, ConfigError> {
        match self.control_mode {
            None => Ok(ControlMode::Pid),
            Some(mode) => ControlMode::from_code(mode).ok_or(ConfigError::ControlMode {
                mode,
                expected: "0 to 3 with strategy = \"servo\"".to_owned(),
            }),
        }
    }

    /// `control-mode` against `strategy`: 0 to 3 need `servo`, 4 needs `gpc-ncs`.
    fn check_control_mode(&self) -> Result<(), ConfigError> {
        let Some(mode) = self.control_mode else {
            return Ok(());
        };
        let fits = match mode {
            0..=3 => self.strategy == StrategyKind::Servo,
            4 => self.strategy == StrategyKind::GpcNcs,
            _ => false,
        };
        if fits {
            return Ok(());
        }
        Err(ConfigError::ControlMode {
            mode,
            expected: format!(
                "0 to 3 with strategy = \"servo\" or 4 with strategy = \"gpc-ncs\" (strategy = \"{}\")",
                self.strategy
            ),
        })
    }

    /// Checks everything and builds the run's laws with the node's limits.
    pub(crate) fn build(&self, period: TimeDelta) -> Result<RunLaws, ConfigError> {
        if period <= TimeDelta::ZERO {
            return Err(ConfigError::Period(period));
        }
        self.check_control_mode()?;
        if self.tick_offset() >= period {
            return Err(ConfigError::TickOffset {
                offset_us: self.tick_offset_us,
                period,
            });
        }
        if self.gpc.reference != ReferenceList::default() {
            return Err(ConfigError::ReferenceInGpcSection);
        }
        let (first, limits) = self.build_kind(self.strategy, period)?;
        let (p, m) = (first.outputs(), first.inputs());
        let mut switches = Vec::with_capacity(self.switch.len());
        let (mut running, mut after, mut after_tick) = (self.strategy, TimeDelta::ZERO, 0);
        for (index, entry) in self.switch.iter().enumerate() {
            let tick = entry.tick(period);
            if entry.at <= after || tick <= after_tick {
                return Err(ConfigError::SwitchOrder {
                    index,
                    at: format_duration(entry.at),
                    after: if index == 0 {
                        "the start (0s)".to_owned()
                    } else {
                        format!(
                            "the switch before it ({}) by at least one period ({})",
                            format_duration(after),
                            format_duration(period)
                        )
                    },
                });
            }
            if entry.strategy == running {
                return Err(ConfigError::SwitchToSameStrategy {
                    index,
                    strategy: entry.strategy,
                });
            }
            let (law, _) = self.build_kind(entry.strategy, period).map_err(|source| {
                ConfigError::SwitchLaw {
                    index,
                    strategy: entry.strategy,
                    source: Box::new(source),
                }
            })?;
            if (law.outputs(), law.inputs()) != (p, m) {
                return Err(ConfigError::SwitchShape {
                    index,
                    strategy: entry.strategy,
                    p: law.outputs(),
                    m: law.inputs(),
                    first: self.strategy,
                    want_p: p,
                    want_m: m,
                });
            }
            switches.push(ScheduledSwitch {
                tick,
                strategy: entry.strategy,
                law,
            });
            (running, after, after_tick) = (entry.strategy, entry.at, tick);
        }
        let rates = self.switch_rate_limits(m)?;
        Ok(RunLaws {
            first,
            limits,
            rates,
            switches,
        })
    }

    /// Builds law `kind` with the checks that concern it, and the node's input limits.
    pub(crate) fn build_kind(
        &self,
        kind: StrategyKind,
        period: TimeDelta,
    ) -> Result<(Box<dyn ControlLaw>, Vec<f64>), ConfigError> {
        if kind == StrategyKind::GpcNcs && self.gpc.gpc.hu_max + 1 > MAX_STEPS {
            return Err(ConfigError::PlanTooLong {
                hu_max: self.gpc.gpc.hu_max,
                max: MAX_STEPS,
            });
        }
        if kind == StrategyKind::Mpc && self.mpc.horizon > MAX_STEPS {
            return Err(ConfigError::MpcHorizonTooLong {
                horizon: self.mpc.horizon,
                max: MAX_STEPS,
            });
        }
        if kind == StrategyKind::Hinf && self.hinf.sequence_length > MAX_STEPS {
            return Err(ConfigError::Hinf(FeedbackError::SequenceLength(
                self.hinf.sequence_length,
            )));
        }
        let law = build_law(self, kind, period)?;
        let (p, m) = (law.outputs(), law.inputs());
        if p == 0 || p > MAX_OUTPUTS {
            return Err(ConfigError::TooManyChannels {
                field: "outputs",
                got: p,
                max: MAX_OUTPUTS,
            });
        }
        if m == 0 || m > MAX_INPUTS_PER_STEP {
            return Err(ConfigError::TooManyChannels {
                field: "inputs",
                got: m,
                max: MAX_INPUTS_PER_STEP,
            });
        }
        let limits = self.input_limits(m)?;
        if kind == StrategyKind::Mpc {
            self.check_mpc_limits(m, &limits)?;
        }
        if matches!(kind, StrategyKind::GpcNcs | StrategyKind::GpcLocal) {
            let channels = |values: &[f64], field| {
                per_channel(values, m).ok_or(ConfigError::Channels {
                    field,
                    got: values.len(),
                    want: m,
                })
            };
            let u_limit = channels(&self.gpc.gpc.u_limit, "gpc.gpc.u-limit")?;
            let scale = channels(&self.gpc.scaling.input, "gpc.scaling.input")?;
            for (index, node_limit) in limits.iter().enumerate() {
                let gpc_limit = u_limit[index] * scale[index].abs();
                if gpc_limit > *node_limit * (1.0 + 1e-12) {
                    return Err(ConfigError::GpcLimitAboveInputLimit {
                        index,
                        gpc_limit,
                        node_limit: *node_limit,
                    });
                }
            }
        }
        Ok((law, limits))
    }

    /// The MPC's hard input bounds, in physical units, must lie within the node's limits: the
    /// node would otherwise cut a plan the QP believes feasible.
    fn check_mpc_limits(&self, m: usize, limits: &[f64]) -> Result<(), ConfigError> {
        let channels = |values: &[f64], field| {
            per_channel(values, m).ok_or(ConfigError::Channels {
                field,
                got: values.len(),
                want: m,
            })
        };
        let u_min = channels(&self.mpc.u_min, "mpc.u-min")?;
        let u_max = channels(&self.mpc.u_max, "mpc.u-max")?;
        let scale = match self.mpc.feedback {
            MpcFeedback::State => channels(&self.mpc.input_scale, "mpc.input-scale")?,
            MpcFeedback::Output => channels(&self.gpc.scaling.input, "gpc.scaling.input")?,
        };
        for (index, node_limit) in limits.iter().enumerate() {
            let mpc_limit = u_min[index].abs().max(u_max[index].abs()) * scale[index].abs();
            if mpc_limit > *node_limit * (1.0 + 1e-12) {
                return Err(ConfigError::MpcLimitAboveInputLimit {
                    index,
                    mpc_limit,
                    node_limit: *node_limit,
                });
            }
        }
        Ok(())
    }
}
