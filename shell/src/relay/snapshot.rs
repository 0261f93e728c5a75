//! What a running relay reports: every counter of every flow direction and of the juggling
//! socket, as plain serde values.
//!
//! These types sit below both the forwarder that fills them and the readers that present them
//! (the control server's JSON, the Prometheus text in [`super::metrics`]), so neither reader
//! needs the forwarder's threads and sockets to describe a snapshot.

use std::net::SocketAddr;

use netem_relay::{DelayHistogram, HeldLimit, Stats};
use serde::Serialize;

/// Counters of one direction of a flow (relay-level; the engine has its own).
#[derive(Debug, Clone, Copy, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub(super) struct Counters {
    pub(super) received: u64,
    pub(super) oversize: u64,
    pub(super) delivered: u64,
    pub(super) delivered_bytes: u64,
    pub(super) bounces_sent: u64,
    pub(super) bounces_received: u64,
    pub(super) send_errors: u64,
    pub(super) no_sender: u64,
    pub(super) forward_unreachable: u64,
    pub(super) kernel_drops: u64,
}

/// All counters of a relay.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct RelaySnapshot {
    /// Seconds since start.
    pub uptime_s: f64,
    /// Per flow.
    pub flows: Vec<FlowSnapshot>,
    /// The juggling socket, if any.
    pub juggle: Option<JuggleSnapshot>,
    /// The control socket, if any.
    pub control: Option<ControlSnapshot>,
}

/// One flow's counters.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct FlowSnapshot {
    /// Name.
    pub name: String,
    /// Id in hop headers.
    pub id: u16,
    /// Bound listen address.
    pub listen: Option<SocketAddr>,
    /// Forward address.
    pub forward: SocketAddr,
    /// Where replies go.
    pub last_sender: Option<SocketAddr>,
    /// Listen side to forward side.
    pub forward_path: DirectionSnapshot,
    /// Forward side to the last sender.
    pub reverse_path: DirectionSnapshot,
}

/// One direction's counters.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct DirectionSnapshot {
    /// Bounces per packet entering here.
    pub juggle: u32,
    /// Packet copies inside the engine.
    pub held: usize,
    /// Payload bytes inside the engine.
    pub held_bytes: u64,
    /// The most the engine holds; beyond it, arrivals are dropped (`held-limit`).
    pub held_limit: HeldLimit,
    /// Relay-level counters: `received` (datagrams from end nodes), `oversize` (dropped before
    /// the engine), `delivered` (to end nodes), `bounces-sent`/`bounces-received` (to and from
    /// the peer hop), `send-errors`, `no-sender` (replies before any sender was seen),
    /// `forward-unreachable` (ICMP errors reported by the forward-side socket),
    /// `kernel-drops` (datagrams the kernel dropped at the socket this direction receives on,
    /// its receive buffer full: the listen socket forward, the forward-side socket reverse).
    #[serde(flatten)]
    pub(super) counters: Counters,
    /// The engine's counters (every crossing at this hop, including bounces received).
    pub engine: Stats,
    /// Actual send time minus the engine's release time.
    pub send_lateness: DelayHistogram,
}

impl DirectionSnapshot {
    /// Datagrams received from end nodes.
    pub fn received(&self) -> u64 {
        self.counters.received
    }
    /// Datagrams delivered to end nodes.
    pub fn delivered(&self) -> u64 {
        self.counters.delivered
    }
    /// Bounces sent to the peer hop.
    pub fn bounces_sent(&self) -> u64 {
        self.counters.bounces_sent
    }
    /// Bounces received from the peer hop.
    pub fn bounces_received(&self) -> u64 {
        self.counters.bounces_received
    }
    /// Datagrams dropped for being longer than the relay's maximum.
    pub fn oversize(&self) -> u64 {
        self.counters.oversize
    }
    /// Failed sends.
    pub fn send_errors(&self) -> u64 {
        self.counters.send_errors
    }
    /// Replies that arrived before any sender was known.
    pub fn no_sender(&self) -> u64 {
        self.counters.no_sender
    }
    /// Forward-side ICMP errors.
    pub fn forward_unreachable(&self) -> u64 {
        self.counters.forward_unreachable
    }
    /// Datagrams the kernel dropped at the receiving socket (receive buffer full).
    pub fn kernel_drops(&self) -> u64 {
        self.counters.kernel_drops
    }
}

/// The juggling socket's counters.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct JuggleSnapshot {
    /// Bound address.
    pub bind: Option<SocketAddr>,
    /// The peer hop.
    pub peer: SocketAddr,
    /// Datagrams received (accepted or not).
    pub received: u64,
    /// Datagrams from any address but the peer's, dropped unread.
    pub not_from_peer: u64,
    /// Datagrams without a valid hop header.
    pub bad_header: u64,
    /// Hop headers naming a flow this hop does not have.
    pub unknown_flow: u64,
    /// Hop headers with at least as many bounces left as the path's juggle count (the entry
    /// hop made one, so a genuine packet carries fewer).
    pub too_many_bounces: u64,
    /// Reverse-direction hop headers naming an end node other than the flow's last sender.
    pub unknown_end: u64,
    /// Datagrams longer than the maximum.
    pub oversize: u64,
    /// Datagrams the kernel dropped at the juggling socket (receive buffer full).
    pub kernel_drops: u64,
}

/// The control socket's refusals.
#[derive(Debug, Clone, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct ControlSnapshot {
    /// `read-only`, `token` or `insecure`.
    pub access: &'static str,
    /// Requests that needed a token and carried none (401).
    pub missing_token: u64,
    /// Requests with a token that is not the relay's (403).
    pub wrong_token: u64,
    /// Changes refused because no token is configured (403).
    pub no_token_configured: u64,
}
