//! Plant models stepped in explicit time, and the virtual DAQ that exposes them.
#![forbid(unsafe_code)]
