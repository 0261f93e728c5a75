//! `[run]`: what every engine needs to know about a run: its name, length, control period and
//! seed.

use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::error::Problem;
use crate::units;

/// The `[run]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct RunSection {
    /// A short name, used in the run directory's name.
    #[serde(default = "default_name")]
    pub name: String,
    /// How long the run lasts.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_duration", with = "units::duration")]
    pub duration: TimeDelta,
    /// The control period `h`: sensor packets, control and actuation all tick at `epoch + k*h`.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_period", with = "units::duration")]
    pub period: TimeDelta,
    /// Seed of every random draw in the run (noise, network impairments, clock errors).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Run identifier carried in every packet, so that packets of another run are refused.
    /// Defaults to a value derived from the name and seed.
    #[serde(default)]
    pub run_id: Option<u32>,
}

fn default_name() -> String {
    "experiment".to_owned()
}
fn default_duration() -> TimeDelta {
    TimeDelta::from_millis(20_000)
}
fn default_period() -> TimeDelta {
    TimeDelta::from_millis(10)
}
fn default_seed() -> u64 {
    1
}

impl Default for RunSection {
    fn default() -> Self {
        RunSection {
            name: default_name(),
            duration: default_duration(),
            period: default_period(),
            seed: default_seed(),
            run_id: None,
        }
    }
}

impl RunSection {
    /// The run id: the configured one, or an FNV-1a hash of name and seed (stable across
    /// versions and platforms, unlike `std`'s hasher).
    pub fn effective_run_id(&self) -> u32 {
        if let Some(id) = self.run_id {
            return id;
        }
        let mut hash: u32 = 0x811c_9dc5;
        for byte in self.name.bytes().chain(self.seed.to_le_bytes()) {
            hash ^= u32::from(byte);
            hash = hash.wrapping_mul(0x0100_0193);
        }
        hash
    }

    /// Number of control steps in the run.
    pub fn steps(&self) -> u64 {
        if self.period.as_nanos() <= 0 {
            return 0;
        }
        (self.duration.as_nanos() / self.period.as_nanos()) as u64
    }

    pub(crate) fn check(&self, problems: &mut Vec<Problem>) {
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            problems.push(Problem::new(
                "run.name",
                "a non-empty name of letters, digits, '-', '_' or '.'",
                format!("{:?}", self.name),
            ));
        }
        let period = self.period.as_nanos();
        if !(10_000..=10_000_000_000).contains(&period) {
            problems.push(Problem::new(
                "run.period",
                "a period from 10us to 10s",
                units::format_duration(self.period),
            ));
        }
        if self.duration.as_nanos() <= 0 || (period > 0 && self.duration.as_nanos() < period) {
            problems.push(Problem::new(
                "run.duration",
                "a duration of at least one period",
                units::format_duration(self.duration),
            ));
        }
    }
}
