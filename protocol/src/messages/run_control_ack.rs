//! `RunControlAck`: a node's answer to a [`RunControl`], node to supervisor.
//!
//! The thesis's web tier answers every command with an acknowledgement and tracks each
//! node's main state; here every node answers every copy of a run-control command it
//! authenticated, applied or not. A `RunControl` has no id of its own: it is named by the
//! sequence number of the copy answered (its header's, unique per sender and receiver) and
//! by the command itself (a `Start` with its epoch), so the sender can tell the answer to
//! this command from a late answer to an earlier one. Run control is idempotent at its
//! receiver, so a copy of a command already in force is answered as applied with the same
//! state.

use serde::Serialize;

use super::command_ack::{CommandOutcome, MAX_REASON_LEN};
use super::run_control::{RunControl, Wire as CommandWire};
use crate::error::{DecodeError, EncodeError};
use crate::seq::SeqNum;
use crate::time::TimeDelta;
use crate::wire::body::check_len;
use crate::wire::{BodyReader, MessageKind, emit_body};

/// A node's run state after a command, as every node reports it. On the wire: the variant
/// index as a varint, in declaration order from 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum NodeRunState {
    /// No `Start` yet. Wire value 0.
    Idle,
    /// Started, ticking. Wire value 1.
    Running,
    /// `Hold` in force. Wire value 2.
    Holding,
    /// `EmergencyStop` in force, until `Resume`. Wire value 3.
    EmergencyStopped,
    /// The actuator's watchdog latched the safe input, until `Resume`. Wire value 4.
    WatchdogSafe,
    /// `Stop`: the run is over. Wire value 5.
    Stopped,
}

impl NodeRunState {
    const ALL: [NodeRunState; 6] = [
        NodeRunState::Idle,
        NodeRunState::Running,
        NodeRunState::Holding,
        NodeRunState::EmergencyStopped,
        NodeRunState::WatchdogSafe,
        NodeRunState::Stopped,
    ];

    /// The kebab-case name (`emergency-stopped`), for logs and the web API.
    pub fn name(self) -> &'static str {
        match self {
            NodeRunState::Idle => "idle",
            NodeRunState::Running => "running",
            NodeRunState::Holding => "holding",
            NodeRunState::EmergencyStopped => "emergency-stopped",
            NodeRunState::WatchdogSafe => "watchdog-safe",
            NodeRunState::Stopped => "stopped",
        }
    }
}

/// The acknowledgement of one copy of a [`RunControl`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RunControlAck {
    /// The sequence number of the copy answered.
    pub seq: SeqNum,
    /// The command answered.
    pub command: RunControl,
    /// The node's run state after it (unchanged when refused).
    pub state: NodeRunState,
    /// Applied (or already in force) or refused with the reason.
    pub outcome: CommandOutcome,
}

#[derive(Serialize)]
enum OutcomeWire<'a> {
    Applied,
    Refused { reason: &'a str },
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
struct Wire<'a> {
    seq: u32,
    command: CommandWire,
    state: u32,
    outcome: OutcomeWire<'a>,
}

impl RunControlAck {
    pub(crate) fn emit_body(&self, out: &mut [u8], overhead: usize) -> Result<usize, EncodeError> {
        let outcome = match &self.outcome {
            CommandOutcome::Applied => OutcomeWire::Applied,
            CommandOutcome::Refused { reason } => {
                check_len("reason", reason.len(), MAX_REASON_LEN)?;
                OutcomeWire::Refused { reason }
            }
        };
        let command = match self.command {
            RunControl::Start { epoch, period } => {
                if period <= TimeDelta::ZERO {
                    return Err(EncodeError::InvalidField { field: "period" });
                }
                CommandWire::Start {
                    epoch_ns: epoch.as_nanos(),
                    period_ns: period.as_nanos(),
                }
            }
            RunControl::Stop => CommandWire::Stop,
            RunControl::Hold => CommandWire::Hold,
            RunControl::EmergencyStop => CommandWire::EmergencyStop,
            RunControl::Resume => CommandWire::Resume,
        };
        let wire = Wire {
            seq: self.seq.0,
            command,
            state: self.state as u32,
            outcome,
        };
        emit_body(MessageKind::RunControlAck, &wire, out, overhead)
    }

    pub(crate) fn parse_body(r: &mut BodyReader<'_>) -> Result<RunControlAck, DecodeError> {
        let seq = SeqNum(r.take("seq")?);
        let command = RunControl::parse_body(r)?;
        let state: u32 = r.take("state")?;
        let state = usize::try_from(state)
            .ok()
            .and_then(|i| NodeRunState::ALL.get(i).copied())
            .ok_or(DecodeError::InvalidField { field: "state" })?;
        let variant: u32 = r.take("outcome")?;
        let outcome = match variant {
            0 => CommandOutcome::Applied,
            1 => CommandOutcome::Refused {
                reason: r.str("reason", MAX_REASON_LEN)?,
            },
            _ => return Err(DecodeError::InvalidField { field: "outcome" }),
        };
        Ok(RunControlAck {
            seq,
            command,
            state,
            outcome,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Message;
    use crate::time::RefTime;

    fn parse(body: &[u8]) -> Result<Message, DecodeError> {
        Message::parse_body(MessageKind::RunControlAck, body, RefTime::default())
    }

    #[test]
    fn every_state_and_both_outcomes_round_trip() {
        let mut buf = [0u8; 256];
        let start = RunControl::Start {
            epoch: RefTime::from_nanos(5_000_000_000),
            period: TimeDelta::from_millis(10),
        };
        for (i, state) in NodeRunState::ALL.into_iter().enumerate() {
            for command in [start, RunControl::Hold, RunControl::Resume] {
                let ack = RunControlAck {
                    seq: SeqNum(70_000 + i as u32),
                    command,
                    state,
                    outcome: CommandOutcome::Applied,
                };
                let n = ack.emit_body(&mut buf, 39).unwrap();
                assert_eq!(parse(&buf[..n]), Ok(Message::RunControlAck(ack)));
            }
        }
        let refused = RunControlAck {
            seq: SeqNum(3),
            command: RunControl::Hold,
            state: NodeRunState::Idle,
            outcome: CommandOutcome::refused("only a running controller can hold"),
        };
        let n = refused.emit_body(&mut buf, 39).unwrap();
        // seq 3, Hold (2), Idle (0), Refused (1), then the reason's length.
        assert_eq!(&buf[..5], &[3, 2, 0, 1, 34]);
        assert_eq!(parse(&buf[..n]), Ok(Message::RunControlAck(refused)));
    }

    #[test]
    fn the_decoder_refuses_every_field_out_of_its_bound() {
        assert_eq!(parse(&[]), Err(DecodeError::Truncated { part: "seq" }));
        assert_eq!(
            parse(&[1, 9]),
            Err(DecodeError::InvalidField { field: "command" })
        );
        assert_eq!(
            parse(&[1, 1]),
            Err(DecodeError::Truncated { part: "state" })
        );
        assert_eq!(
            parse(&[1, 1, 6, 0]),
            Err(DecodeError::InvalidField { field: "state" })
        );
        assert_eq!(
            parse(&[1, 1, 5, 2]),
            Err(DecodeError::InvalidField { field: "outcome" })
        );
        assert_eq!(
            parse(&[1, 1, 5, 0, 0]),
            Err(DecodeError::TrailingBytes { count: 1 })
        );
        assert_eq!(
            parse(&[1, 0, 0, 0, 1, 0]),
            Err(DecodeError::InvalidField { field: "period" })
        );
        let mut buf = [0u8; 64];
        let bad = RunControlAck {
            seq: SeqNum(1),
            command: RunControl::Start {
                epoch: RefTime::default(),
                period: TimeDelta::ZERO,
            },
            state: NodeRunState::Idle,
            outcome: CommandOutcome::Applied,
        };
        assert_eq!(
            bad.emit_body(&mut buf, 39),
            Err(EncodeError::InvalidField { field: "period" })
        );
    }
}
