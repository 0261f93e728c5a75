//! The pre-shared key and its text form.
//!
//! A key file (read by the shell, `ncs_runtime::key_file`) holds the 32-byte key as 64 hexadecimal digits (surrounding whitespace, such as
//! a trailing newline, is ignored). Make one with
//! `head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n' > run.key && chmod 600 run.key`.
//! A key file that group or others may read, write or execute is refused, as OpenSSH refuses a
//! private key with loose permissions: a key that others can read authenticates nothing.

use core::fmt;

/// A 32-byte pre-shared key. Its `Debug` output does not show the key.
#[derive(Clone, PartialEq, Eq)]
pub struct Key([u8; 32]);

/// Why a key text is not a key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum KeyError {
    /// The text is not 64 hex digits long (after trimming whitespace).
    #[error("expected 64 hex digits, found {found} characters")]
    WrongLength {
        /// Characters found.
        found: usize,
    },
    /// A character is not a hex digit.
    #[error("character {index} is not a hex digit")]
    NotHex {
        /// Its index in the trimmed text.
        index: usize,
    },
}

impl Key {
    /// Length of a key in bytes.
    pub const LEN: usize = 32;

    /// A key from its bytes.
    pub const fn from_bytes(bytes: [u8; 32]) -> Key {
        Key(bytes)
    }

    /// The key bytes.
    pub const fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// A key from 64 hex digits (either case; surrounding whitespace ignored).
    pub fn from_hex(text: &str) -> Result<Key, KeyError> {
        let text = text.trim();
        let digits = text.as_bytes();
        if digits.len() != 2 * Self::LEN {
            return Err(KeyError::WrongLength {
                found: text.chars().count(),
            });
        }
        let mut key = [0u8; 32];
        for (i, pair) in digits.chunks_exact(2).enumerate() {
            let hi = hex_value(pair[0]).ok_or(KeyError::NotHex { index: 2 * i })?;
            let lo = hex_value(pair[1]).ok_or(KeyError::NotHex { index: 2 * i + 1 })?;
            key[i] = hi << 4 | lo;
        }
        Ok(Key(key))
    }

    /// The key as 64 lowercase hex digits (to write a key file).
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }
}

fn hex_value(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

impl fmt::Debug for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Key(<redacted>)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

    #[test]
    fn hex_round_trip_and_errors() {
        let key = Key::from_hex(&format!("  {}\n", HEX.to_uppercase())).unwrap();
        assert_eq!(key.as_bytes()[31], 0x1f);
        assert_eq!(key.to_hex(), HEX);
        assert_eq!(
            Key::from_hex("abcd"),
            Err(KeyError::WrongLength { found: 4 })
        );
        let mut bad = HEX.to_string();
        bad.replace_range(10..11, "g");
        assert_eq!(Key::from_hex(&bad), Err(KeyError::NotHex { index: 10 }));
        // Multi-byte characters are counted as characters, never split.
        assert!(matches!(
            Key::from_hex(&"é".repeat(32)),
            Err(KeyError::WrongLength { found: 32 }) | Err(KeyError::NotHex { .. })
        ));
        assert_eq!(format!("{key:?}"), "Key(<redacted>)");
    }
}
