//! One way to install the tracing subscriber, shared by all daemons and tools.
//!
//! Filter from `RUST_LOG` when set, else the given default (the project default is `"warn"`:
//! a control daemon is quiet unless something is wrong). Output goes to
//! stderr, so that stdout stays free for JSON results, with colours only when stderr is a
//! terminal (the launch scripts send each daemon's stderr to a log file in the run directory).
//!
//! Logging never panics. A write to stderr can fail (the log file's disk is full, the pipe to
//! a launcher is closed), and `eprintln!`, which tracing-subscriber also uses for its own
//! write errors, panics then: with `panic = "abort"` one failed log line would kill a control
//! daemon. Log lines go through [`LogWriter`] instead, which drops a line it cannot write and
//! counts it ([`dropped_lines`]), and [`print_error`] is the daemons' `eprintln!`.

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicU64, Ordering};

use tracing_subscriber::EnvFilter;

/// Log lines dropped because stderr could not take them.
static DROPPED_LINES: AtomicU64 = AtomicU64::new(0);

/// Log lines (and [`print_error`] messages) dropped so far because stderr failed.
pub fn dropped_lines() -> u64 {
    DROPPED_LINES.load(Ordering::Relaxed)
}

/// Stderr that never fails: a line it cannot write is dropped and counted.
#[derive(Debug, Clone, Copy, Default)]
pub struct LogWriter;

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if std::io::stderr().write_all(buf).is_err() {
            DROPPED_LINES.fetch_add(1, Ordering::Relaxed);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        let _ = std::io::stderr().flush();
        Ok(())
    }
}

/// Writes one line to stderr, as `eprintln!` does, but drops and counts it if stderr fails.
pub fn print_error(line: std::fmt::Arguments<'_>) {
    if writeln!(std::io::stderr(), "{line}").is_err() {
        DROPPED_LINES.fetch_add(1, Ordering::Relaxed);
    }
}

/// The project's default filter.
pub const DEFAULT_FILTER: &str = "warn";

/// Installs a stderr `fmt` subscriber filtered by `RUST_LOG`, or by `default_filter` when
/// `RUST_LOG` is unset or invalid. Calling it twice is harmless (the second call does nothing
/// and returns `false`).
pub fn init(default_filter: &str) -> bool {
    let filter = EnvFilter::try_from_default_env()
        .or_else(|_| EnvFilter::try_new(default_filter))
        .unwrap_or_else(|_| EnvFilter::new(DEFAULT_FILTER));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(|| LogWriter)
        .with_ansi(std::io::stderr().is_terminal())
        .log_internal_errors(false)
        .try_init()
        .is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn second_init_is_a_no_op() {
        // The first call installs it (at "error", to keep other tests' expected warnings out of
        // the test output); after that it must report `false`, not panic.
        let _ = init("error");
        assert!(!init("debug"));
    }
}
