//! The one crate that touches syscalls: real-time ticker, clocks, socket setup, process setup.
