//! What the commands print on stdout, written so that a closed pipe (`ncs report --json |
//! head`) ends the output quietly instead of panicking.
//!
//! `println!` panics when stdout is a pipe whose reader has gone (the Rust runtime ignores
//! SIGPIPE, so the write fails with `EPIPE`). Every binary prints through [`print`] (or the
//! [`out!`](crate::out) and [`outln!`](crate::outln) macros) instead: a broken pipe stops the
//! output, the command goes on and exits with its own status, and any other write error is
//! logged once.

use std::fmt;
use std::io::{self, Write as _};
use std::sync::atomic::{AtomicBool, Ordering};

/// Set once stdout has failed: nothing more is written.
static CLOSED: AtomicBool = AtomicBool::new(false);

/// Writes `args` to stdout and flushes it. A reader that has gone (`EPIPE`) or any other
/// failure closes the output for the rest of the process; only a failure other than a
/// broken pipe is logged.
pub fn print(args: fmt::Arguments<'_>) {
    if CLOSED.load(Ordering::Relaxed) {
        return;
    }
    let mut out = io::stdout().lock();
    if let Err(e) = out.write_fmt(args).and_then(|()| out.flush()) {
        CLOSED.store(true, Ordering::Relaxed);
        if e.kind() != io::ErrorKind::BrokenPipe {
            tracing::warn!("stdout: {e}; nothing more is printed");
        }
    }
}

/// Whether stdout has been closed by a failed write.
pub fn closed() -> bool {
    CLOSED.load(Ordering::Relaxed)
}

/// `print!` to stdout that never panics (see [`print`]).
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::stdout::print(::std::format_args!($($arg)*))
    };
}

/// `println!` to stdout that never panics (see [`print`]).
#[macro_export]
macro_rules! outln {
    () => {
        $crate::stdout::print(::std::format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::stdout::print(::std::format_args!("{}\n", ::std::format_args!($($arg)*)))
    };
}
