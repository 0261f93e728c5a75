//! `ActuatorTelemetry`: what the actuator applies, its buffer, fallback and watchdog, live,
//! actuator to the web service.
//!
//! The controller's [`super::Telemetry`] shows what the law sends; what reaches the plant is
//! the actuator's choice at each tick: a buffered slot, a held value, the fallback, or the safe
//! input. The actuator sends one `ActuatorTelemetry` per window of ticks (the telemetry rate,
//! 50 Hz by default) to the run supervisor's node id, as a few of its ticks (the window's last
//! and those where each applied input reached its minimum and maximum, the buffer its least
//! and most depth and the source its worst: min/max decimation, so a fallback tick or an
//! underrun between two windows is never lost), with the run's counts of fallbacks, underruns
//! and watchdog trips, the watchdog's time left and the node's health.
//!
//! Like every kind, it travels in the run's authenticated envelope; a receiver only displays it.

use serde::Serialize;

use super::limits::MAX_INPUTS_PER_STEP;
use super::telemetry::{MAX_POINTS, NodeHealth};
use super::{AppliedSource, from_offset, offset_from};
use crate::error::{DecodeError, EncodeError};
use crate::time::{RefTime, TimeDelta};
use crate::wire::body::{check_finite, check_len};
use crate::wire::{BodyReader, MessageKind, emit_body};

/// Longest actuator state name, bytes of UTF-8.
pub const MAX_STATE_LEN: usize = 32;

/// One tick of an actuator telemetry window.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ActuatorPoint {
    /// The step.
    pub k: u64,
    /// Its time stamp: the tick's deadline, reference time.
    pub at: RefTime,
    /// The inputs applied, at most [`MAX_INPUTS_PER_STEP`].
    pub applied: Vec<f64>,
    /// Where they came from.
    pub source: AppliedSource,
    /// Steps buffered ahead.
    pub buffer_depth: u32,
    /// Consecutive steps from `k + 1` the buffer covers: the steps left before the fallback.
    pub steps_left: u32,
}

/// One window of the actuator's telemetry.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ActuatorTelemetry {
    /// The run's epoch (step 0), reference time.
    pub epoch: RefTime,
    /// The actuator's state after the window's last tick (`running`, `holding`,
    /// `safe-watchdog`, ...), at most [`MAX_STATE_LEN`] bytes.
    pub state: String,
    /// The window's points in tick order, 1 to [`MAX_POINTS`].
    pub points: Vec<ActuatorPoint>,
    /// Ticks that applied the configured fallback for an empty slot, since the start.
    pub fallback_ticks: u64,
    /// Ticks that held the last value for an empty slot, since the start.
    pub hold_ticks: u64,
    /// Running ticks that found their slot empty, since the start.
    pub underruns: u64,
    /// Watchdog trips since the start.
    pub watchdog_trips: u64,
    /// Time from the window's last tick to the watchdog's expiry (`None`: not armed).
    pub watchdog_left: Option<TimeDelta>,
    /// The node's health.
    pub health: NodeHealth,
    /// Telemetry the node dropped so far (ticks its queue had no room for plus windows its
    /// socket could not take at once).
    pub dropped: u64,
}

#[derive(Serialize)]
struct PointWire<'a> {
    k: u64,
    at_offset_ns: i64,
    applied: &'a [f64],
    source: AppliedSource,
    buffer_depth: u32,
    steps_left: u32,
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
struct Wire<'a> {
    epoch_offset_ns: i64,
    state: &'a str,
    points: Vec<PointWire<'a>>,
    fallback_ticks: u64,
    hold_ticks: u64,
    underruns: u64,
    watchdog_trips: u64,
    watchdog_left_ns: Option<i64>,
    health: NodeHealth,
    dropped: u64,
}

impl ActuatorTelemetry {
    pub(crate) fn emit_body(
        &self,
        header_time: RefTime,
        out: &mut [u8],
        overhead: usize,
    ) -> Result<usize, EncodeError> {
        check_len("state", self.state.len(), MAX_STATE_LEN)?;
        if self.points.is_empty() {
            return Err(EncodeError::InvalidField { field: "points" });
        }
        check_len("points", self.points.len(), MAX_POINTS)?;
        for p in &self.points {
            check_len("applied", p.applied.len(), MAX_INPUTS_PER_STEP)?;
            check_finite("applied", &p.applied)?;
        }
        let wire = Wire {
            epoch_offset_ns: offset_from(self.epoch, header_time),
            state: &self.state,
            points: self
                .points
                .iter()
                .map(|p| PointWire {
                    k: p.k,
                    at_offset_ns: offset_from(p.at, header_time),
                    applied: &p.applied,
                    source: p.source,
                    buffer_depth: p.buffer_depth,
                    steps_left: p.steps_left,
                })
                .collect(),
            fallback_ticks: self.fallback_ticks,
            hold_ticks: self.hold_ticks,
            underruns: self.underruns,
            watchdog_trips: self.watchdog_trips,
            watchdog_left_ns: self.watchdog_left.map(TimeDelta::as_nanos),
            health: self.health,
            dropped: self.dropped,
        };
        emit_body(MessageKind::ActuatorTelemetry, &wire, out, overhead)
    }

    pub(crate) fn parse_body(
        r: &mut BodyReader<'_>,
        header_time: RefTime,
    ) -> Result<ActuatorTelemetry, DecodeError> {
        let epoch_offset: i64 = r.take("epoch_offset_ns")?;
        let state = r.str("state", MAX_STATE_LEN)?;
        let n = r.len("points", MAX_POINTS)?;
        if n == 0 {
            return Err(DecodeError::InvalidField { field: "points" });
        }
        let mut points = Vec::with_capacity(n);
        for _ in 0..n {
            let k = r.take("point.k")?;
            let at_offset: i64 = r.take("point.at_offset_ns")?;
            let applied = r.finite_f64s("applied", MAX_INPUTS_PER_STEP)?;
            let source_index: u32 = r.take("source")?;
            let source = usize::try_from(source_index)
                .ok()
                .and_then(|i| AppliedSource::ALL.get(i).copied())
                .ok_or(DecodeError::InvalidField { field: "source" })?;
            points.push(ActuatorPoint {
                k,
                at: from_offset(at_offset, header_time),
                applied,
                source,
                buffer_depth: r.take("buffer_depth")?,
                steps_left: r.take("steps_left")?,
            });
        }
        let fallback_ticks = r.take("fallback_ticks")?;
        let hold_ticks = r.take("hold_ticks")?;
        let underruns = r.take("underruns")?;
        let watchdog_trips = r.take("watchdog_trips")?;
        let watchdog_left_ns: Option<i64> = r.take("watchdog_left_ns")?;
        let health = NodeHealth {
            lateness_p99_ns: r.take("lateness_p99_ns")?,
            deadline_misses: r.take("deadline_misses")?,
            sync_bound_ns: r.take("sync_bound_ns")?,
        };
        let dropped = r.take("dropped")?;
        Ok(ActuatorTelemetry {
            epoch: from_offset(epoch_offset, header_time),
            state,
            points,
            fallback_ticks,
            hold_ticks,
            underruns,
            watchdog_trips,
            watchdog_left: watchdog_left_ns.map(TimeDelta::from_nanos),
            health,
            dropped,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Message;

    pub(crate) fn sample() -> ActuatorTelemetry {
        let point = |k: u64, u: f64, source| ActuatorPoint {
            k,
            at: RefTime::from_nanos(10_000_000_000 - 10_000_000 * (1001 - k as i64)),
            applied: vec![u, -u],
            source,
            buffer_depth: 7,
            steps_left: 6,
        };
        ActuatorTelemetry {
            epoch: RefTime::from_nanos(0),
            state: "running".into(),
            points: vec![
                point(1000, 0.5, AppliedSource::Hold),
                point(1001, 0.25, AppliedSource::FreshSlot),
            ],
            fallback_ticks: 2,
            hold_ticks: 5,
            underruns: 7,
            watchdog_trips: 0,
            watchdog_left: Some(TimeDelta::from_millis(180)),
            health: NodeHealth {
                lateness_p99_ns: 31_000,
                deadline_misses: 2,
                sync_bound_ns: None,
            },
            dropped: 1,
        }
    }

    fn parse(body: &[u8]) -> Result<Message, DecodeError> {
        Message::parse_body(
            MessageKind::ActuatorTelemetry,
            body,
            RefTime::from_nanos(10_000_000_000),
        )
    }

    #[test]
    fn round_trips_and_every_field_survives() {
        let mut buf = [0u8; 512];
        let h = RefTime::from_nanos(10_000_000_000);
        let n = sample().emit_body(h, &mut buf, 41).unwrap();
        assert_eq!(parse(&buf[..n]), Ok(Message::ActuatorTelemetry(sample())));
        let mut t = sample();
        t.watchdog_left = None;
        t.points[0].source = AppliedSource::Safe;
        let n = t.emit_body(h, &mut buf, 41).unwrap();
        assert_eq!(parse(&buf[..n]), Ok(Message::ActuatorTelemetry(t)));
    }

    #[test]
    fn a_full_window_is_sent_without_its_earliest_points() {
        // MAX_POINTS points of MAX_INPUTS_PER_STEP inputs each, the largest counters: more
        // than a datagram, so the codec drops the earliest points and keeps the last.
        let mut t = sample();
        t.state = "x".repeat(MAX_STATE_LEN);
        t.points = (0..MAX_POINTS as u64)
            .map(|i| ActuatorPoint {
                k: u64::MAX - (MAX_POINTS as u64 - 1 - i),
                at: RefTime::from_nanos(i64::MIN),
                applied: vec![f64::MAX; MAX_INPUTS_PER_STEP],
                source: AppliedSource::Safe,
                buffer_depth: u32::MAX,
                steps_left: u32::MAX,
            })
            .collect();
        t.fallback_ticks = u64::MAX;
        t.underruns = u64::MAX;
        t.dropped = u64::MAX;
        let mut codec = crate::Codec::new(
            crate::CodecConfig::new(4, 9)
                .with_key(crate::Key::from_bytes([1; 32]))
                .sending(MessageKind::ActuatorTelemetry, crate::node_id::SUPERVISOR),
        );
        let mut buf = [0u8; crate::BUFFER_LEN];
        let mut message = Message::ActuatorTelemetry(t);
        let h = RefTime::from_nanos(i64::MAX);
        let len = codec.encode_window(&mut message, h, &mut buf).unwrap();
        assert!(len <= crate::wire::MAX_PACKET_LEN);
        let Message::ActuatorTelemetry(sent) = message else {
            panic!()
        };
        assert!(sent.points.len() < MAX_POINTS && sent.points.len() > 1);
        assert_eq!(sent.points.last().map(|p| p.k), Some(u64::MAX));
    }

    #[test]
    fn refuses_no_points_long_states_non_finite_inputs_and_bad_sources() {
        let mut buf = [0u8; 1500];
        let h = RefTime::from_nanos(0);
        let mut t = sample();
        t.points.clear();
        assert_eq!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::InvalidField { field: "points" })
        );
        let mut t = sample();
        t.state = "x".repeat(MAX_STATE_LEN + 1);
        assert!(matches!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::TooLong { field: "state", .. })
        ));
        let mut t = sample();
        t.points[1].applied[1] = f64::INFINITY;
        assert_eq!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::NonFinite {
                field: "applied",
                index: 1
            })
        );
        // A source index past the four known ones.
        let mut t = sample();
        t.points.truncate(1);
        t.points[0].applied.clear();
        let n = t.emit_body(h, &mut buf, 41).unwrap();
        // epoch offset 0, the state, 1 point, k 1000 (2 bytes), at −10 ms (5 bytes), no input.
        let source_at = 1 + 1 + "running".len() + 1 + 2 + 5 + 1;
        let mut body = buf[..n].to_vec();
        assert_eq!(body[source_at], 1, "{body:?}");
        body[source_at] = 4;
        assert_eq!(
            Message::parse_body(MessageKind::ActuatorTelemetry, &body, h),
            Err(DecodeError::InvalidField { field: "source" })
        );
    }
}
