//! Switching the control law during a run: the schedule in the experiment file, and the rate
//! limit that keeps the applied input from jumping at a switch.
//!
//! ```toml
//! [controller]
//! strategy = "pid"              # the law the run starts with
//! switch-rate-limit = [0.5]     # input units per step, per input or one for all (optional)
//!
//! [[controller.switch]]
//! at = "6s"                     # from the run's epoch: the first tick k with k h >= at
//! strategy = "gpc-ncs"          # configured in its own [controller.gpc] section, as always
//!
//! [[controller.switch]]
//! at = "12s"
//! strategy = "pid"
//! ```
//!
//! Why in the node core: the daemon and the testbed both drive [`crate::ControllerNode`] with
//! the same tick indices, so a schedule keyed to the tick index switches at the same tick in
//! both engines, and a run is reproducible from its file alone.
//!
//! At the switch the outgoing law hands its history to the incoming one
//! ([`ncs_control::law::ControlLaw::take_over`]: applied inputs, measured and estimated outputs,
//! `τ_ca`, the last tick, and the plan last sent). A law that starts from the real input
//! history (`gpc-ncs`'s incremental plan from `u(k − 1)`, the PID's integrator set to the
//! applied input) has no bump of its own; the rate limit bounds whatever remains, e.g. a plan
//! of another shape or another steady-state input of the new law. While it is in force, every
//! plan is cut so that the input the actuator applies where the plan takes effect moves at most
//! `switch-rate-limit` per step from the input the actuator applies the step before (predicted
//! from the plans sent, as the actuator chooses: the buffered slot of the step, else the newest
//! plan held). It ends at the first plan that needs no cut: the new law's own plan is reached.
//! From then on the new law moves the input as it does when it runs alone.

use ncs_protocol::duration_text::{format_duration, parse_duration};
use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::kind::StrategyKind;

/// One `[[controller.switch]]` entry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SwitchEntry {
    /// When, from the run's epoch (a duration with its unit, e.g. `"6s"`).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(with = "duration_text")]
    pub at: TimeDelta,
    /// The law that runs from then on.
    pub strategy: StrategyKind,
}

impl SwitchEntry {
    /// The first tick `k` with `k h >= at`.
    pub fn tick(&self, period: TimeDelta) -> u64 {
        let (at, h) = (self.at.as_nanos().max(0), period.as_nanos().max(1));
        u64::try_from(at.div_euclid(h) + i64::from(at.rem_euclid(h) != 0)).unwrap_or(u64::MAX)
    }
}

mod duration_text {
    use super::*;

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<TimeDelta, D::Error> {
        let text = String::deserialize(d)?;
        parse_duration(&text).map_err(serde::de::Error::custom)
    }

    pub fn serialize<S: Serializer>(v: &TimeDelta, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format_duration(*v))
    }
}

/// Plans the limiter remembers to predict the actuator's input (more than the steps a plan
/// stays buffered at the actuator on a working network).
const REMEMBERED_PLANS: usize = 8;

/// A plan as sent: its first step and `m` values per step.
#[derive(Debug, Clone)]
struct Sent {
    first_step: u64,
    values: Vec<f64>,
}

impl Sent {
    fn steps(&self, m: usize) -> u64 {
        (self.values.len() / m) as u64
    }

    /// Whether the actuator has it by step `t`'s tick, the plan taking `delay` steps to arrive.
    fn arrived(&self, t: u64, delay: u64) -> bool {
        self.first_step.saturating_add(delay) <= t
    }

    fn covers(&self, t: u64, m: usize) -> bool {
        t >= self.first_step && t < self.first_step + self.steps(m)
    }

    fn value(&self, t: u64, i: usize, m: usize) -> f64 {
        let last = self.steps(m).saturating_sub(1);
        let j = t.saturating_sub(self.first_step).min(last) as usize;
        self.values[j * m + i]
    }
}

/// The rate limit after a switch. See the module docs.
///
/// It predicts the input the actuator applies at each step from the plans sent, as the
/// actuator chooses it: the slot for the step of the newest plan that has arrived and covers
/// it, else the newest arrived plan's value held. A new plan is cut so that, where it first
/// takes effect, the applied input moves at most one rate from the predicted input of the
/// step before.
#[derive(Debug, Clone)]
pub(crate) struct HandOverLimiter {
    rate: Vec<f64>,
    active: bool,
    /// The plans sent, oldest first (at most [`REMEMBERED_PLANS`]).
    sent: Vec<Sent>,
    m: usize,
    max_values: usize,
}

impl HandOverLimiter {
    /// A limiter with `rate` per input (empty: no limit) for plans of up to `max_values`.
    pub(crate) fn new(rate: Vec<f64>, max_values: usize) -> Self {
        HandOverLimiter {
            rate,
            max_values,
            active: false,
            sent: Vec::with_capacity(REMEMBERED_PLANS),
            m: 0,
        }
    }

    /// A switch happened: limit the plans from now on (when a rate is configured and a plan
    /// has been sent to limit against).
    pub(crate) fn begin(&mut self) {
        self.active = !self.rate.is_empty() && !self.sent.is_empty();
    }

    /// Whether plans are being limited.
    pub(crate) fn is_active(&self) -> bool {
        self.active
    }

    /// The plan sent last: first step, values.
    pub(crate) fn last_sent(&self) -> Option<(u64, &[f64])> {
        self.sent
            .last()
            .map(|p| (p.first_step, p.values.as_slice()))
    }

    /// Remembers the plan sent at `first_step` (`m` values per step). Only while a rate is
    /// configured are older plans kept; the buffers are reused, so after the first few plans
    /// this allocates nothing.
    pub(crate) fn sent(&mut self, first_step: u64, m: usize, values: &[f64]) {
        self.m = m;
        let keep = if self.rate.is_empty() {
            1
        } else {
            REMEMBERED_PLANS
        };
        let mut slot = if self.sent.len() >= keep {
            self.sent.remove(0)
        } else {
            Sent {
                first_step,
                values: Vec::with_capacity(self.max_values.max(values.len())),
            }
        };
        slot.first_step = first_step;
        slot.values.clear();
        slot.values.extend_from_slice(values);
        self.sent.push(slot);
    }

    /// Forgets the plans (a new run).
    pub(crate) fn reset(&mut self) {
        self.active = false;
        self.sent.clear();
    }

    /// The input `i` the actuator is predicted to apply at step `t`.
    fn predicted(&self, t: u64, delay: u64, i: usize) -> Option<f64> {
        let m = self.m;
        let mut arrived = self.sent.iter().rev().filter(|p| p.arrived(t, delay));
        let newest = arrived.clone().next()?;
        Some(match arrived.find(|p| p.covers(t, m)) {
            Some(slot) => slot.value(t, i, m),
            None => newest.value(t, i, m),
        })
    }

    /// Cuts `plan` (tick `k`, `m` per step) in place while a hand-over is in force; returns
    /// the number of values cut. The plan takes effect at step `k + d` (`d` = the actuator's
    /// newest delay in whole steps): its element for that step (its last when it is shorter,
    /// then held) moves at most one rate from the predicted input at `k + d − 1`, each later
    /// element at most one rate from the one before it, and an element before `k + d` stays
    /// within one rate of the predicted input of the step before its own. The first plan that
    /// takes effect where it is predicted to and needs no cut ends the hand-over.
    pub(crate) fn limit(&mut self, k: u64, delay_steps: usize, m: usize, plan: &mut [f64]) -> u64 {
        if !self.active || m == 0 || m != self.m || self.sent.is_empty() {
            return 0;
        }
        let steps = plan.len() / m;
        if steps == 0 {
            return 0;
        }
        let delay = delay_steps as u64;
        let t0 = k + delay;
        let j0 = delay_steps.min(steps - 1);
        // A short plan (one step, held) takes effect at `k + d` only if no plan sent before
        // still has a slot there; otherwise a later plan of the new law will.
        let takes_effect = steps > delay_steps
            || !self
                .sent
                .iter()
                .any(|p| p.arrived(t0, delay) && p.covers(t0, m));
        let mut cut = 0;
        for i in 0..m {
            let rate = self.rate[i % self.rate.len()];
            let mut clamp = |j: usize, prev: f64| {
                let v = &mut plan[j * m + i];
                let c = v.clamp(prev - rate, prev + rate);
                if c != *v {
                    cut += 1;
                    *v = c;
                }
                c
            };
            if let Some(mut prev) = self.predicted(t0.saturating_sub(1), delay, i) {
                for j in j0..steps {
                    prev = clamp(j, prev);
                }
            }
            // Elements before it apply only if the plan arrives sooner than the delay says.
            for j in 0..j0 {
                if let Some(before) = self.predicted((k + j as u64).saturating_sub(1), delay, i) {
                    clamp(j, before);
                }
            }
        }
        if cut == 0 && takes_effect {
            self.active = false;
        }
        cut
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_switch_takes_effect_at_the_first_tick_at_or_after_its_time() {
        let entry = |ms| SwitchEntry {
            at: TimeDelta::from_millis(ms),
            strategy: StrategyKind::Pid,
        };
        let h = TimeDelta::from_millis(10);
        assert_eq!(entry(6000).tick(h), 600);
        assert_eq!(entry(6001).tick(h), 601);
        assert_eq!(entry(0).tick(h), 0);
    }

    #[test]
    fn the_limiter_bounds_the_applied_input_where_the_plan_takes_effect() {
        let mut limiter = HandOverLimiter::new(vec![0.5], 8);
        // Nothing sent yet: no limit can apply.
        limiter.begin();
        assert!(!limiter.is_active());
        // A one-step law held 1.0 (plan of tick 9).
        limiter.sent(9, 1, &[1.0]);
        limiter.begin();
        assert!(limiter.is_active());
        // A new law wants 4.0 at once; with one step of delay its element 1 applies at step
        // 11, after the held 1.0 at step 10; later elements follow at one rate per step.
        // Element 0 would apply at step 10, where nothing had arrived: it is left.
        let mut plan = [4.0, 4.0, 4.0, 4.0];
        assert_eq!(limiter.limit(10, 1, 1, &mut plan), 3);
        assert_eq!(plan, [4.0, 1.5, 2.0, 2.5]);
        limiter.sent(10, 1, &plan);
        // The next plan is anchored to what the actuator applies at step 11: 1.5.
        let mut plan = [4.0, 4.0, 4.0];
        limiter.limit(11, 1, 1, &mut plan);
        assert_eq!(plan, [1.5, 2.0, 2.5]);
        limiter.sent(11, 1, &plan);
        // A plan within the limit passes unchanged and ends the hand-over.
        let mut plan = [1.9, 2.4, 2.6];
        assert_eq!(limiter.limit(12, 1, 1, &mut plan), 0);
        assert!(!limiter.is_active());
        let mut plan = [9.0];
        assert_eq!(limiter.limit(13, 1, 1, &mut plan), 0);
    }

    #[test]
    fn a_held_one_step_plan_is_limited_against_the_buffered_plan_it_follows() {
        let mut limiter = HandOverLimiter::new(vec![0.5], 8);
        // The outgoing law's last plan covers steps 20..=24.
        limiter.sent(20, 1, &[3.0, 3.0, 3.0, 3.0, 5.0]);
        limiter.begin();
        // A one-step law's plan of tick 21 takes effect nowhere (slots 22..=24 are covered):
        // it is cut against the slot before, and the hand-over goes on.
        let mut plan = [0.0];
        limiter.limit(21, 1, 1, &mut plan);
        assert_eq!(plan, [2.5]);
        limiter.sent(21, 1, &plan);
        let mut plan = [4.9];
        assert_eq!(
            limiter.limit(21 + 1, 1, 1, &mut plan),
            1,
            "against slot 22 = 3.0"
        );
        assert!(limiter.is_active());
        limiter.sent(22, 1, &plan);
        // The plan of tick 24 is held from step 25, after the buffered 5.0 of step 24.
        limiter.sent(23, 1, &[3.5]);
        let mut plan = [0.0];
        assert_eq!(limiter.limit(24, 1, 1, &mut plan), 1);
        assert_eq!(plan, [4.5]);
        assert!(limiter.is_active());
        limiter.sent(24, 1, &plan);
        let mut plan = [4.2];
        assert_eq!(limiter.limit(25, 1, 1, &mut plan), 0);
        assert!(!limiter.is_active());
    }
}
