//! `ClockRequest`: a clocksync client asks the reference node for its time.
//!
//! NTP-style exchange (RFC 5905 §8): the client stamps `t1` when it sends the request, the
//! server `t2` on receipt and `t3` when it replies, the client `t4` on receipt of the reply.
//! `t1` is read from the client's *local* clock (it does not know reference time yet: that is
//! what it is asking for), so it travels as a [`LocalTime`] and the server echoes it untouched;
//! the client matches replies to requests by it.

use serde::Serialize;

use crate::error::{DecodeError, EncodeError};
use crate::time::LocalTime;
use crate::wire::{BodyReader, MessageKind, emit_body};

/// A request for the reference time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ClockRequest {
    /// Client transmit time, on the client's local clock.
    pub t1: LocalTime,
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
pub(crate) struct Wire {
    /// `t1`, ns, absolute (local clock).
    pub(crate) t1_ns: i64,
}

impl ClockRequest {
    pub(crate) fn emit_body(&self, out: &mut [u8], overhead: usize) -> Result<usize, EncodeError> {
        let wire = Wire {
            t1_ns: self.t1.as_nanos(),
        };
        emit_body(MessageKind::ClockRequest, &wire, out, overhead)
    }

    pub(crate) fn parse_body(r: &mut BodyReader<'_>) -> Result<ClockRequest, DecodeError> {
        Ok(ClockRequest {
            t1: LocalTime::from_nanos(r.take("t1_ns")?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Message;
    use crate::time::RefTime;

    #[test]
    fn t1_is_a_zigzag_varint() {
        let mut buf = [0u8; 16];
        let req = ClockRequest {
            t1: LocalTime::from_nanos(-3),
        };
        let n = req.emit_body(&mut buf, 39).unwrap();
        assert_eq!(&buf[..n], &[0x05]); // zigzag(-3) = 5
        let back = Message::parse_body(MessageKind::ClockRequest, &buf[..n], RefTime::default());
        assert_eq!(back, Ok(Message::ClockRequest(req)));
        let max = ClockRequest {
            t1: LocalTime::from_nanos(i64::MIN),
        };
        let n = max.emit_body(&mut buf, 39).unwrap();
        assert_eq!(n, 10);
        assert_eq!(
            Message::parse_body(MessageKind::ClockRequest, &buf[..n], RefTime::default()),
            Ok(Message::ClockRequest(max))
        );
    }

    #[test]
    fn empty_body_is_truncated() {
        assert_eq!(
            Message::parse_body(MessageKind::ClockRequest, &[], RefTime::default()),
            Err(DecodeError::Truncated { part: "t1_ns" })
        );
    }
}
