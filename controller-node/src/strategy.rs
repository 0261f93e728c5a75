//! The strategies behind one interface: what the node needs from a controller core.
//!
//! The four cores of ncs-control differ in what they use (`gpc-ncs` and `mpc` use the actuator's
//! reports and estimate missing data) and in what they send (`gpc-ncs` the whole sequence
//! `u(k..k+Hu)`, `mpc` its whole plan `u(k..k+H-1)`, the baselines only `u(k)`), but the node
//! drives them the same way: samples and reports in any order, then one tick per step.
//!
//! `hinf` (the paper's controller (3), [`ncs_control::hinf::feedback`]) is fed full state
//! packets too and sends `u` alone, held by the actuator (`sequence-length = 1`), or a short
//! plan of the law on the nominal prediction.
//!
//! `mpc` is fed full state packets (all four states of the thesis's X axis, `C = I`), so its
//! "outputs" are the states. Its QP is bounded by the core's iteration cap (`max-iterations`):
//! the sans-IO node reads no clock, so a wall-clock budget is the caller's to add
//! ([`Strategy::tick_with_deadline`]). `Strategy::tick` copies the plan into a
//! buffer allocated once, so the node can borrow it while it inspects the core's counters.

use ncs_control::gpc_local::{GpcLocal, GpcLocalCounters};
use ncs_control::gpc_ncs::{ControllerConfigError, GpcNcs, GpcNcsCounters, SampleError};
use ncs_control::hinf::HinfCounters;
use ncs_control::hinf::feedback::{HinfFeedback, TickError};
use ncs_control::horizon::HorizonRule;
use ncs_control::mpc::{Mpc, MpcCounters};
use ncs_control::pid::Pid;
use ncs_control::reference::Reference;
use ncs_protocol::time::TimeDelta;
use serde::Serialize;

use crate::config::{ConfigError, ControllerConfig, StrategyKind};

/// Why a tick produced no plan (nothing is sent; the actuator keeps executing its buffer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum NoPlan {
    /// The tick index did not increase.
    #[error("tick index did not increase")]
    NotMonotonic,
    /// More samples missing than the estimator may fill (`gpc-ncs`).
    #[error("sensor link failed: too many samples missing")]
    SensorLinkFailed,
    /// The GPC could not compute the moves.
    #[error("the solver failed")]
    SolverFailed,
    /// A value would have been NaN or infinite.
    #[error("non-finite result")]
    NonFinite,
    /// No measurement has arrived yet (`pid`).
    #[error("no measurement yet")]
    NoMeasurement,
}

/// The core's own counters, by strategy (serde snapshot for the stats file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StrategyCounters {
    /// `gpc-ncs`.
    GpcNcs(GpcNcsCounters),
    /// `gpc-local`.
    GpcLocal(GpcLocalCounters),
    /// `pid`.
    Pid(PidCounters),
    /// `mpc`.
    Mpc(MpcCounters),
    /// `hinf`.
    Hinf(HinfCounters),
}

/// Counters of the PID strategy.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct PidCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Inputs produced.
    pub plans: u64,
    /// Samples accepted.
    pub samples: u64,
    /// Samples dropped.
    pub samples_dropped: u64,
}

/// What the last tick decided, where the strategy has it (for the trace).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StrategyInfo {
    /// Control horizon.
    pub hu: Option<usize>,
    /// Maximum prediction horizon.
    pub h2: Option<usize>,
    /// The output weight in use (scheduled for `gpc-ncs` when the schedule is on).
    pub weight: Option<f64>,
}

/// One remote PID per channel, on the newest measurement.
#[derive(Debug)]
struct PidChannels {
    pids: Vec<Pid>,
    references: Vec<Reference>,
    newest_k: Option<u64>,
    newest: Vec<f64>,
    last_tick: Option<u64>,
    counters: PidCounters,
}

impl PidChannels {
    fn on_sensor(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        let result = self.accept(k, outputs);
        match result {
            Ok(()) => self.counters.samples += 1,
            Err(_) => self.counters.samples_dropped += 1,
        }
        result
    }

    fn accept(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        let p = self.pids.len();
        if outputs.len() != p {
            return Err(SampleError::Width {
                got: outputs.len(),
                want: p,
            });
        }
        if outputs.iter().any(|v| !v.is_finite()) {
            return Err(SampleError::NonFinite);
        }
        if self
            .last_tick
            .is_some_and(|last| k > last.saturating_add(1))
        {
            return Err(SampleError::Future(k));
        }
        match self.newest_k {
            Some(newest) if k == newest => Err(SampleError::Duplicate(k)),
            // A remote PID only ever uses the newest measurement.
            Some(newest) if k < newest => Err(SampleError::Stale(k)),
            _ => {
                self.newest_k = Some(k);
                self.newest.copy_from_slice(outputs);
                Ok(())
            }
        }
    }

    fn tick(&mut self, k: u64, out: &mut Vec<f64>) -> Result<(), NoPlan> {
        if self.last_tick.is_some_and(|last| k <= last) {
            return Err(NoPlan::NotMonotonic);
        }
        self.last_tick = Some(k);
        self.counters.ticks += 1;
        if self.newest_k.is_none() {
            return Err(NoPlan::NoMeasurement);
        }
        let k_i = i64::try_from(k).unwrap_or(i64::MAX);
        out.clear();
        for (i, pid) in self.pids.iter_mut().enumerate() {
            out.push(pid.update(self.references[i].value(k_i), self.newest[i]));
        }
        if out.iter().any(|v| !v.is_finite()) {
            return Err(NoPlan::NonFinite);
        }
        self.counters.plans += 1;
        Ok(())
    }
}

/// The GPC cores build the reference from `controller.reference` (copied into their config):
/// report its problems under that name, not under `controller.gpc`.
fn gpc_error(error: ControllerConfigError) -> ConfigError {
    match error {
        ControllerConfigError::Reference(e) => ConfigError::Reference(e),
        other => ConfigError::Gpc(other),
    }
}

#[derive(Debug)]
enum Core {
    GpcNcs(Box<GpcNcs>),
    GpcLocal {
        core: Box<GpcLocal>,
        info: StrategyInfo,
    },
    Pid(PidChannels),
    Mpc(Box<Mpc>),
    Hinf(Box<HinfFeedback>),
}

/// A controller core and the buffer its plans are copied into.
#[derive(Debug)]
pub(crate) struct Strategy {
    core: Core,
    p: usize,
    m: usize,
    plan: Vec<f64>,
}

impl Strategy {
    /// The strategy's own reference for each recorded output at step `k` (NaN: not
    /// tracked), or `false` when the configured reference is what it tracks. Only `hinf`
    /// tracks something else: its reference model's output `y_r`.
    pub(crate) fn tracked_reference(&mut self, k: u64, out: &mut [f64]) -> bool {
        match &mut self.core {
            Core::Hinf(c) => {
                c.tracked_reference(k, out);
                true
            }
            _ => false,
        }
    }

    /// Builds the configured strategy for a run with period `period` (positive).
    pub(crate) fn new(config: &ControllerConfig, period: TimeDelta) -> Result<Self, ConfigError> {
        let mut gpc = config.gpc.clone();
        gpc.reference = config.reference.clone();
        let (core, p, m, max_plan) = match config.strategy {
            StrategyKind::GpcNcs => {
                let core = GpcNcs::new(&gpc, period.as_nanos()).map_err(gpc_error)?;
                let (p, m) = (core.outputs(), core.inputs());
                (Core::GpcNcs(Box::new(core)), p, m, (gpc.gpc.hu_max + 1) * m)
            }
            StrategyKind::GpcLocal => {
                let core = GpcLocal::new(&gpc).map_err(gpc_error)?;
                let model = gpc.model.build().map_err(|e| gpc_error(e.into()))?;
                let (p, m) = (model.outputs(), model.inputs());
                let g = &gpc.gpc;
                let h = HorizonRule {
                    alpha: g.alpha,
                    beta: g.beta,
                    h1: g.h1,
                    hu_max: g.alpha + g.beta,
                }
                .horizons(0);
                let info = StrategyInfo {
                    hu: Some(h.hu),
                    h2: Some(h.h2),
                    weight: g.q.first().copied(),
                };
                (
                    Core::GpcLocal {
                        core: Box::new(core),
                        info,
                    },
                    p,
                    m,
                    m,
                )
            }
            StrategyKind::Pid => {
                let channels = config.pid.per_channel()?;
                if channels.is_empty() {
                    return Err(ConfigError::TooManyChannels {
                        field: "pid.channels",
                        got: 0,
                        max: ncs_protocol::messages::limits::MAX_INPUTS_PER_STEP,
                    });
                }
                let n = channels.len();
                let pids = channels
                    .into_iter()
                    .enumerate()
                    .map(|(channel, c)| {
                        Pid::new(c, period.as_secs_f64())
                            .map_err(|source| ConfigError::Pid { channel, source })
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                let references = config.reference.build(n)?;
                let core = PidChannels {
                    pids,
                    references,
                    newest_k: None,
                    newest: vec![0.0; n],
                    last_tick: None,
                    counters: PidCounters::default(),
                };
                (Core::Pid(core), n, n, n)
            }
            StrategyKind::Mpc => {
                let core = Mpc::new(&config.mpc, period.as_nanos()).map_err(ConfigError::Mpc)?;
                let (p, m) = (core.states(), core.inputs());
                let plan = core.horizon() * m;
                (Core::Mpc(Box::new(core)), p, m, plan)
            }
            StrategyKind::Hinf => {
                let core = hinf_core(config, period)?;
                let (p, m) = (core.states(), core.inputs());
                let plan = core.sequence_length() * m;
                (Core::Hinf(Box::new(core)), p, m, plan)
            }
        };
        Ok(Strategy {
            core,
            p,
            m,
            plan: Vec::with_capacity(max_plan),
        })
    }

    /// Outputs used (`p`): for `hinf` and `mpc` the plant states a sample carries.
    pub(crate) fn outputs(&self) -> usize {
        self.p
    }

    /// Inputs driven (`m`).
    pub(crate) fn inputs(&self) -> usize {
        self.m
    }

    /// A measurement `y(k)` in physical units.
    pub(crate) fn on_sensor(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        match &mut self.core {
            Core::GpcNcs(c) => c.on_sensor(k, outputs),
            Core::GpcLocal { core, .. } => core.on_sensor(k, outputs),
            Core::Pid(c) => c.on_sensor(k, outputs),
            Core::Mpc(c) => c.on_sensor(k, outputs),
            Core::Hinf(c) => c.on_sample(k, outputs),
        }
    }

    /// The actuator applied `applied` at `step`; `tau_ca_ns` is its newest measured delay.
    /// `gpc-ncs` and `mpc` use reports (the baselines keep their computed inputs as history, as
    /// the thesis's naive controller does); for them the report is accepted and unused.
    pub(crate) fn on_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca_ns: Option<i64>,
    ) -> Result<(), SampleError> {
        match &mut self.core {
            Core::GpcNcs(c) => c.on_actuator_report(step, applied, tau_ca_ns),
            Core::Mpc(c) => c.on_actuator_report(step, applied, tau_ca_ns),
            // `hinf` is memoryless: the paper's law needs no input history.
            Core::GpcLocal { .. } | Core::Pid(_) | Core::Hinf(_) => {
                if applied.len() != self.m {
                    return Err(SampleError::Width {
                        got: applied.len(),
                        want: self.m,
                    });
                }
                Ok(())
            }
        }
    }

    /// Runs tick `k`; on success the plan is in [`Strategy::plan`]. `mpc` is bounded by its
    /// iteration cap only.
    pub(crate) fn tick(&mut self, k: u64) -> Result<(), NoPlan> {
        self.tick_with_deadline(k, || false)
    }

    /// Runs tick `k` with a budget for `mpc`'s QP: `deadline` is polled once per QP iteration
    /// and, once it returns `true`, the best feasible plan so far is sent (counted in
    /// `budget-exhausted`). The caller builds it from its own clock reading (e.g. half the
    /// period after the tick began); the other strategies never call it.
    pub(crate) fn tick_with_deadline(
        &mut self,
        k: u64,
        deadline: impl FnMut() -> bool,
    ) -> Result<(), NoPlan> {
        match &mut self.core {
            Core::Mpc(c) => {
                let before = c.counters();
                match c.tick_with_deadline(k, deadline) {
                    Some(plan) => {
                        self.plan.clear();
                        self.plan.extend_from_slice(plan.inputs);
                    }
                    None => return Err(mpc_no_plan(before, c.counters())),
                }
            }
            Core::GpcNcs(c) => {
                let before = c.counters();
                match c.tick(k) {
                    Some(plan) => {
                        self.plan.clear();
                        self.plan.extend_from_slice(plan.inputs);
                    }
                    None => {
                        let after = c.counters();
                        return Err(if after.non_monotonic_ticks > before.non_monotonic_ticks {
                            NoPlan::NotMonotonic
                        } else if after.sensor_link_failed > before.sensor_link_failed {
                            NoPlan::SensorLinkFailed
                        } else if after.solver_failed > before.solver_failed {
                            NoPlan::SolverFailed
                        } else {
                            NoPlan::NonFinite
                        });
                    }
                }
            }
            Core::GpcLocal { core, .. } => {
                let before = core.counters();
                match core.tick(k) {
                    Some(plan) => {
                        self.plan.clear();
                        self.plan.extend_from_slice(plan.inputs);
                    }
                    None => {
                        return Err(if core.counters().failed > before.failed {
                            NoPlan::NonFinite
                        } else {
                            NoPlan::NotMonotonic
                        });
                    }
                }
            }
            Core::Pid(c) => c.tick(k, &mut self.plan)?,
            Core::Hinf(c) => match c.tick(k) {
                Ok(plan) => {
                    self.plan.clear();
                    self.plan.extend_from_slice(plan);
                }
                Err(TickError::NotMonotonic) => return Err(NoPlan::NotMonotonic),
                Err(TickError::SampleTooOld) => return Err(NoPlan::SensorLinkFailed),
                Err(_) => return Err(NoPlan::NonFinite),
            },
        }
        Ok(())
    }

    /// The last plan `u(k), u(k+1), ...` (flat, `m` per step, physical units).
    pub(crate) fn plan(&self) -> &[f64] {
        &self.plan
    }

    /// Sending resumes after `Hold` or `EmergencyStop`: a PID's integrator wound up against
    /// the held input meanwhile, so it restarts from zero. The GPC cores keep no such state
    /// (their input history is what the actuator reported).
    pub(crate) fn on_resume(&mut self) {
        if let Core::Pid(c) = &mut self.core {
            c.pids.iter_mut().for_each(Pid::reset);
        }
    }

    /// What the last tick decided.
    pub(crate) fn info(&self) -> StrategyInfo {
        match &self.core {
            Core::GpcNcs(c) => {
                let i = c.last_tick_info();
                StrategyInfo {
                    hu: Some(i.hu),
                    h2: Some(i.h2),
                    weight: Some(i.weight),
                }
            }
            Core::GpcLocal { info, .. } => *info,
            // A fixed horizon: the whole plan of H steps, every tick.
            Core::Mpc(c) => StrategyInfo {
                hu: Some(c.horizon()),
                h2: Some(c.horizon()),
                weight: None,
            },
            Core::Pid(_) => StrategyInfo::default(),
            // The plan is u(k..k+N-1): a control horizon of N - 1, as for gpc-ncs.
            Core::Hinf(c) => StrategyInfo {
                hu: Some(c.sequence_length() - 1),
                h2: None,
                weight: None,
            },
        }
    }

    /// The output history at `k` (measured or estimated) where the strategy keeps one
    /// (`gpc-ncs`; for `mpc` the observer's state estimate of its last tick, which the node asks
    /// for right after tick `k`); `false` otherwise.
    pub(crate) fn estimated_output(&self, k: u64, out: &mut [f64]) -> bool {
        match &self.core {
            Core::GpcNcs(c) => match i64::try_from(k) {
                Ok(k) => {
                    c.output_history(k, out);
                    true
                }
                Err(_) => false,
            },
            Core::Mpc(c)
                if c.counters().plans > 0 && u64::try_from(c.last_tick_info().k) == Ok(k) =>
            {
                c.state_estimate(out);
                true
            }
            _ => false,
        }
    }

    /// The core's counters.
    pub(crate) fn counters(&self) -> StrategyCounters {
        match &self.core {
            Core::GpcNcs(c) => StrategyCounters::GpcNcs(c.counters()),
            Core::GpcLocal { core, .. } => StrategyCounters::GpcLocal(core.counters()),
            Core::Pid(c) => StrategyCounters::Pid(c.counters),
            Core::Mpc(c) => StrategyCounters::Mpc(c.counters()),
            Core::Hinf(c) => StrategyCounters::Hinf(c.counters()),
        }
    }
}

/// The `hinf` law: gains checked against the run's period and the models, the reference model
/// driven by `controller.reference` (one per reference-model input), and a warning when the
/// configured network exceeds the certificate's `tau2`.
fn hinf_core(config: &ControllerConfig, period: TimeDelta) -> Result<HinfFeedback, ConfigError> {
    let hinf = &config.hinf;
    let period_ms = period.as_nanos() as f64 * 1e-6;
    let model = hinf.feedback_model(period_ms)?;
    let references = config.reference.build(model.reference_inputs())?;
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

/// Why an `mpc` tick gave no plan, from the counter it moved (as for `gpc-ncs`). No state yet
/// is `NoMeasurement`; a state older than `tau-max` is `SensorLinkFailed`.
fn mpc_no_plan(before: MpcCounters, after: MpcCounters) -> NoPlan {
    if after.non_monotonic_ticks > before.non_monotonic_ticks {
        NoPlan::NotMonotonic
    } else if after.sensor_link_failed > before.sensor_link_failed {
        if after.samples == 0 {
            NoPlan::NoMeasurement
        } else {
            NoPlan::SensorLinkFailed
        }
    } else if after.solver_failed > before.solver_failed {
        NoPlan::SolverFailed
    } else {
        NoPlan::NonFinite
    }
}
