//! Encoding and decoding whole packets: the stateless functions and the stateful [`Codec`].
//!
//! [`encode_packet`] and [`decode_packet`] do the envelope, the body and the tag and nothing
//! else; they are what a test or a packet inspector wants. [`Codec`] is what a node wants: it
//! owns the node's identity, key and sequence counter, and on receipt also enforces the run id,
//! the freshness bound and the replay windows, and counts every drop by cause.
//!
//! Decode checks, in order (the first failing one is the error): length, magic, version,
//! reserved flags, kind; tag policy and tag (before the body is read, so unauthenticated bytes
//! are never parsed); run id; destination; sender; freshness; replay window; body. The replay
//! window records the packet only once everything has passed.
//!
//! # Destinations and senders
//!
//! Every packet names its destination, under the tag. A [`Codec`] refuses packets addressed to
//! another node ([`DecodeError::Misdirected`]): replay windows are per receiver, so without
//! this a packet captured on its way to one node could be replayed, authentic and fresh, to
//! another. The codec also knows its node's routes ([`CodecConfig::sending`],
//! [`CodecConfig::accepting`]): where each kind it sends goes, and from whom it takes each kind
//! it receives. With any `accepting` route configured, a packet whose (kind, sender) is not one
//! of them is refused ([`DecodeError::UnexpectedSender`]), which binds the direction: a
//! controller's plan cannot be passed off as the actuator's report, nor a node's packet as the
//! supervisor's run control. The daemons and the testbed build their routes from one function
//! (`ncs_experiment::Experiment::codec_config`).

use crate::auth::{Key, compute_tag, verify_tag};
use crate::counters::DropCounters;
use crate::error::{DecodeError, EncodeError};
use crate::kind::MessageKind;
use crate::messages::Message;
use crate::replay::ReplayGuard;
use crate::seq::SeqNum;
use crate::time::{RefTime, TimeDelta};
use crate::wire::{HEADER_LEN, Header, MAX_PACKET_LEN, Packet, TAG_LEN};

/// The sender-chosen header fields; kind and tag flag follow from the message and the key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Envelope {
    /// Sender node id.
    pub sender: u16,
    /// Destination node id.
    pub destination: u16,
    /// Run id.
    pub run_id: u32,
    /// Sequence number.
    pub seq: SeqNum,
    /// Send timestamp (reference time).
    pub timestamp: RefTime,
}

/// Encode one packet into `buf`, with a tag when `key` is given; returns its length.
///
/// Refuses (and writes nothing meaningful) when the message is invalid, the packet would exceed
/// [`MAX_PACKET_LEN`] or `buf` is too small. Allocates nothing.
pub fn encode_packet(
    envelope: &Envelope,
    message: &Message,
    key: Option<&Key>,
    buf: &mut [u8],
) -> Result<usize, EncodeError> {
    if buf.len() < HEADER_LEN {
        return Err(EncodeError::BufferTooSmall);
    }
    let tag_len = if key.is_some() { TAG_LEN } else { 0 };
    let header = Header {
        kind: message.kind(),
        tagged: key.is_some(),
        sender: envelope.sender,
        destination: envelope.destination,
        run_id: envelope.run_id,
        seq: envelope.seq,
        timestamp: envelope.timestamp,
    };
    let (head, rest) = buf.split_at_mut(HEADER_LEN);
    let body_room = rest.len().saturating_sub(tag_len);
    let body_len = message.emit_body(
        envelope.timestamp,
        &mut rest[..body_room],
        HEADER_LEN + tag_len,
    )?;
    if body_len + tag_len > rest.len() {
        return Err(EncodeError::BufferTooSmall);
    }
    header.emit(&mut Packet::new_unchecked(head));
    let body_end = HEADER_LEN + body_len;
    if let Some(key) = key {
        let tag = compute_tag(key, &buf[..body_end]);
        buf[body_end..body_end + TAG_LEN].copy_from_slice(&tag);
    }
    Ok(body_end + tag_len)
}

/// Decode one packet: header, tag policy and tag, body. No run, destination, sender,
/// freshness or replay checks.
///
/// With `key`, a packet without a valid tag is refused; without one, a tagged packet is refused
/// ([`DecodeError::UnexpectedTag`]): a receiver that cannot check a tag should not pretend the
/// packet is authentic.
pub fn decode_packet(bytes: &[u8], key: Option<&Key>) -> Result<(Header, Message), DecodeError> {
    let header = check_header_and_tag(bytes, key)?;
    let packet = Packet::new_unchecked(bytes);
    let message = Message::parse_body(header.kind, packet.body(), header.timestamp)?;
    Ok((header, message))
}

fn check_header_and_tag(bytes: &[u8], key: Option<&Key>) -> Result<Header, DecodeError> {
    let packet = Packet::new_checked(bytes)?;
    let header = Header::parse(&packet)?;
    match (key, packet.tag()) {
        (Some(_), None) => Err(DecodeError::MissingTag),
        (None, Some(_)) => Err(DecodeError::UnexpectedTag),
        (Some(key), Some(tag)) if !verify_tag(key, packet.authenticated_bytes(), &tag) => {
            Err(DecodeError::BadTag)
        }
        _ => Ok(header),
    }
}

/// How a node speaks the protocol.
#[derive(Debug, Clone)]
pub struct CodecConfig {
    /// This node's id, written as the sender of every packet.
    pub node: u16,
    /// The run this node takes part in; written into every packet.
    pub run_id: u32,
    /// Accept packets of any run id (a clocksync server that serves several runs, a packet
    /// inspector). Default: false, only `run_id` is accepted.
    pub accept_any_run: bool,
    /// The pre-shared key: with it every packet sent is tagged and every packet received must
    /// carry a valid tag.
    pub key: Option<Key>,
    /// Largest `|now - header timestamp|` accepted, for all kinds but clock messages (whose
    /// senders do not know reference time yet). `None` disables the check. Default
    /// [`CodecConfig::DEFAULT_FRESHNESS`].
    pub freshness: Option<TimeDelta>,
    /// First sequence number to send. Default 0.
    pub initial_seq: SeqNum,
    /// Where each kind goes, and whom each kind is taken from. Default: no routes.
    pub routes: Routes,
}

/// A node's routes: where each kind it sends goes, and from whom it takes each kind.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Routes {
    /// Where each kind this node sends goes ([`Codec::encode`]). Empty: nowhere.
    pub sends: Vec<Route>,
    /// From whom this node takes each kind. Empty: from any sender; otherwise a packet whose
    /// (kind, sender) is not listed is refused.
    pub accepts: Vec<Route>,
}

impl Routes {
    /// Sending `kind` to node `to` (a later route for the same kind replaces it).
    #[must_use]
    pub fn sending(mut self, kind: MessageKind, to: u16) -> Routes {
        self.sends.retain(|route| route.kind != kind);
        self.sends.push(Route { kind, peer: to });
        self
    }

    /// Taking `kind` from node `from` (besides any other senders of it already configured).
    #[must_use]
    pub fn accepting(mut self, kind: MessageKind, from: u16) -> Routes {
        let route = Route { kind, peer: from };
        if !self.accepts.contains(&route) {
            self.accepts.push(route);
        }
        self
    }

    /// The destination configured for `kind`.
    pub fn destination_of(&self, kind: MessageKind) -> Option<u16> {
        self.sends
            .iter()
            .find(|route| route.kind == kind)
            .map(|route| route.peer)
    }

    /// Whether `kind` is taken from `sender`.
    pub fn accepts_from(&self, kind: MessageKind, sender: u16) -> bool {
        self.accepts.is_empty()
            || self
                .accepts
                .iter()
                .any(|route| route.kind == kind && route.peer == sender)
    }
}

/// One kind of message between this node and one peer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Route {
    /// The message kind.
    pub kind: MessageKind,
    /// The peer: the destination of a sent kind, the sender of an accepted one.
    pub peer: u16,
}

impl CodecConfig {
    /// One second: far above any delay the loop tolerates (the thesis's loop is unstable past
    /// about 90 ms of round trip), far below the time an attacker needs to matter.
    pub const DEFAULT_FRESHNESS: TimeDelta = TimeDelta::from_millis(1_000);

    /// Node `node` in run `run_id`, without a key, default freshness bound.
    pub fn new(node: u16, run_id: u32) -> CodecConfig {
        CodecConfig {
            node,
            run_id,
            accept_any_run: false,
            key: None,
            freshness: Some(Self::DEFAULT_FRESHNESS),
            initial_seq: SeqNum(0),
            routes: Routes::default(),
        }
    }

    /// Sending `kind` to node `to` (a later route for the same kind replaces it).
    #[must_use]
    pub fn sending(mut self, kind: MessageKind, to: u16) -> CodecConfig {
        self.routes = self.routes.sending(kind, to);
        self
    }

    /// Taking `kind` from node `from` (besides any other senders of it already configured).
    #[must_use]
    pub fn accepting(mut self, kind: MessageKind, from: u16) -> CodecConfig {
        self.routes = self.routes.accepting(kind, from);
        self
    }

    /// With these routes (replacing any configured).
    #[must_use]
    pub fn with_routes(mut self, routes: Routes) -> CodecConfig {
        self.routes = routes;
        self
    }

    /// With a pre-shared key.
    #[must_use]
    pub fn with_key(mut self, key: Key) -> CodecConfig {
        self.key = Some(key);
        self
    }

    /// With another freshness bound (`None`: no check).
    #[must_use]
    pub fn with_freshness(mut self, bound: Option<TimeDelta>) -> CodecConfig {
        self.freshness = bound;
        self
    }

    /// Accepting packets of every run id.
    #[must_use]
    pub fn accepting_any_run(mut self) -> CodecConfig {
        self.accept_any_run = true;
        self
    }

    /// Starting the sequence numbers at `seq`.
    #[must_use]
    pub fn with_initial_seq(mut self, seq: SeqNum) -> CodecConfig {
        self.initial_seq = seq;
        self
    }
}

/// A received, accepted packet.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    /// Its header.
    pub header: Header,
    /// Its message.
    pub message: Message,
}

/// A node's protocol endpoint: stamps, numbers and tags what it sends; authenticates, checks
/// freshness and replay of what it receives, and counts what it drops.
///
/// Sans-IO: it never reads a clock (`now` is an argument) and never touches a socket.
///
/// ```
/// use ncs_protocol::{Codec, CodecConfig, Message, SensorSample, Key};
/// use ncs_protocol::time::{RefTime, TimeDelta};
///
/// let key = Key::from_bytes([42; 32]);
/// use ncs_protocol::wire::MessageKind;
/// let mut sensor = Codec::new(
///     CodecConfig::new(1, 7).with_key(key.clone()).sending(MessageKind::SensorSample, 2),
/// );
/// let mut controller = Codec::new(
///     CodecConfig::new(2, 7).with_key(key).accepting(MessageKind::SensorSample, 1),
/// );
///
/// let now = RefTime::from_nanos(1_000_000_000);
/// let sample = SensorSample { k: 100, sampled_at: now, outputs: vec![0.5, -0.25], actuator: None };
/// let mut buf = [0u8; ncs_protocol::wire::MAX_PACKET_LEN];
/// let bytes = sensor.encode(&sample.clone().into(), now, &mut buf).unwrap();
/// assert!(bytes.len() <= 64);
///
/// let received = controller.decode(bytes, now + TimeDelta::from_micros(300)).unwrap();
/// assert_eq!(received.header.sender, 1);
/// assert_eq!(received.message, Message::SensorSample(sample));
/// // The same bytes again are a replay.
/// assert!(controller.decode(bytes, now).is_err());
/// assert_eq!(controller.counters().replayed, 1);
/// ```
#[derive(Debug, Clone)]
pub struct Codec {
    config: CodecConfig,
    next_seq: SeqNum,
    replay: ReplayGuard,
    counters: DropCounters,
}

impl Codec {
    /// An endpoint with this configuration.
    pub fn new(config: CodecConfig) -> Codec {
        Codec {
            next_seq: config.initial_seq,
            config,
            replay: ReplayGuard::new(),
            counters: DropCounters::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &CodecConfig {
        &self.config
    }

    /// The sequence number the next packet will carry.
    pub fn next_seq(&self) -> SeqNum {
        self.next_seq
    }

    /// Accepted and dropped packets so far, by cause.
    pub fn counters(&self) -> &DropCounters {
        &self.counters
    }

    /// The replay windows.
    pub fn replay_guard(&self) -> &ReplayGuard {
        &self.replay
    }

    /// Encode `message` sent at `now` to the destination configured for its kind
    /// ([`CodecConfig::sending`]) into `buf` (give it [`MAX_PACKET_LEN`] bytes) and return the
    /// packet. The sequence number advances only when encoding succeeds.
    pub fn encode<'b>(
        &mut self,
        message: &Message,
        now: RefTime,
        buf: &'b mut [u8],
    ) -> Result<&'b [u8], EncodeError> {
        let kind = message.kind();
        let destination = self
            .config
            .routes
            .destination_of(kind)
            .ok_or(EncodeError::NoDestination { kind })?;
        self.encode_to(message, destination, now, buf)
    }

    /// [`Codec::encode`] of a telemetry window (either kind): a window too large for one
    /// datagram (many outputs) loses its earliest points until it fits, its last tick always
    /// staying, then its attributes and parameters ([`Message::shrink_window`]). Returns the
    /// packet's length in `buf`; the error when nothing more can go, or for any other
    /// failure.
    pub fn encode_window(
        &mut self,
        message: &mut Message,
        now: RefTime,
        buf: &mut [u8],
    ) -> Result<usize, EncodeError> {
        loop {
            match self.encode(message, now, buf) {
                Ok(packet) => return Ok(packet.len()),
                Err(EncodeError::Oversize { .. }) if message.shrink_window() => {}
                Err(error) => return Err(error),
            }
        }
    }

    /// [`Codec::encode`] to an explicit destination (a supervisor's run control to each node, a
    /// clock server's reply to the client that asked).
    pub fn encode_to<'b>(
        &mut self,
        message: &Message,
        destination: u16,
        now: RefTime,
        buf: &'b mut [u8],
    ) -> Result<&'b [u8], EncodeError> {
        let envelope = Envelope {
            sender: self.config.node,
            destination,
            run_id: self.config.run_id,
            seq: self.next_seq,
            timestamp: now,
        };
        let len = encode_packet(&envelope, message, self.config.key.as_ref(), buf)?;
        self.next_seq = self.next_seq.next();
        Ok(&buf[..len])
    }

    /// Decode a datagram received at `now`, or say why it is dropped (and count it).
    pub fn decode(&mut self, bytes: &[u8], now: RefTime) -> Result<Received, DecodeError> {
        match self.accept(bytes, now) {
            Ok(received) => {
                self.counters.record_accepted();
                Ok(received)
            }
            Err(error) => {
                self.counters.record(&error);
                Err(error)
            }
        }
    }

    fn accept(&mut self, bytes: &[u8], now: RefTime) -> Result<Received, DecodeError> {
        let header = check_header_and_tag(bytes, self.config.key.as_ref())?;
        if !self.config.accept_any_run && header.run_id != self.config.run_id {
            return Err(DecodeError::WrongRun {
                expected: self.config.run_id,
                found: header.run_id,
            });
        }
        if header.destination != self.config.node {
            return Err(DecodeError::Misdirected {
                expected: self.config.node,
                found: header.destination,
            });
        }
        if !self.config.routes.accepts_from(header.kind, header.sender) {
            return Err(DecodeError::UnexpectedSender {
                kind: header.kind,
                sender: header.sender,
            });
        }
        if let Some(bound) = self.config.freshness
            && !header.kind.is_clock()
        {
            let age = now - header.timestamp;
            if age.abs() > bound {
                return Err(DecodeError::Stale { age, bound });
            }
        }
        self.replay.check(&header)?;
        let packet = Packet::new_unchecked(bytes);
        let message = Message::parse_body(header.kind, packet.body(), header.timestamp)?;
        self.replay.accept(&header);
        Ok(Received { header, message })
    }
}

/// Size of a buffer that holds any packet.
pub const BUFFER_LEN: usize = MAX_PACKET_LEN;
