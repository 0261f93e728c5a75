//! The names of the control strategies, as the experiment file writes them.

use serde::{Deserialize, Serialize};

/// Which control strategy the node runs.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum StrategyKind {
    /// The thesis's strategy: GPC with estimation of missing outputs, delay-dependent horizon,
    /// the whole sequence `u(k..k+Hu)` sent each tick.
    #[default]
    GpcNcs,
    /// The same GPC used naively over the network: only `u(k)` is sent.
    GpcLocal,
    /// A remote PID per channel: only `u(k)` is sent.
    Pid,
    /// The thesis's Ch. 4 constrained state-space MPC on full state packets: the whole plan
    /// `u(k..k+H-1)` sent each tick.
    Mpc,
    /// The paper's robust H-infinity tracking law `u = K1 x_p(i_k h) + K2 x_r(i_k h)` on full
    /// state packets, the newest sample only: `u` held at the actuator, or a short predicted
    /// sequence (`controller.hinf.sequence-length`).
    Hinf,
    /// The thesis's Ch. 7 I-PD servo of (7.1) with its dead-band term, per channel: only `u(k)`
    /// is sent.
    Servo,
}

impl StrategyKind {
    /// The name as written in the file.
    pub fn as_str(self) -> &'static str {
        match self {
            StrategyKind::GpcNcs => "gpc-ncs",
            StrategyKind::GpcLocal => "gpc-local",
            StrategyKind::Pid => "pid",
            StrategyKind::Mpc => "mpc",
            StrategyKind::Hinf => "hinf",
            StrategyKind::Servo => "servo",
        }
    }
}

impl std::fmt::Display for StrategyKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}
