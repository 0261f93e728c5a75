//! `[supervisor]`: the supervisor node of thesis Fig. 7.3, which runs the servo's supervision
//! (attribute extractor, performance evaluator, MRAFC, selector) away from the controller when
//! `[controller.servo] supervision = "remote"`. What it supervises (the control mode, the
//! reference model, the selector's options) is the controller's section; here is only how it
//! copes with its network link (`[network.supervisor]`).

use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::error::Problem;

/// The `[supervisor]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SupervisorSection {
    /// How long a servo tick waits for older ones overtaken on the way before the history is
    /// fed on in tick order.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_reorder", with = "ncs_protocol::unit_serde::delta")]
    pub reorder: TimeDelta,
    /// The longest run of lost ticks a step's window may have and still be evaluated (shorter
    /// runs are filled with the previous tick's values).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_max_gap", with = "ncs_protocol::unit_serde::delta")]
    pub max_gap: TimeDelta,
    /// How long a decision may take to show in the controller's ticks before it is sent again.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default = "default_resend", with = "ncs_protocol::unit_serde::delta")]
    pub resend: TimeDelta,
    /// Sends of a decision after the first.
    #[serde(default = "default_retries")]
    pub retries: u32,
}

fn default_reorder() -> TimeDelta {
    TimeDelta::from_millis(25)
}
fn default_max_gap() -> TimeDelta {
    TimeDelta::from_millis(50)
}
fn default_resend() -> TimeDelta {
    TimeDelta::from_millis(300)
}
fn default_retries() -> u32 {
    3
}

impl Default for SupervisorSection {
    /// 25 ms of reordering, 50 ms the longest gap, a resend after 300 ms, three retries.
    fn default() -> Self {
        SupervisorSection {
            reorder: default_reorder(),
            max_gap: default_max_gap(),
            resend: default_resend(),
            retries: default_retries(),
        }
    }
}

impl SupervisorSection {
    pub(crate) fn check(&self, problems: &mut Vec<Problem>) {
        for (name, value) in [
            ("reorder", self.reorder),
            ("max-gap", self.max_gap),
            ("resend", self.resend),
        ] {
            if value.as_nanos() < 0 {
                problems.push(Problem::new(
                    format!("supervisor.{name}"),
                    "a duration of 0 s or more",
                    ncs_protocol::duration_text::format_duration(value),
                ));
            }
        }
    }
}
