//! One time base for every node: least-squares offset and drift from request/reply timestamps.
//!
//! The loop (`docs/development/code-structure.md`, Timescales) stamps every packet and schedules every tick in *reference time*,
//! the reference node's monotonic clock. Each other node learns the affine map from its own
//! monotonic clock to reference time with the method of the thesis (Nilsson 1998, as used in
//! thesis §2.2.2): request/reply exchanges with a server on the reference node, and a
//! least-squares line `t_ref = m · t_local + c` through them. Beyond the thesis, samples are
//! gated by round-trip time and cleaned of outliers, every estimate reports its uncertainty,
//! and a new estimate is slewed in so that reference time never jumps (least of all
//! backwards). The system clock is never stepped or slewed: the estimate is a mapping.
//!
//! Layout, sans-IO first:
//! * [`sample`]: one exchange's four timestamps, validated;
//! * [`fit`]: the centred least-squares line, and the thesis's algorithm verbatim;
//! * [`estimator`]: gate, fit, reject, report quality;
//! * [`envelope`]: minimum-delay envelopes (an alternative estimator, and a tighter bound);
//! * [`blend`]: the published, continuous, monotone clock;
//! * [`client`], [`server`]: the protocol cores, driven with explicit time;
//! * [`messages`]: the cores' request and reply.
//!
//! The library holds only cores. The shells around them are the `clocksync` binary of the
//! `ncs` package (serve, probe, demo) and `ncs_shell::clock_service`, which keeps a node
//! daemon's time base current for the whole run.
#![forbid(unsafe_code)]

pub mod blend;
pub mod client;
pub mod envelope;
pub mod estimator;
pub mod fit;
pub mod messages;
pub mod sample;
pub mod server;

pub use blend::{BlendConfig, BlendedClock};
pub use client::{Client, ClientAction, ClientConfig, Schedule};
pub use estimator::{Estimate, EstimatorConfig, Quality};
pub use sample::Sample;
pub use server::Server;
