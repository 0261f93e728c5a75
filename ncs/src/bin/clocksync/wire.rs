//! The clocksync messages on the wire: the cores' [`TimeRequest`]/[`TimeReply`] inside the
//! `ncs-protocol` envelope (`ClockRequest`/`ClockReply` bodies, optional keyed-BLAKE3 tag).
//!
//! Why the server decodes statelessly ([`decode_packet`], no replay window) while the client
//! uses a full [`Codec`]: a replay window keyed by sender would refuse a probe that restarts
//! with sequence number 0, and a replayed *request* gains an attacker nothing (the reply
//! echoes a `t1` the real client no longer waits for, and the client core drops it). The
//! client, whose estimate an attacker would want to bend, keeps the replay check on replies.

use ncs_protocol::time::{LocalTime, RefTime};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    ClockReply, ClockRequest, Codec, CodecConfig, DecodeError, DropCounters, EncodeError, Key,
    Message, decode_packet, node_id,
};

use clocksync::messages::{TimeReply, TimeRequest};

/// Why a datagram was not a message for us.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    /// The envelope or body did not decode (or failed authentication / replay checks).
    #[error("undecodable datagram: {0}")]
    Decode(#[from] DecodeError),
    /// A valid packet of another kind.
    #[error("unexpected message kind {0}")]
    UnexpectedKind(&'static str),
}

/// A clock request as the server received it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Request {
    /// The node that asked: the reply's destination.
    pub from_node: u16,
    /// The request.
    pub request: TimeRequest,
}

fn kind_name(message: &Message) -> &'static str {
    match message {
        Message::SensorSample(_) => "sensor-sample",
        Message::ControlSequence(_) => "control-sequence",
        Message::ActuatorReport(_) => "actuator-report",
        Message::ClockRequest(_) => "clock-request",
        Message::ClockReply(_) => "clock-reply",
        Message::RunControl(_) => "run-control",
        Message::Command(_) => "command",
        Message::CommandAck(_) => "command-ack",
        Message::Telemetry(_) => "telemetry",
        Message::ActuatorTelemetry(_) => "actuator-telemetry",
    }
}

/// The server's side.
#[derive(Debug)]
pub struct ServerWire {
    codec: Codec,
    key: Option<Key>,
}

impl ServerWire {
    /// With an optional pre-shared key (then unauthenticated requests are refused).
    pub fn new(key: Option<Key>) -> Self {
        let mut config = CodecConfig::new(node_id::CLOCK_SERVER, 0).accepting_any_run();
        if let Some(key) = &key {
            config = config.with_key(key.clone());
        }
        ServerWire {
            codec: Codec::new(config),
            key,
        }
    }

    /// Decode a request (addressed to the clock server).
    pub fn decode_request(&self, bytes: &[u8]) -> Result<Request, WireError> {
        let (header, message) = decode_packet(bytes, self.key.as_ref())?;
        if header.destination != node_id::CLOCK_SERVER {
            return Err(DecodeError::Misdirected {
                expected: node_id::CLOCK_SERVER,
                found: header.destination,
            }
            .into());
        }
        match message {
            Message::ClockRequest(ClockRequest { t1 }) => Ok(Request {
                from_node: header.sender,
                request: TimeRequest { client_send: t1 },
            }),
            other => Err(WireError::UnexpectedKind(kind_name(&other))),
        }
    }

    /// Encode a reply to node `to`; the envelope's timestamp is the reply's transmit stamp
    /// `t3`.
    pub fn encode_reply<'b>(
        &mut self,
        reply: &TimeReply,
        to: u16,
        buf: &'b mut [u8],
    ) -> Result<&'b [u8], EncodeError> {
        let message = Message::ClockReply(ClockReply {
            t1: reply.client_send,
            t2: reply.server_receive,
            t3: reply.server_send,
        });
        self.codec.encode_to(&message, to, reply.server_send, buf)
    }
}

/// The client's side.
#[derive(Debug)]
pub struct ClientWire {
    codec: Codec,
}

impl ClientWire {
    /// With an optional pre-shared key (then unauthenticated replies are refused).
    pub fn new(key: Option<Key>) -> Self {
        let mut config = CodecConfig::new(node_id::PROBE, 0)
            .accepting_any_run()
            .accepting(MessageKind::ClockReply, node_id::CLOCK_SERVER)
            .sending(MessageKind::ClockRequest, node_id::CLOCK_SERVER);
        if let Some(key) = key {
            config = config.with_key(key);
        }
        ClientWire {
            codec: Codec::new(config),
        }
    }

    /// Encode a request. The envelope wants a reference-time stamp, which the client does not
    /// know yet (that is what it asks for); clock messages are exempt from the freshness check,
    /// so it carries the client's best knowledge, `best_ref`.
    pub fn encode_request<'b>(
        &mut self,
        request: &TimeRequest,
        best_ref: RefTime,
        buf: &'b mut [u8],
    ) -> Result<&'b [u8], EncodeError> {
        let message = Message::ClockRequest(ClockRequest {
            t1: request.client_send,
        });
        self.codec.encode(&message, best_ref, buf)
    }

    /// Decode a reply (with replay protection).
    pub fn decode_reply(&mut self, bytes: &[u8], now: LocalTime) -> Result<TimeReply, WireError> {
        // The freshness bound does not apply to clock messages; `now` only feeds the codec.
        let received = self
            .codec
            .decode(bytes, RefTime::from_nanos(now.as_nanos()))?;
        match received.message {
            Message::ClockReply(ClockReply { t1, t2, t3 }) => Ok(TimeReply {
                client_send: t1,
                server_receive: t2,
                server_send: t3,
            }),
            other => Err(WireError::UnexpectedKind(kind_name(&other))),
        }
    }

    /// Datagrams dropped by the codec, by cause.
    pub fn counters(&self) -> &DropCounters {
        self.codec.counters()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ncs_protocol::wire::MAX_PACKET_LEN;

    #[test]
    fn request_and_reply_round_trip_with_a_key() {
        let key = Key::from_bytes([7; 32]);
        let mut client = ClientWire::new(Some(key.clone()));
        let mut server = ServerWire::new(Some(key));
        let request = TimeRequest {
            client_send: LocalTime::from_nanos(123_456_789),
        };
        let mut buf = [0u8; MAX_PACKET_LEN];
        let bytes = client
            .encode_request(&request, RefTime::from_nanos(1), &mut buf)
            .unwrap()
            .to_vec();
        let received = server.decode_request(&bytes).unwrap();
        assert_eq!(received.request, request);
        assert_eq!(received.from_node, node_id::PROBE);
        let reply = TimeReply {
            client_send: request.client_send,
            server_receive: RefTime::from_nanos(987_000_000),
            server_send: RefTime::from_nanos(987_000_350),
        };
        let bytes = server
            .encode_reply(&reply, received.from_node, &mut buf)
            .unwrap()
            .to_vec();
        assert_eq!(
            client
                .decode_reply(&bytes, LocalTime::from_nanos(0))
                .unwrap(),
            reply
        );
        // The same reply again is a replay.
        assert!(
            client
                .decode_reply(&bytes, LocalTime::from_nanos(0))
                .is_err()
        );
        assert_eq!(client.counters().replayed, 1);
    }

    #[test]
    fn unauthenticated_and_wrong_kind_are_refused() {
        let mut open_client = ClientWire::new(None);
        let server = ServerWire::new(Some(Key::from_bytes([1; 32])));
        let mut buf = [0u8; MAX_PACKET_LEN];
        let request = TimeRequest {
            client_send: LocalTime::from_nanos(5),
        };
        let bytes = open_client
            .encode_request(&request, RefTime::from_nanos(5), &mut buf)
            .unwrap()
            .to_vec();
        assert!(matches!(
            server.decode_request(&bytes),
            Err(WireError::Decode(DecodeError::MissingTag))
        ));
        // A request is not a reply: it is addressed to the server.
        assert!(matches!(
            open_client.decode_reply(&bytes, LocalTime::from_nanos(0)),
            Err(WireError::Decode(DecodeError::Misdirected { .. }))
        ));
        assert!(server.decode_request(&[0u8; 3]).is_err());
    }
}
