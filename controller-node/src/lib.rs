//! The controller node: at every tick `k` it runs the configured control strategy on the
//! sensor samples and actuator reports that have arrived, and sends the actuator a
//! time-stamped control sequence.
//!
//! Split as every node is:
//!
//! - [`ControllerNode`] ([`node`]): the sans-IO core. Datagrams in with their arrival time,
//!   encoded `ControlSequence` datagrams out at each tick, a [`TickRecord`] per tick. The
//!   real-time daemon and the virtual-time testbed drive this same code.
//! - [`ControllerConfig`] ([`config`]): the experiment file's `[controller]` section; the
//!   strategies' settings are ncs-control's own config types.
//! - the real-time shell (receive thread with kernel stamps, ticker thread, CSV trace and JSON
//!   stats) is `ncs_shell::controller`.
//!
//! The strategies (`gpc-ncs`, `gpc-local`, `pid`, `mpc`, `hinf`) are ncs-control's laws, each
//! behind its [`ControlLaw`] trait; [`strategy`] builds the configured one, and [`switch`]
//! switches laws during a run (`[[controller.switch]]`) with a rate limit on the hand-over.
#![forbid(unsafe_code)]

pub mod command;
pub mod config;
pub mod kind;
pub mod node;
pub mod record;
pub mod run_state;
pub mod servo_state;
pub mod step_response;
pub mod strategy;
pub mod switch;
pub mod telemetry;

pub use config::{ConfigError, ControllerConfig, LoopShape, PidGains, PidSection, StrategyKind};
pub use ncs_control::law::{ControlLaw, ParameterError, ParameterInfo};
pub use node::{
    ActuatorView, ControllerNode, DropReason, Handled, NodeCounters, NodeSnapshot, RunState,
    Silence, SwitchError, TickOutcome,
};
pub use record::TickRecord;
pub use strategy::{NoPlan, PidCounters, StrategyCounters, StrategyInfo};
pub use switch::SwitchEntry;
