//! The web tier of ncs: the thesis's web server and middle server (thesis §6.3 to §6.5) in
//! one process.
//!
//! - [`store`]: users, sessions, bookings and the audit log in SQLite.
#![forbid(unsafe_code)]

pub mod store;
