//! The web tier's supervision logic, sans-IO: who may watch, who holds the control token of
//! the plant, who waits for it, for how long a holder keeps it, the booked slots, the login
//! rate limit, and one audit [`Event`] for every transition.
//!
//! The thesis's middle server (thesis Ch. 6, Table 6.2) grants one user at a time the right to
//! change a system's parameters and main states, first come first served among the users of
//! the highest access level, passes it to the longest-waiting eligible user when the holder
//! leaves, and drops clients whose keep-alive lapses. This crate is that logic with the
//! extensions the issue asks for: a maximum hold time with warnings, extension while nobody
//! waits, explicit release, administrator pre-emption and booked slots.
//!
//! # How to drive it
//!
//! Time is a [`Time`] (milliseconds since the Unix epoch) passed into every call; the core
//! reads no clock. The shell:
//!
//! - calls `handle_*` for each input (a login connects a client, a request, a release, a
//!   keep-alive, a booking, a command to authorize) with the current time;
//! - calls [`Supervisor::handle_timeout`] when [`Supervisor::poll_timeout`] is due (every
//!   `handle_*` also processes whatever fell due before its `now`, in time order, so a late
//!   timer never reorders events);
//! - drains [`Supervisor::poll_event`] after each call into the audit log and the users'
//!   notices.
#![forbid(unsafe_code)]

pub mod event;
pub mod level;
pub mod login;
pub mod refusal;
pub mod supervisor;
pub mod time;

pub use event::{DisconnectReason, Event, EventKind, GrantReason, ReleaseReason};
pub use level::Level;
pub use login::{LoginLimiter, LoginLimits};
pub use supervisor::{
    Booking, BookingId, ClientId, ClientView, CommandClass, Config, ConfigError, Grant, HolderView,
    QueueEntry, Refusal, Supervisor,
};
pub use time::Time;
