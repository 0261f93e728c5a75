//! The server core: the reference clock's side of the exchange.
//!
//! Its whole job is two timestamps, and the only subtlety is *when* the second is taken: as
//! late as possible before the reply leaves, so that the time the server spends between
//! receiving and sending (scheduling, encoding) is measured as turnaround and subtracted, not
//! mistaken for network delay. [`Server::handle_request`] therefore does not produce a reply; it
//! returns a [`PendingReply`] token, and the shell stamps it right before sending
//! ([`PendingReply::stamp`]). The token is not `Clone`, so one request yields one reply.

use std::net::SocketAddr;

use ncs_protocol::time::RefTime;
use serde::Serialize;

use crate::messages::{TimeReply, TimeRequest};

/// Counters of the server, as a serde snapshot.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct ServerCounters {
    /// Requests answered.
    pub requests: u64,
    /// Datagrams that did not decode as a request (counted by the shell via
    /// [`Server::record_malformed`]).
    pub malformed: u64,
}

/// The server core.
#[derive(Debug, Default)]
pub struct Server {
    counters: ServerCounters,
}

/// A received request waiting for its transmit stamp.
#[derive(Debug)]
#[must_use = "a pending reply must be stamped and sent"]
pub struct PendingReply {
    request: TimeRequest,
    received: RefTime,
    /// Where the reply goes.
    pub to: SocketAddr,
}

impl PendingReply {
    /// Stamp the reply with the transmit time, read as late as possible before sending.
    pub fn stamp(self, now: RefTime) -> TimeReply {
        TimeReply {
            client_send: self.request.client_send,
            server_receive: self.received,
            // A clock read before the receive stamp (e.g. a kernel receive timestamp that is
            // later than a user-space read on another CPU) would give a negative turnaround,
            // which the client would reject; never send one.
            server_send: now.max(self.received),
        }
    }
}

impl Server {
    /// A server with zeroed counters.
    pub fn new() -> Self {
        Server::default()
    }

    /// A request arrived at `received` (reference clock, the receive timestamp) from `from`.
    pub fn handle_request(
        &mut self,
        received: RefTime,
        from: SocketAddr,
        request: TimeRequest,
    ) -> PendingReply {
        self.counters.requests += 1;
        PendingReply {
            request,
            received,
            to: from,
        }
    }

    /// A datagram that was not a valid request.
    pub fn record_malformed(&mut self) {
        self.counters.malformed += 1;
    }

    /// Counters snapshot.
    pub fn counters(&self) -> &ServerCounters {
        &self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ncs_protocol::time::LocalTime;

    #[test]
    fn echoes_and_stamps() {
        let mut server = Server::new();
        let from: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let request = TimeRequest {
            client_send: LocalTime::from_nanos(-3),
        };
        let pending = server.handle_request(RefTime::from_nanos(100), from, request);
        assert_eq!(pending.to, from);
        let reply = pending.stamp(RefTime::from_nanos(150));
        assert_eq!(
            reply,
            TimeReply {
                client_send: LocalTime::from_nanos(-3),
                server_receive: RefTime::from_nanos(100),
                server_send: RefTime::from_nanos(150),
            }
        );
        server.record_malformed();
        assert_eq!(
            server.counters(),
            &ServerCounters {
                requests: 1,
                malformed: 1
            }
        );
    }

    #[test]
    fn never_sends_a_negative_turnaround() {
        let mut server = Server::new();
        let from: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let request = TimeRequest {
            client_send: LocalTime::from_nanos(0),
        };
        let reply = server
            .handle_request(RefTime::from_nanos(100), from, request)
            .stamp(RefTime::from_nanos(90));
        assert_eq!(reply.server_send, RefTime::from_nanos(100));
    }
}
