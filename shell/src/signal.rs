//! SIGINT and SIGTERM (and the relay's SIGHUP) as flags the serving loop polls.
//!
//! A daemon that cannot wait for `Stop` (the plant: its physics must end cleanly so the trace
//! and stats are complete) ends its run when the flag goes up; a second signal while the flag
//! is up exits the process at once (code 1), for an operator who does not want to wait.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use crate::io_error::{IoError, io_error};

/// A flag raised by the first SIGINT or SIGTERM.
pub fn shutdown_flag() -> Result<Arc<AtomicBool>, IoError> {
    let shutdown = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(signal, 1, Arc::clone(&shutdown))
            .and_then(|_| signal_hook::flag::register(signal, Arc::clone(&shutdown)))
            .map_err(io_error(format!(
                "installing the handler for signal {signal}"
            )))?;
    }
    Ok(shutdown)
}

/// A flag raised by SIGHUP (the relay re-reads its file); the loop lowers it when it has.
pub fn hangup_flag() -> Result<Arc<AtomicBool>, IoError> {
    let hangup = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGHUP, Arc::clone(&hangup))
        .map_err(io_error("installing the SIGHUP handler"))?;
    Ok(hangup)
}
