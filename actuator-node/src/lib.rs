//! The actuator node: buffers control sequences by step and applies the current one, with safe fallbacks.
#![forbid(unsafe_code)]
