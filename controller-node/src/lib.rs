//! The controller node.
#![forbid(unsafe_code)]
