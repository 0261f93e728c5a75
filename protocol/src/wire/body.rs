//! Reading and writing postcard bodies.
//!
//! Bodies are written with postcard's serde serializer from small borrowed "wire" structs, so the
//! bytes are postcard's by construction. They are *read* field by field with
//! [`postcard::take_from_bytes`] rather than by deserializing a whole struct, for two reasons:
//! every list length is checked against its bound before the vector is allocated (serde's `Vec`
//! visitor would pre-allocate up to 1 MiB on a hostile length prefix), and each failure maps onto
//! a typed [`DecodeError`] naming the field. Tests check that both paths agree with a plain
//! `postcard::from_bytes` of the same struct.

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::MessageKind;
use crate::error::{DecodeError, EncodeError};

/// Serialize `body` into `out`, returning the number of bytes written.
///
/// `overhead` is the length of the packet around the body (header and tag): a body that would
/// take the packet past [`super::MAX_PACKET_LEN`] gives [`EncodeError::Oversize`], one that only
/// does not fit the caller's `out` gives [`EncodeError::BufferTooSmall`].
pub(crate) fn emit_body<B: Serialize>(
    kind: MessageKind,
    body: &B,
    out: &mut [u8],
    overhead: usize,
) -> Result<usize, EncodeError> {
    let len = postcard::serialize_with_flavor(body, postcard::ser_flavors::Size::default())
        .map_err(|_| EncodeError::InvalidField { field: "body" })?;
    if len + overhead > super::MAX_PACKET_LEN {
        return Err(EncodeError::Oversize {
            kind,
            len: len + overhead,
            max: super::MAX_PACKET_LEN,
        });
    }
    if len > out.len() {
        return Err(EncodeError::BufferTooSmall);
    }
    let written = postcard::to_slice(body, out).map_err(|_| EncodeError::BufferTooSmall)?;
    Ok(written.len())
}

/// A cursor over a body that decodes one postcard field at a time.
#[derive(Debug)]
pub(crate) struct BodyReader<'a> {
    rest: &'a [u8],
}

impl<'a> BodyReader<'a> {
    pub(crate) fn new(body: &'a [u8]) -> Self {
        BodyReader { rest: body }
    }

    /// One postcard value.
    pub(crate) fn take<T: DeserializeOwned>(
        &mut self,
        field: &'static str,
    ) -> Result<T, DecodeError> {
        match postcard::take_from_bytes::<T>(self.rest) {
            Ok((value, rest)) => {
                self.rest = rest;
                Ok(value)
            }
            Err(postcard::Error::DeserializeUnexpectedEnd) => {
                Err(DecodeError::Truncated { part: field })
            }
            Err(_) => Err(DecodeError::InvalidField { field }),
        }
    }

    /// A sequence length prefix (postcard: varint), checked against `max` before anything is
    /// allocated for the elements.
    pub(crate) fn len(&mut self, field: &'static str, max: usize) -> Result<usize, DecodeError> {
        let len: u64 = self.take(field)?;
        match usize::try_from(len) {
            Ok(n) if n <= max => Ok(n),
            _ => Err(DecodeError::TooLong { field, len, max }),
        }
    }

    /// A postcard `seq` of `f64` of at most `max` elements, every one finite.
    pub(crate) fn finite_f64s(
        &mut self,
        field: &'static str,
        max: usize,
    ) -> Result<Vec<f64>, DecodeError> {
        let len = self.len(field, max)?;
        // Cheap early refusal: each f64 takes 8 bytes, so a length the body cannot hold is a
        // truncation, found before the allocation.
        if self.rest.len() < len.saturating_mul(8) {
            return Err(DecodeError::Truncated { part: field });
        }
        let mut values = Vec::with_capacity(len);
        for index in 0..len {
            let v: f64 = self.take(field)?;
            if !v.is_finite() {
                return Err(DecodeError::NonFinite { field, index });
            }
            values.push(v);
        }
        Ok(values)
    }

    /// A postcard `str` of at most `max` bytes of UTF-8, length checked before allocating.
    pub(crate) fn str(&mut self, field: &'static str, max: usize) -> Result<String, DecodeError> {
        let len = self.len(field, max)?;
        let Some((bytes, rest)) = self.rest.split_at_checked(len) else {
            return Err(DecodeError::Truncated { part: field });
        };
        let text = std::str::from_utf8(bytes).map_err(|_| DecodeError::InvalidField { field })?;
        self.rest = rest;
        Ok(text.to_string())
    }

    /// The end of the body: nothing may be left.
    pub(crate) fn finish(self) -> Result<(), DecodeError> {
        if self.rest.is_empty() {
            Ok(())
        } else {
            Err(DecodeError::TrailingBytes {
                count: self.rest.len(),
            })
        }
    }
}

/// The index of the first non-finite value, for the encoders.
pub(crate) fn check_finite(field: &'static str, values: &[f64]) -> Result<(), EncodeError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(EncodeError::NonFinite { field, index }),
        None => Ok(()),
    }
}

/// Refuse a list longer than its bound, for the encoders.
pub(crate) fn check_len(field: &'static str, len: usize, max: usize) -> Result<(), EncodeError> {
    if len > max {
        Err(EncodeError::TooLong { field, len, max })
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reader_maps_postcard_errors_to_typed_ones() {
        // An unterminated varint at the end is a truncation.
        let mut r = BodyReader::new(&[0x80]);
        assert_eq!(
            r.take::<u64>("k"),
            Err(DecodeError::Truncated { part: "k" })
        );
        // Eleven continuation bytes overflow a u64 varint: invalid.
        let bad = [0xffu8; 11];
        let mut r = BodyReader::new(&bad);
        assert_eq!(
            r.take::<u64>("k"),
            Err(DecodeError::InvalidField { field: "k" })
        );
        // An Option tag of 2 is invalid.
        let mut r = BodyReader::new(&[0x02]);
        assert_eq!(
            r.take::<Option<i64>>("delay"),
            Err(DecodeError::InvalidField { field: "delay" })
        );
    }

    #[test]
    fn lengths_are_bounded_before_allocation() {
        // Length 2^63, far beyond any bound, with no data behind it: refused on the length.
        let huge = [0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x01];
        let mut r = BodyReader::new(&huge);
        assert_eq!(
            r.finite_f64s("outputs", 16),
            Err(DecodeError::TooLong {
                field: "outputs",
                len: 1 << 63,
                max: 16
            })
        );
        let mut r = BodyReader::new(&[17]);
        assert_eq!(
            r.finite_f64s("outputs", 16),
            Err(DecodeError::TooLong {
                field: "outputs",
                len: 17,
                max: 16
            })
        );
        let mut r = BodyReader::new(&[3, 0, 0]);
        assert_eq!(
            r.finite_f64s("outputs", 16),
            Err(DecodeError::Truncated { part: "outputs" })
        );
    }

    #[test]
    fn non_finite_values_are_refused_with_their_index() {
        let mut bytes = vec![2u8];
        bytes.extend_from_slice(&1.5f64.to_le_bytes());
        bytes.extend_from_slice(&f64::NAN.to_le_bytes());
        let mut r = BodyReader::new(&bytes);
        assert_eq!(
            r.finite_f64s("outputs", 16),
            Err(DecodeError::NonFinite {
                field: "outputs",
                index: 1
            })
        );
        assert_eq!(
            check_finite("inputs", &[0.0, f64::NEG_INFINITY]),
            Err(EncodeError::NonFinite {
                field: "inputs",
                index: 1
            })
        );
    }

    #[test]
    fn trailing_bytes_are_counted() {
        let mut r = BodyReader::new(&[1, 2, 3]);
        assert_eq!(r.take::<u8>("x"), Ok(1));
        assert_eq!(r.finish(), Err(DecodeError::TrailingBytes { count: 2 }));
    }
}
