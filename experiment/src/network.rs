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

use netem_relay::{Profile, ScheduleConfig};
use serde::{Deserialize, Serialize};

use crate::error::Problem;

/// One direction of the loop's network.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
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
}

/// The `[network]` section.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct NetworkSection {
    /// Plant side to controller (sensor samples, actuator reports).
    #[serde(default)]
    pub uplink: PathConfig,
    /// Controller to actuator (control sequences).
    #[serde(default)]
    pub downlink: PathConfig,
}

impl NetworkSection {
    pub(crate) fn check(&self, problems: &mut Vec<Problem>) {
        for (name, path) in [("uplink", &self.uplink), ("downlink", &self.downlink)] {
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
    }
}
