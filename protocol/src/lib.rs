//! Wire format of ncs: the versioned envelope, the messages of the loop, authentication and
//! replay protection. No I/O.
//!
//! Every packet of the loop (sensor samples, control sequences, actuator reports), of clock
//! synchronisation and of run control travels in one envelope: a fixed 25-byte header (magic,
//! version, kind, flags, sender, destination, run id, sequence number, send timestamp in
//! reference time), a
//! postcard body, and, with a pre-shared key, a 16-byte keyed-BLAKE3 tag. The byte layout is
//! specified in `docs/protocol.md` precisely enough for a C implementation.
//!
//! # How to drive it
//!
//! A node builds one [`Codec`] from a [`CodecConfig`] (its node id, the run id, the key its
//! shell read from the key file, its routes: where each kind it sends goes and whom it takes
//! each kind from) and then, with `now` read by its shell from the clocksync
//! mapping:
//!
//! - to send: `codec.encode(&message, now, &mut buf)?` gives the datagram to send (no
//!   allocation; the sequence number advances);
//! - on every datagram received: `codec.decode(bytes, now)` gives a [`Received`] or a
//!   [`DecodeError`]; drop the packet on error (it is already counted in
//!   [`Codec::counters`], a serialisable [`DropCounters`] to publish in the node's snapshot).
//!
//! The lower layers are public for tests, the relay and packet inspectors: [`wire::Packet`] (a
//! zero-copy view), [`wire::Header`], [`encode_packet`]/[`decode_packet`] (no replay state).
//!
//! Decoding never panics and never allocates more than a bounded few hundred bytes, whatever
//! the input (see [`wire`]).
#![forbid(unsafe_code)]

pub mod auth;
mod codec;
mod counters;
pub mod decimation;
pub mod duration_text;
mod error;
pub mod frequency_text;
mod kind;
pub mod messages;
pub mod node_id;
pub mod replay;
pub mod seq;
pub mod time;
pub mod unit_serde;
pub mod wire;

pub use auth::{Key, KeyError};
pub use codec::{
    BUFFER_LEN, Codec, CodecConfig, Envelope, Received, Route, Routes, decode_packet, encode_packet,
};
pub use counters::DropCounters;
pub use error::{DecodeError, EncodeError};
pub use messages::{
    ActuatorCounters, ActuatorPoint, ActuatorReport, ActuatorTelemetry, AppliedSource, ClockReply,
    ClockRequest, Command, CommandAck, CommandAction, CommandOutcome, ControlSequence, Message,
    NodeHealth, NodeRunState, PlanView, RelayedReport, RunControl, RunControlAck, SensorSample,
    ServoChannel, ServoState, ServoTick, Telemetry, TelemetryPoint,
};
pub use messages::{LawParameter, OutputAttributes, SupervisionState};
pub use seq::SeqNum;
