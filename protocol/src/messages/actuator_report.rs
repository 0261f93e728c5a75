//! `ActuatorReport`: what the actuator applied at a step, actuator to controller.
//!
//! The thesis's controller keeps a history of past inputs for its predictor; over a network that
//! history must be the inputs the actuator *applied*, not the ones the controller sent (a plan
//! may be late, lost or overridden by a fallback). The report also carries the measured
//! controller-to-actuator delay `tau_ca` of the newest plan, from which the controller picks its
//! horizon (`Hu = alpha + tau_ca + beta`).

use serde::Serialize;

use super::limits::MAX_INPUTS_PER_STEP;
use crate::error::{DecodeError, EncodeError};
use crate::time::TimeDelta;
use crate::wire::body::{check_finite, check_len};
use crate::wire::{BodyReader, MessageKind, emit_body};

/// Where the applied inputs came from. On the wire: a varint, in declaration order from 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum AppliedSource {
    /// The buffer slot for this step, filled by a plan (the normal case). Wire value 0.
    FreshSlot,
    /// The slot was empty and the last applied inputs were held. Wire value 1.
    Hold,
    /// The slot was empty and the configured fallback inputs (e.g. zero) were applied.
    /// Wire value 2.
    Fallback,
    /// The safe state: the watchdog expired or an emergency stop is in force. Wire value 3.
    Safe,
}

impl AppliedSource {
    pub(crate) const ALL: [AppliedSource; 4] = [
        AppliedSource::FreshSlot,
        AppliedSource::Hold,
        AppliedSource::Fallback,
        AppliedSource::Safe,
    ];
}

/// Running counts kept by the actuator since the start of the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct ActuatorCounters {
    /// Plans accepted into the buffer.
    pub plans_received: u64,
    /// Plans discarded because a newer plan already covered their steps.
    pub plans_discarded: u64,
    /// Ticks at which the slot for the step was empty (hold, fallback or safe was applied).
    pub slots_missed: u64,
}

/// The inputs applied at `step` and the actuator's view of the link.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ActuatorReport {
    /// The step at which the inputs were applied.
    pub step: u64,
    /// The applied inputs, at most [`MAX_INPUTS_PER_STEP`], all finite.
    pub applied: Vec<f64>,
    /// Where they came from.
    pub source: AppliedSource,
    /// `computed_at` of the newest plan received, if any.
    pub newest_plan: Option<u64>,
    /// Measured controller-to-actuator delay of the newest plan (arrival minus its send
    /// timestamp, reference time), if any plan has arrived.
    pub tau_ca: Option<TimeDelta>,
    /// Future steps (after `step`) for which the buffer holds inputs.
    pub buffer_depth: u32,
    /// Running counts.
    pub counters: ActuatorCounters,
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
pub(crate) struct Wire<'a> {
    pub(crate) step: u64,
    pub(crate) applied: &'a [f64],
    pub(crate) source: AppliedSource,
    pub(crate) newest_plan: Option<u64>,
    pub(crate) tau_ca_ns: Option<i64>,
    pub(crate) buffer_depth: u32,
    pub(crate) counters: ActuatorCounters,
}

impl ActuatorReport {
    pub(crate) fn emit_body(&self, out: &mut [u8], overhead: usize) -> Result<usize, EncodeError> {
        check_len("applied", self.applied.len(), MAX_INPUTS_PER_STEP)?;
        check_finite("applied", &self.applied)?;
        let wire = Wire {
            step: self.step,
            applied: &self.applied,
            source: self.source,
            newest_plan: self.newest_plan,
            tau_ca_ns: self.tau_ca.map(TimeDelta::as_nanos),
            buffer_depth: self.buffer_depth,
            counters: self.counters,
        };
        emit_body(MessageKind::ActuatorReport, &wire, out, overhead)
    }

    pub(crate) fn parse_body(r: &mut BodyReader<'_>) -> Result<ActuatorReport, DecodeError> {
        let step = r.take("step")?;
        let applied = r.finite_f64s("applied", MAX_INPUTS_PER_STEP)?;
        let source_index: u32 = r.take("source")?;
        let source = usize::try_from(source_index)
            .ok()
            .and_then(|i| AppliedSource::ALL.get(i).copied())
            .ok_or(DecodeError::InvalidField { field: "source" })?;
        let newest_plan = r.take("newest_plan")?;
        let tau_ca_ns: Option<i64> = r.take("tau_ca_ns")?;
        let buffer_depth = r.take("buffer_depth")?;
        let counters = ActuatorCounters {
            plans_received: r.take("plans_received")?,
            plans_discarded: r.take("plans_discarded")?,
            slots_missed: r.take("slots_missed")?,
        };
        Ok(ActuatorReport {
            step,
            applied,
            source,
            newest_plan,
            tau_ca: tau_ca_ns.map(TimeDelta::from_nanos),
            buffer_depth,
            counters,
        })
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;
    use crate::messages::Message;
    use crate::time::RefTime;

    #[derive(Deserialize)]
    #[allow(dead_code)]
    enum OwnedSource {
        FreshSlot,
        Hold,
        Fallback,
        Safe,
    }

    #[derive(Deserialize)]
    struct OwnedWire {
        step: u64,
        applied: Vec<f64>,
        source: OwnedSource,
        newest_plan: Option<u64>,
        tau_ca_ns: Option<i64>,
        buffer_depth: u32,
        counters: (u64, u64, u64),
    }

    fn report() -> ActuatorReport {
        ActuatorReport {
            step: 512,
            applied: vec![4.5, -0.5],
            source: AppliedSource::Fallback,
            newest_plan: Some(508),
            tau_ca: Some(TimeDelta::from_micros(23_400)),
            buffer_depth: 11,
            counters: ActuatorCounters {
                plans_received: 500,
                plans_discarded: 3,
                slots_missed: 9,
            },
        }
    }

    fn parse(body: &[u8]) -> Result<Message, DecodeError> {
        Message::parse_body(MessageKind::ActuatorReport, body, RefTime::from_nanos(0))
    }

    #[test]
    fn round_trip_and_plain_postcard_agree() {
        let mut buf = [0u8; 128];
        let n = report().emit_body(&mut buf, 39).unwrap();
        let plain: OwnedWire = postcard::from_bytes(&buf[..n]).unwrap();
        assert!(matches!(plain.source, OwnedSource::Fallback));
        assert_eq!(plain.step, 512);
        assert_eq!(plain.applied, vec![4.5, -0.5]);
        assert_eq!(plain.newest_plan, Some(508));
        assert_eq!(plain.tau_ca_ns, Some(23_400_000));
        assert_eq!(plain.buffer_depth, 11);
        assert_eq!(plain.counters, (500, 3, 9));
        assert_eq!(parse(&buf[..n]), Ok(Message::ActuatorReport(report())));
    }

    #[test]
    fn every_source_round_trips_and_unknown_source_is_refused() {
        let mut buf = [0u8; 128];
        for (i, source) in AppliedSource::ALL.into_iter().enumerate() {
            let r = ActuatorReport {
                source,
                tau_ca: None,
                newest_plan: None,
                ..report()
            };
            let n = r.emit_body(&mut buf, 39).unwrap();
            // step 512 = 80 04, one length byte, 16 bytes of inputs, then the source.
            assert_eq!(buf[19], i as u8);
            assert_eq!(parse(&buf[..n]), Ok(Message::ActuatorReport(r)));
        }
        let n = report().emit_body(&mut buf, 39).unwrap();
        buf[19] = 4;
        assert_eq!(
            parse(&buf[..n]),
            Err(DecodeError::InvalidField { field: "source" })
        );
    }

    #[test]
    fn refuses_non_finite_and_too_many_inputs() {
        let mut buf = [0u8; 256];
        let mut r = report();
        r.applied[0] = f64::NAN;
        assert_eq!(
            r.emit_body(&mut buf, 39),
            Err(EncodeError::NonFinite {
                field: "applied",
                index: 0
            })
        );
        r.applied = vec![0.0; 9];
        assert_eq!(
            r.emit_body(&mut buf, 39),
            Err(EncodeError::TooLong {
                field: "applied",
                len: 9,
                max: 8
            })
        );
        let n = report().emit_body(&mut buf, 39).unwrap();
        buf[3..11].copy_from_slice(&f64::NEG_INFINITY.to_le_bytes());
        assert_eq!(
            parse(&buf[..n]),
            Err(DecodeError::NonFinite {
                field: "applied",
                index: 0
            })
        );
    }
}
