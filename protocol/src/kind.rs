//! The message kind byte.
//!
//! A module of its own, below both the wire format and the errors (a decode error names the
//! kind it was decoding).
//!
//! Kinds are grouped by the high nibble (0x0_ the control loop, 0x1_ clock synchronisation,
//! 0x2_ run control and supervisory commands, 0x3_ monitoring) so that a packet dump can be
//! read at a glance; the values are part of the wire format and never reused.

use serde::Serialize;

/// What the body of a packet is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[repr(u8)]
pub enum MessageKind {
    /// [`crate::messages::SensorSample`], sensor to controller.
    SensorSample = 0x01,
    /// [`crate::messages::ControlSequence`], controller to actuator.
    ControlSequence = 0x02,
    /// [`crate::messages::ActuatorReport`], actuator to controller.
    ActuatorReport = 0x03,
    /// [`crate::messages::ClockRequest`], clocksync client to server.
    ClockRequest = 0x10,
    /// [`crate::messages::ClockReply`], clocksync server to client.
    ClockReply = 0x11,
    /// [`crate::messages::RunControl`], supervisor to every node.
    RunControl = 0x20,
    /// [`crate::messages::Command`], supervisor to controller.
    Command = 0x21,
    /// [`crate::messages::CommandAck`], controller to supervisor.
    CommandAck = 0x22,
    /// [`crate::messages::RunControlAck`], every node to supervisor.
    RunControlAck = 0x23,
    /// [`crate::messages::Telemetry`], a node to the web service (its monitor).
    Telemetry = 0x30,
    /// [`crate::messages::ServoState`], controller to the supervisor node.
    ServoState = 0x31,
    /// [`crate::messages::ActuatorTelemetry`], the actuator to the web service.
    ActuatorTelemetry = 0x32,
}

impl MessageKind {
    /// Every kind, in wire order.
    pub const ALL: [MessageKind; 12] = [
        MessageKind::SensorSample,
        MessageKind::ControlSequence,
        MessageKind::ActuatorReport,
        MessageKind::ClockRequest,
        MessageKind::ClockReply,
        MessageKind::RunControl,
        MessageKind::Command,
        MessageKind::CommandAck,
        MessageKind::RunControlAck,
        MessageKind::Telemetry,
        MessageKind::ServoState,
        MessageKind::ActuatorTelemetry,
    ];

    /// The kind byte.
    pub const fn as_u8(self) -> u8 {
        self as u8
    }

    /// A short kebab-case name, for logs and counters.
    pub const fn name(self) -> &'static str {
        match self {
            MessageKind::SensorSample => "sensor-sample",
            MessageKind::ControlSequence => "control-sequence",
            MessageKind::ActuatorReport => "actuator-report",
            MessageKind::ClockRequest => "clock-request",
            MessageKind::ClockReply => "clock-reply",
            MessageKind::RunControl => "run-control",
            MessageKind::Command => "command",
            MessageKind::CommandAck => "command-ack",
            MessageKind::RunControlAck => "run-control-ack",
            MessageKind::Telemetry => "telemetry",
            MessageKind::ServoState => "servo-state",
            MessageKind::ActuatorTelemetry => "actuator-telemetry",
        }
    }

    /// Clock messages are exchanged before (and in order to) agree on reference time, so their
    /// header timestamps cannot be held to a freshness bound.
    pub const fn is_clock(self) -> bool {
        matches!(self, MessageKind::ClockRequest | MessageKind::ClockReply)
    }
}

impl core::fmt::Display for MessageKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::DecodeError;

    #[test]
    fn every_kind_round_trips_and_others_are_unknown() {
        for k in MessageKind::ALL {
            assert_eq!(MessageKind::try_from(k.as_u8()), Ok(k));
        }
        let known: Vec<u8> = MessageKind::ALL.iter().map(|k| k.as_u8()).collect();
        for b in 0..=u8::MAX {
            if !known.contains(&b) {
                assert_eq!(
                    MessageKind::try_from(b),
                    Err(DecodeError::UnknownKind { found: b })
                );
            }
        }
    }

    #[test]
    fn names_are_distinct() {
        let mut names: Vec<_> = MessageKind::ALL.iter().map(|k| k.to_string()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), MessageKind::ALL.len());
        assert_eq!(MessageKind::ClockReply.name(), "clock-reply");
    }

    #[test]
    fn only_clock_kinds_are_exempt_from_freshness() {
        let clock: Vec<_> = MessageKind::ALL
            .into_iter()
            .filter(|k| k.is_clock())
            .collect();
        assert_eq!(clock, [MessageKind::ClockRequest, MessageKind::ClockReply]);
    }
}
