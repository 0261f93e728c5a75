//! The real-time shell of every ncs daemon: everything between the sans-IO cores and the
//! operating system.
//!
//! The cores (`sensor-node`, `actuator-node`, `controller-node`, `plant-sim`, `netem-relay`'s
//! engine, `clocksync`'s client, `ncs-daq`'s server) take explicit time and bytes and return
//! what to do; they depend on no socket, thread, file or clock, and `.ci/check-sans-io` keeps it
//! so. This crate is where those things happen, written once for every daemon:
//!
//! - [`receive`]: the node socket (kernel receive stamps, a read timeout) and the receive
//!   thread ([`receive::ReceiveThread`]) that stamps each datagram, maps it to reference time
//!   and hands it over;
//! - [`trace_file`]: the trace file every daemon and the testbed write (flushes by row time,
//!   so a killed node loses at most half a second of rows; a failed write, a full disk, closes
//!   the trace without stopping the run, and the stats list it as incomplete);
//! - [`run`]: when a run starts ([`StartMode`]) and how it ended ([`RunEnd`]);
//! - [`time_base`] and [`clock_service`]: the node's mapping to reference time, kept current by
//!   the clocksync client running in its own threads;
//! - [`stats`]: the stats file, written once at the end with the node's `clock-sync` record;
//! - [`daq_client`]: the virtual DAQ client ([`VirtualDaq`]), sockets and retries over
//!   `ncs-daq`'s wire format;
//! - [`io_error`], [`logging`], [`signal`], [`realtime`]: the failures, log rules, signal flags
//!   and real-time set-up every daemon uses;
//! - [`run_root`]: where run directories and the web service's store go by default;
//! - [`run_control`]: run control as the supervisor sends it (`ncs start`, `ncs send`);
//! - [`stdout`]: what the commands print, without a panic when the pipe is closed;
//! - [`telemetry`]: the live telemetry thread the controller and the actuator share (a bounded
//!   queue from the tick, the node's window, a codec and a non-blocking socket of its own);
//! - [`node_setup`] and [`exit`]: from the experiment file to a daemon's configuration, and the
//!   one `main` ([`daemon_main`]) with the exit codes (0, 1, 64, 78).
//!
//! One module per daemon sits on top of these: [`sensor`], [`actuator`], [`controller`],
//! [`plant`], [`relay`] and [`supervisor_node`], each with that daemon's loop, trace writer, stats type and file
//! names. They are modules of one crate rather than a shell crate per node because they share
//! most of the above, and because the virtual-time testbed writes the same files as the
//! daemons and takes their record types from here (`docs/development/code-structure.md`).
#![forbid(unsafe_code)]

pub mod actuator;
pub mod clock_service;
pub mod controller;
pub mod daq_client;
pub mod exit;
pub mod exit_code;
pub mod io_error;
pub mod logging;
pub mod node_setup;
pub mod plant;
pub mod realtime;
pub mod receive;
pub mod relay;
pub mod run;
pub mod run_control;
pub mod run_root;
pub mod sensor;
pub mod signal;
pub mod stats;
pub mod stdout;
pub mod supervisor_node;
pub mod telemetry;
pub mod time_base;
pub mod trace_file;

pub use daq_client::{ClientCounters, VirtualDaq, VirtualDaqConfig};
pub use exit::{ExitStatus, Failure, daemon_main};
pub use run::{RunEnd, StartMode};
pub use time_base::TimeBase;
