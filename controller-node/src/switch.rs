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
//! applied input) has no bump of its own; the rate limit bounds whatever remains, e.g. a
//! different set-point or steady-state input of the new law. While it is in force, every plan
//! is cut so that the input the actuator applies moves at most `switch-rate-limit` per step
//! from the trajectory sent before ([`HandOverLimiter`]); it ends at the first plan that needs
//! no cut, which is the new law's own plan reached.

use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::config::StrategyKind;

/// One `[[controller.switch]]` entry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SwitchEntry {
    /// When, from the run's epoch (a duration with its unit, e.g. `"6s"`).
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

/// What a duration must look like, for error messages.
pub const DURATION_EXPECTED: &str =
    "a duration with a unit: ns, us, ms, s or min (e.g. \"6s\", \"1500ms\")";

/// Parses a non-negative duration such as `"6s"` or `"1500 ms"`.
pub fn parse_duration(text: &str) -> Option<TimeDelta> {
    let t = text.trim();
    let split = t.find(|c: char| c.is_ascii_alphabetic() || c == 'µ')?;
    let (number, unit) = t.split_at(split);
    let value: f64 = number.trim().parse().ok()?;
    let scale = match unit.trim() {
        "ns" => 1.0,
        "us" | "µs" => 1e3,
        "ms" => 1e6,
        "s" => 1e9,
        "min" => 60e9,
        _ => return None,
    };
    let ns = value * scale;
    (ns.is_finite() && (0.0..=9.0e18).contains(&ns)).then(|| TimeDelta::from_nanos(ns.round() as i64))
}

/// Formats a duration with the largest unit that keeps it whole, so it reads back the same.
pub fn format_duration(d: TimeDelta) -> String {
    let ns = d.as_nanos();
    for (unit, scale) in [("s", 1_000_000_000), ("ms", 1_000_000), ("us", 1_000)] {
        if ns % scale == 0 {
            return format!("{}{unit}", ns / scale);
        }
    }
    format!("{ns}ns")
}

mod duration_text {
    use super::*;

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<TimeDelta, D::Error> {
        let text = String::deserialize(d)?;
        parse_duration(&text).ok_or_else(|| {
            serde::de::Error::custom(format!("{text:?} is not {DURATION_EXPECTED}"))
        })
    }

    pub fn serialize<S: Serializer>(v: &TimeDelta, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format_duration(*v))
    }
}

/// The rate limit after a switch. See the module docs.
#[derive(Debug, Clone)]
pub(crate) struct HandOverLimiter {
    rate: Vec<f64>,
    active: bool,
    /// The trajectory sent last: its first step and `m` values per step.
    sent_first_step: Option<u64>,
    sent: Vec<f64>,
}

impl HandOverLimiter {
    /// A limiter with `rate` per input (empty: no limit).
    pub(crate) fn new(rate: Vec<f64>, max_values: usize) -> Self {
        HandOverLimiter {
            rate,
            active: false,
            sent_first_step: None,
            sent: Vec::with_capacity(max_values),
        }
    }

    /// A switch happened: limit the plans from now on (when a rate is configured and a
    /// trajectory has been sent to limit against).
    pub(crate) fn begin(&mut self) {
        self.active = !self.rate.is_empty() && self.sent_first_step.is_some();
    }

    /// Whether plans are being limited.
    pub(crate) fn is_active(&self) -> bool {
        self.active
    }

    /// The plan sent last: first step, values.
    pub(crate) fn last_sent(&self) -> Option<(u64, &[f64])> {
        self.sent_first_step.map(|k| (k, self.sent.as_slice()))
    }

    /// Remembers the plan sent at `first_step`.
    pub(crate) fn sent(&mut self, first_step: u64, values: &[f64]) {
        self.sent_first_step = Some(first_step);
        self.sent.clear();
        self.sent.extend_from_slice(values);
    }

    /// Forgets the trajectory (a new run).
    pub(crate) fn reset(&mut self) {
        self.active = false;
        self.sent_first_step = None;
        self.sent.clear();
    }

    /// The sent trajectory's input `i` at `step` (its last value past its end, its first
    /// before its start).
    fn trajectory(&self, step: u64, i: usize, m: usize) -> f64 {
        let first = self.sent_first_step.unwrap_or(0);
        let steps = self.sent.len() / m;
        let j = usize::try_from(step.saturating_sub(first))
            .unwrap_or(usize::MAX)
            .min(steps.saturating_sub(1));
        self.sent[j * m + i]
    }

    /// Cuts `plan` (tick `k`, `m` per step) in place while a hand-over is in force; returns
    /// the number of values cut. The plan's element for step `k + d` (where it first applies,
    /// `d` = the actuator's newest delay in whole steps) moves at most one rate from the sent
    /// trajectory's value at `k + d − 1`, and every later step at most one rate from the step
    /// before it; an element before `k + d` stays within one rate of the trajectory's value
    /// at the step before its own. A plan that needs no cut ends the hand-over.
    pub(crate) fn limit(&mut self, k: u64, delay_steps: usize, m: usize, plan: &mut [f64]) -> u64 {
        if !self.active || m == 0 || self.sent.len() < m {
            return 0;
        }
        let steps = plan.len() / m;
        if steps == 0 {
            return 0;
        }
        let j0 = delay_steps.min(steps - 1);
        let anchor_step = (k + delay_steps as u64).saturating_sub(1);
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
            let mut prev = self.trajectory(anchor_step, i, m);
            for j in j0..steps {
                prev = clamp(j, prev);
            }
            // Elements before it apply only if the plan arrives sooner than the delay says:
            // each stays within one rate of the trajectory's step before it.
            for j in 0..j0 {
                let before = self.trajectory((k + j as u64).saturating_sub(1), i, m);
                clamp(j, before);
            }
        }
        if cut == 0 {
            self.active = false;
        }
        cut
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_parse_with_units_and_round_trip() {
        assert_eq!(parse_duration("6s"), Some(TimeDelta::from_millis(6000)));
        assert_eq!(parse_duration(" 1500 ms"), Some(TimeDelta::from_millis(1500)));
        assert_eq!(parse_duration("6"), None);
        assert_eq!(parse_duration("-1s"), None);
        assert_eq!(parse_duration("6 hours"), None);
        assert_eq!(format_duration(TimeDelta::from_millis(1500)), "1500ms");
        assert_eq!(format_duration(TimeDelta::from_millis(6000)), "6s");
    }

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
    fn the_limiter_bounds_each_step_from_the_sent_trajectory_and_ends_when_not_needed() {
        let mut limiter = HandOverLimiter::new(vec![0.5], 8);
        // Nothing sent yet: no limit can apply.
        limiter.begin();
        assert!(!limiter.is_active());
        limiter.sent(9, &[1.0, 1.0, 1.0]);
        limiter.begin();
        assert!(limiter.is_active());
        // A new law wants 4.0 at once; with no delay its first element applies at step 10,
        // after the trajectory's 1.0 at step 9.
        let mut plan = [4.0, 4.0, 4.0, 4.0];
        assert_eq!(limiter.limit(10, 0, 1, &mut plan), 4);
        assert_eq!(plan, [1.5, 2.0, 2.5, 3.0]);
        // With two steps of delay the plan first applies at step 12: element 2 is anchored
        // at the trajectory's step 11; the elements before it stay near the trajectory.
        limiter.sent(9, &[1.0, 2.0, 3.0]);
        let mut plan = [4.0, 4.0, 4.0, 4.0];
        limiter.limit(10, 2, 1, &mut plan);
        assert_eq!(plan, [1.5, 2.5, 3.5, 4.0]);
        // A plan within the limit passes unchanged and ends the hand-over.
        limiter.sent(10, &[1.5, 2.0]);
        let mut plan = [1.9, 2.3];
        assert_eq!(limiter.limit(11, 0, 1, &mut plan), 0);
        assert_eq!(plan, [1.9, 2.3]);
        assert!(!limiter.is_active());
        let mut plan = [9.0];
        assert_eq!(limiter.limit(12, 0, 1, &mut plan), 0);
    }
}
