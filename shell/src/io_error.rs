//! An I/O failure with what the daemon was doing when it happened.
//!
//! Every daemon sets up sockets, threads and files the same way and reports a failure as
//! "what was being done" with the operating system's error as its source, so that the message
//! a user sees names the step that failed (`writing out/sensor-stats.json: Permission denied`).

/// A file, socket or thread could not be set up or written.
#[derive(Debug, thiserror::Error)]
#[error("{what}")]
pub struct IoError {
    /// What was being done.
    pub what: String,
    /// Why it failed.
    #[source]
    pub source: std::io::Error,
}

/// `map_err` adapter: `file.write_all(..).map_err(io_error("writing the trace"))?`.
pub fn io_error(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> IoError {
    let what = what.into();
    move |source| IoError { what, source }
}

impl crate::exit::ExitStatus for IoError {}
