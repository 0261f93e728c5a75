//! The actuator node: buffers control sequences by step and applies the current one, with safe
//! fallbacks.
//!
//! This crate is the node's sans-IO core. The controller sends whole predicted input sequences
//! (plans) because the network may delay or lose the next one; the actuator keeps them in a
//! buffer indexed by step and applies, at its tick `k`, the input the newest plan holds for `k`
//! (thesis §3.1.7, and §4.1 for the Ch. 4 MPC). Around that rule sits what a real
//! plant needs: fallbacks when the buffer runs dry, a watchdog, an emergency stop, input and
//! rate limits, and the refusal of anything non-finite or foreign. With `[actuator] apply =
//! "on-arrival"` it also applies the newest plan at once when it arrives, as the paper's
//! event-driven zero-order hold does (paper §1, Assumption 2; see
//! [`actuator`]).
//!
//! * [`node`]: the datagram-level [`ActuatorNode`] that both engines drive: datagrams and
//!   commands in, the inputs to write, the encoded `ActuatorReport` and the trace records out;
//! * [`actuator`]: the plan-level core inside it, which ticks, measures `tau_ca` and reports;
//! * [`plan_buffer`]: the per-slot newest-wins buffer (order-independent by construction);
//! * [`command`]: lifecycle commands and states (Start/Stop/Hold/EmergencyStop/Resume);
//! * [`plan`], [`config`]: the checks of a received plan (the protocol's borrowed
//!   [`ncs_protocol::PlanView`]) and the `[actuator]` section;
//! * [`record`]: the records the node fills and the trace rows built from them and the
//!   engine's timing;
//! * [`telemetry`]: the live telemetry windows (applied input, buffer, fallback, watchdog and
//!   health, min/max decimated) the shell's telemetry thread sends to the web service;
//! * the engines around the node are `ncs_shell::actuator` (the real-time daemon: receive
//!   thread, ticker, DAQ, traces, stats) and the testbed's virtual-time engine; the
//!   `actuator-node` binary in the `ncs` package wires the daemon.
//!
//! Driving the node (the engine owns the clock, the sockets and the DAQ):
//!
//! ```no_run
//! use actuator_node::{ActuatorConfig, ActuatorNode, Command, ReportOutcome};
//! use ncs_protocol::CodecConfig;
//! use ncs_protocol::time::{RefTime, TimeDelta};
//!
//! # fn now() -> RefTime { RefTime::from_nanos(0) }
//! # fn write_daq(_: &[f64]) {}
//! # fn received() -> Option<(Vec<u8>, RefTime)> { None }
//! # fn send(_: &[u8]) {}
//! let period = TimeDelta::from_millis(10);
//! let mut node = ActuatorNode::new(ActuatorConfig::default(), CodecConfig::new(4, 7), period)?;
//! let mut out = [0u8; ncs_protocol::BUFFER_LEN];
//! let epoch = now();
//! if let Ok(start) = node.handle_command(now(), Command::Start { epoch, period }) {
//!     if let Some(inputs) = &start.apply_now { write_daq(inputs) }
//! }
//! for k in 0u64.. {
//!     // Between ticks: hand over every datagram as it arrives, stamped on arrival.
//!     while let Some((bytes, arrival)) = received() {
//!         // Refusals are counted; a Stop, an EmergencyStop or (apply = "on-arrival") a
//!         // newest plan brings an input to write at once.
//!         if let Ok(handled) = node.handle_datagram(arrival, &bytes)
//!             && let Some(inputs) = handled.write_now()
//!         {
//!             write_daq(inputs);
//!         }
//!     }
//!     // At epoch + k h:
//!     let tick = node.handle_tick(k, now());
//!     write_daq(&tick.applied);
//!     // Once the write has returned: the report to the controller.
//!     if let ReportOutcome::Send { len } = node.poll_report(now(), &mut out) {
//!         send(&out[..len]);
//!     }
//! }
//! # Ok::<(), actuator_node::config::ConfigError>(())
//! ```
#![forbid(unsafe_code)]

pub mod actuator;
pub mod command;
pub mod config;
pub mod node;
pub mod plan;
pub mod plan_buffer;
pub mod record;
pub mod report;
pub mod telemetry;

pub use actuator::{
    ActuatorCore, ActuatorCounters, AppliedOnArrival, InputSource, PlanOutcome, TickOutput,
};
pub use command::{ActuatorState, Command, CommandError, CommandOutcome, SafeReason};
pub use config::{
    ActuatorConfig, ApplyMode, ConfigError, Fallback, ReportTo, TauCaFrom, TauCaPlans,
};
pub use node::{ActuatorNode, DropReason, Handled, NodeCounters, NodeSnapshot, ReportOutcome};
pub use plan::PlanError;
pub use plan_buffer::{InsertReport, PlanBuffer, Slot};
pub use report::applied_source;
