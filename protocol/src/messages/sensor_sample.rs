//! `SensorSample`: one sample of the plant outputs, sensor to controller.
//!
//! The thesis's sensor packet (§3.2, 34 bytes) carries the readings and the sample time stamp;
//! the controller uses the stamp to measure `tau_sc`, the age of the newest measurement. The
//! sample time is sent as an offset from the header's send timestamp: the two are a few
//! microseconds apart, so the offset takes two or three bytes instead of eight.
//!
//! It also carries, when the actuator reports through the sensor (`[actuator] report-to =
//! "sensor"`, the thesis's path: §3.1.4, the actuator's `tau_ca` "passed to the co-located
//! sensor node and returned in the sensor packets", and §3.1.7's applied input), the newest
//! [`RelayedReport`] the sensor holds for a step before `k`: what the actuator applied and the
//! delay it measured last.

use serde::Serialize;

use super::limits::{MAX_INPUTS_PER_STEP, MAX_OUTPUTS};
use super::{from_offset, offset_from};
use crate::error::{DecodeError, EncodeError};
use crate::time::{RefTime, TimeDelta};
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
    /// The actuator's newest report relayed by the sensor, if it has one.
    pub actuator: Option<RelayedReport>,
}

/// An actuator report relayed by the sensor: the inputs applied at `step` and the latest
/// controller-to-actuator delay measured by then.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RelayedReport {
    /// The step at which the inputs were applied (before the sample's `k`).
    pub step: u64,
    /// The applied inputs, at most [`MAX_INPUTS_PER_STEP`], all finite.
    pub applied: Vec<f64>,
    /// The latest measured controller-to-actuator delay, if any plan has arrived.
    pub tau_ca: Option<TimeDelta>,
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
pub(crate) struct Wire<'a> {
    pub(crate) k: u64,
    /// `sampled_at - header timestamp`, ns, modulo 2^64.
    pub(crate) sampled_offset_ns: i64,
    pub(crate) outputs: &'a [f64],
    pub(crate) actuator: Option<RelayedWire<'a>>,
}

/// [`RelayedReport`] on the wire.
#[derive(Serialize)]
pub(crate) struct RelayedWire<'a> {
    pub(crate) step: u64,
    pub(crate) applied: &'a [f64],
    pub(crate) tau_ca_ns: Option<i64>,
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
        if let Some(report) = &self.actuator {
            check_len(
                "actuator.applied",
                report.applied.len(),
                MAX_INPUTS_PER_STEP,
            )?;
            check_finite("actuator.applied", &report.applied)?;
        }
        let wire = Wire {
            k: self.k,
            sampled_offset_ns: offset_from(self.sampled_at, header_time),
            outputs: &self.outputs,
            actuator: self.actuator.as_ref().map(|r| RelayedWire {
                step: r.step,
                applied: &r.applied,
                tau_ca_ns: r.tau_ca.map(TimeDelta::as_nanos),
            }),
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
        let tag: u8 = r.take("actuator")?;
        let actuator = match tag {
            0 => None,
            1 => {
                let step = r.take("actuator.step")?;
                let applied = r.finite_f64s("actuator.applied", MAX_INPUTS_PER_STEP)?;
                let tau_ca_ns: Option<i64> = r.take("actuator.tau_ca_ns")?;
                Some(RelayedReport {
                    step,
                    applied,
                    tau_ca: tau_ca_ns.map(TimeDelta::from_nanos),
                })
            }
            _ => return Err(DecodeError::InvalidField { field: "actuator" }),
        };
        Ok(SensorSample {
            k,
            sampled_at: from_offset(offset, header_time),
            outputs,
            actuator,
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
        actuator: Option<(u64, Vec<f64>, Option<i64>)>,
    }

    fn sample() -> SensorSample {
        SensorSample {
            k: 1000,
            sampled_at: RefTime::from_nanos(10_000_000_000 - 2_500),
            outputs: vec![12.5, -3.25],
            actuator: None,
        }
    }

    /// Body of [`sample`] under a header timestamp of 10 s: k = 1000 (varint e8 07),
    /// offset -2500 ns (zigzag 4999 = varint 87 27), 2 outputs, 12.5 and -3.25 as f64 LE, no
    /// relayed report (00).
    static BODY: [u8; 22] = [
        0xe8, 0x07, 0x87, 0x27, 0x02, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x29, 0x40, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x0a, 0xc0, 0x00,
    ];

    #[test]
    fn a_relayed_report_round_trips_and_bad_ones_are_refused() {
        let t = RefTime::from_nanos(10_000_000_000);
        let mut with = sample();
        with.actuator = Some(RelayedReport {
            step: 999,
            applied: vec![0.25, -0.5],
            tau_ca: Some(TimeDelta::from_micros(10_200)),
        });
        let mut buf = [0u8; 128];
        let n = with.emit_body(t, &mut buf, 39).unwrap();
        // The option's tag, varint 999 (e7 07), 2 values, then Some(zigzag 10 200 000).
        assert_eq!(&buf[..22], &[&BODY[..21], &[0x01]].concat()[..]);
        assert_eq!(&buf[22..25], &[0xe7, 0x07, 0x02]);
        let plain: OwnedWire = postcard::from_bytes(&buf[..n]).unwrap();
        assert_eq!(
            plain.actuator,
            Some((999, vec![0.25, -0.5], Some(10_200_000)))
        );
        let back = Message::parse_body(MessageKind::SensorSample, &buf[..n], t).unwrap();
        assert_eq!(back, Message::SensorSample(with.clone()));
        let mut bad_tag = buf[..n].to_vec();
        bad_tag[21] = 2;
        assert_eq!(
            Message::parse_body(MessageKind::SensorSample, &bad_tag, t),
            Err(DecodeError::InvalidField { field: "actuator" })
        );
        with.actuator = Some(RelayedReport {
            step: 1,
            applied: vec![f64::NAN],
            tau_ca: None,
        });
        assert_eq!(
            with.emit_body(t, &mut buf, 39),
            Err(EncodeError::NonFinite {
                field: "actuator.applied",
                index: 0
            })
        );
    }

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
        assert_eq!(
            Message::parse_body(MessageKind::SensorSample, &BODY[..21], t),
            Err(DecodeError::Truncated { part: "actuator" })
        );
    }
}
