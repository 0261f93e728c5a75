//! One time base for every node: least-squares offset and drift from request/reply timestamps.
#![forbid(unsafe_code)]
