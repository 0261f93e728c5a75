//! The audit events: one for every transition of the [`Supervisor`](crate::Supervisor).

use std::fmt;

use crate::level::Level;
use crate::refusal::{BookingId, ClientId, Refusal};
use crate::time::Time;

/// One transition, with who and when.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Event {
    /// When it happened (the `now` of the call, or the deadline that fell due).
    pub at: Time,
    /// The user it concerns.
    pub user: String,
    /// The client (session) it concerns, when it concerns one.
    pub client: Option<ClientId>,
    /// What happened.
    pub kind: EventKind,
}

/// Why a client left.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DisconnectReason {
    /// It logged out.
    Logout,
    /// Its keep-alive lapsed (interval plus grace).
    TimedOut,
}

/// Why a client got the token.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GrantReason {
    /// It asked while the token was free.
    Free,
    /// It was the first in the queue when the holder lost the token.
    Promoted,
    /// Its user's booked slot is running.
    Booking,
    /// An administrator took it.
    Preemption,
}

/// Why a holder lost the token.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReleaseReason {
    /// It released it.
    Explicit,
    /// It logged out.
    Logout,
    /// Its keep-alive lapsed.
    TimedOut,
    /// It reached its maximum hold time.
    HoldLimit,
    /// Another user's booked slot began.
    BookingStart,
    /// Its own booked slot ended.
    SlotEnd,
    /// An administrator took the token.
    Preempted,
}

/// What happened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EventKind {
    /// A client was admitted.
    Connected {
        /// Its user's level.
        level: Level,
    },
    /// A client was not admitted.
    ConnectRefused {
        /// Why.
        refusal: Refusal,
    },
    /// A client left.
    Disconnected {
        /// Why.
        reason: DisconnectReason,
    },
    /// A client got the token.
    Granted {
        /// Why.
        reason: GrantReason,
        /// When it loses it at the latest (unless extended).
        deadline: Time,
    },
    /// The holder lost the token.
    Released {
        /// Why.
        reason: ReleaseReason,
    },
    /// A client joined the queue.
    Queued {
        /// Its position, from 1.
        position: usize,
    },
    /// A queued client left the queue without getting the token.
    Withdrawn,
    /// A token request, release, extension or pre-emption was refused.
    Refused {
        /// The request: `request`, `release`, `extend`, `preempt`.
        request: &'static str,
        /// Why.
        refusal: Refusal,
    },
    /// The holder has this long left.
    Warning {
        /// Milliseconds to the deadline.
        remaining_ms: i64,
        /// What happens then.
        then: ReleaseReason,
    },
    /// The holder's deadline moved.
    Extended {
        /// The new deadline.
        deadline: Time,
    },
    /// The holder's deadline moved earlier: another user's booking starts before it.
    Curtailed {
        /// The new deadline.
        deadline: Time,
    },
    /// A slot was booked.
    Booked {
        /// The booking.
        id: BookingId,
        /// Its start.
        start: Time,
        /// Its end (exclusive).
        end: Time,
    },
    /// A booking was cancelled.
    Cancelled {
        /// The booking.
        id: BookingId,
    },
    /// A booking or a cancellation was refused.
    BookingRefused {
        /// Why.
        refusal: Refusal,
    },
    /// A command passed the token and level check.
    CommandAuthorized {
        /// The command's name.
        command: String,
    },
    /// A command was refused by the token and level check.
    CommandRefused {
        /// The command's name.
        command: String,
        /// Why.
        refusal: Refusal,
    },
}

impl EventKind {
    /// A short fixed name for the audit log's `kind` column.
    pub fn name(&self) -> &'static str {
        match self {
            EventKind::Connected { .. } => "connected",
            EventKind::ConnectRefused { .. } => "connect-refused",
            EventKind::Disconnected { .. } => "disconnected",
            EventKind::Granted { .. } => "token-granted",
            EventKind::Released { .. } => "token-released",
            EventKind::Queued { .. } => "queued",
            EventKind::Withdrawn => "withdrawn",
            EventKind::Refused { .. } => "token-refused",
            EventKind::Warning { .. } => "warning",
            EventKind::Extended { .. } => "extended",
            EventKind::Curtailed { .. } => "curtailed",
            EventKind::Booked { .. } => "booked",
            EventKind::Cancelled { .. } => "booking-cancelled",
            EventKind::BookingRefused { .. } => "booking-refused",
            EventKind::CommandAuthorized { .. } => "command-authorized",
            EventKind::CommandRefused { .. } => "command-refused",
        }
    }
}

impl fmt::Display for EventKind {
    /// The detail for the audit log's `detail` column.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EventKind::Connected { level } => write!(f, "level {}", level.number()),
            EventKind::ConnectRefused { refusal } => write!(f, "{refusal}"),
            EventKind::Disconnected { reason } => write!(f, "{reason:?}"),
            EventKind::Granted { reason, deadline } => {
                write!(f, "{reason:?}, until {}", deadline.millis())
            }
            EventKind::Released { reason } => write!(f, "{reason:?}"),
            EventKind::Queued { position } => write!(f, "position {position}"),
            EventKind::Withdrawn => write!(f, "left the queue"),
            EventKind::Refused { request, refusal } => write!(f, "{request}: {refusal}"),
            EventKind::Warning { remaining_ms, then } => {
                write!(f, "{} s left, then {then:?}", remaining_ms / 1000)
            }
            EventKind::Extended { deadline } => write!(f, "until {}", deadline.millis()),
            EventKind::Curtailed { deadline } => {
                write!(f, "until {} (a booking starts)", deadline.millis())
            }
            EventKind::Booked { id, start, end } => {
                write!(
                    f,
                    "booking {} from {} to {}",
                    id.0,
                    start.millis(),
                    end.millis()
                )
            }
            EventKind::Cancelled { id } => write!(f, "booking {}", id.0),
            EventKind::BookingRefused { refusal } => write!(f, "{refusal}"),
            EventKind::CommandAuthorized { command } => write!(f, "{command}"),
            EventKind::CommandRefused { command, refusal } => write!(f, "{command}: {refusal}"),
        }
    }
}
