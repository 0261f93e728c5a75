//! The fixed header as a zero-copy view ([`Packet`]) and as a value ([`Header`]).

use serde::Serialize;

use super::{
    FLAG_TAG, FLAGS_KNOWN, HEADER_LEN, MAGIC, MAX_PACKET_LEN, MessageKind, TAG_LEN, VERSION,
};
use crate::error::DecodeError;
use crate::seq::SeqNum;
use crate::time::RefTime;

/// Byte ranges of the header fields. All multi-byte integers are little-endian.
pub mod field {
    /// A byte range inside the packet.
    pub type Field = core::ops::Range<usize>;

    /// Magic, ASCII "NC".
    pub const MAGIC: Field = 0..2;
    /// Protocol version.
    pub const VERSION: usize = 2;
    /// Message kind.
    pub const KIND: usize = 3;
    /// Flags (bit 0: tag present).
    pub const FLAGS: usize = 4;
    /// Sender node id, u16.
    pub const SENDER: Field = 5..7;
    /// Destination node id, u16.
    pub const DESTINATION: Field = 7..9;
    /// Run id, u32.
    pub const RUN_ID: Field = 9..13;
    /// Sequence number, u32.
    pub const SEQ: Field = 13..17;
    /// Send timestamp, reference time in ns, i64.
    pub const TIMESTAMP: Field = 17..25;
    /// First byte of the body.
    pub const BODY_START: usize = 25;
}

/// A read-only or read-write view of a packet in a byte buffer.
///
/// Accessors do not check lengths: build the view with [`Packet::new_checked`] (or call
/// [`Packet::check_len`]) before reading from untrusted bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Packet<T: AsRef<[u8]>> {
    buffer: T,
}

impl<T: AsRef<[u8]>> Packet<T> {
    /// Wrap a buffer without checking it.
    pub const fn new_unchecked(buffer: T) -> Packet<T> {
        Packet { buffer }
    }

    /// Wrap a buffer and check that every accessor can index it ([`Packet::check_len`]).
    pub fn new_checked(buffer: T) -> Result<Packet<T>, DecodeError> {
        let packet = Self::new_unchecked(buffer);
        packet.check_len()?;
        Ok(packet)
    }

    /// Check the length: at most [`MAX_PACKET_LEN`], at least the header, and at least the
    /// header plus the tag when the flags announce one.
    pub fn check_len(&self) -> Result<(), DecodeError> {
        let len = self.buffer.as_ref().len();
        if len > MAX_PACKET_LEN {
            return Err(DecodeError::Oversize {
                len,
                max: MAX_PACKET_LEN,
            });
        }
        if len < HEADER_LEN {
            return Err(DecodeError::Truncated { part: "header" });
        }
        if self.has_tag() && len < HEADER_LEN + TAG_LEN {
            return Err(DecodeError::Truncated { part: "tag" });
        }
        Ok(())
    }

    /// Give back the buffer.
    pub fn into_inner(self) -> T {
        self.buffer
    }

    fn bytes<const N: usize>(&self, range: field::Field) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.buffer.as_ref()[range]);
        out
    }

    /// The magic bytes.
    pub fn magic(&self) -> [u8; 2] {
        self.bytes(field::MAGIC)
    }
    /// The version byte.
    pub fn version(&self) -> u8 {
        self.buffer.as_ref()[field::VERSION]
    }
    /// The raw kind byte.
    pub fn kind_raw(&self) -> u8 {
        self.buffer.as_ref()[field::KIND]
    }
    /// The flags byte.
    pub fn flags(&self) -> u8 {
        self.buffer.as_ref()[field::FLAGS]
    }
    /// Whether the flags announce a tag. (Safe on any buffer: false when there is no flags byte.)
    pub fn has_tag(&self) -> bool {
        self.buffer
            .as_ref()
            .get(field::FLAGS)
            .is_some_and(|f| f & FLAG_TAG != 0)
    }
    /// The sender node id.
    pub fn sender(&self) -> u16 {
        u16::from_le_bytes(self.bytes(field::SENDER))
    }
    /// The destination node id.
    pub fn destination(&self) -> u16 {
        u16::from_le_bytes(self.bytes(field::DESTINATION))
    }
    /// The run id.
    pub fn run_id(&self) -> u32 {
        u32::from_le_bytes(self.bytes(field::RUN_ID))
    }
    /// The sequence number.
    pub fn seq(&self) -> SeqNum {
        SeqNum(u32::from_le_bytes(self.bytes(field::SEQ)))
    }
    /// The send timestamp.
    pub fn timestamp(&self) -> RefTime {
        RefTime::from_nanos(i64::from_le_bytes(self.bytes(field::TIMESTAMP)))
    }
    /// Index one past the body's last byte (where the tag starts, if any).
    pub fn body_end(&self) -> usize {
        let len = self.buffer.as_ref().len();
        if self.has_tag() { len - TAG_LEN } else { len }
    }
    /// The body bytes.
    pub fn body(&self) -> &[u8] {
        &self.buffer.as_ref()[field::BODY_START..self.body_end()]
    }
    /// The bytes the tag authenticates: header and body, everything before the tag.
    pub fn authenticated_bytes(&self) -> &[u8] {
        &self.buffer.as_ref()[..self.body_end()]
    }
    /// The tag, when the flags announce one.
    pub fn tag(&self) -> Option<[u8; TAG_LEN]> {
        if self.has_tag() {
            let end = self.buffer.as_ref().len();
            Some(self.bytes(end - TAG_LEN..end))
        } else {
            None
        }
    }
}

impl<T: AsRef<[u8]> + AsMut<[u8]>> Packet<T> {
    fn put(&mut self, range: field::Field, bytes: &[u8]) {
        self.buffer.as_mut()[range].copy_from_slice(bytes);
    }
    /// Write the magic.
    pub fn set_magic(&mut self, magic: [u8; 2]) {
        self.put(field::MAGIC, &magic);
    }
    /// Write the version byte.
    pub fn set_version(&mut self, version: u8) {
        self.buffer.as_mut()[field::VERSION] = version;
    }
    /// Write the kind byte.
    pub fn set_kind_raw(&mut self, kind: u8) {
        self.buffer.as_mut()[field::KIND] = kind;
    }
    /// Write the flags byte.
    pub fn set_flags(&mut self, flags: u8) {
        self.buffer.as_mut()[field::FLAGS] = flags;
    }
    /// Write the sender node id.
    pub fn set_sender(&mut self, sender: u16) {
        self.put(field::SENDER, &sender.to_le_bytes());
    }
    /// Write the destination node id.
    pub fn set_destination(&mut self, destination: u16) {
        self.put(field::DESTINATION, &destination.to_le_bytes());
    }
    /// Write the run id.
    pub fn set_run_id(&mut self, run_id: u32) {
        self.put(field::RUN_ID, &run_id.to_le_bytes());
    }
    /// Write the sequence number.
    pub fn set_seq(&mut self, seq: SeqNum) {
        self.put(field::SEQ, &seq.0.to_le_bytes());
    }
    /// Write the send timestamp.
    pub fn set_timestamp(&mut self, t: RefTime) {
        self.put(field::TIMESTAMP, &t.as_nanos().to_le_bytes());
    }
}

/// The header as a value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Header {
    /// What the body is.
    pub kind: MessageKind,
    /// Whether a tag follows the body.
    pub tagged: bool,
    /// Sender node id.
    pub sender: u16,
    /// Destination node id: receivers refuse packets addressed to another node, and the tag
    /// covers it, so an authenticated packet cannot be replayed to a node it was not sent to.
    pub destination: u16,
    /// Run id: packets of another run are refused by receivers configured for one.
    pub run_id: u32,
    /// Per-sender sequence number.
    pub seq: SeqNum,
    /// Reference time at which the sender encoded the packet (for clock messages, the
    /// sender's best estimate of it).
    pub timestamp: RefTime,
}

impl Header {
    /// Read and validate the header of a checked packet: magic, version, reserved flags, kind.
    pub fn parse<T: AsRef<[u8]>>(packet: &Packet<T>) -> Result<Header, DecodeError> {
        packet.check_len()?;
        if packet.magic() != MAGIC {
            return Err(DecodeError::BadMagic {
                found: packet.magic(),
            });
        }
        if packet.version() != VERSION {
            return Err(DecodeError::UnsupportedVersion {
                found: packet.version(),
            });
        }
        if packet.flags() & !FLAGS_KNOWN != 0 {
            return Err(DecodeError::ReservedFlags {
                flags: packet.flags(),
            });
        }
        let kind = MessageKind::try_from(packet.kind_raw())?;
        Ok(Header {
            kind,
            tagged: packet.has_tag(),
            sender: packet.sender(),
            destination: packet.destination(),
            run_id: packet.run_id(),
            seq: packet.seq(),
            timestamp: packet.timestamp(),
        })
    }

    /// Write this header into the first [`HEADER_LEN`] bytes of a packet buffer.
    ///
    /// The caller guarantees the buffer holds at least [`HEADER_LEN`] bytes.
    pub fn emit<T: AsRef<[u8]> + AsMut<[u8]>>(&self, packet: &mut Packet<T>) {
        packet.set_magic(MAGIC);
        packet.set_version(VERSION);
        packet.set_kind_raw(self.kind.as_u8());
        packet.set_flags(if self.tagged { FLAG_TAG } else { 0 });
        packet.set_sender(self.sender);
        packet.set_destination(self.destination);
        packet.set_run_id(self.run_id);
        packet.set_seq(self.seq);
        packet.set_timestamp(self.timestamp);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A header-only packet: kind ClockRequest, no tag, sender 0x0102, destination 0x0304,
    /// run 0x0a0b0c0d, seq 0x11223344, timestamp 0x0102030405060708 ns.
    static HEADER_BYTES: [u8; 25] = [
        0x4e, 0x43, 0x03, 0x10, 0x00, 0x02, 0x01, 0x04, 0x03, 0x0d, 0x0c, 0x0b, 0x0a, 0x44, 0x33,
        0x22, 0x11, 0x08, 0x07, 0x06, 0x05, 0x04, 0x03, 0x02, 0x01,
    ];

    fn header() -> Header {
        Header {
            kind: MessageKind::ClockRequest,
            tagged: false,
            sender: 0x0102,
            destination: 0x0304,
            run_id: 0x0a0b_0c0d,
            seq: SeqNum(0x1122_3344),
            timestamp: RefTime::from_nanos(0x0102_0304_0506_0708),
        }
    }

    #[test]
    fn parses_fixture_and_emits_it_back() {
        let p = Packet::new_checked(&HEADER_BYTES[..]).unwrap();
        assert_eq!(Header::parse(&p).unwrap(), header());
        assert!(p.body().is_empty());
        assert_eq!(p.tag(), None);
        let mut buf = [0u8; 25];
        header().emit(&mut Packet::new_unchecked(&mut buf[..]));
        assert_eq!(buf, HEADER_BYTES);
    }

    #[test]
    fn length_checks() {
        assert_eq!(
            Packet::new_checked(&HEADER_BYTES[..24]).unwrap_err(),
            DecodeError::Truncated { part: "header" }
        );
        assert_eq!(
            Packet::new_checked(&[][..]).unwrap_err(),
            DecodeError::Truncated { part: "header" }
        );
        let mut tagged = HEADER_BYTES.to_vec();
        tagged[field::FLAGS] = FLAG_TAG;
        tagged.extend_from_slice(&[0; TAG_LEN - 1]);
        assert_eq!(
            Packet::new_checked(&tagged[..]).unwrap_err(),
            DecodeError::Truncated { part: "tag" }
        );
        tagged.push(0);
        let p = Packet::new_checked(&tagged[..]).unwrap();
        assert_eq!(p.tag(), Some([0; TAG_LEN]));
        assert_eq!(p.authenticated_bytes().len(), HEADER_LEN);
        let big = vec![0u8; MAX_PACKET_LEN + 1];
        assert_eq!(
            Packet::new_checked(&big[..]).unwrap_err(),
            DecodeError::Oversize {
                len: MAX_PACKET_LEN + 1,
                max: MAX_PACKET_LEN
            }
        );
    }

    #[test]
    fn header_validation_errors() {
        let mut b = HEADER_BYTES;
        b[0] = b'X';
        assert_eq!(
            Header::parse(&Packet::new_unchecked(&b[..])),
            Err(DecodeError::BadMagic { found: *b"XC" })
        );
        let mut b = HEADER_BYTES;
        b[field::VERSION] = 2;
        assert_eq!(
            Header::parse(&Packet::new_unchecked(&b[..])),
            Err(DecodeError::UnsupportedVersion { found: 2 })
        );
        let mut b = HEADER_BYTES;
        b[field::FLAGS] = 0x80;
        assert_eq!(
            Header::parse(&Packet::new_unchecked(&b[..])),
            Err(DecodeError::ReservedFlags { flags: 0x80 })
        );
        let mut b = HEADER_BYTES;
        b[field::KIND] = 0x7f;
        assert_eq!(
            Header::parse(&Packet::new_unchecked(&b[..])),
            Err(DecodeError::UnknownKind { found: 0x7f })
        );
    }
}
