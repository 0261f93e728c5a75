//! `SensorSample`: one sample of the plant outputs, sensor to controller.
//!
//! The thesis's sensor packet (§3.2, 34 bytes) carries the readings and the sample time stamp;
//! the controller uses the stamp to measure `tau_sc`, the age of the newest measurement. The
//! sample time is sent as an offset from the header's send timestamp: the two are a few
//! microseconds apart, so the offset takes two or three bytes instead of eight.

use serde::Serialize;

use super::limits::MAX_OUTPUTS;
use super::{from_offset, offset_from};
use crate::error::{DecodeError, EncodeError};
use crate::time::RefTime;
use crate::wire::body::{check_finite, check_len};
use crate::wire::{BodyReader, MessageKind, emit_body};

/// The outputs `y(k)` sampled at step `k`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SensorSample {
    /// The sample index: the tick `epoch + k * h` this sample belongs to.
    pub k: u64,
    /// When the outputs were sampled (reference time).
    pub sampled_at: RefTime,
    /// The outputs, at most [`MAX_OUTPUTS`], all finite.
    pub outputs: Vec<f64>,
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
pub(crate) struct Wire<'a> {
    pub(crate) k: u64,
    /// `sampled_at - header timestamp`, ns, modulo 2^64.
    pub(crate) sampled_offset_ns: i64,
    pub(crate) outputs: &'a [f64],
}

impl SensorSample {
    pub(crate) fn emit_body(
        &self,
        header_time: RefTime,
        out: &mut [u8],
        overhead: usize,
    ) -> Result<usize, EncodeError> {
        check_len("outputs", self.outputs.len(), MAX_OUTPUTS)?;
        check_finite("outputs", &self.outputs)?;
        let wire = Wire {
            k: self.k,
            sampled_offset_ns: offset_from(self.sampled_at, header_time),
            outputs: &self.outputs,
        };
        emit_body(MessageKind::SensorSample, &wire, out, overhead)
    }

    pub(crate) fn parse_body(
        r: &mut BodyReader<'_>,
        header_time: RefTime,
    ) -> Result<SensorSample, DecodeError> {
        let k = r.take("k")?;
        let offset: i64 = r.take("sampled_offset_ns")?;
        let outputs = r.finite_f64s("outputs", MAX_OUTPUTS)?;
        Ok(SensorSample {
            k,
            sampled_at: from_offset(offset, header_time),
            outputs,
        })
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;
    use crate::messages::Message;

    #[derive(Deserialize, Debug, PartialEq)]
    struct OwnedWire {
        k: u64,
        sampled_offset_ns: i64,
        outputs: Vec<f64>,
    }

    fn sample() -> SensorSample {
        SensorSample {
            k: 1000,
            sampled_at: RefTime::from_nanos(10_000_000_000 - 2_500),
            outputs: vec![12.5, -3.25],
        }
    }

    /// Body of [`sample`] under a header timestamp of 10 s: k = 1000 (varint e8 07),
    /// offset -2500 ns (zigzag 4999 = varint 87 27), 2 outputs, 12.5 and -3.25 as f64 LE.
    static BODY: [u8; 21] = [
        0xe8, 0x07, 0x87, 0x27, 0x02, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x29, 0x40, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x0a, 0xc0,
    ];

    #[test]
    fn body_matches_fixture_and_plain_postcard() {
        let t = RefTime::from_nanos(10_000_000_000);
        let mut buf = [0u8; 64];
        let n = sample().emit_body(t, &mut buf, 39).unwrap();
        assert_eq!(&buf[..n], &BODY[..]);
        let plain: OwnedWire = postcard::from_bytes(&BODY).unwrap();
        assert_eq!(plain.sampled_offset_ns, -2_500);
        assert_eq!(plain.outputs, sample().outputs);
        let back = Message::parse_body(MessageKind::SensorSample, &BODY, t).unwrap();
        assert_eq!(back, Message::SensorSample(sample()));
    }

    #[test]
    fn encode_refuses_bad_outputs() {
        let t = RefTime::from_nanos(0);
        let mut buf = [0u8; 1472];
        let mut s = sample();
        s.outputs = vec![0.0; MAX_OUTPUTS + 1];
        assert_eq!(
            s.emit_body(t, &mut buf, 39),
            Err(EncodeError::TooLong {
                field: "outputs",
                len: 17,
                max: 16
            })
        );
        s.outputs = vec![1.0, f64::INFINITY];
        assert_eq!(
            s.emit_body(t, &mut buf, 39),
            Err(EncodeError::NonFinite {
                field: "outputs",
                index: 1
            })
        );
    }

    #[test]
    fn decode_refuses_nan_and_trailing_bytes() {
        let t = RefTime::from_nanos(10_000_000_000);
        let mut nan = BODY;
        nan[5..13].copy_from_slice(&f64::NAN.to_le_bytes());
        assert_eq!(
            Message::parse_body(MessageKind::SensorSample, &nan, t),
            Err(DecodeError::NonFinite {
                field: "outputs",
                index: 0
            })
        );
        let mut long = BODY.to_vec();
        long.push(0);
        assert_eq!(
            Message::parse_body(MessageKind::SensorSample, &long, t),
            Err(DecodeError::TrailingBytes { count: 1 })
        );
        assert_eq!(
            Message::parse_body(MessageKind::SensorSample, &BODY[..20], t),
            Err(DecodeError::Truncated { part: "outputs" })
        );
    }
}
