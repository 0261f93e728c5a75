//! `ClockReply`: the reference node's answer to a [`super::ClockRequest`].
//!
//! Carries the request's `t1` back (client clock, untouched) with the server's receive time `t2`
//! and transmit time `t3`, both on the server's clock, which *is* reference time. The client
//! stamps `t4` itself on receipt. `t2` and `t3` travel as offsets from the header timestamp,
//! which the server sets at (about) `t3`, so they take a few bytes each.

use serde::Serialize;

use super::{from_offset, offset_from};
use crate::error::{DecodeError, EncodeError};
use crate::time::{LocalTime, RefTime};
use crate::wire::{BodyReader, MessageKind, emit_body};

/// The server's timestamps for one request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ClockReply {
    /// The request's client transmit time, echoed.
    pub t1: LocalTime,
    /// Server receive time of the request.
    pub t2: RefTime,
    /// Server transmit time of this reply.
    pub t3: RefTime,
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
pub(crate) struct Wire {
    pub(crate) t1_ns: i64,
    /// `t2 - header timestamp`, ns, modulo 2^64.
    pub(crate) t2_offset_ns: i64,
    /// `t3 - header timestamp`, ns, modulo 2^64.
    pub(crate) t3_offset_ns: i64,
}

impl ClockReply {
    pub(crate) fn emit_body(
        &self,
        header_time: RefTime,
        out: &mut [u8],
        overhead: usize,
    ) -> Result<usize, EncodeError> {
        let wire = Wire {
            t1_ns: self.t1.as_nanos(),
            t2_offset_ns: offset_from(self.t2, header_time),
            t3_offset_ns: offset_from(self.t3, header_time),
        };
        emit_body(MessageKind::ClockReply, &wire, out, overhead)
    }

    pub(crate) fn parse_body(
        r: &mut BodyReader<'_>,
        header_time: RefTime,
    ) -> Result<ClockReply, DecodeError> {
        let t1 = LocalTime::from_nanos(r.take("t1_ns")?);
        let t2 = from_offset(r.take("t2_offset_ns")?, header_time);
        let t3 = from_offset(r.take("t3_offset_ns")?, header_time);
        Ok(ClockReply { t1, t2, t3 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Message;

    #[test]
    fn offsets_from_the_header_keep_the_body_small() {
        let header_time = RefTime::from_nanos(5_000_000_123);
        let reply = ClockReply {
            t1: LocalTime::from_nanos(4_999_000_000),
            t2: RefTime::from_nanos(5_000_000_000),
            t3: RefTime::from_nanos(5_000_000_100),
        };
        let mut buf = [0u8; 40];
        let n = reply.emit_body(header_time, &mut buf, 39).unwrap();
        // t1: 5 bytes (zigzag ~1e10 < 2^35), t2: -123 -> zigzag 245 (2 bytes), t3: -23 -> 45.
        assert_eq!(&buf[5..n], &[0xf5, 0x01, 0x2d]);
        assert_eq!(n, 8);
        assert_eq!(
            Message::parse_body(MessageKind::ClockReply, &buf[..n], header_time),
            Ok(Message::ClockReply(reply))
        );
        assert_eq!(
            Message::parse_body(MessageKind::ClockReply, &buf[..n - 1], header_time),
            Err(DecodeError::Truncated {
                part: "t3_offset_ns"
            })
        );
    }
}
