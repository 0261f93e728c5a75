//! The identifiers of clients and bookings, and why a request was refused: what the
//! supervisor and its audit events share.

use crate::level::Level;

/// A connected client (one login session).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ClientId(pub u64);

/// A booked slot's number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct BookingId(pub u64);

/// Why a request was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// The client is not connected (logged out or timed out).
    #[error("no such session (logged out or timed out)")]
    UnknownClient,
    /// The client quota is full.
    #[error("the client quota ({quota}) is full")]
    QuotaFull {
        /// The quota.
        quota: usize,
    },
    /// The user's level is too low.
    #[error("needs level {needed}, the user has {have}")]
    Level {
        /// The level needed.
        needed: Level,
        /// The user's.
        have: Level,
    },
    /// The client does not hold the token.
    #[error("the control token is held by someone else or by nobody; request it first")]
    NoToken,
    /// A release from a client that neither holds nor waits.
    #[error("neither holding nor waiting for the token")]
    NotHoldingOrQueued,
    /// An extension while others wait.
    #[error("others are waiting for the token, so the hold cannot be extended")]
    SomeoneWaits,
    /// An extension that would not move the deadline later.
    #[error("an extension would not move the deadline later (another user's booking starts first)")]
    NothingToExtend,
    /// A booking that ends before it starts.
    #[error("the slot ends at or before its start")]
    EmptySlot,
    /// A booking that starts in the past.
    #[error("the slot starts in the past")]
    InPast,
    /// A booking longer than the maximum.
    #[error("the slot is longer than the maximum of {max_ms} ms")]
    TooLong {
        /// The maximum, in milliseconds.
        max_ms: i64,
    },
    /// A booking number that does not exist.
    #[error("there is no booking {}", id.0)]
    NoSuchBooking {
        /// The number.
        id: BookingId,
    },
    /// A cancellation of another user's booking by a non-administrator.
    #[error("booking {} is another user's; only an administrator may cancel it", id.0)]
    NotYourBooking {
        /// The booking.
        id: BookingId,
    },
    /// A cancellation of a slot that has ended.
    #[error("booking {} has ended", id.0)]
    SlotOver {
        /// The booking.
        id: BookingId,
    },
    /// A booking that overlaps another.
    #[error("the slot overlaps booking {}", id.0)]
    Overlap {
        /// The booking it overlaps.
        id: BookingId,
    },
}
