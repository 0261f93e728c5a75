//! Computing and checking the 16-byte tag.

use super::Key;
use crate::wire::TAG_LEN;

/// The tag of `data`: the first 16 bytes of `BLAKE3-keyed(key, data)`.
///
/// Truncating a PRF output keeps it a PRF; 128 bits leave a forger a 2^-128 chance per try, and
/// a receiver counts every failure ([`crate::DecodeError::BadTag`]).
pub fn compute_tag(key: &Key, data: &[u8]) -> [u8; TAG_LEN] {
    let hash = blake3::keyed_hash(key.as_bytes(), data);
    let mut tag = [0u8; TAG_LEN];
    tag.copy_from_slice(&hash.as_bytes()[..TAG_LEN]);
    tag
}

/// Whether `tag` is the tag of `data`, compared in constant time (the running time does not
/// reveal how many leading bytes of a forged tag were right).
pub fn verify_tag(key: &Key, data: &[u8], tag: &[u8; TAG_LEN]) -> bool {
    constant_time_eq::constant_time_eq_16(&compute_tag(key, data), tag)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_blake3_keyed_test_vector_prefix() {
        // BLAKE3's official test vectors use the key "whats the Elvish word for friend" and the
        // input of length 0; the keyed_hash output begins 92b2b75604ed3c76 1f9d6f62392c8a92.
        let key = Key::from_bytes(*b"whats the Elvish word for friend");
        let tag = compute_tag(&key, &[]);
        assert_eq!(
            tag,
            [
                0x92, 0xb2, 0xb7, 0x56, 0x04, 0xed, 0x3c, 0x76, 0x1f, 0x9d, 0x6f, 0x62, 0x39, 0x2c,
                0x8a, 0x92
            ]
        );
    }

    #[test]
    fn verify_rejects_any_changed_byte_or_key() {
        let key = Key::from_bytes([7; 32]);
        let data = b"header and body";
        let tag = compute_tag(&key, data);
        assert!(verify_tag(&key, data, &tag));
        for i in 0..TAG_LEN {
            let mut bad = tag;
            bad[i] ^= 0x01;
            assert!(!verify_tag(&key, data, &bad));
        }
        assert!(!verify_tag(&key, b"header and bodY", &tag));
        assert!(!verify_tag(&Key::from_bytes([8; 32]), data, &tag));
    }
}
