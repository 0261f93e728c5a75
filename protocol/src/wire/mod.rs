//! The envelope: a fixed 25-byte header, a postcard body, an optional 16-byte tag.
//!
//! ```text
//!  0      2   3    4     5        7        9          13         17                 25      len-16  len
//!  +------+---+----+-----+--------+--------+----------+----------+------------------+--------+------+
//!  | "NC" |ver|kind|flags| sender |  dest  |  run id  |   seq    | send time (ns)   |  body  | tag  |
//!  +------+---+----+-----+--------+--------+----------+----------+------------------+--------+------+
//!                          u16 LE   u16 LE   u32 LE     u32 LE     i64 LE            postcard  opt.
//! ```
//!
//! The destination is in the header, and so under the tag, because replay windows are kept per
//! receiver: without it, a packet captured on its way to one node could be replayed, still
//! authentic, to another that never saw it.
//!
//! Parsing follows smoltcp's `wire` modules: [`Packet`] is a zero-copy view over a byte buffer
//! whose field byte ranges live in one `mod field`, [`Packet::new_checked`] checks the lengths
//! once so that the accessors can index without further checks, and [`Header`] is the
//! high-level representation with `parse`/`emit`.
//!
//! # No-panic contract
//!
//! Nothing in this module or in [`crate::messages`] panics on any input, and no decode allocates
//! more than the bounds in [`crate::messages::limits`] allow (a few hundred bytes): every length
//! is checked against its bound before the vector is created. Malformed input gives a
//! [`crate::DecodeError`]. The property tests and the cargo-fuzz targets in `fuzz/` hold the
//! code to this.
//!
//! The byte-level specification, precise enough for a C implementation, is `docs/protocol.md`.

mod packet;

pub(crate) mod body;
pub use crate::kind::MessageKind;
pub(crate) use body::{BodyReader, emit_body};
pub use packet::{Header, Packet, field};

/// The first two bytes of every packet: ASCII "NC".
pub const MAGIC: [u8; 2] = *b"NC";
/// The protocol version this build speaks (and the only one it accepts).
pub const VERSION: u8 = 3;
/// Length of the fixed header.
pub const HEADER_LEN: usize = field::BODY_START;
/// Length of the authentication tag, when present.
pub const TAG_LEN: usize = 16;
/// The largest datagram we send or accept: a 1500-byte Ethernet MTU minus the IPv4 (20) and
/// UDP (8) headers, so that no packet is ever fragmented.
pub const MAX_PACKET_LEN: usize = 1472;

/// Flag bit 0: the last [`TAG_LEN`] bytes of the packet are an authentication tag.
pub const FLAG_TAG: u8 = 0x01;
/// Flag bits this version defines; any other bit set is an error
/// ([`crate::DecodeError::ReservedFlags`]).
pub const FLAGS_KNOWN: u8 = FLAG_TAG;
