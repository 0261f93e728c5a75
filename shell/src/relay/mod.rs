//! The relay daemon: UDP flows `listen -> forward` through the impairment engine, in real time.
//!
//! Why it is built this way:
//!
//! - **The receive path never sleeps.** One blocking receive thread per socket hands each
//!   datagram, stamped by the kernel when it arrived ([`ncs_runtime::socket`]), to the flow
//!   direction's [`Impairment`](netem_relay::Impairment) engine and sends whatever is due at
//!   once (a zero-delay profile adds no thread hand-off). Everything delayed waits in the engine's
//!   time-ordered release queue.
//! - **One precise release thread** serves every engine: it waits on a condition variable
//!   while the next release is far (so an arrival with an earlier release wakes it), then
//!   sleeps to the absolute deadline with `clock_nanosleep(TIMER_ABSTIME)` plus a short spin
//!   ([`ncs_runtime::ticker::sleep_until`]). Its lateness is measured per direction
//!   (`send-lateness` in the stats).
//! - **Sends happen under the direction's lock**, so two threads releasing packets of the same
//!   direction cannot reorder them between the engine and the socket.
//! - **Bidirectional:** datagrams from senders to `listen` go to `forward` through the flow's
//!   forward path; datagrams from `forward` (replies) go back to the last sender through the
//!   reverse path. The forward-side socket is connected to `forward`, so only its replies are
//!   accepted and an ICMP port-unreachable shows up as an error (logged once per interval).
//! - **Juggling** (thesis Ch. 2-3): with a peer configured, a path with `juggle = N` bounces
//!   each packet N times between this hop and its peer before delivery, each bounce a real UDP
//!   send carrying a [`hop_header::HopHeader`]; each crossing (entry, then every bounce's
//!   arrival) passes the path's engine at the hop that receives it. The hop that holds the
//!   packet after the last bounce strips the header and delivers it.
//! - **The juggling socket trusts only the peer.** A hop header says where a packet goes, so
//!   a datagram from anyone else would make the relay a reflector (deliver any payload to any
//!   address from its own port), inject into a flow, or start an endless ping-pong between the
//!   hops. Hop packets are accepted only from the configured peer address; a header may carry
//!   fewer bounces than the path's juggle count (the entry hop made the first); a reverse
//!   packet is delivered only to the flow's last sender. Everything else is counted by cause
//!   and dropped. A sender that can forge the peer's source address (root on a host on the
//!   path) is not kept out; the bounce cap bounds what it can start.
//! - **Memory is bounded.** Each engine holds at most [`netem_relay::HeldLimit`] (default
//!   1 000 000 packets and 256 MiB of payload), so a long delay at a high rate drops at the
//!   tail, counted, instead of growing until the allocator fails. Drops the kernel makes at a
//!   full receive buffer are read from `SO_RXQ_OVFL` and reported too (`kernel-drops`).
//! - **Live control** ([`control`]): HTTP on loopback, because both consumers already speak it:
//!   `curl` for people and scripts, Prometheus for dashboards (its text format is served over
//!   HTTP); no client tool to write. The server is `axum` on a current-thread tokio runtime in
//!   a thread of its own, apart from the forwarding threads. Changes need a bearer token
//!   ([`control_access`]).
//! - **Layers:** [`snapshot`] (the counters as plain values) sits below both the forwarder that
//!   fills it and [`metrics`] that presents it; the control server sits above the forwarder,
//!   and [`Relay`] (in `running`) above both, so no two of these modules import each other.
//!
//! Configuration is plain values ([`RelayConfig`]); the `netem-relay` binary builds it from the
//! experiment file's `[network]` section or from flags.

mod config;
mod control;
pub mod control_access;
mod forwarder;
pub mod hop_header;
pub mod metrics;
mod rate_limited;
mod running;
pub mod setup;
pub mod snapshot;

pub use control_access::{ControlAccess, ControlToken};
pub use forwarder::RelayHandle;
pub use hop_header::Direction;
pub use rate_limited::RateLimited;
pub use running::Relay;
pub use snapshot::{
    ControlSnapshot, DirectionSnapshot, FlowSnapshot, JuggleSnapshot, RelaySnapshot,
};

pub use config::{
    DaemonError, FlowConfig, Hop, JuggleConfig, MAX_UDP_PAYLOAD, PathImpairment, RelayConfig,
};
