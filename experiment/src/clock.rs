//! `[clock]`: how the nodes agree on one time base.
//!
//! The defaults are the thesis's (Nilsson 1998 as used in its §2.2.2): the plant-side node's
//! clock is the reference, 100 request/reply exchanges, re-run every 10 minutes; 10 ms between
//! requests is this project's choice.
//! The gating and blending keys are ours (see `docs/clocksync.md`). `[clock.simulated.ROLE]`
//! gives a node a clock error in the virtual-time testbed, so that the time base is exercised
//! there rather than assumed.

use std::collections::BTreeMap;

use clocksync::blend::BlendConfig;
use clocksync::client::{ClientConfig, Schedule};
use clocksync::estimator::EstimatorConfig;
use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::error::Problem;
use crate::nodes::Role;
use crate::units;

/// When the clock mapping is re-estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum ResyncPolicy {
    /// A burst of `samples` exchanges every `resync-every` (the thesis's off-line method).
    Periodic,
    /// Exchanges every `interval` for the whole run, fitted over a sliding window of `samples`.
    Continuous,
}

/// A simulated clock error of one node (virtual-time testbed only).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SimulatedClock {
    /// The node's clock minus reference time at the start of the run.
    #[schemars(with = "ncs_protocol::unit_serde::SignedDurationSchema")]
    #[serde(default, with = "units::signed_duration")]
    pub offset: TimeDelta,
    /// The node's rate error in parts per million (positive: the node's clock runs fast).
    #[serde(default)]
    pub drift_ppm: f64,
}

/// The `[clock]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ClockSection {
    /// The node whose monotonic clock is reference time (the thesis: the control server, which
    /// hosts sensing and actuation).
    #[serde(default = "default_reference")]
    pub reference: Role,
    /// Request/reply exchanges per estimate (thesis: 100).
    #[serde(default = "default_samples")]
    pub samples: u32,
    /// Mean spacing of the exchanges (with `requests-per-slot = 2`, a pair every two
    /// intervals).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_interval", with = "units::duration")]
    pub interval: TimeDelta,
    /// Requests sent back to back per slot: 2 (default) removes the cold-send-path asymmetry
    /// measured on this kind of VM (see `docs/clocksync.md`); 1 is the thesis's schedule.
    #[serde(default = "default_requests_per_slot")]
    pub requests_per_slot: u32,
    /// How offset and rate are computed: `least-squares` (the thesis's line fit, gated and
    /// cleaned) or `minimum-delay` (per-direction lower envelopes).
    #[serde(default)]
    pub method: clocksync::estimator::Method,
    /// A request whose reply has not arrived within this time is dropped from the set.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_reply_timeout", with = "units::duration")]
    pub reply_timeout: TimeDelta,
    /// When to re-estimate.
    #[serde(default = "default_resync")]
    pub resync: ResyncPolicy,
    /// Period of re-estimation with `resync = "periodic"` (thesis: 10 min).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_resync_every", with = "units::duration")]
    pub resync_every: TimeDelta,
    /// Fraction of the exchanges with the shortest round trips that the fit keeps.
    #[schemars(with = "crate::units::PercentSchema")]
    #[serde(default = "default_keep_fastest", with = "units::percent")]
    pub keep_fastest: f64,
    /// Time over which a new estimate is blended in, so reference time never jumps.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_blend", with = "units::duration")]
    pub blend: TimeDelta,
    /// An estimate whose uncertainty exceeds this is flagged as not meeting its target.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_max_uncertainty", with = "units::duration")]
    pub max_uncertainty: TimeDelta,
    /// Simulated clock errors per node, for the virtual-time testbed.
    #[serde(default)]
    pub simulated: BTreeMap<Role, SimulatedClock>,
}

fn default_reference() -> Role {
    Role::Actuator
}
fn default_samples() -> u32 {
    100
}
fn default_interval() -> TimeDelta {
    TimeDelta::from_millis(10)
}
fn default_requests_per_slot() -> u32 {
    2
}
fn default_reply_timeout() -> TimeDelta {
    TimeDelta::from_millis(100)
}
fn default_resync() -> ResyncPolicy {
    ResyncPolicy::Periodic
}
fn default_resync_every() -> TimeDelta {
    TimeDelta::from_millis(600_000)
}
fn default_keep_fastest() -> f64 {
    0.5
}
fn default_blend() -> TimeDelta {
    TimeDelta::from_millis(1_000)
}
fn default_max_uncertainty() -> TimeDelta {
    TimeDelta::from_micros(20)
}

impl Default for ClockSection {
    fn default() -> Self {
        ClockSection {
            reference: default_reference(),
            samples: default_samples(),
            interval: default_interval(),
            requests_per_slot: default_requests_per_slot(),
            method: clocksync::estimator::Method::default(),
            reply_timeout: default_reply_timeout(),
            resync: default_resync(),
            resync_every: default_resync_every(),
            keep_fastest: default_keep_fastest(),
            blend: default_blend(),
            max_uncertainty: default_max_uncertainty(),
            simulated: BTreeMap::new(),
        }
    }
}

impl ClockSection {
    /// The clocksync client configuration this section describes: the one mapping that both
    /// a daemon's clock-sync service and the virtual-time testbed's clients use.
    pub fn client_config(&self) -> ClientConfig {
        let interval_ns = self.interval.as_nanos();
        ClientConfig {
            samples: self.samples as usize,
            interval_ns,
            reply_timeout_ns: self.reply_timeout.as_nanos(),
            schedule: match self.resync {
                ResyncPolicy::Periodic => Schedule::Periodic {
                    every_ns: self.resync_every.as_nanos(),
                },
                // A refit per sampling window: the window slides by all of its samples.
                ResyncPolicy::Continuous => Schedule::Continuous {
                    refit_every_ns: interval_ns.saturating_mul(i64::from(self.samples)),
                },
            },
            estimator: EstimatorConfig {
                keep_fastest_fraction: self.keep_fastest,
                required_uncertainty_ns: self.max_uncertainty.as_nanos() as f64,
                ..EstimatorConfig::default()
            },
            blend: BlendConfig {
                min_blend_ns: self.blend.as_nanos(),
                ..BlendConfig::default()
            },
            ..ClientConfig::default()
        }
    }

    pub(crate) fn check(&self, problems: &mut Vec<Problem>) {
        if !(3..=100_000).contains(&self.samples) {
            problems.push(Problem::new(
                "clock.samples",
                "from 3 to 100000 exchanges (a line fit needs at least 3)",
                self.samples,
            ));
        }
        if self.interval.as_nanos() < 100_000 {
            problems.push(Problem::new(
                "clock.interval",
                "at least 100us between exchanges",
                units::format_duration(self.interval),
            ));
        }
        if !(1..=8).contains(&self.requests_per_slot) {
            problems.push(Problem::new(
                "clock.requests-per-slot",
                "from 1 to 8 requests per slot",
                self.requests_per_slot,
            ));
        }
        if self.reply_timeout.as_nanos() <= 0 {
            problems.push(Problem::new(
                "clock.reply-timeout",
                "a positive duration",
                units::format_duration(self.reply_timeout),
            ));
        }
        let window = self.interval.saturating_mul(i64::from(self.samples));
        if self.resync == ResyncPolicy::Periodic && self.resync_every < window {
            problems.push(Problem::new(
                "clock.resync-every",
                format!(
                    "at least one sampling window ({} = samples x interval)",
                    units::format_duration(window)
                ),
                units::format_duration(self.resync_every),
            ));
        }
        if self.keep_fastest.is_nan() || self.keep_fastest <= 0.0 {
            problems.push(Problem::new(
                "clock.keep-fastest",
                "a fraction above 0%",
                format!("{}%", self.keep_fastest * 100.0),
            ));
        }
        if self.max_uncertainty.as_nanos() <= 0 {
            problems.push(Problem::new(
                "clock.max-uncertainty",
                "a positive duration",
                units::format_duration(self.max_uncertainty),
            ));
        }
        for (role, sim) in &self.simulated {
            if !sim.drift_ppm.is_finite() || sim.drift_ppm.abs() > 1000.0 {
                problems.push(Problem::new(
                    format!("clock.simulated.{role}.drift-ppm"),
                    "a drift within ±1000 ppm",
                    sim.drift_ppm,
                ));
            }
        }
        if let Some(sim) = self.simulated.get(&self.reference)
            && (sim.offset != TimeDelta::ZERO || sim.drift_ppm != 0.0)
        {
            problems.push(Problem::new(
                format!("clock.simulated.{}", self.reference),
                "no error on the reference node (its clock defines reference time)",
                format!(
                    "offset {} and drift {} ppm",
                    units::format_duration(sim.offset.abs()),
                    sim.drift_ppm
                ),
            ));
        }
    }
}
