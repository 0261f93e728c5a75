//! A user-space network emulator with netem's semantics: the impairment engine (the relay
//! daemon around it is `ncs_shell::relay`).
//!
//! The engine ([`Impairment`]) is a sans-IO, seeded model of one direction of one flow: the
//! caller hands it datagrams with their arrival time and asks it which datagrams are due at a
//! given time. It never reads a clock, a socket or a global RNG, so the relay daemon drives it
//! from a precise release thread in real time and the testbed drives it in virtual time, with
//! the same results for the same seed.
//!
//! Each knob keeps Linux netem's meaning (read from `sch_netem.c` and iproute2's `tc`), with
//! documented exceptions where netem is known to be broken (delay correlation) or cannot do
//! what the thesis's experiments need (order preservation, byte-limited queues shared with cross
//! traffic, the FIFO step channel). `docs/netem-relay.md` lists each knob's semantics, every
//! difference from netem and the measured accuracy. [`tc::netem_command`] turns a profile into
//! the nearest `tc qdisc ... netem ...` command line and lists what the kernel cannot express.
//!
//! Around the engine: `ncs_shell::relay` runs it in real time behind UDP sockets (flows, the
//! precise release thread, juggling between two hops, the HTTP control socket; the
//! `netem-relay` binary of the `ncs` package wires it up), and [`probe`] is netprobe's sans-IO
//! core, which measures a path so that the engine can replay it as a delay trace.
//!
//! ```no_run
//! # use ncs_protocol::time::LocalTime;
//! # use netem_relay::{Impairment, Profile};
//! # fn now() -> LocalTime { LocalTime::from_nanos(0) }
//! # fn recv() -> Option<Vec<u8>> { None }
//! # fn send(_: &[u8]) {}
//! # fn sleep_until(_: Option<LocalTime>) {}
//! let profile: Profile = toml::from_str("[delay]\nbase = \"10ms\"\njitter = \"1ms\"").unwrap();
//! let mut engine = Impairment::<()>::new(profile, 1).unwrap();
//! loop {
//!     while let Some(datagram) = recv() {
//!         let _ = engine.handle_arrival(now(), datagram, ());
//!     }
//!     while let Some(out) = engine.poll_release(now()) {
//!         send(&out.payload);
//!     }
//!     sleep_until(engine.next_release_time());
//! }
//! ```
#![forbid(unsafe_code)]

mod correlated;
pub mod delay;
mod engine;
pub mod jitter;
mod link;
mod loss;
pub mod probe;
pub mod profile;
mod rng;
mod schedule;
pub mod stats;
pub mod tc;
mod trace_csv;
pub mod units;

pub use engine::{ArrivalOutcome, HeldLimit, Impairment, Released};
pub use profile::{ConfigError, ParseError, Profile, ScheduleConfig};
pub use stats::{DelayHistogram, DropCause, Fate, LogRecord, Stats};
pub use units::{Probability, Rate, Span};
