//! Sequence numbers: 32 bits that wrap, compared with serial-number arithmetic (RFC 1982).
//!
//! A node sending 100 packets a second wraps a `u32` after 497 days, a 1 kHz one after 50 days,
//! and a sender may also start anywhere; so `<` on the raw value is wrong. [`SeqNum`] therefore
//! has no `Ord`: compare with [`SeqNum::is_after`] or [`SeqNum::distance_from`], which read the
//! difference modulo 2^32 as a signed number (RFC 1982 §3.2 with SERIAL_BITS = 32). Two numbers
//! exactly 2^31 apart are, as the RFC says, undefined; we call neither after the other.
//!
//! ```compile_fail
//! use ncs_protocol::SeqNum;
//! let _ = SeqNum(1) < SeqNum(2); // no Ord: use is_after
//! ```

use core::fmt;

use serde::{Deserialize, Serialize};

/// A packet sequence number (per sender, incremented by one per packet, wrapping).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct SeqNum(pub u32);

impl SeqNum {
    /// The next number, wrapping from `u32::MAX` to 0.
    #[must_use]
    pub const fn next(self) -> SeqNum {
        SeqNum(self.0.wrapping_add(1))
    }

    /// `self - earlier` as a signed distance in `[-2^31, 2^31)`: positive means `self` is newer.
    /// The one ambiguous difference, 2^31, reads as `i32::MIN` (neither is newer).
    pub const fn distance_from(self, earlier: SeqNum) -> i32 {
        // Wrapping subtraction gives the difference modulo 2^32; reinterpreting it as i32 maps
        // it onto the signed range centred on zero, which is RFC 1982's comparison.
        self.0.wrapping_sub(earlier.0) as i32
    }

    /// Whether `self` was sent after `other` (RFC 1982 "greater than").
    pub const fn is_after(self, other: SeqNum) -> bool {
        let d = self.distance_from(other);
        d > 0
    }
}

impl fmt::Debug for SeqNum {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "#{}", self.0)
    }
}

impl fmt::Display for SeqNum {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ordering_holds_across_the_wrap() {
        let before = SeqNum(u32::MAX - 1);
        let after = before.next().next().next(); // MAX-1 -> MAX -> 0 -> 1
        assert_eq!(after, SeqNum(1));
        assert!(after.is_after(before));
        assert!(!before.is_after(after));
        assert_eq!(after.distance_from(before), 3);
        assert_eq!(before.distance_from(after), -3);
    }

    #[test]
    fn equal_is_not_after_and_half_range_is_undefined() {
        let a = SeqNum(7);
        assert!(!a.is_after(a));
        let b = SeqNum(7u32.wrapping_add(1 << 31));
        assert!(!a.is_after(b));
        assert!(!b.is_after(a));
        // Just under half the range is still ordered.
        let c = SeqNum(7 + (1 << 31) - 1);
        assert!(c.is_after(a));
    }
}
