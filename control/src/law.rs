//! One interface for every control law the controller node runs: `gpc-ncs`, `gpc-local`,
//! `pid`, `mpc` and `hinf`.
//!
//! Why a trait: the node (and the supervisor and web tools above it) must drive, observe, tune
//! and exchange laws without knowing which one runs. Each law is a sans-IO core; the trait
//! fixes the one vocabulary they share:
//!
//! - **In:** [`ControlLaw::handle_sample`] (`y(k)`, physical units) and
//!   [`ControlLaw::handle_actuator_report`] (what the actuator applied at a step and its newest
//!   measured `τ_ca`), in any order. A refusal is a [`SampleError`]; it changes no state.
//! - **Out:** [`ControlLaw::tick`]`(k)` returns the plan `u(k), u(k+1), …` or a typed
//!   [`NoPlan`] saying why nothing should be sent. The reason comes from the law itself, not
//!   from comparing its counters before and after.
//! - **Tuning:** [`ControlLaw::parameters`] lists what may change at run time (gains, weights,
//!   horizons) with its current value and valid range; [`ControlLaw::set_parameter`] checks a
//!   new value and applies it from the next tick, or says which name, value and range were
//!   wrong ([`ParameterError`]).
//! - **Hand-over:** [`ControlLaw::hand_over`] exports what a successor can use (the applied
//!   input history, the measured or estimated outputs, `τ_ca`, the last tick), and
//!   [`ControlLaw::take_over`] imports it, so a law switched in mid-run starts from the loop's
//!   actual state instead of from rest: the GPC's free response and the MPC's observer
//!   continue from the real input and output history, and the PID's integrator is set so
//!   that its first output equals the input being applied (bumpless transfer).
//!
//! ```
//! use ncs_control::law::{ControlLaw, NoPlan};
//! use ncs_control::pid::{AntiWindup, PidConfig, PidLaw};
//! use ncs_control::reference::Reference;
//!
//! let config = PidConfig {
//!     kp: 2.0,
//!     ki: 0.0,
//!     kd: 0.0,
//!     derivative_filter: 0.01,
//!     u_min: -10.0,
//!     u_max: 10.0,
//!     anti_windup: AntiWindup::Clamping,
//! };
//! let mut law = PidLaw::new(vec![config], vec![Reference::Constant(1.0)], 0.01).unwrap();
//! assert_eq!(law.tick(0).unwrap_err(), NoPlan::NoMeasurement);
//! law.handle_sample(1, &[0.25]).unwrap();
//! assert_eq!(law.tick(1).unwrap().inputs, &[1.5]); // 2 x (1 - 0.25)
//! law.set_parameter("kp", 4.0).unwrap();
//! let e = law.set_parameter("kp", -1.0).unwrap_err().to_string();
//! assert!(e.contains("kp") && e.contains("-1"), "{e}");
//! ```

use ncs_protocol::time::TimeDelta;
use std::fmt;

use serde::Serialize;

use crate::counters::{GpcLocalCounters, GpcNcsCounters, HinfCounters, MpcCounters, PidCounters};
pub use crate::history::{HandOver, HistoryEntry, SampleError, SentPlan};
use ncs_protocol::PlanView;

/// Why a tick produced no plan (nothing is sent; the actuator keeps executing its buffer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum NoPlan {
    /// The tick index did not increase.
    #[error("tick index did not increase")]
    NotMonotonic,
    /// More samples missing than the estimator may fill, or the newest sample is too old to
    /// predict from.
    #[error("sensor link failed: too many samples missing")]
    SensorLinkFailed,
    /// The solver could not compute the plan.
    #[error("the solver failed")]
    SolverFailed,
    /// A value would have been NaN or infinite.
    #[error("non-finite result")]
    NonFinite,
    /// No measurement has arrived yet.
    #[error("no measurement yet")]
    NoMeasurement,
}

impl NoPlan {
    /// The keyword for traces and logs.
    pub fn name(self) -> &'static str {
        match self {
            NoPlan::NotMonotonic => "not-monotonic",
            NoPlan::SensorLinkFailed => "sensor-link-failed",
            NoPlan::SolverFailed => "solver-failed",
            NoPlan::NonFinite => "non-finite",
            NoPlan::NoMeasurement => "no-measurement",
        }
    }
}

/// A parameter a law lets change at run time.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct ParameterInfo {
    /// The name [`ControlLaw::parameter`] and [`ControlLaw::set_parameter`] take, e.g. `kp`,
    /// `q[1]`, `k1[0,1]`.
    pub name: String,
    /// What it is, in a few words.
    pub description: &'static str,
    /// Its current value.
    pub value: f64,
    /// The smallest value accepted.
    pub min: f64,
    /// The largest value accepted.
    pub max: f64,
    /// Whether only whole numbers are accepted (horizons, iteration caps).
    pub integer: bool,
}

impl ParameterInfo {
    /// Checks `value` against the range; the error names the parameter.
    pub fn check(&self, value: f64) -> Result<(), ParameterError> {
        if !(value.is_finite() && value >= self.min && value <= self.max) {
            return Err(ParameterError::OutOfRange {
                name: self.name.clone(),
                value,
                min: self.min,
                max: self.max,
            });
        }
        if self.integer && value.fract() != 0.0 {
            return Err(ParameterError::NotInteger {
                name: self.name.clone(),
                value,
            });
        }
        Ok(())
    }
}

/// Why a parameter could not be read or changed. Every message names the parameter, the value
/// given and what is expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ParameterError {
    /// The law has no parameter of that name.
    #[error("{law} has no parameter {name:?}; it has: {known}")]
    Unknown {
        /// The law.
        law: &'static str,
        /// The name asked for.
        name: String,
        /// The names it has, comma-separated.
        known: String,
    },
    /// The value is outside the parameter's range (or not finite).
    #[error("{name} = {value}: expected a finite value from {min} to {max}")]
    OutOfRange {
        /// The parameter.
        name: String,
        /// The value given.
        value: f64,
        /// Smallest accepted.
        min: f64,
        /// Largest accepted.
        max: f64,
    },
    /// The parameter takes whole numbers only.
    #[error("{name} = {value}: expected a whole number")]
    NotInteger {
        /// The parameter.
        name: String,
        /// The value given.
        value: f64,
    },
    /// The value is in range but the law cannot use it (e.g. the gain it implies is singular);
    /// the old value stays.
    #[error("{name} = {value}: {reason}")]
    Rejected {
        /// The parameter.
        name: String,
        /// The value given.
        value: f64,
        /// Why.
        reason: String,
    },
}

/// Looks `name` up in `parameters` and checks `value` against it: what every
/// [`ControlLaw::set_parameter`] does first.
pub fn checked<'a>(
    law: &'static str,
    parameters: &'a [ParameterInfo],
    name: &str,
    value: f64,
) -> Result<&'a ParameterInfo, ParameterError> {
    let info = find(law, parameters, name)?;
    info.check(value)?;
    Ok(info)
}

/// Looks `name` up in `parameters`.
pub fn find<'a>(
    law: &'static str,
    parameters: &'a [ParameterInfo],
    name: &str,
) -> Result<&'a ParameterInfo, ParameterError> {
    parameters
        .iter()
        .find(|p| p.name == name)
        .ok_or_else(|| ParameterError::Unknown {
            law,
            name: name.to_owned(),
            known: parameters
                .iter()
                .map(|p| p.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        })
}

/// `name[i]` for per-channel parameters, `name` alone when there is one channel.
pub(crate) fn indexed(name: &str, i: usize, n: usize) -> String {
    if n == 1 {
        name.to_owned()
    } else {
        format!("{name}[{i}]")
    }
}

/// The core's own counters, by law (serde snapshot for the stats file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LawCounters {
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

/// What the last tick decided, where the law has it (for the trace).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawTickInfo {
    /// Control horizon.
    pub hu: Option<usize>,
    /// Maximum prediction horizon.
    pub h2: Option<usize>,
    /// The output weight in use.
    pub weight: Option<f64>,
}

/// What a supervised law (the servo of thesis Ch. 7) holds after its last tick, per channel,
/// for the trace: sized by the node once, overwritten by
/// [`ControlLaw::supervision_tick`] every tick.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SupervisionTick {
    /// The reference model's output `y_m(k)` per channel.
    pub model: Vec<f64>,
    /// The supervisory mode in force per channel: 0 ALL-OFF, 1 MRFC, 2 MRAFC.
    pub mode: Vec<f64>,
    /// The gains in force per channel, in the order `K_P`, `K_I`, `K_D` of each.
    pub gains: Vec<[f64; 3]>,
    /// Gain changes and mode switches the safety layer refused so far (all channels).
    pub refused: u64,
    /// Fallbacks to the baseline so far (all channels).
    pub fallbacks: u64,
    /// Whether a channel's fallback is latched now.
    pub latched: bool,
}

impl SupervisionTick {
    /// Sized for `channels`, every value 0.
    pub fn new(channels: usize) -> Self {
        SupervisionTick {
            model: vec![0.0; channels],
            mode: vec![0.0; channels],
            gains: vec![[0.0; 3]; channels],
            refused: 0,
            fallbacks: 0,
            latched: false,
        }
    }
}

/// A control law driven by the controller node. See the module docs.
pub trait ControlLaw: fmt::Debug + Send {
    /// The strategy's name as in the experiment file (`gpc-ncs`, `pid`, …).
    fn name(&self) -> &'static str;

    /// Values used from each sample (`p`; for `mpc` and `hinf` the plant states).
    fn outputs(&self) -> usize;

    /// Inputs driven (`m`).
    fn inputs(&self) -> usize;

    /// The longest plan a tick returns, in steps.
    fn max_plan_steps(&self) -> usize;

    /// A measurement `y(k)` in physical units.
    fn handle_sample(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError>;

    /// The actuator applied `applied` at `step`; `tau_ca` is its newest measured delay.
    fn handle_actuator_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError>;

    /// Runs tick `k`: the plan `u(k), u(k+1), …` in physical units, or why there is none.
    fn tick(&mut self, k: u64) -> Result<PlanView<'_>, NoPlan> {
        self.tick_with_deadline(k, &mut || false)
    }

    /// As [`ControlLaw::tick`], with a compute budget for laws that iterate (`mpc`): polled
    /// once per iteration; once it returns `true` the best feasible plan so far is returned.
    /// The other laws never call it.
    fn tick_with_deadline(
        &mut self,
        k: u64,
        deadline: &mut dyn FnMut() -> bool,
    ) -> Result<PlanView<'_>, NoPlan>;

    /// The law's counters.
    fn counters(&self) -> LawCounters;

    /// What the last tick decided.
    fn tick_info(&self) -> LawTickInfo {
        LawTickInfo::default()
    }

    /// The output at `k` as the law holds it (measured or estimated) into `out`, where it
    /// keeps one; `false` otherwise.
    fn estimated_output(&self, _k: u64, _out: &mut [f64]) -> bool {
        false
    }

    /// The law's own reference at `k` per output (NaN: not tracked) into `out`, or `false`
    /// when it tracks the configured reference.
    fn tracked_reference(&mut self, _k: u64, _out: &mut [f64]) -> bool {
        false
    }

    /// Sending resumes after a hold: state that wound up against the held input restarts.
    fn handle_resume(&mut self) {}

    /// A supervised law's state after the last tick into `out` (sized for its channels);
    /// `false` for a law without supervision.
    fn supervision_tick(&self, _out: &mut SupervisionTick) -> bool {
        false
    }

    /// The operator re-arms a latched safety fallback (the run-control `Resume`): `Ok(true)`
    /// when one was re-armed, `Ok(false)` when the law has none latched, `Err` with the
    /// reason when it refuses (the latch time has not passed).
    fn handle_rearm(&mut self) -> Result<bool, String> {
        Ok(false)
    }

    /// The operator puts control mode `mode` in force (the thesis's `controlMode`: 0 the PID
    /// servo, 1 MRFC, 2 MRAFC, 3 automatic switching; 4, GPC, is a change of law the node
    /// makes). `Err` with the reason when the law has no such mode or its safety layer refuses
    /// it; nothing changes then.
    fn handle_control_mode(&mut self, mode: u8) -> Result<(), String> {
        Err(format!(
            "{} has no control mode {mode} (modes 0 to 3 are the servo's)",
            self.name()
        ))
    }

    /// The operator replaces the configured reference by the constant set-points `values`,
    /// one per output, from the next tick on. `Err` with the reason when the law does not
    /// take set-points at run time, or `values` is not one finite value per output; nothing
    /// changes then.
    fn handle_set_reference(&mut self, _values: &[f64]) -> Result<(), String> {
        Err(format!("{} takes no set-point at run time", self.name()))
    }

    /// A supervisor puts the gain set `[K_P, K_I, K_D]` of servo channel `channel` in force
    /// as one change, from the next tick on: the law (and its safety layer) checks the set as
    /// a whole and applies all three gains or none. `Err` with the reason when the law has no
    /// gain sets, the channel does not exist or the set is refused; nothing changes then.
    fn handle_set_gains(&mut self, channel: usize, _gains: [f64; 3]) -> Result<(), String> {
        Err(format!(
            "{} takes no gain set (channel {channel}): gain sets are the servo's",
            self.name()
        ))
    }

    /// The parameters that may change at run time, with their values and ranges.
    fn parameters(&self) -> Vec<ParameterInfo>;

    /// The current value of parameter `name`.
    fn parameter(&self, name: &str) -> Result<f64, ParameterError> {
        find(self.name(), &self.parameters(), name).map(|p| p.value)
    }

    /// Sets parameter `name` to `value` from the next tick, after checking it.
    fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), ParameterError>;

    /// What a successor can take over from this law.
    fn hand_over(&self) -> HandOver;

    /// Takes the loop's state over from the law that ran before (see the module docs).
    fn take_over(&mut self, from: &HandOver);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpc_local::GpcLocal;
    use crate::gpc_ncs::{GpcNcs, GpcNcsConfig};
    use crate::hinf::feedback::{FeedbackModel, HinfFeedback};
    use crate::mpc::{Mpc, MpcConfig};
    use crate::pid::{AntiWindup, PidConfig, PidLaw};
    use crate::reference::Reference;

    const H: TimeDelta = TimeDelta::from_millis(10);

    fn every_law() -> Vec<Box<dyn ControlLaw>> {
        let pid = PidConfig {
            kp: 1.0,
            ki: 1.0,
            kd: 0.0,
            derivative_filter: 0.01,
            u_min: -10.0,
            u_max: 10.0,
            anti_windup: AntiWindup::Clamping,
        };
        vec![
            Box::new(GpcNcs::new(&GpcNcsConfig::default(), H).unwrap()),
            Box::new(GpcLocal::new(&GpcNcsConfig::default(), H).unwrap()),
            Box::new(PidLaw::new(vec![pid; 2], vec![Reference::Constant(1.0); 2], 0.01).unwrap()),
            Box::new(Mpc::new(&MpcConfig::default(), H).unwrap()),
            Box::new(
                HinfFeedback::new(
                    &FeedbackModel::example1(&[-12.984, -0.5767], &[6.3553]),
                    vec![Reference::Constant(1.0)],
                    0.015,
                    1,
                )
                .unwrap(),
            ),
        ]
    }

    /// The same law configured with a constant reference from the start.
    fn gpc_with_constant(local: bool, value: f64) -> Box<dyn ControlLaw> {
        use crate::reference::{ReferenceConfig, ReferenceList};
        let config = GpcNcsConfig {
            reference: ReferenceList::All(ReferenceConfig::Constant { value }),
            ..GpcNcsConfig::default()
        };
        if local {
            Box::new(GpcLocal::new(&config, H).unwrap())
        } else {
            Box::new(GpcNcs::new(&config, H).unwrap())
        }
    }

    #[test]
    fn a_gpcs_plan_after_a_set_point_is_the_plan_of_that_constant_reference() {
        for local in [false, true] {
            let mut commanded: Box<dyn ControlLaw> = if local {
                Box::new(GpcLocal::new(&GpcNcsConfig::default(), H).unwrap())
            } else {
                Box::new(GpcNcs::new(&GpcNcsConfig::default(), H).unwrap())
            };
            let mut configured = gpc_with_constant(local, 0.25);
            let p = commanded.outputs();
            let m = commanded.inputs();
            assert!(commanded.handle_set_reference(&vec![0.25; p + 1]).is_err());
            assert!(commanded.handle_set_reference(&vec![f64::NAN; p]).is_err());
            commanded.handle_set_reference(&vec![0.25; p]).unwrap();
            let mut differed = false;
            for k in 0..60u64 {
                let y: Vec<f64> = (0..p).map(|i| 0.01 * k as f64 * (i + 1) as f64).collect();
                for law in [&mut commanded, &mut configured] {
                    law.handle_sample(k, &y).unwrap();
                }
                let a = commanded.tick(k).unwrap().inputs.to_vec();
                let b = configured.tick(k).unwrap().inputs.to_vec();
                assert_eq!(a, b, "{} at k = {k}", commanded.name());
                differed |= a.iter().any(|v| *v != 0.0);
                let applied = a[..m].to_vec();
                for law in [&mut commanded, &mut configured] {
                    law.handle_actuator_report(k, &applied, None).unwrap();
                }
            }
            assert!(differed, "{}: the plan moved", commanded.name());
        }
    }

    #[test]
    fn every_law_lists_its_parameters_and_refuses_bad_values_by_name() {
        let names: Vec<&str> = every_law().iter().map(|l| l.name()).collect();
        assert_eq!(names, ["gpc-ncs", "gpc-local", "pid", "mpc", "hinf"]);
        for mut law in every_law() {
            let list = law.parameters();
            assert!(!list.is_empty(), "{}", law.name());
            for info in &list {
                assert_eq!(law.parameter(&info.name).unwrap(), info.value);
                // Above the range: refused, naming the parameter, value and range.
                let too_big = info.max * 2.0 + 1.0;
                let e = law.set_parameter(&info.name, too_big).unwrap_err();
                assert_eq!(
                    e,
                    ParameterError::OutOfRange {
                        name: info.name.clone(),
                        value: too_big,
                        min: info.min,
                        max: info.max
                    },
                    "{}",
                    law.name()
                );
                assert!(law.set_parameter(&info.name, f64::NAN).is_err());
                assert_eq!(law.parameter(&info.name).unwrap(), info.value, "unchanged");
            }
            let e = law.set_parameter("no-such", 1.0).unwrap_err().to_string();
            assert!(
                e.starts_with(&format!(
                    "{} has no parameter \"no-such\"; it has: ",
                    law.name()
                )),
                "{e}"
            );
        }
    }

    #[test]
    fn a_changed_parameter_is_used_from_the_next_tick() {
        let mut law = every_law().remove(4); // hinf: u = k1 x + k2 x_r
        law.handle_sample(0, &[0.5, 0.0]).unwrap();
        let before = law.tick(0).unwrap().inputs[0];
        law.set_parameter("k1[0,0]", -20.0).unwrap();
        law.handle_sample(1, &[0.5, 0.0]).unwrap();
        let after = law.tick(1).unwrap().inputs[0];
        // x_r moved a little between the ticks; the gain change dominates.
        assert!(
            (after - before - (-20.0 + 12.984) * 0.5).abs() < 0.1,
            "{before} {after}"
        );
        let mut mpc = every_law().remove(3);
        mpc.set_parameter("max-iterations", 3.0).unwrap();
        assert_eq!(mpc.parameter("max-iterations").unwrap(), 3.0);
        let e = mpc.set_parameter("max-iterations", 2.5).unwrap_err();
        assert_eq!(
            e,
            ParameterError::NotInteger {
                name: "max-iterations".into(),
                value: 2.5
            }
        );
    }

    #[test]
    fn gpc_ncs_takes_the_history_over_and_continues_from_the_applied_input() {
        // A loop that another law has held at y = 3 mm with u = 5 mA applied for 40 steps.
        let mut from = HandOver {
            last_tick: Some(39),
            tau_ca: Some(TimeDelta::from_millis(20)),
            ..HandOver::default()
        };
        for k in 0..40u64 {
            from.inputs.push(HistoryEntry {
                step: k,
                values: vec![5.0, 5.0],
                measured: true,
            });
            from.outputs.push(HistoryEntry {
                step: k,
                values: vec![3.0, 3.0],
                measured: true,
            });
        }
        from.outputs.push(HistoryEntry {
            step: 40,
            values: vec![3.0, 3.0],
            measured: true,
        });
        let config = GpcNcsConfig::default();
        let mut warm = GpcNcs::new(&config, H).unwrap();
        warm.take_over(&from);
        assert_eq!(warm.history().last_tick(), Some(39));
        assert_eq!(warm.history().newest_measured(), 40);
        assert_eq!(warm.history().tau_ca_steps(), 2);
        assert_eq!(
            ControlLaw::tick(&mut warm, 39).unwrap_err(),
            NoPlan::NotMonotonic
        );
        let mut u = [0.0; 2];
        warm.input_history(38, &mut u);
        assert_eq!(u, [5.0, 5.0]);
        let first = ControlLaw::tick(&mut warm, 40).unwrap().inputs[0];
        // The same law started cold sees a plant at 3 mm with no input: its first input
        // starts from zero.
        let mut cold = GpcNcs::new(&config, H).unwrap();
        cold.handle_sample(0, &[3.0, 3.0]).unwrap();
        let cold_first = ControlLaw::tick(&mut cold, 0).unwrap().inputs[0];
        assert!(
            (first - 5.0).abs() < (cold_first - 5.0).abs(),
            "warm {first}, cold {cold_first}"
        );
        // And it hands the history on: what it was given and what it computed since.
        let next = warm.hand_over();
        assert_eq!(next.last_tick, Some(40));
        assert!(next.inputs.iter().any(|e| e.step == 38 && e.measured));
        assert!(next.outputs.iter().any(|e| e.step == 40 && e.measured));
    }

    #[test]
    fn hand_over_input_at_prefers_the_sent_plan() {
        let mut h = HandOver::default();
        h.inputs.push(HistoryEntry {
            step: 3,
            values: vec![1.0],
            measured: true,
        });
        assert_eq!(h.input_at(5), Some(&[1.0][..]));
        assert_eq!(h.input_at(2), None);
        h.last_plan = Some(SentPlan {
            first_step: 4,
            m: 1,
            inputs: vec![2.0, 3.0],
        });
        assert_eq!(h.input_at(4), Some(&[2.0][..]));
        assert_eq!(h.input_at(9), Some(&[3.0][..]));
        assert_eq!(h.input_at(3), Some(&[1.0][..]));
    }
}
