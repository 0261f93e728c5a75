//! Wire format of ncs: the versioned envelope, the messages of the loop, authentication and
//! replay protection. No I/O.
#![forbid(unsafe_code)]

pub mod time;
