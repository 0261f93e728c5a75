//! `[network]`: what the packet network does to each direction of the loop.
//!
//! Two directions, as in the thesis's loop (its sensor and actuator shared one machine, the
//! control server, so everything the plant side sends to the controller shares one path):
//! - `uplink`: plant side to controller: sensor samples and actuator reports (`τ_sc`);
//! - `downlink`: controller to actuator: the control sequences (`τ_ca`).
//!
//! Each direction is a netem-relay impairment profile, or a schedule of named profiles (the
//! thesis switched its network load every 200 samples). The same description drives the relay
//! daemons in real time and the impairment engine in the virtual-time testbed.
//!
//! `juggle` is the thesis's way of making delay: the packet bounces between two relay hops that
//! many times before delivery. The rule both engines follow: a packet crosses the direction's
//! profile `1 + juggle` times, once on entering the relay and once per bounce, and each
//! crossing draws its own delay, loss and the rest. With real daemons each bounce is a real UDP
//! send between the two hops (adding the host's own hop latency); in virtual time each crossing
//! is one pass through the impairment engine.
//!
//! `[network.relay]` holds the relay daemons' own resource bounds, not part of the modelled
//! network: how much each flow direction's engine may hold before it drops arrivals (a long
//! delay at a high rate would otherwise fill the host's memory). The virtual-time testbed keeps
//! the engine's default bound.

use controller_node::config::NetworkBound;
use ncs_protocol::time::TimeDelta;
use netem_relay::profile::{Distribution, LossConfig};
use netem_relay::{HeldLimit, Profile, ScheduleConfig};
use serde::{Deserialize, Serialize};

use crate::error::Problem;

/// One direction of the loop's network.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PathConfig {
    /// The impairment profile (default: none).
    #[serde(default)]
    pub profile: Profile,
    /// A schedule of named profiles instead of one profile.
    #[serde(default)]
    pub schedule: Option<ScheduleConfig>,
    /// Bounces between two relay hops before delivery (0: one relay, no juggling); the packet
    /// crosses the profile `1 + juggle` times.
    #[serde(default)]
    pub juggle: u32,
    /// The mean one-way delay of this direction (`"17ms"`), the way to say it whatever the
    /// juggling: the loader makes it the profile's per-crossing `delay.base` (this divided by
    /// `1 + juggle`); the profile's `jitter` stays per crossing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay: Option<netem_relay::Span>,
    /// The fraction of this direction's packets lost end to end (`"3%"`): the loader makes
    /// it the profile's independent per-crossing loss `1 - (1 - loss)^(1 / (1 + juggle))`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss: Option<netem_relay::Probability>,
}

/// The `[network]` section.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct NetworkSection {
    /// Plant side to controller (sensor samples, actuator reports).
    #[serde(default)]
    pub uplink: PathConfig,
    /// Controller to actuator (control sequences).
    #[serde(default)]
    pub downlink: PathConfig,
    /// The supervisor node's link (`[controller.servo] supervision = "remote"`): the servo's
    /// ticks to the supervisor and its commands back each cross this profile on
    /// their own, with their own random draws (default: no impairment).
    #[serde(default)]
    pub supervisor: PathConfig,
    /// The relay daemons' resource bounds.
    #[serde(default)]
    pub relay: RelayBounds,
}

/// `[network.relay]`: what each engine of a relay daemon may hold (per flow direction; the
/// daemon's `--max-held-packets` and `--max-held-bytes` override these).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct RelayBounds {
    /// Packet copies held at most (default 1 000 000).
    #[serde(default = "default_max_held_packets")]
    pub max_held_packets: u64,
    /// Payload bytes held at most (default 268 435 456, 256 MiB).
    #[serde(default = "default_max_held_bytes")]
    pub max_held_bytes: u64,
}

fn default_max_held_packets() -> u64 {
    HeldLimit::DEFAULT.packets as u64
}

fn default_max_held_bytes() -> u64 {
    HeldLimit::DEFAULT.bytes
}

impl Default for RelayBounds {
    fn default() -> Self {
        RelayBounds {
            max_held_packets: default_max_held_packets(),
            max_held_bytes: default_max_held_bytes(),
        }
    }
}

impl RelayBounds {
    /// The engines' bound (a packet count beyond the address space is no bound at all).
    pub fn held_limit(&self) -> HeldLimit {
        HeldLimit {
            packets: usize::try_from(self.max_held_packets).unwrap_or(usize::MAX),
            bytes: self.max_held_bytes,
        }
    }
}

impl NetworkSection {
    /// The loop's worst case, for the `hinf` strategy's certificate check: the largest
    /// uplink-plus-downlink delay and the longest run of lost control packets, where the
    /// profiles bound them. Bounded here: constant or uniform delay (no histogram, trace,
    /// link queue, step FIFO or schedule), times `1 + juggle`; no loss on the uplink (its
    /// losses fall on samples and reports alike) and none, or a pattern, on the downlink.
    pub fn worst_case(&self) -> NetworkBound {
        let up = max_delay_ns(&self.uplink);
        let down = max_delay_ns(&self.downlink);
        let uplink_lossless = loses_nothing(&self.uplink.profile) && self.uplink.schedule.is_none();
        let dropouts = match (&self.downlink.profile.loss, &self.downlink.schedule) {
            _ if !uplink_lossless => None,
            (_, Some(_)) => None,
            (_, None) if !self.downlink.profile.corrupt.probability.is_zero() => None,
            (LossConfig::None, None) => Some(0),
            (LossConfig::Pattern(p), None) if self.downlink.juggle == 0 => {
                longest_cyclic_run(&p.pattern)
            }
            _ => None,
        };
        NetworkBound {
            max_delay_ns: up.zip(down).map(|(a, b)| a.saturating_add(b)),
            max_consecutive_dropouts: dropouts,
        }
    }

    pub(crate) fn check(&self, problems: &mut Vec<Problem>) {
        for (name, path) in [
            ("uplink", &self.uplink),
            ("downlink", &self.downlink),
            ("supervisor", &self.supervisor),
        ] {
            if let Err(e) = path.profile.check() {
                problems.push(Problem::new(
                    format!("network.{name}.profile"),
                    "a valid impairment profile",
                    e,
                ));
            }
            if let Some(schedule) = &path.schedule {
                if let Err(e) = schedule.check() {
                    problems.push(Problem::new(
                        format!("network.{name}.schedule"),
                        "a valid schedule of profiles",
                        e,
                    ));
                }
                if path.profile != Profile::default() {
                    problems.push(Problem::new(
                        format!("network.{name}"),
                        "either `profile` or `schedule`, not both",
                        "both",
                    ));
                }
            }
            if path.juggle > 1000 {
                problems.push(Problem::new(
                    format!("network.{name}.juggle"),
                    "at most 1000 bounces",
                    path.juggle,
                ));
            }
        }
        if self.relay.max_held_packets == 0 {
            problems.push(Problem::new(
                "network.relay.max-held-packets",
                "at least 1 packet (default 1000000)",
                0,
            ));
        }
        if self.relay.max_held_bytes == 0 {
            problems.push(Problem::new(
                "network.relay.max-held-bytes",
                "at least 1 byte (default 268435456, 256 MiB)",
                0,
            ));
        }
    }
}

/// What one direction does to a packet end to end: its profile crossed `1 + juggle` times.
#[derive(Debug, Clone, PartialEq)]
pub struct Effective {
    /// Crossings of the profile per packet (`1 + juggle`).
    pub crossings: u32,
    /// Mean one-way delay: crossings times the profile's base (jitter symmetric about it);
    /// `None` for a schedule, a histogram, a trace, a link or a step FIFO.
    pub mean_delay: Option<TimeDelta>,
    /// Largest one-way delay, where the profile bounds it (constant or uniform jitter).
    pub max_delay: Option<TimeDelta>,
    /// Fraction of packets lost end to end, `1 - (1 - p)^crossings` for independent loss of
    /// `p` per crossing; `None` for a correlated, patterned or scheduled loss.
    pub loss: Option<f64>,
}

impl std::fmt::Display for Effective {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let delay = |d: Option<TimeDelta>| {
            d.map_or_else(
                || "not bounded here".to_owned(),
                |d| format!("{:.3} ms", d.as_millis_f64()),
            )
        };
        write!(
            f,
            "{} crossing(s): delay mean {}, max {}; loss {}",
            self.crossings,
            delay(self.mean_delay),
            delay(self.max_delay),
            self.loss.map_or_else(
                || "not independent per crossing (see the profile)".to_owned(),
                |l| format!("{:.2} %", l * 100.0)
            )
        )
    }
}

impl PathConfig {
    /// The per-crossing delay base and loss that `delay` and `loss` ask for.
    fn per_crossing(&self) -> (Option<netem_relay::Span>, Option<LossConfig>) {
        let crossings = u64::from(self.juggle) + 1;
        let base = self
            .delay
            .map(|d| netem_relay::Span::from_nanos((d.as_nanos() + crossings / 2) / crossings));
        let loss = self.loss.map(|l| {
            let kept = (1.0 - l.fraction()).powf(1.0 / crossings as f64);
            match netem_relay::Probability::new(1.0 - kept) {
                Some(p) if !p.is_zero() => {
                    LossConfig::Bernoulli(netem_relay::profile::BernoulliConfig {
                        probability: p,
                        correlation: netem_relay::Probability::ZERO,
                    })
                }
                _ => LossConfig::None,
            }
        });
        (base, loss)
    }

    /// Writes `delay` and `loss` into the profile as per-crossing values; a profile that
    /// already says otherwise is a problem at `network.{name}`.
    pub(crate) fn apply_per_direction(&mut self, name: &str, problems: &mut Vec<Problem>) {
        if self.schedule.is_some() && (self.delay.is_some() || self.loss.is_some()) {
            problems.push(Problem::new(
                format!("network.{name}"),
                "delay and loss of the direction with one profile, not with a schedule (give them in each scheduled profile)",
                "a schedule",
            ));
            return;
        }
        let (base, loss) = self.per_crossing();
        if let Some(base) = base {
            let current = self.profile.delay.base;
            if current != netem_relay::Span::ZERO && current != base {
                problems.push(Problem::new(
                    format!("network.{name}.delay"),
                    format!(
                        "either the direction's delay or the profile's per-crossing delay.base, not both (the profile's base is {})",
                        crate::units::format_duration(current.as_delta())
                    ),
                    crate::units::format_duration(self.delay.map_or(TimeDelta::ZERO, |d| d.as_delta())),
                ));
            } else {
                self.profile.delay.base = base;
            }
        }
        if let Some(loss) = loss {
            let current = &self.profile.loss;
            if *current != LossConfig::None && !same_loss(current, &loss) {
                problems.push(Problem::new(
                    format!("network.{name}.loss"),
                    "either the direction's loss or the profile's per-crossing loss, not both",
                    format!("{} %", self.loss.map_or(0.0, |l| l.fraction() * 100.0)),
                ));
            } else {
                self.profile.loss = loss;
            }
        }
    }

    /// What this direction does end to end (every crossing draws its own delay and loss).
    pub fn effective(&self) -> Effective {
        let crossings = self.juggle.saturating_add(1);
        let p = &self.profile;
        let plain = self.schedule.is_none()
            && p.link.is_none()
            && p.step_fifo.is_none()
            && p.delay.histogram.is_none()
            && p.delay.trace.is_none();
        let times =
            |d: TimeDelta| TimeDelta::from_nanos(d.as_nanos().saturating_mul(i64::from(crossings)));
        let mean_delay = plain.then(|| times(p.delay.base.as_delta()));
        let max_delay = max_delay_ns(self).map(TimeDelta::from_nanos);
        let per_crossing = match &p.loss {
            _ if self.schedule.is_some() || p.link.is_some() => None,
            LossConfig::None => Some(0.0),
            LossConfig::Bernoulli(b) if b.correlation.is_zero() => Some(b.probability.fraction()),
            _ => None,
        };
        let corrupt = p.corrupt.probability.fraction();
        let loss = per_crossing.map(|l| {
            // A corrupted packet is refused by its receiver: lost too.
            let kept = (1.0 - l) * (1.0 - corrupt);
            1.0 - kept.powi(i32::try_from(crossings).unwrap_or(i32::MAX))
        });
        Effective {
            crossings,
            mean_delay,
            max_delay,
            loss,
        }
    }
}

/// The largest delay of one direction, if its profile bounds it.
fn max_delay_ns(path: &PathConfig) -> Option<i64> {
    let p = &path.profile;
    let d = &p.delay;
    if path.schedule.is_some()
        || p.link.is_some()
        || p.step_fifo.is_some()
        || d.histogram.is_some()
        || d.trace.is_some()
        || (d.jitter.as_nanos() > 0 && d.distribution != Distribution::Uniform)
    {
        return None;
    }
    let crossing = d
        .base
        .as_delta()
        .as_nanos()
        .saturating_add(d.jitter.as_delta().as_nanos());
    crossing.checked_mul(i64::from(path.juggle) + 1)
}

/// Whether a profile never loses a packet (corrupted packets are refused by the receiver).
fn loses_nothing(p: &Profile) -> bool {
    p.loss == LossConfig::None && p.corrupt.probability.is_zero() && p.link.is_none()
}

/// The longest run of `1` (drop) in a repeating pattern; `None` when it never delivers.
fn longest_cyclic_run(pattern: &str) -> Option<u32> {
    if !pattern.contains('0') {
        return None;
    }
    let (mut longest, mut run) = (0u32, 0u32);
    for c in pattern.chars().chain(pattern.chars()) {
        run = if c == '1' { run + 1 } else { 0 };
        longest = longest.max(run);
    }
    Some(longest)
}

/// Whether the profile's loss is the per-crossing loss derived from the direction's: equal, or
/// the same Bernoulli probability to within the precision a resolved file writes it with (a
/// run directory's `experiment.toml` holds both, and is read back by `ncs report`).
fn same_loss(written: &LossConfig, derived: &LossConfig) -> bool {
    match (written, derived) {
        (LossConfig::Bernoulli(a), LossConfig::Bernoulli(b)) => {
            a.correlation == b.correlation
                && (a.probability.fraction() - b.probability.fraction()).abs() <= 1e-9
        }
        _ => written == derived,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_network_is_bounded_by_15_ms_and_2_dropouts() {
        let paper: NetworkSection = toml::from_str(
            "[downlink.profile.delay]\nbase = \"10ms\"\njitter = \"5ms\"\n\
             [downlink.profile.loss]\nmodel = \"pattern\"\npattern = \"011\"\n",
        )
        .unwrap();
        let bound = paper.worst_case();
        assert_eq!(bound.max_delay_ns, Some(15_000_000));
        assert_eq!(bound.max_consecutive_dropouts, Some(2));
        assert_eq!(longest_cyclic_run("1001"), Some(2)); // wraps around
        assert_eq!(longest_cyclic_run("11"), None);
        // Uplink loss falls on reports too, a normal jitter has no bound: not bounded here.
        let lossy: NetworkSection = toml::from_str(
            "[uplink.profile.loss]\nmodel = \"bernoulli\"\nprobability = \"1%\"\n\
             [downlink.profile.delay]\nbase = \"10ms\"\njitter = \"1ms\"\ndistribution = \"normal\"\n",
        )
        .unwrap();
        assert_eq!(lossy.worst_case(), NetworkBound::default());
        assert_eq!(NetworkSection::default().worst_case().max_delay_ns, Some(0));
    }

    #[test]
    fn the_effective_direction_is_the_crossing_times_the_crossings() {
        // The default scenario: 16 crossings of 1.09 ms +- 1.09 ms and 0.2 % loss each.
        let path: PathConfig = toml::from_str(
            "juggle = 15
[profile.delay]
base = \"1.09ms\"
jitter = \"1.09ms\"
\
             [profile.loss]
model = \"bernoulli\"
probability = \"0.2%\"
",
        )
        .unwrap();
        let e = path.effective();
        assert_eq!(e.crossings, 16);
        assert_eq!(e.mean_delay, Some(TimeDelta::from_micros(17_440)));
        assert_eq!(e.max_delay, Some(TimeDelta::from_micros(34_880)));
        let loss = e.loss.unwrap();
        assert!((loss - (1.0 - 0.998_f64.powi(16))).abs() < 1e-12, "{loss}");
        assert!(e.to_string().contains("loss 3.15 %"), "{e}");
    }

    #[test]
    fn a_per_direction_delay_and_loss_become_per_crossing_values() {
        let mut path: PathConfig = toml::from_str(
            "juggle = 15
delay = \"16ms\"
loss = \"3%\"
",
        )
        .unwrap();
        let mut problems = Vec::new();
        path.apply_per_direction("uplink", &mut problems);
        assert!(problems.is_empty(), "{problems:?}");
        assert_eq!(
            path.profile.delay.base.as_delta(),
            TimeDelta::from_millis(1)
        );
        let e = path.effective();
        assert_eq!(e.mean_delay, Some(TimeDelta::from_millis(16)));
        assert!((e.loss.unwrap() - 0.03).abs() < 1e-12, "{e}");
        // Applied again (a resolved file read back): the same, no conflict.
        let again = path.clone();
        path.apply_per_direction("uplink", &mut problems);
        assert!(problems.is_empty() && path == again, "{problems:?}");
        // Read back from its text, whose probability has fewer digits than the fraction.
        let mut reread: PathConfig = toml::from_str(&toml::to_string(&path).unwrap()).unwrap();
        reread.apply_per_direction("uplink", &mut problems);
        assert!(problems.is_empty(), "{problems:?}");
        // A profile that says otherwise is a problem.
        let mut both: PathConfig = toml::from_str(
            "loss = \"3%\"
[profile.loss]
model = \"bernoulli\"
probability = \"1%\"
",
        )
        .unwrap();
        both.apply_per_direction("downlink", &mut problems);
        assert_eq!(problems.len(), 1);
        assert_eq!(problems[0].key, "network.downlink.loss");
    }

    #[test]
    fn relay_bounds_default_to_the_engines_and_refuse_zero() {
        let default = NetworkSection::default();
        assert_eq!(default.relay.held_limit(), HeldLimit::DEFAULT);
        let set: NetworkSection =
            toml::from_str("[relay]\nmax-held-packets = 10\nmax-held-bytes = 5000\n").unwrap();
        assert_eq!(
            set.relay.held_limit(),
            HeldLimit {
                packets: 10,
                bytes: 5000
            }
        );
        let zero: NetworkSection = toml::from_str("[relay]\nmax-held-bytes = 0\n").unwrap();
        let mut problems = Vec::new();
        zero.check(&mut problems);
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(toml::from_str::<NetworkSection>("[relay]\nmax-held = 1\n").is_err());
    }
}
