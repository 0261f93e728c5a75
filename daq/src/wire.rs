//! The virtual DAQ protocol: one request, one reply, over UDP on the plant's host.
//!
//! Why UDP and not a pipe or shared memory: the plant-sim daemon, the sensor and the actuator
//! are separate processes that may start in any order and die independently (a fault test
//! kills one); a datagram socket has no connection to break, and a lost or late reply is just a
//! timeout. Why request/reply rather than a stream of samples: the node decides *when* it
//! samples (its tick on the reference time base), exactly like a program polling an A/D board.
//!
//! ## Layout (version 1)
//!
//! Every datagram is two header bytes and a [postcard] body:
//!
//! | bytes | field | value |
//! |---|---|---|
//! | 0 | magic | `0xDA` |
//! | 1 | version | `1` |
//! | 2.. | body | postcard of [`Request`] (client to server) or [`Reply`] (server to client) |
//!
//! Postcard writes an enum as its variant index (varint, declaration order from 0) followed by
//! the fields in order; integers are varints (`i64` zigzag), `bool` one byte, `f64` 8 bytes
//! little-endian, a list its length (varint) then its items. So a read request is 3 to 7 bytes
//! and the reply to it for two channels about 30.
//!
//! | request | index | fields |
//! |---|---|---|
//! | `Describe` | 0 | `id: u32` |
//! | `ReadOutputs` | 1 | `id: u32` |
//! | `WriteInputs` | 2 | `id: u32, ack: bool, inputs: [f64]` |
//!
//! | reply | index | fields |
//! |---|---|---|
//! | `Description` | 0 | `id: u32, outputs: u16, inputs: u16` |
//! | `Outputs` | 1 | `id: u32, plant_time_ns: i64, values: [f64]` |
//! | `Written` | 2 | `id: u32` (only when `ack` was set) |
//! | `Refused` | 3 | `id: u32, reason:` [`Refusal`] |
//!
//! A reply carries the id of its request, so that a client that retried can tell a late reply
//! to an old request from the one it waits for. `plant_time_ns` is the reference time (ns)
//! at which the plant was evaluated. Output values may be NaN (a failed channel is the signal
//! path's business); inputs must be finite. Lists hold at most [`MAX_CHANNELS`] values.
//!
//! ## No-panic contract
//!
//! Decoding never panics and allocates at most [`MAX_CHANNELS`] values, whatever the bytes:
//! the list length is checked before the list is allocated, and trailing bytes are an error.
//! A new version number is a new layout; a receiver refuses versions it does not know.

use serde::{Deserialize, Serialize};

/// First byte of every virtual DAQ datagram.
pub const MAGIC: u8 = 0xDA;
/// The protocol version this crate speaks.
pub const VERSION: u8 = 1;
/// Most channels in one list.
pub const MAX_CHANNELS: usize = 64;
/// Largest datagram of version 1 (header, the longest reply, margin): a buffer of this size
/// holds any valid packet.
pub const MAX_PACKET_LEN: usize = 2 + 1 + 5 + 10 + 1 + MAX_CHANNELS * 8 + 16;

/// A request from a node to the plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Request {
    /// Ask for the channel counts (sent once at start-up).
    Describe {
        /// Request id, echoed in the reply.
        id: u32,
    },
    /// Sample every output channel now.
    ReadOutputs {
        /// Request id, echoed in the reply.
        id: u32,
    },
    /// Apply these inputs from now on.
    WriteInputs {
        /// Request id, echoed in the reply.
        id: u32,
        /// Whether to reply with [`Reply::Written`].
        ack: bool,
        /// One finite value per input channel.
        #[serde(with = "channels")]
        inputs: Vec<f64>,
    },
}

/// A reply from the plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Reply {
    /// The channel counts.
    Description {
        /// Id of the request.
        id: u32,
        /// Output channels (what a read returns).
        outputs: u16,
        /// Input channels (what a write takes).
        inputs: u16,
    },
    /// The outputs sampled.
    Outputs {
        /// Id of the request.
        id: u32,
        /// When the plant was evaluated, reference time in ns.
        plant_time_ns: i64,
        /// One value per output channel.
        #[serde(with = "channels")]
        values: Vec<f64>,
    },
    /// The inputs were applied.
    Written {
        /// Id of the request.
        id: u32,
    },
    /// The request was refused; nothing changed.
    Refused {
        /// Id of the request.
        id: u32,
        /// Why.
        reason: Refusal,
    },
}

/// Why the server refused a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
pub enum Refusal {
    /// A write with the wrong number of inputs. Wire value 0.
    #[error("the plant has {expected} inputs, the write had {got}")]
    InputCount {
        /// The plant's input count.
        expected: u16,
        /// Values in the write.
        got: u16,
    },
    /// A write with a NaN or infinite input. Wire value 1.
    #[error("input {index} is not finite")]
    NonFiniteInput {
        /// Index of the first bad value.
        index: u16,
    },
}

impl Request {
    /// The request id.
    pub fn id(&self) -> u32 {
        match *self {
            Request::Describe { id } | Request::ReadOutputs { id } => id,
            Request::WriteInputs { id, .. } => id,
        }
    }
}

impl Reply {
    /// The id of the request this answers.
    pub fn id(&self) -> u32 {
        match *self {
            Reply::Description { id, .. }
            | Reply::Outputs { id, .. }
            | Reply::Written { id }
            | Reply::Refused { id, .. } => id,
        }
    }
}

/// Why a datagram could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WireError {
    /// Fewer bytes than the two-byte header.
    #[error("datagram of {len} bytes is shorter than the header")]
    TooShort {
        /// Bytes received.
        len: usize,
    },
    /// Longer than [`MAX_PACKET_LEN`].
    #[error("datagram of {len} bytes exceeds {MAX_PACKET_LEN}")]
    Oversize {
        /// Bytes received.
        len: usize,
    },
    /// The first byte is not [`MAGIC`].
    #[error("bad magic byte {0:#04x}")]
    BadMagic(u8),
    /// A version this crate does not speak.
    #[error("unsupported virtual DAQ version {0}")]
    UnsupportedVersion(u8),
    /// The body is not a valid postcard encoding of the expected type.
    #[error("malformed body")]
    Body(#[source] postcard::Error),
    /// Bytes left after the body.
    #[error("{count} trailing bytes after the body")]
    TrailingBytes {
        /// How many.
        count: usize,
    },
    /// A list longer than [`MAX_CHANNELS`] (encoding only; decoding reports it as `Body`).
    #[error("{count} channels exceed the protocol's {MAX_CHANNELS}")]
    TooManyChannels {
        /// The list's length.
        count: usize,
    },
    /// The output buffer cannot hold the datagram.
    #[error("buffer too small for the datagram")]
    BufferTooSmall,
}

/// Encodes a request into `buf`; returns its length.
pub fn encode_request(request: &Request, buf: &mut [u8]) -> Result<usize, WireError> {
    if let Request::WriteInputs { inputs, .. } = request {
        check_channels(inputs.len())?;
    }
    encode(request, buf)
}

/// Encodes a reply into `buf`; returns its length.
pub fn encode_reply(reply: &Reply, buf: &mut [u8]) -> Result<usize, WireError> {
    if let Reply::Outputs { values, .. } = reply {
        check_channels(values.len())?;
    }
    encode(reply, buf)
}

/// Decodes a request datagram.
pub fn decode_request(bytes: &[u8]) -> Result<Request, WireError> {
    decode(bytes)
}

/// Decodes a reply datagram.
pub fn decode_reply(bytes: &[u8]) -> Result<Reply, WireError> {
    decode(bytes)
}

fn check_channels(count: usize) -> Result<(), WireError> {
    if count > MAX_CHANNELS {
        Err(WireError::TooManyChannels { count })
    } else {
        Ok(())
    }
}

fn encode<T: Serialize>(value: &T, buf: &mut [u8]) -> Result<usize, WireError> {
    if buf.len() < 2 {
        return Err(WireError::BufferTooSmall);
    }
    let (head, body) = buf.split_at_mut(2);
    head.copy_from_slice(&[MAGIC, VERSION]);
    let used = postcard::to_slice(value, body).map_err(|e| match e {
        postcard::Error::SerializeBufferFull => WireError::BufferTooSmall,
        other => WireError::Body(other),
    })?;
    Ok(2 + used.len())
}

fn decode<'de, T: Deserialize<'de>>(bytes: &'de [u8]) -> Result<T, WireError> {
    if bytes.len() > MAX_PACKET_LEN {
        return Err(WireError::Oversize { len: bytes.len() });
    }
    let (&[magic, version], body) = bytes
        .split_first_chunk::<2>()
        .ok_or(WireError::TooShort { len: bytes.len() })?;
    if magic != MAGIC {
        return Err(WireError::BadMagic(magic));
    }
    if version != VERSION {
        return Err(WireError::UnsupportedVersion(version));
    }
    let (value, rest) = postcard::take_from_bytes(body).map_err(WireError::Body)?;
    if !rest.is_empty() {
        return Err(WireError::TrailingBytes { count: rest.len() });
    }
    Ok(value)
}

/// A channel list: a postcard sequence of `f64` whose length is checked against
/// [`MAX_CHANNELS`] before anything is allocated.
mod channels {
    use std::fmt;

    use serde::de::{Error, SeqAccess, Visitor};
    use serde::{Deserializer, Serializer};

    use super::MAX_CHANNELS;

    pub fn serialize<S: Serializer>(values: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(values)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        d.deserialize_seq(Bounded)
    }

    struct Bounded;

    impl<'de> Visitor<'de> for Bounded {
        type Value = Vec<f64>;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "at most {MAX_CHANNELS} channel values")
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<f64>, A::Error> {
            // postcard knows the exact length from the prefix; refuse before allocating.
            let hint = seq.size_hint().unwrap_or(0);
            if hint > MAX_CHANNELS {
                return Err(A::Error::invalid_length(hint, &self));
            }
            let mut values = Vec::with_capacity(hint);
            while let Some(value) = seq.next_element()? {
                if values.len() == MAX_CHANNELS {
                    return Err(A::Error::invalid_length(MAX_CHANNELS + 1, &self));
                }
                values.push(value);
            }
            Ok(values)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `ReadOutputs { id: 300 }`: magic, version, variant 1, varint 300 = ac 02.
    static READ_300: [u8; 5] = [0xDA, 0x01, 0x01, 0xac, 0x02];

    /// `Outputs { id: 1, plant_time_ns: -1, values: [0.5, 2.0] }`: variant 1, id 1, zigzag(-1)
    /// = 1, two values, 0.5 and 2.0 as f64 LE.
    static OUTPUTS: [u8; 22] = [
        0xDA, 0x01, 0x01, 0x01, 0x01, 0x02, 0, 0, 0, 0, 0, 0, 0xe0, 0x3f, 0, 0, 0, 0, 0, 0, 0, 0x40,
    ];

    #[test]
    fn requests_match_the_documented_bytes() {
        let mut buf = [0u8; MAX_PACKET_LEN];
        let n = encode_request(&Request::ReadOutputs { id: 300 }, &mut buf).unwrap();
        assert_eq!(&buf[..n], &READ_300);
        assert_eq!(
            decode_request(&READ_300).unwrap(),
            Request::ReadOutputs { id: 300 }
        );
        let write = Request::WriteInputs {
            id: 7,
            ack: true,
            inputs: vec![1.0],
        };
        let n = encode_request(&write, &mut buf).unwrap();
        assert_eq!(&buf[..6], &[0xDA, 0x01, 0x02, 0x07, 0x01, 0x01]);
        assert_eq!(n, 6 + 8);
        assert_eq!(decode_request(&buf[..n]).unwrap(), write);
    }

    #[test]
    fn replies_match_the_documented_bytes() {
        let reply = Reply::Outputs {
            id: 1,
            plant_time_ns: -1,
            values: vec![0.5, 2.0],
        };
        let mut buf = [0u8; MAX_PACKET_LEN];
        let n = encode_reply(&reply, &mut buf).unwrap();
        assert_eq!(&buf[..n], &OUTPUTS);
        assert_eq!(decode_reply(&OUTPUTS).unwrap(), reply);
        for reply in [
            Reply::Description {
                id: 2,
                outputs: 2,
                inputs: 1,
            },
            Reply::Written { id: u32::MAX },
            Reply::Refused {
                id: 3,
                reason: Refusal::InputCount {
                    expected: 2,
                    got: 3,
                },
            },
            Reply::Refused {
                id: 4,
                reason: Refusal::NonFiniteInput { index: 1 },
            },
        ] {
            let n = encode_reply(&reply, &mut buf).unwrap();
            assert_eq!(decode_reply(&buf[..n]).unwrap(), reply);
        }
    }

    #[test]
    fn nan_outputs_travel_but_the_longest_reply_fits() {
        let reply = Reply::Outputs {
            id: u32::MAX,
            plant_time_ns: i64::MIN,
            values: vec![f64::NAN; MAX_CHANNELS],
        };
        let mut buf = [0u8; MAX_PACKET_LEN];
        let n = encode_reply(&reply, &mut buf).unwrap();
        match decode_reply(&buf[..n]).unwrap() {
            Reply::Outputs { values, .. } => assert!(values.iter().all(|v| v.is_nan())),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn malformed_datagrams_are_typed_errors() {
        assert!(matches!(
            decode_request(&[0xDA]),
            Err(WireError::TooShort { len: 1 })
        ));
        assert!(matches!(
            decode_request(&[0xDB, 1, 1, 0]),
            Err(WireError::BadMagic(0xDB))
        ));
        assert!(matches!(
            decode_request(&[0xDA, 2, 1, 0]),
            Err(WireError::UnsupportedVersion(2))
        ));
        assert!(matches!(
            decode_request(&[0xDA, 1, 9, 0]),
            Err(WireError::Body(_))
        ));
        assert!(matches!(
            decode_request(&[0xDA, 1, 1, 0, 0]),
            Err(WireError::TrailingBytes { count: 1 })
        ));
        assert!(matches!(
            decode_request(&[0u8; MAX_PACKET_LEN + 1]),
            Err(WireError::Oversize { .. })
        ));
        // A write claiming 2^28 inputs in a 10-byte datagram: refused before allocating.
        assert!(matches!(
            decode_request(&[0xDA, 1, 2, 0, 1, 0x80, 0x80, 0x80, 0x80, 0x01]),
            Err(WireError::Body(_))
        ));
        // 65 inputs: one more than allowed.
        let mut long = vec![0xDA, 1, 2, 0, 1, 65];
        long.extend(std::iter::repeat_n(0u8, 65 * 8));
        assert!(matches!(decode_request(&long), Err(WireError::Body(_))));
        let too_many = Request::WriteInputs {
            id: 0,
            ack: false,
            inputs: vec![0.0; MAX_CHANNELS + 1],
        };
        let mut buf = [0u8; 2 * MAX_PACKET_LEN];
        assert!(matches!(
            encode_request(&too_many, &mut buf),
            Err(WireError::TooManyChannels { count: 65 })
        ));
        assert!(matches!(
            encode_request(&Request::Describe { id: 1 }, &mut buf[..3]),
            Err(WireError::BufferTooSmall)
        ));
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..700)) {
            let _ = decode_request(&bytes);
            let _ = decode_reply(&bytes);
            let mut framed = vec![MAGIC, VERSION];
            framed.extend_from_slice(&bytes);
            let _ = decode_request(&framed);
            let _ = decode_reply(&framed);
        }

        #[test]
        fn writes_round_trip(id in 0u32.., ack: bool, inputs in proptest::collection::vec(-1e9f64..1e9, 0..=MAX_CHANNELS)) {
            let request = Request::WriteInputs { id, ack, inputs };
            let mut buf = [0u8; MAX_PACKET_LEN];
            let n = encode_request(&request, &mut buf).unwrap();
            proptest::prop_assert_eq!(decode_request(&buf[..n]).unwrap(), request);
        }
    }
}
