//! `Telemetry`: what a running node shows its monitor, node to the web service.
//!
//! The thesis's web tier (thesis Ch. 6) shows the loop live: each output against its
//! reference, the input, the delays, the losses and the node's health. A node sends one
//! `Telemetry` per window of ticks (50 Hz by default, so a 100 Hz loop has windows of two
//! ticks) to the run supervisor's node id, the web service. A window is sent as a few of its
//! ticks, each a [`TelemetryPoint`] with its own reference time stamp: the window's last tick
//! and the ticks where each output and each input reached its minimum and maximum and each
//! delay its maximum (min/max decimation, so a peak between two windows is never lost). The
//! points are real ticks, not averages.
//!
//! Telemetry never moves the plant: a receiver only displays it. It travels in the same
//! authenticated envelope as every other kind so that a monitor can tell the run's node from a
//! forger.

use serde::Serialize;

use super::limits::{MAX_INPUTS_PER_STEP, MAX_OUTPUTS};
use super::{from_offset, offset_from};
use crate::error::{DecodeError, EncodeError};
use crate::time::{RefTime, TimeDelta};
use crate::wire::body::{check_finite, check_len};
use crate::wire::{BodyReader, MessageKind, emit_body};

/// Most points in one [`Telemetry`].
pub const MAX_POINTS: usize = 16;
/// Longest law name, bytes of UTF-8.
pub const MAX_LAW_LEN: usize = 32;

/// One tick of a telemetry window.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TelemetryPoint {
    /// The tick.
    pub k: u64,
    /// Its time stamp: the tick's deadline, reference time.
    pub at: RefTime,
    /// The newest measurement the node held at the tick, at most [`MAX_OUTPUTS`] (empty when
    /// it had none yet).
    pub y: Vec<f64>,
    /// The reference `r(k)`, at most [`MAX_OUTPUTS`] (empty when the law had none).
    pub r: Vec<f64>,
    /// The input `u(k)` planned at the tick, at most [`MAX_INPUTS_PER_STEP`] (empty when
    /// nothing was sent).
    pub u: Vec<f64>,
    /// The age of the newest measurement at the tick (`tau_sc`).
    pub tau_sc: Option<TimeDelta>,
    /// The newest controller-to-actuator delay reported by then (`tau_ca`).
    pub tau_ca: Option<TimeDelta>,
}

/// The node's health over the run so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct NodeHealth {
    /// 99th percentile of the tick wake-up lateness over the last second, ns.
    pub lateness_p99_ns: u64,
    /// Ticks run after their deadline had passed or skipped, since the start.
    pub deadline_misses: u64,
    /// The clock-sync bound on this node's offset from reference time, ns (`None`: unknown).
    pub sync_bound_ns: Option<u64>,
}

/// One window of a node's telemetry.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Telemetry {
    /// The run's epoch (step 0), reference time.
    pub epoch: RefTime,
    /// The law that ran the window's last tick, at most [`MAX_LAW_LEN`] bytes.
    pub law: String,
    /// The window's points in tick order, 1 to [`MAX_POINTS`].
    pub points: Vec<TelemetryPoint>,
    /// Sensor samples the node never got, among the indices up to the newest it got.
    pub samples_lost: u64,
    /// Plans the actuator reports it never got, among those sent up to its newest.
    pub plans_lost: u64,
    /// The node's health.
    pub health: NodeHealth,
    /// Telemetry the node dropped so far: ticks its telemetry queue had no room for plus
    /// windows its socket could not take at once.
    pub dropped: u64,
}

#[derive(Serialize)]
struct PointWire<'a> {
    k: u64,
    at_offset_ns: i64,
    y: &'a [f64],
    r: &'a [f64],
    u: &'a [f64],
    tau_sc_ns: Option<i64>,
    tau_ca_ns: Option<i64>,
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
struct Wire<'a> {
    epoch_offset_ns: i64,
    law: &'a str,
    points: Vec<PointWire<'a>>,
    samples_lost: u64,
    plans_lost: u64,
    health: NodeHealth,
    dropped: u64,
}

impl Telemetry {
    pub(crate) fn emit_body(
        &self,
        header_time: RefTime,
        out: &mut [u8],
        overhead: usize,
    ) -> Result<usize, EncodeError> {
        check_len("law", self.law.len(), MAX_LAW_LEN)?;
        if self.points.is_empty() {
            return Err(EncodeError::InvalidField { field: "points" });
        }
        check_len("points", self.points.len(), MAX_POINTS)?;
        for p in &self.points {
            check_len("y", p.y.len(), MAX_OUTPUTS)?;
            check_len("r", p.r.len(), MAX_OUTPUTS)?;
            check_len("u", p.u.len(), MAX_INPUTS_PER_STEP)?;
            check_finite("y", &p.y)?;
            check_finite("r", &p.r)?;
            check_finite("u", &p.u)?;
        }
        let wire = Wire {
            epoch_offset_ns: offset_from(self.epoch, header_time),
            law: &self.law,
            points: self
                .points
                .iter()
                .map(|p| PointWire {
                    k: p.k,
                    at_offset_ns: offset_from(p.at, header_time),
                    y: &p.y,
                    r: &p.r,
                    u: &p.u,
                    tau_sc_ns: p.tau_sc.map(TimeDelta::as_nanos),
                    tau_ca_ns: p.tau_ca.map(TimeDelta::as_nanos),
                })
                .collect(),
            samples_lost: self.samples_lost,
            plans_lost: self.plans_lost,
            health: self.health,
            dropped: self.dropped,
        };
        emit_body(MessageKind::Telemetry, &wire, out, overhead)
    }

    pub(crate) fn parse_body(
        r: &mut BodyReader<'_>,
        header_time: RefTime,
    ) -> Result<Telemetry, DecodeError> {
        let epoch_offset: i64 = r.take("epoch_offset_ns")?;
        let law = r.str("law", MAX_LAW_LEN)?;
        let n = r.len("points", MAX_POINTS)?;
        if n == 0 {
            return Err(DecodeError::InvalidField { field: "points" });
        }
        let mut points = Vec::with_capacity(n);
        for _ in 0..n {
            let k = r.take("point.k")?;
            let at_offset: i64 = r.take("point.at_offset_ns")?;
            let y = r.finite_f64s("y", MAX_OUTPUTS)?;
            let rr = r.finite_f64s("r", MAX_OUTPUTS)?;
            let u = r.finite_f64s("u", MAX_INPUTS_PER_STEP)?;
            let tau_sc_ns: Option<i64> = r.take("tau_sc_ns")?;
            let tau_ca_ns: Option<i64> = r.take("tau_ca_ns")?;
            points.push(TelemetryPoint {
                k,
                at: from_offset(at_offset, header_time),
                y,
                r: rr,
                u,
                tau_sc: tau_sc_ns.map(TimeDelta::from_nanos),
                tau_ca: tau_ca_ns.map(TimeDelta::from_nanos),
            });
        }
        let samples_lost = r.take("samples_lost")?;
        let plans_lost = r.take("plans_lost")?;
        let health = NodeHealth {
            lateness_p99_ns: r.take("lateness_p99_ns")?,
            deadline_misses: r.take("deadline_misses")?,
            sync_bound_ns: r.take("sync_bound_ns")?,
        };
        let dropped = r.take("dropped")?;
        Ok(Telemetry {
            epoch: from_offset(epoch_offset, header_time),
            law,
            points,
            samples_lost,
            plans_lost,
            health,
            dropped,
        })
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;
    use crate::messages::Message;

    #[derive(Deserialize, Debug)]
    #[allow(dead_code)]
    struct OwnedPoint {
        k: u64,
        at_offset_ns: i64,
        y: Vec<f64>,
        r: Vec<f64>,
        u: Vec<f64>,
        tau_sc_ns: Option<i64>,
        tau_ca_ns: Option<i64>,
    }

    #[derive(Deserialize, Debug)]
    struct OwnedWire {
        epoch_offset_ns: i64,
        law: String,
        points: Vec<OwnedPoint>,
        samples_lost: u64,
        plans_lost: u64,
        health: (u64, u64, Option<u64>),
        dropped: u64,
    }

    pub(crate) fn sample() -> Telemetry {
        let point = |k: u64, y: f64| TelemetryPoint {
            k,
            at: RefTime::from_nanos(10_000_000_000 - 10_000_000 * (1001 - k as i64)),
            y: vec![y, -1.0],
            r: vec![10.0, -10.0],
            u: vec![0.25, 0.5],
            tau_sc: Some(TimeDelta::from_micros(20_500)),
            tau_ca: None,
        };
        Telemetry {
            epoch: RefTime::from_nanos(0),
            law: "gpc-ncs".into(),
            points: vec![point(1000, 9.5), point(1001, 10.5)],
            samples_lost: 3,
            plans_lost: 4,
            health: NodeHealth {
                lateness_p99_ns: 48_000,
                deadline_misses: 1,
                sync_bound_ns: Some(7_000),
            },
            dropped: 0,
        }
    }

    fn parse(body: &[u8]) -> Result<Message, DecodeError> {
        Message::parse_body(
            MessageKind::Telemetry,
            body,
            RefTime::from_nanos(10_000_000_000),
        )
    }

    #[test]
    fn round_trip_and_plain_postcard_agree() {
        let mut buf = [0u8; 512];
        let h = RefTime::from_nanos(10_000_000_000);
        let n = sample().emit_body(h, &mut buf, 41).unwrap();
        let plain: OwnedWire = postcard::from_bytes(&buf[..n]).unwrap();
        assert_eq!(plain.law, "gpc-ncs");
        assert_eq!(plain.epoch_offset_ns, -10_000_000_000);
        assert_eq!(plain.points.len(), 2);
        assert_eq!(plain.points[1].at_offset_ns, 0);
        assert_eq!(plain.points[0].tau_sc_ns, Some(20_500_000));
        assert_eq!((plain.samples_lost, plain.plans_lost), (3, 4));
        assert_eq!(plain.health, (48_000, 1, Some(7_000)));
        assert_eq!(plain.dropped, 0);
        assert_eq!(parse(&buf[..n]), Ok(Message::Telemetry(sample())));
    }

    #[test]
    fn refuses_empty_or_too_many_points_long_names_and_non_finite_values() {
        let mut buf = [0u8; 1500];
        let h = RefTime::from_nanos(0);
        let mut t = sample();
        t.points.clear();
        assert_eq!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::InvalidField { field: "points" })
        );
        let mut t = sample();
        t.points = vec![t.points[0].clone(); MAX_POINTS + 1];
        assert!(matches!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::TooLong {
                field: "points",
                ..
            })
        ));
        let mut t = sample();
        t.law = "x".repeat(MAX_LAW_LEN + 1);
        assert!(matches!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::TooLong { field: "law", .. })
        ));
        let mut t = sample();
        t.points[1].u[0] = f64::NAN;
        assert_eq!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::NonFinite {
                field: "u",
                index: 0
            })
        );
        // A body with zero points is refused by the decoder too.
        let n = sample().emit_body(h, &mut buf, 41).unwrap();
        let law_end = 5 + 1 + "gpc-ncs".len();
        let mut body = buf[..law_end].to_vec();
        body.push(0);
        body.extend_from_slice(&buf[n - 7..n]);
        assert!(parse(&body).is_err());
    }
}
