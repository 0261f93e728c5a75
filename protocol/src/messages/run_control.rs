//! `RunControl`: the run's state machine commands, from the supervisor to every node.
//!
//! The thesis's nodes share execution states (start, stop, hold, ready) through shared memory
//! and carry them over TCP; here they are datagrams like everything else, authenticated and
//! replay-protected, so that an `EmergencyStop` cannot be forged and an old `Start` cannot be
//! replayed into a later run.

use serde::Serialize;

use crate::error::{DecodeError, EncodeError};
use crate::time::{RefTime, TimeDelta};
use crate::wire::{BodyReader, MessageKind, emit_body};

/// A run-control command. On the wire: the variant index as a varint (in declaration order
/// from 0), then the variant's fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum RunControl {
    /// Start ticking: step `k` is at `epoch + k * period` (reference time). Wire value 0.
    Start {
        /// Reference time of step 0.
        epoch: RefTime,
        /// The sampling period `h`; positive.
        period: TimeDelta,
    },
    /// End the run: stop ticking, outputs to the safe state. Wire value 1.
    Stop,
    /// Keep ticking, freeze the reference trajectory (hold position). Wire value 2.
    Hold,
    /// Go to the safe state at once and stay there until `Resume`. Wire value 3.
    EmergencyStop,
    /// Leave `Hold` or `EmergencyStop`. Wire value 4.
    Resume,
}

/// Body layout: postcard of this enum.
#[derive(Serialize)]
pub(crate) enum Wire {
    Start { epoch_ns: i64, period_ns: i64 },
    Stop,
    Hold,
    EmergencyStop,
    Resume,
}

impl RunControl {
    pub(crate) fn emit_body(&self, out: &mut [u8], overhead: usize) -> Result<usize, EncodeError> {
        let wire = match *self {
            RunControl::Start { epoch, period } => {
                if period <= TimeDelta::ZERO {
                    return Err(EncodeError::InvalidField { field: "period" });
                }
                Wire::Start {
                    epoch_ns: epoch.as_nanos(),
                    period_ns: period.as_nanos(),
                }
            }
            RunControl::Stop => Wire::Stop,
            RunControl::Hold => Wire::Hold,
            RunControl::EmergencyStop => Wire::EmergencyStop,
            RunControl::Resume => Wire::Resume,
        };
        emit_body(MessageKind::RunControl, &wire, out, overhead)
    }

    pub(crate) fn parse_body(r: &mut BodyReader<'_>) -> Result<RunControl, DecodeError> {
        let variant: u32 = r.take("command")?;
        Ok(match variant {
            0 => {
                let epoch = RefTime::from_nanos(r.take("epoch_ns")?);
                let period = TimeDelta::from_nanos(r.take("period_ns")?);
                if period <= TimeDelta::ZERO {
                    return Err(DecodeError::InvalidField { field: "period" });
                }
                RunControl::Start { epoch, period }
            }
            1 => RunControl::Stop,
            2 => RunControl::Hold,
            3 => RunControl::EmergencyStop,
            4 => RunControl::Resume,
            _ => return Err(DecodeError::InvalidField { field: "command" }),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Message;

    fn parse(body: &[u8]) -> Result<Message, DecodeError> {
        Message::parse_body(MessageKind::RunControl, body, RefTime::default())
    }

    #[test]
    fn every_command_round_trips_with_its_wire_value() {
        let start = RunControl::Start {
            epoch: RefTime::from_nanos(1_000_000_000),
            period: TimeDelta::from_millis(10),
        };
        let mut buf = [0u8; 32];
        for (i, cmd) in [
            start,
            RunControl::Stop,
            RunControl::Hold,
            RunControl::EmergencyStop,
            RunControl::Resume,
        ]
        .into_iter()
        .enumerate()
        {
            let n = cmd.emit_body(&mut buf, 39).unwrap();
            assert_eq!(buf[0], i as u8);
            assert_eq!(parse(&buf[..n]), Ok(Message::RunControl(cmd)));
        }
        let n = start.emit_body(&mut buf, 39).unwrap();
        // 0, zigzag(1e9) = 2e9 (5 bytes), zigzag(1e7) = 2e7 (4 bytes)
        assert_eq!(n, 10);
    }

    #[test]
    fn refuses_unknown_commands_and_bad_periods() {
        assert_eq!(
            parse(&[5]),
            Err(DecodeError::InvalidField { field: "command" })
        );
        // Start with period 0, and with period -1 (zigzag 1).
        assert_eq!(
            parse(&[0, 0, 0]),
            Err(DecodeError::InvalidField { field: "period" })
        );
        assert_eq!(
            parse(&[0, 0, 1]),
            Err(DecodeError::InvalidField { field: "period" })
        );
        assert_eq!(
            parse(&[0, 0]),
            Err(DecodeError::Truncated { part: "period_ns" })
        );
        let mut buf = [0u8; 32];
        let bad = RunControl::Start {
            epoch: RefTime::default(),
            period: TimeDelta::ZERO,
        };
        assert_eq!(
            bad.emit_body(&mut buf, 39),
            Err(EncodeError::InvalidField { field: "period" })
        );
    }
}
