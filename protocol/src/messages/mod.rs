//! The messages of the loop, one file each, and [`Message`], the sum of them.
//!
//! Each message is a plain owned struct (the high-level "repr"). On the wire its body is a
//! postcard encoding of a slightly different, more compact "wire" struct: times are sent as
//! offsets from the header timestamp (a zigzag varint of a few bytes instead of a full `i64`),
//! and a plan's first step as its lead over the step it was computed at. The conversion is
//! exact: every message that encodes decodes to an equal message.

mod actuator_report;
mod actuator_telemetry;
mod clock_reply;
mod clock_request;
mod command;
mod command_ack;
mod control_sequence;
mod run_control;
mod run_control_ack;
mod sensor_sample;
mod servo_state;
mod telemetry;

pub use actuator_report::{ActuatorCounters, ActuatorReport, AppliedSource};
pub use actuator_telemetry::{ActuatorPoint, ActuatorTelemetry, MAX_STATE_LEN};
pub use clock_reply::ClockReply;
pub use clock_request::ClockRequest;
pub use command::{
    Command, CommandAction, MAX_CONTROL_MODE, MAX_PARAMETER_NAME_LEN, MAX_STRATEGY_LEN,
};
pub use command_ack::{CommandAck, CommandOutcome, MAX_REASON_LEN};
pub use control_sequence::{ControlSequence, PlanView};
pub use run_control::RunControl;
pub use run_control_ack::{NodeRunState, RunControlAck};
pub use sensor_sample::{RelayedReport, SensorSample};
pub use servo_state::{MAX_SERVO_TICKS, ServoChannel, ServoState, ServoTick};
pub use telemetry::{
    LawParameter, MAX_LAW_LEN, MAX_LAW_PARAMETERS, MAX_POINTS, NodeHealth, OutputAttributes,
    SupervisionState, Telemetry, TelemetryPoint,
};

use crate::error::{DecodeError, EncodeError};
use crate::time::RefTime;
use crate::wire::{BodyReader, MessageKind};

/// Bounds on list lengths, enforced at encode and at decode (before allocating).
///
/// A packet must also fit [`crate::wire::MAX_PACKET_LEN`]: a plan of 64 steps of 8 inputs
/// would not (4 KiB), and is refused as oversize even though each bound alone allows it.
pub mod limits {
    /// Most outputs in one [`super::SensorSample`].
    pub const MAX_OUTPUTS: usize = 16;
    /// Most inputs per step (`m`) in a [`super::ControlSequence`] or [`super::ActuatorReport`].
    pub const MAX_INPUTS_PER_STEP: usize = 8;
    /// Most steps in one [`super::ControlSequence`].
    pub const MAX_STEPS: usize = 64;
    /// Most values in a [`super::ControlSequence`]'s flat input list.
    pub const MAX_PLAN_VALUES: usize = MAX_STEPS * MAX_INPUTS_PER_STEP;
}

/// Any message of the protocol.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum Message {
    /// Sensor to controller.
    SensorSample(SensorSample),
    /// Controller to actuator.
    ControlSequence(ControlSequence),
    /// Actuator to controller.
    ActuatorReport(ActuatorReport),
    /// Clocksync client to server.
    ClockRequest(ClockRequest),
    /// Clocksync server to client.
    ClockReply(ClockReply),
    /// Supervisor to nodes.
    RunControl(RunControl),
    /// Supervisor to controller.
    Command(Command),
    /// Controller to supervisor.
    CommandAck(CommandAck),
    /// Every node to supervisor.
    RunControlAck(RunControlAck),
    /// A node to the web service.
    Telemetry(Telemetry),
    /// Controller to the supervisor node.
    ServoState(ServoState),
    /// The actuator to the web service.
    ActuatorTelemetry(ActuatorTelemetry),
}

impl Message {
    /// Makes a telemetry window (either kind) smaller, for a datagram it does not fit: drops
    /// its earliest point while it has more than one (the last tick always stays), then a
    /// Telemetry's step attributes, then its parameters (both are repeated once a second).
    /// `false` when there is nothing left to drop, or the message is not telemetry.
    pub fn shrink_window(&mut self) -> bool {
        match self {
            Message::Telemetry(t) if t.points.len() > 1 => {
                t.points.remove(0);
                true
            }
            Message::Telemetry(t) if !t.attributes.is_empty() => {
                t.attributes.clear();
                true
            }
            Message::Telemetry(t) if t.parameters.is_some() => {
                t.parameters = None;
                true
            }
            Message::ActuatorTelemetry(t) if t.points.len() > 1 => {
                t.points.remove(0);
                true
            }
            _ => false,
        }
    }

    /// The kind byte this message travels under.
    pub fn kind(&self) -> MessageKind {
        match self {
            Message::SensorSample(_) => MessageKind::SensorSample,
            Message::ControlSequence(_) => MessageKind::ControlSequence,
            Message::ActuatorReport(_) => MessageKind::ActuatorReport,
            Message::ClockRequest(_) => MessageKind::ClockRequest,
            Message::ClockReply(_) => MessageKind::ClockReply,
            Message::RunControl(_) => MessageKind::RunControl,
            Message::Command(_) => MessageKind::Command,
            Message::CommandAck(_) => MessageKind::CommandAck,
            Message::RunControlAck(_) => MessageKind::RunControlAck,
            Message::Telemetry(_) => MessageKind::Telemetry,
            Message::ServoState(_) => MessageKind::ServoState,
            Message::ActuatorTelemetry(_) => MessageKind::ActuatorTelemetry,
        }
    }

    /// Write the body into `out`; `header_time` is the header's timestamp (offsets are taken
    /// from it) and `overhead` the bytes of header and tag around the body.
    pub(crate) fn emit_body(
        &self,
        header_time: RefTime,
        out: &mut [u8],
        overhead: usize,
    ) -> Result<usize, EncodeError> {
        match self {
            Message::SensorSample(m) => m.emit_body(header_time, out, overhead),
            Message::ControlSequence(m) => m.emit_body(out, overhead),
            Message::ActuatorReport(m) => m.emit_body(out, overhead),
            Message::ClockRequest(m) => m.emit_body(out, overhead),
            Message::ClockReply(m) => m.emit_body(header_time, out, overhead),
            Message::RunControl(m) => m.emit_body(out, overhead),
            Message::Command(m) => m.emit_body(out, overhead),
            Message::CommandAck(m) => m.emit_body(out, overhead),
            Message::RunControlAck(m) => m.emit_body(out, overhead),
            Message::Telemetry(m) => m.emit_body(header_time, out, overhead),
            Message::ServoState(m) => m.emit_body(out, overhead),
            Message::ActuatorTelemetry(m) => m.emit_body(header_time, out, overhead),
        }
    }

    /// Read a body of the given kind.
    pub(crate) fn parse_body(
        kind: MessageKind,
        body: &[u8],
        header_time: RefTime,
    ) -> Result<Message, DecodeError> {
        let mut r = BodyReader::new(body);
        let message = match kind {
            MessageKind::SensorSample => {
                Message::SensorSample(SensorSample::parse_body(&mut r, header_time)?)
            }
            MessageKind::ControlSequence => {
                Message::ControlSequence(ControlSequence::parse_body(&mut r)?)
            }
            MessageKind::ActuatorReport => {
                Message::ActuatorReport(ActuatorReport::parse_body(&mut r)?)
            }
            MessageKind::ClockRequest => Message::ClockRequest(ClockRequest::parse_body(&mut r)?),
            MessageKind::ClockReply => {
                Message::ClockReply(ClockReply::parse_body(&mut r, header_time)?)
            }
            MessageKind::RunControl => Message::RunControl(RunControl::parse_body(&mut r)?),
            MessageKind::Command => Message::Command(Command::parse_body(&mut r)?),
            MessageKind::CommandAck => Message::CommandAck(CommandAck::parse_body(&mut r)?),
            MessageKind::RunControlAck => {
                Message::RunControlAck(RunControlAck::parse_body(&mut r)?)
            }
            MessageKind::Telemetry => {
                Message::Telemetry(Telemetry::parse_body(&mut r, header_time)?)
            }
            MessageKind::ServoState => Message::ServoState(ServoState::parse_body(&mut r)?),
            MessageKind::ActuatorTelemetry => {
                Message::ActuatorTelemetry(ActuatorTelemetry::parse_body(&mut r, header_time)?)
            }
        };
        r.finish()?;
        Ok(message)
    }
}

macro_rules! impl_from {
    ($($variant:ident),*) => {$(
        impl From<$variant> for Message {
            fn from(m: $variant) -> Message {
                Message::$variant(m)
            }
        }
    )*};
}
impl_from!(
    SensorSample,
    ControlSequence,
    ActuatorReport,
    ClockRequest,
    ClockReply,
    RunControl,
    Command,
    CommandAck,
    RunControlAck,
    Telemetry,
    ServoState,
    ActuatorTelemetry
);

/// `t - base` modulo 2^64 as a signed offset: always exact, even at the ends of the `i64`
/// range, because the decoder adds it back modulo 2^64 ([`from_offset`]).
pub(crate) fn offset_from<S: crate::time::Timescale>(
    t: crate::time::Timestamp<S>,
    base: RefTime,
) -> i64 {
    t.as_nanos().wrapping_sub(base.as_nanos())
}

/// Inverse of [`offset_from`].
pub(crate) fn from_offset<S: crate::time::Timescale>(
    offset: i64,
    base: RefTime,
) -> crate::time::Timestamp<S> {
    crate::time::Timestamp::from_nanos(base.as_nanos().wrapping_add(offset))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_are_exact_at_the_extremes() {
        for (t, base) in [(i64::MAX, i64::MIN), (i64::MIN, i64::MAX), (0, 0), (-5, 17)] {
            let off = offset_from(RefTime::from_nanos(t), RefTime::from_nanos(base));
            let back: RefTime = from_offset(off, RefTime::from_nanos(base));
            assert_eq!(back.as_nanos(), t);
        }
    }
}
