//! The binary's I/O shell around the sans-IO cores of the library.

pub mod demo;
pub mod probe;
pub mod report;
pub mod serve;
pub mod sim_clock;
pub mod wire;
