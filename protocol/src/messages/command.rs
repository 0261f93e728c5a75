//! `Command`: a supervisory command to the running controller, supervisor to controller.
//!
//! The thesis's web tier changes a law's parameters, its control mode (thesis Ch. 7,
//! `controlMode` 0 to 4) and the set-points of a running loop (thesis Ch. 6, messages M2 and
//! M4). Here each change is one datagram from the supervisor's node id, authenticated and bound
//! to the controller like run control. Datagrams can be lost, so the sender retransmits until
//! the controller's [`super::CommandAck`] arrives; the command id it chooses (unique per run,
//! the same in every copy) lets the controller apply a command once however many copies
//! arrive.

use serde::Serialize;

use super::limits::MAX_OUTPUTS;
use crate::error::{DecodeError, EncodeError};
use crate::wire::body::{check_finite, check_len};
use crate::wire::{BodyReader, MessageKind, emit_body};

/// Longest parameter name, bytes of UTF-8.
pub const MAX_PARAMETER_NAME_LEN: usize = 32;
/// Longest strategy name, bytes of UTF-8.
pub const MAX_STRATEGY_LEN: usize = 32;
/// The highest control mode (thesis Ch. 6: 0 PID servo, 1 MRFC, 2 MRAFC, 3 automatic
/// switching, 4 GPC).
pub const MAX_CONTROL_MODE: u8 = 4;

/// What a [`Command`] asks of the controller. On the wire: the variant index as a varint (in
/// declaration order from 0), then the variant's fields.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum CommandAction {
    /// Set the running law's parameter `name` (as its parameter list names it) to `value`.
    /// Wire value 0.
    SetParameter {
        /// The parameter, at most [`MAX_PARAMETER_NAME_LEN`] bytes.
        name: String,
        /// The new value; finite.
        value: f64,
    },
    /// Put control mode `mode` in force, 0 to [`MAX_CONTROL_MODE`]. Wire value 1.
    SetControlMode {
        /// The thesis's `controlMode`.
        mode: u8,
    },
    /// Switch to the configured strategy named `strategy` (`pid`, `gpc-ncs`, ...). Wire
    /// value 2.
    SetLaw {
        /// The strategy's name as in the experiment file, at most [`MAX_STRATEGY_LEN`] bytes.
        strategy: String,
    },
    /// Track a constant set-point per output from the effective tick on, in place of the
    /// configured reference. Wire value 3.
    SetReference {
        /// One finite value per output, 1 to [`MAX_OUTPUTS`].
        values: Vec<f64>,
    },
    /// Re-arm the safety layer after a fallback. Wire value 4.
    Rearm,
    /// Put the gain set `K_P`, `K_I`, `K_D` of servo channel `channel` in force as one
    /// change: the law's safety layer checks the set as a whole and applies all three gains
    /// or none. Wire value 5.
    SetGains {
        /// The servo channel, 0 to [`MAX_OUTPUTS`] − 1.
        channel: u8,
        /// The proportional gain; finite.
        kp: f64,
        /// The integral gain; finite.
        ki: f64,
        /// The derivative gain; finite.
        kd: f64,
    },
}

impl CommandAction {
    /// A short kebab-case name, for logs and counters.
    pub fn name(&self) -> &'static str {
        match self {
            CommandAction::SetParameter { .. } => "set-parameter",
            CommandAction::SetControlMode { .. } => "set-control-mode",
            CommandAction::SetLaw { .. } => "set-law",
            CommandAction::SetReference { .. } => "set-reference",
            CommandAction::Rearm => "rearm",
            CommandAction::SetGains { .. } => "set-gains",
        }
    }
}

/// A supervisory command with the id its sender gave it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Command {
    /// Chosen by the sender, unique per run; every retransmission of a command carries the
    /// same id, and the acknowledgement names it.
    pub id: u32,
    /// What to do.
    pub action: CommandAction,
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
struct Wire<'a> {
    id: u32,
    action: ActionWire<'a>,
}

#[derive(Serialize)]
enum ActionWire<'a> {
    SetParameter {
        name: &'a str,
        value: f64,
    },
    SetControlMode {
        mode: u8,
    },
    SetLaw {
        strategy: &'a str,
    },
    SetReference {
        values: &'a [f64],
    },
    Rearm,
    SetGains {
        channel: u8,
        kp: f64,
        ki: f64,
        kd: f64,
    },
}

impl Command {
    pub(crate) fn emit_body(&self, out: &mut [u8], overhead: usize) -> Result<usize, EncodeError> {
        let action = match &self.action {
            CommandAction::SetParameter { name, value } => {
                check_len("name", name.len(), MAX_PARAMETER_NAME_LEN)?;
                check_finite("value", &[*value])?;
                ActionWire::SetParameter {
                    name,
                    value: *value,
                }
            }
            CommandAction::SetControlMode { mode } => {
                if *mode > MAX_CONTROL_MODE {
                    return Err(EncodeError::InvalidField { field: "mode" });
                }
                ActionWire::SetControlMode { mode: *mode }
            }
            CommandAction::SetLaw { strategy } => {
                check_len("strategy", strategy.len(), MAX_STRATEGY_LEN)?;
                ActionWire::SetLaw { strategy }
            }
            CommandAction::SetReference { values } => {
                if values.is_empty() {
                    return Err(EncodeError::InvalidField { field: "values" });
                }
                check_len("values", values.len(), MAX_OUTPUTS)?;
                check_finite("values", values)?;
                ActionWire::SetReference { values }
            }
            CommandAction::Rearm => ActionWire::Rearm,
            CommandAction::SetGains {
                channel,
                kp,
                ki,
                kd,
            } => {
                if usize::from(*channel) >= MAX_OUTPUTS {
                    return Err(EncodeError::InvalidField { field: "channel" });
                }
                check_finite("gains", &[*kp, *ki, *kd])?;
                ActionWire::SetGains {
                    channel: *channel,
                    kp: *kp,
                    ki: *ki,
                    kd: *kd,
                }
            }
        };
        let wire = Wire {
            id: self.id,
            action,
        };
        emit_body(MessageKind::Command, &wire, out, overhead)
    }

    pub(crate) fn parse_body(r: &mut BodyReader<'_>) -> Result<Command, DecodeError> {
        let id = r.take("id")?;
        let variant: u32 = r.take("action")?;
        let action = match variant {
            0 => {
                let name = r.str("name", MAX_PARAMETER_NAME_LEN)?;
                let value: f64 = r.take("value")?;
                if !value.is_finite() {
                    return Err(DecodeError::NonFinite {
                        field: "value",
                        index: 0,
                    });
                }
                CommandAction::SetParameter { name, value }
            }
            1 => {
                let mode: u8 = r.take("mode")?;
                if mode > MAX_CONTROL_MODE {
                    return Err(DecodeError::InvalidField { field: "mode" });
                }
                CommandAction::SetControlMode { mode }
            }
            2 => CommandAction::SetLaw {
                strategy: r.str("strategy", MAX_STRATEGY_LEN)?,
            },
            3 => {
                let values = r.finite_f64s("values", MAX_OUTPUTS)?;
                if values.is_empty() {
                    return Err(DecodeError::InvalidField { field: "values" });
                }
                CommandAction::SetReference { values }
            }
            4 => CommandAction::Rearm,
            5 => {
                let channel: u8 = r.take("channel")?;
                if usize::from(channel) >= MAX_OUTPUTS {
                    return Err(DecodeError::InvalidField { field: "channel" });
                }
                let gains: [f64; 3] = r.take("gains")?;
                if let Some(index) = gains.iter().position(|g| !g.is_finite()) {
                    return Err(DecodeError::NonFinite {
                        field: "gains",
                        index,
                    });
                }
                let [kp, ki, kd] = gains;
                CommandAction::SetGains {
                    channel,
                    kp,
                    ki,
                    kd,
                }
            }
            _ => return Err(DecodeError::InvalidField { field: "action" }),
        };
        Ok(Command { id, action })
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;
    use crate::messages::Message;
    use crate::time::RefTime;

    #[derive(Deserialize, Debug, PartialEq)]
    enum OwnedAction {
        SetParameter {
            name: String,
            value: f64,
        },
        SetControlMode {
            mode: u8,
        },
        SetLaw {
            strategy: String,
        },
        SetReference {
            values: Vec<f64>,
        },
        Rearm,
        SetGains {
            channel: u8,
            kp: f64,
            ki: f64,
            kd: f64,
        },
    }

    fn parse(body: &[u8]) -> Result<Message, DecodeError> {
        Message::parse_body(MessageKind::Command, body, RefTime::default())
    }

    fn every_action() -> Vec<CommandAction> {
        vec![
            CommandAction::SetParameter {
                name: "kp".into(),
                value: 2.5,
            },
            CommandAction::SetControlMode { mode: 4 },
            CommandAction::SetLaw {
                strategy: "gpc-ncs".into(),
            },
            CommandAction::SetReference {
                values: vec![10.0, -3.5],
            },
            CommandAction::Rearm,
            CommandAction::SetGains {
                channel: 1,
                kp: 4.3,
                ki: 0.077,
                kd: 2.2,
            },
        ]
    }

    #[test]
    fn every_action_round_trips_with_its_wire_value_and_plain_postcard_agrees() {
        let mut buf = [0u8; 128];
        for (i, action) in every_action().into_iter().enumerate() {
            let command = Command {
                id: 300 + i as u32,
                action,
            };
            let n = command.emit_body(&mut buf, 41).unwrap();
            // id 300+i: a two-byte varint, then the variant index.
            assert_eq!(buf[2], i as u8);
            let (id, rest): (u32, &[u8]) = postcard::take_from_bytes(&buf[..n]).unwrap();
            assert_eq!(id, command.id);
            let plain: OwnedAction = postcard::from_bytes(rest).unwrap();
            let expected = match &command.action {
                CommandAction::SetParameter { name, value } => OwnedAction::SetParameter {
                    name: name.clone(),
                    value: *value,
                },
                CommandAction::SetControlMode { mode } => {
                    OwnedAction::SetControlMode { mode: *mode }
                }
                CommandAction::SetLaw { strategy } => OwnedAction::SetLaw {
                    strategy: strategy.clone(),
                },
                CommandAction::SetReference { values } => OwnedAction::SetReference {
                    values: values.clone(),
                },
                CommandAction::Rearm => OwnedAction::Rearm,
                CommandAction::SetGains {
                    channel,
                    kp,
                    ki,
                    kd,
                } => OwnedAction::SetGains {
                    channel: *channel,
                    kp: *kp,
                    ki: *ki,
                    kd: *kd,
                },
            };
            assert_eq!(plain, expected);
            assert_eq!(parse(&buf[..n]), Ok(Message::Command(command)));
        }
    }

    #[test]
    fn the_encoder_refuses_every_field_out_of_its_bound() {
        let mut buf = [0u8; 512];
        let refused = |action: CommandAction, buf: &mut [u8]| {
            Command { id: 1, action }.emit_body(buf, 41).unwrap_err()
        };
        assert!(matches!(
            refused(
                CommandAction::SetParameter {
                    name: "k".repeat(MAX_PARAMETER_NAME_LEN + 1),
                    value: 1.0
                },
                &mut buf
            ),
            EncodeError::TooLong { field: "name", .. }
        ));
        assert_eq!(
            refused(
                CommandAction::SetParameter {
                    name: "kp".into(),
                    value: f64::INFINITY
                },
                &mut buf
            ),
            EncodeError::NonFinite {
                field: "value",
                index: 0
            }
        );
        assert_eq!(
            refused(CommandAction::SetControlMode { mode: 5 }, &mut buf),
            EncodeError::InvalidField { field: "mode" }
        );
        assert!(matches!(
            refused(
                CommandAction::SetLaw {
                    strategy: "s".repeat(MAX_STRATEGY_LEN + 1)
                },
                &mut buf
            ),
            EncodeError::TooLong {
                field: "strategy",
                ..
            }
        ));
        assert_eq!(
            refused(CommandAction::SetReference { values: vec![] }, &mut buf),
            EncodeError::InvalidField { field: "values" }
        );
        assert!(matches!(
            refused(
                CommandAction::SetReference {
                    values: vec![0.0; MAX_OUTPUTS + 1]
                },
                &mut buf
            ),
            EncodeError::TooLong {
                field: "values",
                ..
            }
        ));
        assert_eq!(
            refused(
                CommandAction::SetReference {
                    values: vec![1.0, f64::NAN]
                },
                &mut buf
            ),
            EncodeError::NonFinite {
                field: "values",
                index: 1
            }
        );
        let gains = |channel, kd| CommandAction::SetGains {
            channel,
            kp: 1.0,
            ki: 0.1,
            kd,
        };
        assert_eq!(
            refused(gains(16, 1.0), &mut buf),
            EncodeError::InvalidField { field: "channel" }
        );
        assert_eq!(
            refused(gains(0, f64::NAN), &mut buf),
            EncodeError::NonFinite {
                field: "gains",
                index: 2
            }
        );
    }

    #[test]
    fn the_decoder_refuses_every_field_out_of_its_bound() {
        // id 7, then the action.
        let body = |tail: &[u8]| [&[7u8][..], tail].concat();
        assert_eq!(parse(&[]), Err(DecodeError::Truncated { part: "id" }));
        assert_eq!(
            parse(&body(&[])),
            Err(DecodeError::Truncated { part: "action" })
        );
        assert_eq!(
            parse(&body(&[6])),
            Err(DecodeError::InvalidField { field: "action" })
        );
        // SetGains: channel 16, a NaN gain, a truncated set.
        assert_eq!(
            parse(&body(&[5, 16])),
            Err(DecodeError::InvalidField { field: "channel" })
        );
        let mut gains = body(&[5, 0]);
        for g in [1.0, f64::NAN, 2.0] {
            gains.extend_from_slice(&f64::to_le_bytes(g));
        }
        assert_eq!(
            parse(&gains),
            Err(DecodeError::NonFinite {
                field: "gains",
                index: 1
            })
        );
        assert!(matches!(
            parse(&gains[..10]),
            Err(DecodeError::Truncated { .. })
        ));
        // SetParameter: a name of 33 bytes, a name that is not UTF-8, a truncated and a NaN value.
        assert!(matches!(
            parse(&body(&[0, 33])),
            Err(DecodeError::TooLong { field: "name", .. })
        ));
        assert_eq!(
            parse(&body(&[0, 1, 0xff, 0, 0, 0, 0, 0, 0, 0, 0])),
            Err(DecodeError::InvalidField { field: "name" })
        );
        assert_eq!(
            parse(&body(&[0, 2, b'k', b'p', 0, 0])),
            Err(DecodeError::Truncated { part: "value" })
        );
        let mut nan = body(&[0, 2, b'k', b'p']);
        nan.extend_from_slice(&f64::NAN.to_le_bytes());
        assert_eq!(
            parse(&nan),
            Err(DecodeError::NonFinite {
                field: "value",
                index: 0
            })
        );
        // SetControlMode 5, and a missing mode.
        assert_eq!(
            parse(&body(&[1, 5])),
            Err(DecodeError::InvalidField { field: "mode" })
        );
        assert_eq!(
            parse(&body(&[1])),
            Err(DecodeError::Truncated { part: "mode" })
        );
        // SetLaw with a 33-byte name, and one cut short.
        assert!(matches!(
            parse(&body(&[2, 33])),
            Err(DecodeError::TooLong {
                field: "strategy",
                ..
            })
        ));
        assert_eq!(
            parse(&body(&[2, 3, b'p', b'i'])),
            Err(DecodeError::Truncated { part: "strategy" })
        );
        // SetReference: none, 17, and an infinite value.
        assert_eq!(
            parse(&body(&[3, 0])),
            Err(DecodeError::InvalidField { field: "values" })
        );
        assert!(matches!(
            parse(&body(&[3, 17])),
            Err(DecodeError::TooLong {
                field: "values",
                ..
            })
        ));
        let mut inf = body(&[3, 1]);
        inf.extend_from_slice(&f64::NEG_INFINITY.to_le_bytes());
        assert_eq!(
            parse(&inf),
            Err(DecodeError::NonFinite {
                field: "values",
                index: 0
            })
        );
        // Rearm with a byte left over.
        assert_eq!(
            parse(&body(&[4, 0])),
            Err(DecodeError::TrailingBytes { count: 1 })
        );
        assert_eq!(
            parse(&body(&[4])),
            Ok(Message::Command(Command {
                id: 7,
                action: CommandAction::Rearm
            }))
        );
    }
}
