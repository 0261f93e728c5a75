//! A discrete PID controller: the baseline an engineer would try first over a network.
//!
//! Parallel form `u = Kp e + I + D` with
//! * the integral by forward Euler, protected against wind-up either by **clamping**
//!   (conditional integration: the integrator stops while the output is saturated and the error
//!   would push it further) or by **back-calculation** (the integrator is pulled back by
//!   `(u_sat − u)/T_t`, Åström & Hägglund);
//! * the derivative on the measurement (no kick on reference steps), low-pass filtered with
//!   time constant `T_f` (backward Euler: `D ← T_f/(T_f+h) D − K_d/(T_f+h) (y − y_prev)`);
//! * output limits.

use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::history::SampleError;
use crate::law::{
    ControlLaw, HandOver, LawCounters, NoPlan, ParameterError, ParameterInfo, checked, indexed,
};
use crate::one_step::OneStepLoop;
use crate::reference::Reference;
use ncs_protocol::PlanView;

/// Anti-wind-up method.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, tag = "kind")]
pub enum AntiWindup {
    /// Conditional integration.
    #[default]
    Clamping,
    /// Back-calculation with tracking time constant `tracking-time`.
    BackCalculation {
        /// `T_t`, written with its unit (`tracking-time = "50ms"`; kept in seconds); a common
        /// choice is `sqrt(T_i T_d)` or `T_i`.
        #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
        #[serde(rename = "tracking-time", with = "ncs_protocol::unit_serde::secs_f64")]
        tracking_time: f64,
    },
    /// No protection (for comparison).
    None,
}

/// PID settings; gains act on the error in the plant's units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PidConfig {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain (per second).
    #[serde(default)]
    pub ki: f64,
    /// Derivative gain (seconds).
    #[serde(default)]
    pub kd: f64,
    /// Derivative filter time constant `T_f`, written with its unit (`derivative-filter =
    /// "10ms"`; kept in seconds).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_tf", with = "ncs_protocol::unit_serde::secs_f64")]
    pub derivative_filter: f64,
    /// Lower output limit.
    #[serde(default = "default_u_min")]
    pub u_min: f64,
    /// Upper output limit.
    #[serde(default = "default_u_max")]
    pub u_max: f64,
    /// Anti-wind-up method.
    #[serde(default)]
    pub anti_windup: AntiWindup,
}

fn default_tf() -> f64 {
    0.01
}
fn default_u_min() -> f64 {
    -1.0
}
fn default_u_max() -> f64 {
    1.0
}

/// Why a PID configuration is unusable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PidError {
    /// A gain or limit is not finite, `u_min > u_max`, a time constant is not positive, or the
    /// period is not positive.
    #[error("PID parameters must be finite, u-min <= u-max, time constants and period > 0")]
    Parameters,
}

/// One PID channel.
#[derive(Clone, Debug)]
pub struct Pid {
    config: PidConfig,
    h: f64,
    integral: f64,
    derivative: f64,
    prev_y: Option<f64>,
}

impl Pid {
    /// A PID with period `h` seconds.
    pub fn new(config: PidConfig, h: f64) -> Result<Self, PidError> {
        let c = &config;
        // The limits may be infinite (no limit: a plant whose inputs have no range), not NaN.
        let finite = [c.kp, c.ki, c.kd].iter().all(|v| v.is_finite())
            && !c.u_min.is_nan()
            && !c.u_max.is_nan()
            && c.u_min < f64::INFINITY
            && c.u_max > f64::NEG_INFINITY;
        let tt_ok = match c.anti_windup {
            AntiWindup::BackCalculation { tracking_time } => {
                tracking_time.is_finite() && tracking_time > 0.0
            }
            _ => true,
        };
        if !finite
            || c.u_min > c.u_max
            || c.derivative_filter.is_nan()
            || c.derivative_filter < 0.0
            || !tt_ok
            || h.is_nan()
            || h <= 0.0
            || !h.is_finite()
        {
            return Err(PidError::Parameters);
        }
        Ok(Self {
            config,
            h,
            integral: 0.0,
            derivative: 0.0,
            prev_y: None,
        })
    }

    /// Forgets the state.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.derivative = 0.0;
        self.prev_y = None;
    }

    /// The integrator state.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// The settings.
    pub fn config(&self) -> &PidConfig {
        &self.config
    }

    /// New settings from the next step, checked as [`Pid::new`] checks them; the state stays.
    pub fn set_config(&mut self, config: PidConfig) -> Result<(), PidError> {
        let checked = Pid::new(config, self.h)?;
        self.config = checked.config;
        Ok(())
    }

    /// Bumpless transfer: sets the state so that the PID continues from output `u` with error
    /// `r - y` and measurement `y` (the integrator takes what the proportional term does not
    /// explain; the derivative starts from rest).
    pub fn track(&mut self, u: f64, r: f64, y: f64) {
        if !(u.is_finite() && r.is_finite() && y.is_finite()) {
            return;
        }
        let c = &self.config;
        self.integral = (u - c.kp * (r - y)).clamp(c.u_min, c.u_max);
        self.derivative = 0.0;
        self.prev_y = Some(y);
    }

    /// One step with reference value `r` and measurement `y`; returns the limited output.
    /// Non-finite inputs leave the state untouched and return the last integrator value, limited.
    pub fn update(&mut self, r: f64, y: f64) -> f64 {
        let c = &self.config;
        if !r.is_finite() || !y.is_finite() {
            return self.integral.clamp(c.u_min, c.u_max);
        }
        let e = r - y;
        let tf = c.derivative_filter;
        if let Some(prev) = self.prev_y {
            self.derivative = (tf * self.derivative - c.kd * (y - prev)) / (tf + self.h);
        }
        self.prev_y = Some(y);
        let unsat = c.kp * e + self.integral + self.derivative;
        let u = unsat.clamp(c.u_min, c.u_max);
        match c.anti_windup {
            AntiWindup::None => self.integral += c.ki * self.h * e,
            AntiWindup::Clamping => {
                let pushing_out = (unsat > c.u_max && e > 0.0) || (unsat < c.u_min && e < 0.0);
                if !pushing_out {
                    self.integral += c.ki * self.h * e;
                }
            }
            AntiWindup::BackCalculation { tracking_time } => {
                self.integral += c.ki * self.h * e + self.h / tracking_time * (u - unsat);
            }
        }
        u
    }
}

pub use crate::counters::PidCounters;

/// Why a `pid` law could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PidLawError {
    /// A channel's PID settings.
    #[error("channel {channel}: {source}")]
    Channel {
        /// The channel.
        channel: usize,
        /// Why.
        #[source]
        source: PidError,
    },
    /// No channels, or not one reference per channel.
    #[error("{references} references for {channels} channels (need one per channel, at least one)")]
    Channels {
        /// Channels configured.
        channels: usize,
        /// References given.
        references: usize,
    },
}

/// The remote PID baseline (`pid`): one PID per channel on the newest measurement (by
/// index); only `u(k)` is sent. Channel `i` drives input `i` from output `i`.
///
/// It records the samples it uses and the actuator's reports in a [`LoopHistory`] of its own,
/// which it does not control from, so that a law switched in after it takes the loop's
/// history over ([`ControlLaw::hand_over`]).
#[derive(Debug)]
pub struct PidLaw {
    pids: Vec<Pid>,
    channels: OneStepLoop,
}

/// Steps of history a `pid` law keeps for a successor.
const PID_HISTORY: usize = 64;

impl PidLaw {
    /// One PID per channel with `configs[i]` and `references[i]`, period `h` seconds.
    pub fn new(
        configs: Vec<PidConfig>,
        references: Vec<Reference>,
        h: f64,
    ) -> Result<Self, PidLawError> {
        let n = configs.len();
        if n == 0 || references.len() != n {
            return Err(PidLawError::Channels {
                channels: n,
                references: references.len(),
            });
        }
        let pids = configs
            .into_iter()
            .enumerate()
            .map(|(channel, c)| {
                Pid::new(c, h).map_err(|source| PidLawError::Channel { channel, source })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let period = TimeDelta::from_nanos(((h * 1e9).round() as i64).max(1));
        Ok(PidLaw {
            pids,
            channels: OneStepLoop::new(references, period, PID_HISTORY),
        })
    }

    /// The channels' PIDs.
    pub fn pids(&self) -> &[Pid] {
        &self.pids
    }

    /// The law's counters.
    pub fn pid_counters(&self) -> PidCounters {
        self.channels.counters()
    }

    fn gain_parameters(&self) -> Vec<ParameterInfo> {
        let n = self.pids.len();
        let mut list = Vec::with_capacity(3 * n);
        for (i, pid) in self.pids.iter().enumerate() {
            let c = pid.config();
            for (name, description, value) in [
                (
                    "kp",
                    "proportional gain (input units per output unit)",
                    c.kp,
                ),
                ("ki", "integral gain (per second)", c.ki),
                ("kd", "derivative gain (seconds)", c.kd),
            ] {
                list.push(ParameterInfo {
                    name: indexed(name, i, n),
                    description,
                    value,
                    min: 0.0,
                    max: MAX_PID_GAIN,
                    integer: false,
                });
            }
        }
        list
    }
}

/// The largest PID gain accepted at run time.
const MAX_PID_GAIN: f64 = 1e6;

impl ControlLaw for PidLaw {
    fn name(&self) -> &'static str {
        "pid"
    }

    fn outputs(&self) -> usize {
        self.pids.len()
    }

    fn inputs(&self) -> usize {
        self.pids.len()
    }

    fn max_plan_steps(&self) -> usize {
        1
    }

    fn handle_sample(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        self.channels.handle_sample(k, outputs)
    }

    /// The PID keeps its computed inputs, as the thesis's naive controller does: a report is
    /// checked for width and recorded for a successor only.
    fn handle_actuator_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError> {
        self.channels.handle_actuator_report(step, applied, tau_ca)
    }

    fn tick_with_deadline(
        &mut self,
        k: u64,
        _deadline: &mut dyn FnMut() -> bool,
    ) -> Result<PlanView<'_>, NoPlan> {
        let pids = &mut self.pids;
        self.channels
            .tick(k, |i, reference, output| pids[i].update(reference, output))
    }

    fn counters(&self) -> LawCounters {
        LawCounters::Pid(self.channels.counters())
    }

    /// A PID's integrator wound up against the held input meanwhile: it restarts from zero.
    fn handle_resume(&mut self) {
        self.pids.iter_mut().for_each(Pid::reset);
    }

    fn parameters(&self) -> Vec<ParameterInfo> {
        self.gain_parameters()
    }

    fn handle_set_reference(&mut self, values: &[f64]) -> Result<(), String> {
        self.channels.set_constant_references(values)
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), ParameterError> {
        let list = self.gain_parameters();
        let info = checked("pid", &list, name, value)?;
        let index = list.iter().position(|p| p.name == info.name).unwrap_or(0);
        let (channel, which) = (index / 3, index % 3);
        let pid = &mut self.pids[channel];
        let mut c = pid.config().clone();
        match which {
            0 => c.kp = value,
            1 => c.ki = value,
            _ => c.kd = value,
        }
        pid.set_config(c).map_err(|e| ParameterError::Rejected {
            name: name.to_owned(),
            value,
            reason: e.to_string(),
        })
    }

    fn hand_over(&self) -> HandOver {
        self.channels.hand_over()
    }

    /// Bumpless transfer: each channel's integrator is set so that the first output equals the
    /// input the actuator applies when this law's first plan arrives (the newest measured
    /// output against the next tick's reference).
    fn take_over(&mut self, from: &HandOver) {
        let Some(point) = self.channels.take_over(from) else {
            return;
        };
        let k_i = i64::try_from(point.next).unwrap_or(i64::MAX);
        for (i, pid) in self.pids.iter_mut().enumerate() {
            pid.track(
                point.applied[i],
                self.channels.reference(i, k_i),
                point.measured[i],
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_time_constants_are_written_with_their_unit() {
        let c: PidConfig = toml::from_str(
            "kp = 1.0\nderivative-filter = \"20ms\"\n\
             [anti-windup]\nkind = \"back-calculation\"\ntracking-time = \"50ms\"\n",
        )
        .unwrap();
        assert!((c.derivative_filter - 0.02).abs() < 1e-12);
        assert_eq!(
            c.anti_windup,
            AntiWindup::BackCalculation {
                tracking_time: 0.05
            }
        );
        // A bare number lacks its unit.
        assert!(toml::from_str::<PidConfig>("kp = 1.0\nderivative-filter = 0.02\n").is_err());
    }

    /// First-order plant `y(k+1) = 0.95 y(k) + 0.05 u(k)` (unit DC gain).
    fn run(cfg: PidConfig, r: impl Fn(usize) -> f64, n: usize) -> (Vec<f64>, Vec<f64>) {
        let mut pid = Pid::new(cfg, 0.01).unwrap();
        let (mut y, mut ys, mut us) = (0.0, Vec::new(), Vec::new());
        for k in 0..n {
            let u = pid.update(r(k), y);
            ys.push(y);
            us.push(u);
            y = 0.95 * y + 0.05 * u;
        }
        (ys, us)
    }

    fn cfg(anti_windup: AntiWindup) -> PidConfig {
        PidConfig {
            kp: 2.0,
            ki: 20.0,
            kd: 0.0,
            derivative_filter: 0.01,
            u_min: -1.0,
            u_max: 1.0,
            anti_windup,
        }
    }

    #[test]
    fn integral_action_removes_steady_state_error() {
        let (ys, us) = run(cfg(AntiWindup::Clamping), |_| 0.5, 2000);
        assert!((ys[1999] - 0.5).abs() < 1e-6);
        assert!(us.iter().all(|u| u.abs() <= 1.0));
    }

    #[test]
    fn anti_windup_limits_overshoot_after_saturation() {
        // Reference 0.9 needs u = 0.9, close to the limit: the start saturates.
        let overshoot = |aw| {
            let (ys, _) = run(cfg(aw), |_| 0.9, 3000);
            ys.iter().copied().fold(f64::MIN, f64::max) - 0.9
        };
        let none = overshoot(AntiWindup::None);
        let clamp = overshoot(AntiWindup::Clamping);
        let back = overshoot(AntiWindup::BackCalculation {
            tracking_time: 0.05,
        });
        assert!(none > 0.05, "windup overshoot {none}");
        assert!(
            clamp < none / 2.0 && back < none / 2.0,
            "none {none} clamp {clamp} back {back}"
        );
    }

    #[test]
    fn derivative_is_filtered_and_on_measurement() {
        let mut pid = Pid::new(
            PidConfig {
                kp: 0.0,
                ki: 0.0,
                kd: 1.0,
                derivative_filter: 0.04,
                ..cfg(AntiWindup::None)
            },
            0.01,
        )
        .unwrap();
        assert_eq!(pid.update(1.0, 0.0), 0.0); // reference step: no kick
        // Measurement step of 0.01: raw derivative −1.0, filtered −kd·Δy/(Tf + h) = −0.2.
        let u = pid.update(1.0, 0.01);
        assert!((u + 0.2).abs() < 1e-12, "{u}");
        let u2 = pid.update(1.0, 0.01);
        assert!((u2 + 0.2 * 0.8).abs() < 1e-12, "{u2}");
        assert!(
            Pid::new(
                PidConfig {
                    u_min: 1.0,
                    u_max: 0.0,
                    ..cfg(AntiWindup::None)
                },
                0.01
            )
            .is_err()
        );
        assert_eq!(pid.update(f64::NAN, 0.0), 0.0);
    }

    #[test]
    fn remote_pid_law_tracks_a_step_and_drops_bad_samples() {
        let reference = Reference::Step {
            at: 10,
            before: 0.0,
            after: 0.5,
        };
        let config = PidConfig {
            kp: 2.0,
            ki: 20.0,
            ..cfg(AntiWindup::Clamping)
        };
        let mut law = PidLaw::new(vec![config], vec![reference], 0.01).unwrap();
        let mut y = 0.0;
        for k in 0..1500u64 {
            law.handle_sample(k, &[y]).unwrap();
            let u = law.tick(k).unwrap().inputs[0];
            y = 0.95 * y + 0.05 * u;
        }
        assert!((y - 0.5).abs() < 1e-6);
        assert_eq!(law.handle_sample(3, &[0.0]), Err(SampleError::Stale(3)));
        assert_eq!(
            law.handle_sample(1499, &[0.0]),
            Err(SampleError::Duplicate(1499))
        );
        assert_eq!(
            law.handle_sample(1500, &[f64::NAN]),
            Err(SampleError::NonFinite)
        );
        assert_eq!(
            law.handle_sample(3000, &[0.0]),
            Err(SampleError::Future(3000))
        );
        assert_eq!(law.tick(1499).unwrap_err(), NoPlan::NotMonotonic);
        assert_eq!(
            law.pid_counters(),
            PidCounters {
                ticks: 1500,
                plans: 1500,
                samples: 1500,
                samples_dropped: 4
            }
        );
        assert!(matches!(
            PidLaw::new(
                vec![cfg(AntiWindup::None); 3],
                vec![Reference::Constant(0.0)],
                0.01
            ),
            Err(PidLawError::Channels {
                channels: 3,
                references: 1
            })
        ));
    }

    #[test]
    fn gains_are_listed_read_and_changed_with_range_checks() {
        let mut law = PidLaw::new(
            vec![cfg(AntiWindup::Clamping); 2],
            vec![Reference::Constant(0.0); 2],
            0.01,
        )
        .unwrap();
        let names: Vec<String> = law.parameters().into_iter().map(|p| p.name).collect();
        assert_eq!(
            names,
            ["kp[0]", "ki[0]", "kd[0]", "kp[1]", "ki[1]", "kd[1]"]
        );
        law.set_parameter("ki[1]", 7.5).unwrap();
        assert_eq!(law.parameter("ki[1]").unwrap(), 7.5);
        assert_eq!(law.pids()[1].config().ki, 7.5);
        let e = law.set_parameter("ki[1]", -2.0).unwrap_err();
        assert_eq!(
            e,
            ParameterError::OutOfRange {
                name: "ki[1]".into(),
                value: -2.0,
                min: 0.0,
                max: MAX_PID_GAIN
            }
        );
        assert!(e.to_string().starts_with("ki[1] = -2: expected"), "{e}");
        let e = law.set_parameter("kp", f64::NAN).unwrap_err().to_string();
        assert!(
            e.contains("no parameter \"kp\"") && e.contains("kp[0]"),
            "{e}"
        );
        assert_eq!(
            law.parameter("ki[1]").unwrap(),
            7.5,
            "a refusal changes nothing"
        );
    }

    #[test]
    fn take_over_continues_from_the_applied_input_without_a_bump() {
        // Another law drove the plant to y = 0.3 with u = 0.6 applied; reference 0.5.
        let mut from = HandOver {
            last_tick: Some(99),
            tau_ca: Some(TimeDelta::from_millis(3)),
            ..HandOver::default()
        };
        for k in 90..100u64 {
            from.inputs.push(crate::law::HistoryEntry {
                step: k,
                values: vec![0.6],
                measured: true,
            });
            from.outputs.push(crate::law::HistoryEntry {
                step: k,
                values: vec![0.3],
                measured: true,
            });
        }
        let config = PidConfig {
            kp: 1.0,
            ki: 1.0,
            ..cfg(AntiWindup::Clamping)
        };
        let mut law =
            PidLaw::new(vec![config.clone()], vec![Reference::Constant(0.5)], 0.01).unwrap();
        law.take_over(&from);
        assert_eq!(law.tick(99).unwrap_err(), NoPlan::NotMonotonic);
        let u = law.tick(100).unwrap().inputs[0];
        // The first output is the applied input plus one integration step, not kp e = 0.2.
        assert!((u - 0.6).abs() < 0.01, "{u}");
        let mut cold = PidLaw::new(vec![config], vec![Reference::Constant(0.5)], 0.01).unwrap();
        cold.handle_sample(99, &[0.3]).unwrap();
        assert!((cold.tick(100).unwrap().inputs[0] - 0.2).abs() < 1e-9);
        // What it hands on: the outputs it used and the inputs reported to it.
        law.handle_actuator_report(100, &[0.61], None).unwrap();
        let next = law.hand_over();
        assert_eq!(next.last_tick, Some(100));
        assert_eq!(next.inputs.last().unwrap().values, vec![0.61]);
        assert_eq!(next.newest_measured_output().unwrap().step, 99);
    }
}
