//! The virtual-time testbed: the daemons' very cores (plant, sensor, controller, actuator, the
//! relay's impairment engine as the links, clocksync with simulated clocks) driven by a
//! deterministic discrete-event engine, and the run reports (summary and plots) that serve
//! runs of the testbed and of the real daemons alike.
#![forbid(unsafe_code)]

pub mod engine;
pub mod report;
