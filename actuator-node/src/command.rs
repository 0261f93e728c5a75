//! Operator and supervisor commands, and the actuator's lifecycle states.
//!
//! ```text
//! state \ event   Start      Stop      Hold      EmergencyStop  Resume         watchdog
//! Idle            Running    -         refused   Safe           -              -
//! Running         (same: -)  Stopped   Holding   Safe           -              Safe
//! Holding         (same: -)  Stopped   -         Safe           Running        suspended
//! Safe (latched)  refused    stays     refused   Safe           interrupted    -
//! Stopped         Running    -         refused   Safe           -              -
//! ```
//! ("-": accepted, no change; "interrupted": the state Safe was entered from, Holding
//! resuming as Running; a Start with a different schedule while running is refused.)
//!
//! * **Start { epoch, period }** begins a run: ticks are at `epoch + k * period` in reference
//!   time. Accepted from `Idle` or `Stopped`; the buffer is emptied and the watchdog starts from
//!   `max(epoch, now)`. Repeating the same Start while running is harmless; a different one is
//!   refused (stop first). Refused while latched in `Safe`.
//! * **Stop** ends the run: the safe input is applied at once and plans are refused. It does not
//!   release a latched safe state (the latch is there so that only an explicit Resume can
//!   restart motion).
//! * **Hold** freezes the actuator at the value it applied last: every tick applies exactly that
//!   value (source `Hold`), plans are refused and counted, the buffer is emptied, and the
//!   watchdog is suspended (the operator has taken over; no plans are expected). Stop and
//!   EmergencyStop still act. Only from `Running`.
//! * **EmergencyStop** enters the safe state at once from any state: the safe input is applied
//!   immediately (not at the next tick), without rate limiting, the buffer is emptied, and the
//!   state is latched.
//! * **Resume** leaves `Safe` or `Holding`: back to the state the safe state interrupted
//!   (`Running` for a running or holding actuator, `Idle` or `Stopped` otherwise) with an empty
//!   buffer and the watchdog restarted from the time of the Resume, so that plans
//!   computed before the stop can never be applied after it. In other states it does nothing.

use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{NodeRunState, RunControl};
use serde::{Deserialize, Serialize};

/// A command to the actuator core.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Command {
    /// Begin a run with this tick schedule.
    Start {
        /// Reference time of step 0.
        epoch: RefTime,
        /// Step period h.
        period: TimeDelta,
    },
    /// End the run; apply the safe input.
    Stop,
    /// Freeze at the last applied value; ignore plans until Resume.
    Hold,
    /// Apply the safe input now and latch.
    EmergencyStop,
    /// Leave Safe or Holding.
    Resume,
}

impl Command {
    /// Short name for logs and errors.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Start { .. } => "start",
            Command::Stop => "stop",
            Command::Hold => "hold",
            Command::EmergencyStop => "emergency-stop",
            Command::Resume => "resume",
        }
    }
}

impl From<RunControl> for Command {
    /// The core's command for a run-control message.
    fn from(control: RunControl) -> Command {
        match control {
            RunControl::Start { epoch, period } => Command::Start { epoch, period },
            RunControl::Stop => Command::Stop,
            RunControl::Hold => Command::Hold,
            RunControl::EmergencyStop => Command::EmergencyStop,
            RunControl::Resume => Command::Resume,
        }
    }
}

/// Why the actuator is in its safe state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SafeReason {
    /// No fresh plan for `watchdog`.
    Watchdog,
    /// An EmergencyStop command.
    EmergencyStop,
}

/// The actuator's lifecycle state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActuatorState {
    /// No run yet: applies the safe input, refuses plans.
    Idle,
    /// Applying plans.
    Running,
    /// Frozen at the last applied value by a Hold command.
    Holding,
    /// Latched in the safe input until Resume.
    Safe(SafeReason),
    /// Run ended: applies the safe input, refuses plans.
    Stopped,
}

impl ActuatorState {
    /// Short name for logs and errors.
    pub fn name(&self) -> &'static str {
        match self {
            ActuatorState::Idle => "idle",
            ActuatorState::Running => "running",
            ActuatorState::Holding => "holding",
            ActuatorState::Safe(SafeReason::Watchdog) => "safe (watchdog)",
            ActuatorState::Safe(SafeReason::EmergencyStop) => "safe (emergency stop)",
            ActuatorState::Stopped => "stopped",
        }
    }

    /// The state as a run-control acknowledgement reports it.
    pub fn acknowledged(&self) -> NodeRunState {
        match self {
            ActuatorState::Idle => NodeRunState::Idle,
            ActuatorState::Running => NodeRunState::Running,
            ActuatorState::Holding => NodeRunState::Holding,
            ActuatorState::Safe(SafeReason::Watchdog) => NodeRunState::WatchdogSafe,
            ActuatorState::Safe(SafeReason::EmergencyStop) => NodeRunState::EmergencyStopped,
            ActuatorState::Stopped => NodeRunState::Stopped,
        }
    }
}

/// Why a command was refused (the state is unchanged; the refusal is counted).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CommandError {
    /// The command does not apply in this state.
    #[error("{command} is not allowed while {state}")]
    NotAllowed {
        /// The command.
        command: &'static str,
        /// The current state.
        state: &'static str,
    },
    /// A Start with a different schedule arrived during a run.
    #[error("already running with another schedule; stop first")]
    AlreadyRunning,
    /// The period of a Start is not positive.
    #[error("start period must be positive, got {0:?}")]
    InvalidPeriod(TimeDelta),
}

/// What a command did.
#[derive(Clone, Debug, PartialEq)]
#[must_use = "apply_now must be written to the DAQ at once"]
pub struct CommandOutcome {
    /// The state after the command.
    pub state: ActuatorState,
    /// When set, the shell must write these inputs to the DAQ immediately (Stop and
    /// EmergencyStop do not wait for the next tick).
    pub apply_now: Option<Vec<f64>>,
}
