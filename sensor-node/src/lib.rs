//! The sensor node: samples, filters, time-stamps and sends measurements.
#![forbid(unsafe_code)]
