//! The actuator node: buffers control sequences by step and applies the current one, with safe
//! fallbacks.
//!
//! This crate is the node's sans-IO core. The controller sends whole predicted input sequences
//! (plans) because the network may delay or lose the next one; the actuator keeps them in a
//! buffer indexed by step and applies, at its tick `k`, the input the newest plan holds for `k`
//! (`reference/thesis-ch3.md` §10, `thesis-ch2-4.md` §3.6). Around that rule sits what a real
//! plant needs: fallbacks when the buffer runs dry, a watchdog, an emergency stop, input and
//! rate limits, and the refusal of anything non-finite or foreign. With `[actuator] apply =
//! "on-arrival"` it also applies the newest plan at once when it arrives, as the paper's
//! event-driven zero-order hold does (`reference/paper-hinf-tracking.md` §1.3 A2; see
//! [`actuator`]).
//!
//! * [`plan_buffer`]: the per-slot newest-wins buffer (order-independent by construction);
//! * [`actuator`]: the core that ticks, measures `tau_ca` and reports;
//! * [`command`]: lifecycle commands and states (Start/Stop/Hold/EmergencyStop/Resume);
//! * [`plan`], [`config`]: the received plan and the `[actuator]` section;
//! * the real-time shell around the core (receive thread, ticker, DAQ, reports, traces) is
//!   `ncs_shell::actuator`; the `actuator-node` binary in the `ncs` package wires the two.
//!
//! Driving the core (the shell owns the clock, the sockets and the DAQ):
//!
//! ```no_run
//! use actuator_node::{ActuatorConfig, ActuatorCore, Command, Plan};
//! use ncs_protocol::time::{RefTime, TimeDelta};
//!
//! # fn now() -> RefTime { RefTime::from_nanos(0) }
//! # fn write_daq(_: &[f64]) {}
//! # fn received() -> Option<(Plan, u32, RefTime)> { None }
//! # fn report(_: &actuator_node::TickOutput) {}
//! let mut core = ActuatorCore::new(ActuatorConfig::default(), 7)?;
//! let epoch = now();
//! let start = core.handle_command(Command::Start { epoch, period: TimeDelta::from_millis(10) }, now());
//! if let Ok(outcome) = start {
//!     if let Some(inputs) = outcome.apply_now { write_daq(&inputs) }
//! }
//! for k in 0u64.. {
//!     // Between ticks: hand over every plan as it arrives.
//!     while let Some((plan, run_id, sent_at)) = received() {
//!         // Refusals are counted; with apply = "on-arrival" a newest plan acts at once.
//!         if let Ok(outcome) = core.handle_plan(&plan, run_id, sent_at, now())
//!             && outcome.applied_now.is_some()
//!         {
//!             write_daq(core.last_applied());
//!         }
//!     }
//!     // At epoch + k h:
//!     let tick = core.handle_tick(k, now());
//!     write_daq(&tick.applied);
//!     report(&tick); // ActuatorReport to the controller, and a trace row
//! }
//! # Ok::<(), actuator_node::config::ConfigError>(())
//! ```
#![forbid(unsafe_code)]

pub mod actuator;
pub mod command;
pub mod config;
pub mod plan;
pub mod plan_buffer;
pub mod record;
pub mod report;

pub use actuator::{
    ActuatorCore, ActuatorCounters, AppliedOnArrival, InputSource, PlanOutcome, TickOutput,
};
pub use command::{ActuatorState, Command, CommandError, CommandOutcome, SafeReason};
pub use config::{ActuatorConfig, ApplyMode, ConfigError, Fallback};
pub use plan::{Plan, PlanError};
pub use plan_buffer::{InsertReport, PlanBuffer, Slot};
pub use report::applied_source;
