//! The two messages of the exchange, as the cores see them.
//!
//! These are the cores' own small types, independent of the byte layout: the shell converts
//! them to and from the wire messages of `ncs-protocol`. Keeping the cores free of the wire
//! format lets the simulated network in the tests drive them without encoding anything.

use ncs_protocol::time::{LocalTime, RefTime};
use serde::{Deserialize, Serialize};

/// Client to server: "stamp this".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimeRequest {
    /// Client clock at send (`t1`); the server echoes it back untouched, and the client matches
    /// the reply to the request by it.
    pub client_send: LocalTime,
}

/// Server to client: the request's receive and transmit stamps on the reference clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimeReply {
    /// The request's `t1`, echoed.
    pub client_send: LocalTime,
    /// Reference clock when the request arrived (`t2`).
    pub server_receive: RefTime,
    /// Reference clock when this reply was sent (`t3`).
    pub server_send: RefTime,
}
