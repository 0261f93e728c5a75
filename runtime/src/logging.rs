//! One way to install the tracing subscriber, shared by all daemons and tools.
//!
//! Filter from `RUST_LOG` when set, else the given default (the project default is `"warn"`,
//! STYLE.md rule 20: a control daemon must be quiet unless something is wrong). Output goes to
//! stderr, so that stdout stays free for JSON results, with colours only when stderr is a
//! terminal (the launch scripts send each daemon's stderr to a log file in the run directory).

use std::io::IsTerminal;

use tracing_subscriber::EnvFilter;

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
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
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
