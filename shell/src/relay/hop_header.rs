//! The relay header that travels with a juggled packet between hop A and hop B.
//!
//! Only the two relay hops ever see it: the entry hop adds it to the end node's datagram when
//! it bounces the packet to its peer, and whichever hop delivers strips it, so the end nodes
//! receive their datagram byte for byte.
//!
//! Layout (big endian, 10 bytes + the end-node address):
//!
//! ```text
//! 0      2        3       4                 6          8           9
//! +------+--------+-------+-----------------+----------+-----------+------------------+
//! | 'NJ' | version| flags | bounces left u16| flow u16 | addr kind | IPv4 4 / IPv6 16 |
//! +------+--------+-------+-----------------+----------+-----------+------------------+
//!                                                        then port u16, then the payload
//! ```
//!
//! - `flags` bit 0: the packet travels in the reverse direction (replies, forward side to the
//!   last sender); the other bits must be zero.
//! - `bounces left`: UDP sends between the hops still to come after this one; the hop that
//!   receives a packet with 0 delivers it.
//! - the end-node address: in the forward direction the original sender (so the delivering hop
//!   learns where replies go), in the reverse direction the end node to deliver to.
//!
//! Parsing never panics: every malformed input is a [`HopHeaderError`] (the module's no-panic
//! contract, as in smoltcp's `wire`).

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};

/// The two magic bytes.
pub const MAGIC: [u8; 2] = *b"NJ";
/// The header version this relay speaks.
pub const VERSION: u8 = 1;
/// The longest header (IPv6 end address).
pub const MAX_LEN: usize = 9 + 16 + 2;

const FLAG_REVERSE: u8 = 1;
const KIND_V4: u8 = 4;
const KIND_V6: u8 = 6;

/// Which way a packet travels through a flow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Direction {
    /// From the listen side (senders) to the forward address.
    Forward,
    /// From the forward address back to the last sender.
    Reverse,
}

impl Direction {
    /// 0 for forward, 1 for reverse (index into per-direction arrays).
    pub fn index(self) -> usize {
        match self {
            Direction::Forward => 0,
            Direction::Reverse => 1,
        }
    }

    /// The name used in stats and control URLs.
    pub fn as_str(self) -> &'static str {
        match self {
            Direction::Forward => "forward",
            Direction::Reverse => "reverse",
        }
    }
}

/// A parsed hop header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HopHeader {
    /// Direction of travel.
    pub direction: Direction,
    /// Bounces still to come after this one.
    pub bounces_left: u16,
    /// The flow, as numbered in both hops' configuration.
    pub flow: u16,
    /// Forward: the original sender; reverse: the destination end node.
    pub end: SocketAddr,
}

/// Why a datagram on the juggling socket is not a hop packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum HopHeaderError {
    /// Shorter than the header it announces.
    #[error("datagram too short for a hop header")]
    Truncated,
    /// The first two bytes are not `NJ`.
    #[error("no hop-header magic")]
    BadMagic,
    /// A version this relay does not speak.
    #[error("hop-header version {0} not supported (this relay speaks {VERSION})")]
    BadVersion(u8),
    /// Unknown flag bits.
    #[error("unknown hop-header flags {0:#04x}")]
    BadFlags(u8),
    /// Address kind neither 4 nor 6.
    #[error("unknown end-address kind {0}")]
    BadAddressKind(u8),
}

impl HopHeader {
    /// Bytes this header takes on the wire.
    pub fn len(&self) -> usize {
        match self.end {
            SocketAddr::V4(_) => 9 + 4 + 2,
            SocketAddr::V6(_) => 9 + 16 + 2,
        }
    }

    /// Always false (a header is never empty); here for clippy's `len_without_is_empty`.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Appends the header, then `payload`, to `out` (cleared first).
    pub fn emit(&self, payload: &[u8], out: &mut Vec<u8>) {
        out.clear();
        out.extend_from_slice(&MAGIC);
        out.push(VERSION);
        out.push(match self.direction {
            Direction::Forward => 0,
            Direction::Reverse => FLAG_REVERSE,
        });
        out.extend_from_slice(&self.bounces_left.to_be_bytes());
        out.extend_from_slice(&self.flow.to_be_bytes());
        match self.end.ip() {
            IpAddr::V4(ip) => {
                out.push(KIND_V4);
                out.extend_from_slice(&ip.octets());
            }
            IpAddr::V6(ip) => {
                out.push(KIND_V6);
                out.extend_from_slice(&ip.octets());
            }
        }
        out.extend_from_slice(&self.end.port().to_be_bytes());
        out.extend_from_slice(payload);
    }

    /// Parses the header at the start of `datagram`; returns it and the payload after it.
    pub fn parse(datagram: &[u8]) -> Result<(HopHeader, &[u8]), HopHeaderError> {
        let fixed = datagram.get(..9).ok_or(HopHeaderError::Truncated)?;
        if fixed[..2] != MAGIC {
            return Err(HopHeaderError::BadMagic);
        }
        if fixed[2] != VERSION {
            return Err(HopHeaderError::BadVersion(fixed[2]));
        }
        let direction = match fixed[3] {
            0 => Direction::Forward,
            FLAG_REVERSE => Direction::Reverse,
            other => return Err(HopHeaderError::BadFlags(other)),
        };
        let bounces_left = u16::from_be_bytes([fixed[4], fixed[5]]);
        let flow = u16::from_be_bytes([fixed[6], fixed[7]]);
        let (ip, rest): (IpAddr, &[u8]) = match fixed[8] {
            KIND_V4 => {
                let b = datagram.get(9..13).ok_or(HopHeaderError::Truncated)?;
                (
                    IpAddr::V4(Ipv4Addr::new(b[0], b[1], b[2], b[3])),
                    &datagram[13..],
                )
            }
            KIND_V6 => {
                let b: [u8; 16] = datagram
                    .get(9..25)
                    .and_then(|b| b.try_into().ok())
                    .ok_or(HopHeaderError::Truncated)?;
                (IpAddr::V6(Ipv6Addr::from(b)), &datagram[25..])
            }
            other => return Err(HopHeaderError::BadAddressKind(other)),
        };
        let port = rest.get(..2).ok_or(HopHeaderError::Truncated)?;
        let port = u16::from_be_bytes([port[0], port[1]]);
        Ok((
            HopHeader {
                direction,
                bounces_left,
                flow,
                end: SocketAddr::new(ip, port),
            },
            &rest[2..],
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    static V4_FORWARD: [u8; 18] = [
        b'N', b'J', 1, 0, 0, 3, 0, 7, 4, 127, 0, 0, 1, 0x23, 0x28, 0xaa, 0xbb, 0xcc,
    ];

    #[test]
    fn parses_fixture_and_round_trips() {
        let (h, payload) = HopHeader::parse(&V4_FORWARD).unwrap();
        assert_eq!(h.direction, Direction::Forward);
        assert_eq!(h.bounces_left, 3);
        assert_eq!(h.flow, 7);
        assert_eq!(h.end, "127.0.0.1:9000".parse().unwrap());
        assert_eq!(payload, [0xaa, 0xbb, 0xcc]);
        let mut out = Vec::new();
        h.emit(payload, &mut out);
        assert_eq!(out, V4_FORWARD);
        assert_eq!(h.len(), 15);
    }

    #[test]
    fn v6_reverse_round_trips() {
        let h = HopHeader {
            direction: Direction::Reverse,
            bounces_left: 65535,
            flow: 1,
            end: "[::1]:5".parse().unwrap(),
        };
        let mut out = Vec::new();
        h.emit(b"x", &mut out);
        assert_eq!(out.len(), h.len() + 1);
        assert_eq!(HopHeader::parse(&out).unwrap(), (h, &b"x"[..]));
    }

    #[test]
    fn every_truncation_and_corruption_is_an_error() {
        for n in 0..15 {
            assert_eq!(
                HopHeader::parse(&V4_FORWARD[..n]),
                Err(HopHeaderError::Truncated),
                "{n}"
            );
        }
        let mut bad = V4_FORWARD;
        bad[0] = b'X';
        assert_eq!(HopHeader::parse(&bad), Err(HopHeaderError::BadMagic));
        let mut bad = V4_FORWARD;
        bad[2] = 9;
        assert_eq!(HopHeader::parse(&bad), Err(HopHeaderError::BadVersion(9)));
        let mut bad = V4_FORWARD;
        bad[3] = 2;
        assert_eq!(HopHeader::parse(&bad), Err(HopHeaderError::BadFlags(2)));
        let mut bad = V4_FORWARD;
        bad[8] = 5;
        assert_eq!(
            HopHeader::parse(&bad),
            Err(HopHeaderError::BadAddressKind(5))
        );
    }
}
