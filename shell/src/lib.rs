//! The real-time shell of every ncs daemon.
#![forbid(unsafe_code)]

pub mod actuator;
pub mod clock_service;
pub mod controller;
pub mod daq_client;
pub mod exit;
pub mod io_error;
pub mod logging;
pub mod node_setup;
pub mod plant;
pub mod realtime;
pub mod receive;
pub mod relay;
pub mod run;
pub mod sensor;
pub mod signal;
pub mod stats;
pub mod time_base;

pub use daq_client::{ClientCounters, VirtualDaq, VirtualDaqConfig};
pub use exit::{ExitStatus, Failure, daemon_main};
pub use run::{RunEnd, StartMode};
pub use time_base::TimeBase;
