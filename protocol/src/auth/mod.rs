//! Authentication: a pre-shared key and a truncated keyed-BLAKE3 tag.
//!
//! Every node of a run holds the same 32-byte key, read from a key file that only its owner may
//! read. A tagged packet ends in `BLAKE3-keyed(key, header || body)[0..16]`: the tag covers
//! every byte before it, including the flags byte that says the tag is there, so stripping the
//! tag or flipping any header bit invalidates the packet. Why BLAKE3 and not HMAC-SHA256 is
//! argued in `docs/protocol.md` (one compression call per small packet, a keyed mode that is a
//! PRF by design, one dependency that the workspace already has).

mod key;
mod tag;

pub use key::{Key, KeyError};
pub use tag::{compute_tag, verify_tag};
