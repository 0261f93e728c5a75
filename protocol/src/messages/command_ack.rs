//! `CommandAck`: the controller's answer to a [`super::Command`], controller to supervisor.
//!
//! Sent once for every copy of a command that reaches the controller: the first copy is
//! applied (or refused) and answered, a retransmission with the same id is answered with the
//! same acknowledgement and not applied again. So the sender knows whether the node took the
//! command, from which tick it is in force, and why not when it was refused.

use serde::Serialize;

use crate::error::{DecodeError, EncodeError};
use crate::wire::body::check_len;
use crate::wire::{BodyReader, MessageKind, emit_body};

/// Longest refusal reason, bytes of UTF-8.
pub const MAX_REASON_LEN: usize = 120;

/// What became of a command. On the wire: the variant index as a varint, then its fields.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub enum CommandOutcome {
    /// Applied. Wire value 0.
    Applied,
    /// Not applied; nothing changed. Wire value 1.
    Refused {
        /// Why, at most [`MAX_REASON_LEN`] bytes (the law's parameter error, the safety
        /// layer's refusal, ...).
        reason: String,
    },
}

impl CommandOutcome {
    /// A refusal for `reason`, cut at a character boundary to [`MAX_REASON_LEN`] bytes.
    pub fn refused(reason: impl Into<String>) -> CommandOutcome {
        let mut reason = reason.into();
        if reason.len() > MAX_REASON_LEN {
            let mut cut = MAX_REASON_LEN;
            while !reason.is_char_boundary(cut) {
                cut -= 1;
            }
            reason.truncate(cut);
        }
        CommandOutcome::Refused { reason }
    }

    /// Whether the command was applied.
    pub fn is_applied(&self) -> bool {
        matches!(self, CommandOutcome::Applied)
    }
}

/// The acknowledgement of command `id`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CommandAck {
    /// The command's id.
    pub id: u32,
    /// The first tick the command is in force at; `None` when it was refused, or applied
    /// while the run is not ticking.
    pub effective_tick: Option<u64>,
    /// Applied or refused.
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
    id: u32,
    effective_tick: Option<u64>,
    outcome: OutcomeWire<'a>,
}

impl CommandAck {
    pub(crate) fn emit_body(&self, out: &mut [u8], overhead: usize) -> Result<usize, EncodeError> {
        let outcome = match &self.outcome {
            CommandOutcome::Applied => OutcomeWire::Applied,
            CommandOutcome::Refused { reason } => {
                check_len("reason", reason.len(), MAX_REASON_LEN)?;
                OutcomeWire::Refused { reason }
            }
        };
        let wire = Wire {
            id: self.id,
            effective_tick: self.effective_tick,
            outcome,
        };
        emit_body(MessageKind::CommandAck, &wire, out, overhead)
    }

    pub(crate) fn parse_body(r: &mut BodyReader<'_>) -> Result<CommandAck, DecodeError> {
        let id = r.take("id")?;
        let effective_tick = r.take("effective_tick")?;
        let variant: u32 = r.take("outcome")?;
        let outcome = match variant {
            0 => CommandOutcome::Applied,
            1 => CommandOutcome::Refused {
                reason: r.str("reason", MAX_REASON_LEN)?,
            },
            _ => return Err(DecodeError::InvalidField { field: "outcome" }),
        };
        Ok(CommandAck {
            id,
            effective_tick,
            outcome,
        })
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;
    use crate::messages::Message;
    use crate::time::RefTime;

    #[derive(Deserialize, Debug, PartialEq)]
    enum OwnedOutcome {
        Applied,
        Refused { reason: String },
    }

    #[derive(Deserialize, Debug, PartialEq)]
    struct OwnedWire {
        id: u32,
        effective_tick: Option<u64>,
        outcome: OwnedOutcome,
    }

    fn parse(body: &[u8]) -> Result<Message, DecodeError> {
        Message::parse_body(MessageKind::CommandAck, body, RefTime::default())
    }

    #[test]
    fn both_outcomes_round_trip_and_plain_postcard_agrees() {
        let mut buf = [0u8; 256];
        let applied = CommandAck {
            id: 70_000,
            effective_tick: Some(1234),
            outcome: CommandOutcome::Applied,
        };
        let n = applied.emit_body(&mut buf, 41).unwrap();
        let plain: OwnedWire = postcard::from_bytes(&buf[..n]).unwrap();
        assert_eq!(
            plain,
            OwnedWire {
                id: 70_000,
                effective_tick: Some(1234),
                outcome: OwnedOutcome::Applied
            }
        );
        assert_eq!(parse(&buf[..n]), Ok(Message::CommandAck(applied)));
        let refused = CommandAck {
            id: 3,
            effective_tick: None,
            outcome: CommandOutcome::refused("kp = -1: expected a finite value from 0 to 10"),
        };
        let n = refused.emit_body(&mut buf, 41).unwrap();
        // id 3, None, variant 1, then the reason's length.
        assert_eq!(&buf[..4], &[3, 0, 1, 45]);
        assert_eq!(parse(&buf[..n]), Ok(Message::CommandAck(refused)));
    }

    #[test]
    fn reasons_are_bounded_and_cut_at_a_character_boundary() {
        let long = "é".repeat(MAX_REASON_LEN);
        let CommandOutcome::Refused { reason } = CommandOutcome::refused(long) else {
            panic!("not a refusal");
        };
        assert_eq!(reason.len(), MAX_REASON_LEN);
        let mut buf = [0u8; 512];
        let too_long = CommandAck {
            id: 1,
            effective_tick: None,
            outcome: CommandOutcome::Refused {
                reason: "x".repeat(MAX_REASON_LEN + 1),
            },
        };
        assert!(matches!(
            too_long.emit_body(&mut buf, 41),
            Err(EncodeError::TooLong {
                field: "reason",
                ..
            })
        ));
    }

    #[test]
    fn the_decoder_refuses_every_field_out_of_its_bound() {
        assert_eq!(parse(&[]), Err(DecodeError::Truncated { part: "id" }));
        assert_eq!(
            parse(&[1]),
            Err(DecodeError::Truncated {
                part: "effective_tick"
            })
        );
        assert_eq!(
            parse(&[1, 2]),
            Err(DecodeError::InvalidField {
                field: "effective_tick"
            })
        );
        assert_eq!(
            parse(&[1, 0]),
            Err(DecodeError::Truncated { part: "outcome" })
        );
        assert_eq!(
            parse(&[1, 0, 2]),
            Err(DecodeError::InvalidField { field: "outcome" })
        );
        assert!(matches!(
            parse(&[1, 0, 1, 121]),
            Err(DecodeError::TooLong {
                field: "reason",
                ..
            })
        ));
        assert_eq!(
            parse(&[1, 0, 1, 2, 0xc3, 0x28]),
            Err(DecodeError::InvalidField { field: "reason" })
        );
        assert_eq!(
            parse(&[1, 1, 5, 0, 9]),
            Err(DecodeError::TrailingBytes { count: 1 })
        );
        assert_eq!(
            parse(&[1, 1, 5, 0]),
            Ok(Message::CommandAck(CommandAck {
                id: 1,
                effective_tick: Some(5),
                outcome: CommandOutcome::Applied
            }))
        );
    }
}
