//! The control token of one plant: admission, the queue, hold limits, bookings, commands.
//!
//! # Rules
//!
//! - **Admission.** A login connects a client (one per session); at most
//!   [`Config::client_quota`] clients at once, whatever their level (thesis Table 6.2, 401).
//! - **Liveness.** Each client must be seen (any request counts as a keep-alive) at least every
//!   [`Config::keep_alive_ms`]; after that interval plus [`Config::grace_ms`] without one it is
//!   disconnected, and loses the token and its place in the queue.
//! - **Who may hold it.** Operators and administrators (L1, L2); guests (L0) only watch.
//! - **Granting.** A request while the token is free is granted at once; otherwise the client
//!   joins the queue. The queue is ordered by level, highest first, then by the time of the
//!   request, oldest first: first come first served at the highest level present.
//! - **Promotion.** When the holder releases the token, logs out, times out, reaches its limit
//!   or is displaced by a booking, the token goes at once to the first eligible client: the
//!   booked user of a running slot if connected, else the head of the queue.
//! - **Hold limit.** A walk-in holder keeps the token at most [`Config::max_hold_ms`], and
//!   never past the start of another user's booking; it is warned at each of
//!   [`Config::warnings_ms`] before that deadline (5 and 1 minutes by default), and at once when
//!   a new booking brings the deadline within the largest warning. It may extend the hold
//!   (a new full limit from now, still capped by the next booking) only while nobody waits.
//! - **Release.** The holder may release the token; a queued client may leave the queue.
//! - **Pre-emption.** An administrator may take the token from any holder.
//! - **Bookings.** Operators and administrators book slots `[start, end)`; overlapping slots,
//!   empty ones, ones starting in the past and ones longer than [`Config::max_booking_ms`] are
//!   refused. At the start of a slot the booked user, if connected, gets the token (the walk-in
//!   holder having been warned), and keeps it to the end of the slot; a booked user who
//!   connects or asks during the slot gets it at once. A booked user who releases the token
//!   during the slot lets walk-ins have it until they ask again. The owner or an
//!   administrator may cancel a booking that has not ended; a holder whose deadline it set
//!   gets the deadline it would have without it.
//! - **Commands.** Changing a main state or a parameter needs the token; an emergency stop
//!   needs only level L1 (every logged-in operator, token or not).
//!
//! Every transition is one [`Event`], in the order it happened.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use crate::event::{DisconnectReason, Event, EventKind, GrantReason, ReleaseReason};
use crate::level::Level;
pub use crate::refusal::{BookingId, ClientId, Refusal};
use crate::time::Time;

/// The timers and limits.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Config {
    /// How often a client must be seen, in milliseconds (60 s, thesis Table 6.2 msg 106).
    pub keep_alive_ms: i64,
    /// How much longer a silent client is kept before it is dropped, in milliseconds.
    pub grace_ms: i64,
    /// Most clients connected at once.
    pub client_quota: usize,
    /// Longest a walk-in holder keeps the token without an extension, in milliseconds.
    pub max_hold_ms: i64,
    /// How long before the holder's deadline it is warned, in milliseconds, largest first.
    pub warnings_ms: Vec<i64>,
    /// Longest booking, in milliseconds.
    pub max_booking_ms: i64,
}

impl Default for Config {
    fn default() -> Config {
        Config {
            keep_alive_ms: 60_000,
            grace_ms: 15_000,
            client_quota: 32,
            max_hold_ms: 30 * 60_000,
            warnings_ms: vec![5 * 60_000, 60_000],
            max_booking_ms: 4 * 3_600_000,
        }
    }
}

/// A configuration value out of its range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key} = {value}: expected {expected}")]
pub struct ConfigError {
    /// The setting.
    pub key: &'static str,
    /// Its value.
    pub value: String,
    /// What it must be.
    pub expected: &'static str,
}

impl Config {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = |key, value: i64| {
            if value > 0 {
                Ok(())
            } else {
                Err(ConfigError {
                    key,
                    value: value.to_string(),
                    expected: "more than 0 ms",
                })
            }
        };
        positive("keep_alive_ms", self.keep_alive_ms)?;
        positive("max_hold_ms", self.max_hold_ms)?;
        positive("max_booking_ms", self.max_booking_ms)?;
        if self.grace_ms < 0 {
            return Err(ConfigError {
                key: "grace_ms",
                value: self.grace_ms.to_string(),
                expected: "0 ms or more",
            });
        }
        if self.client_quota == 0 {
            return Err(ConfigError {
                key: "client_quota",
                value: "0".into(),
                expected: "at least 1",
            });
        }
        for &w in &self.warnings_ms {
            if w <= 0 || w >= self.max_hold_ms {
                return Err(ConfigError {
                    key: "warnings_ms",
                    value: w.to_string(),
                    expected: "each more than 0 and less than max_hold_ms",
                });
            }
        }
        Ok(())
    }
}

/// What a token request or pre-emption gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grant {
    /// The client got the token now.
    Granted,
    /// The client already held it.
    Held,
    /// The client waits at this position (from 1).
    Queued {
        /// Its position.
        position: usize,
    },
}

/// What a command needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandClass {
    /// An emergency stop: any operator.
    EmergencyStop,
    /// Anything that changes the plant: the token holder.
    Control,
}

/// A booked slot `[start, end)`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Booking {
    /// Its number.
    pub id: BookingId,
    /// Whose it is.
    pub user: String,
    /// Its start.
    pub start: Time,
    /// Its end (exclusive).
    pub end: Time,
}

impl Booking {
    /// Whether the slot is running at `now`.
    pub fn is_active(&self, now: Time) -> bool {
        self.start <= now && now < self.end
    }
}

/// A connected client, as seen from outside.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClientView {
    /// The client.
    pub client: ClientId,
    /// Its user.
    pub user: String,
    /// Its user's level.
    pub level: Level,
    /// When it connected.
    pub connected_at: Time,
    /// When it was last seen.
    pub last_seen: Time,
}

/// The token holder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HolderView {
    /// The client.
    pub client: ClientId,
    /// Its user.
    pub user: String,
    /// When it got the token.
    pub since: Time,
    /// When it loses it at the latest.
    pub deadline: Time,
    /// What happens at the deadline.
    pub then: ReleaseReason,
}

/// A waiting client.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QueueEntry {
    /// The client.
    pub client: ClientId,
    /// Its user.
    pub user: String,
    /// Its user's level.
    pub level: Level,
    /// When it asked.
    pub since: Time,
}

#[derive(Debug, Clone)]
struct Client {
    user: String,
    level: Level,
    connected_at: Time,
    last_seen: Time,
    /// When it joined the queue, and a counter that orders requests made in the same
    /// millisecond.
    waiting: Option<(Time, u64)>,
}

#[derive(Debug, Clone)]
struct Hold {
    client: ClientId,
    reason: GrantReason,
    since: Time,
    deadline: Time,
    then: ReleaseReason,
    /// The deadline before any cut by another user's booking: the grant or extension time
    /// plus the hold limit, or the end of the holder's own slot.
    limit: Time,
    /// The warnings (milliseconds before the deadline) still to give.
    pending: Vec<i64>,
}

/// Something that falls due at a time. The order of the variants is the order at equal times.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Due {
    Expiry(ClientId),
    HoldDeadline,
    BookingStart(BookingId),
    Warning(i64),
}

/// The token and booking logic of one plant.
#[derive(Debug, Clone)]
pub struct Supervisor {
    config: Config,
    now: Time,
    next_client: u64,
    next_booking: u64,
    next_request: u64,
    clients: BTreeMap<ClientId, Client>,
    hold: Option<Hold>,
    bookings: BTreeMap<BookingId, Booking>,
    /// Bookings whose start has been handled.
    started: BTreeSet<BookingId>,
    /// Running slots whose user released the token: it is not pushed on them again until
    /// they ask.
    declined: BTreeSet<BookingId>,
    events: VecDeque<Event>,
}

impl Supervisor {
    /// A supervisor with nobody connected, at `now`.
    pub fn new(config: Config, now: Time) -> Result<Supervisor, ConfigError> {
        config.validate()?;
        Ok(Supervisor {
            config,
            now,
            next_client: 1,
            next_booking: 1,
            next_request: 0,
            clients: BTreeMap::new(),
            hold: None,
            bookings: BTreeMap::new(),
            started: BTreeSet::new(),
            declined: BTreeSet::new(),
            events: VecDeque::new(),
        })
    }

    /// Puts back a booking read from storage (no event). A slot that has already begun is
    /// not started again.
    pub fn restore_booking(&mut self, booking: Booking) {
        self.next_booking = self.next_booking.max(booking.id.0 + 1);
        if booking.start < self.now {
            self.started.insert(booking.id);
        }
        self.bookings.insert(booking.id, booking);
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The latest time seen.
    pub fn now(&self) -> Time {
        self.now
    }

    // ---- inputs ----

    /// Admits a client of `user` at `level`.
    pub fn handle_connect(
        &mut self,
        now: Time,
        user: &str,
        level: Level,
    ) -> Result<ClientId, Refusal> {
        self.advance(now);
        if self.clients.len() >= self.config.client_quota {
            let refusal = Refusal::QuotaFull {
                quota: self.config.client_quota,
            };
            self.emit(
                user,
                None,
                EventKind::ConnectRefused {
                    refusal: refusal.clone(),
                },
            );
            return Err(refusal);
        }
        let id = ClientId(self.next_client);
        self.next_client += 1;
        self.clients.insert(
            id,
            Client {
                user: user.to_string(),
                level,
                connected_at: self.now,
                last_seen: self.now,
                waiting: None,
            },
        );
        self.emit(user, Some(id), EventKind::Connected { level });
        self.give_to_booked_user();
        Ok(id)
    }

    /// A keep-alive from `client`.
    pub fn handle_keep_alive(&mut self, now: Time, client: ClientId) -> Result<(), Refusal> {
        self.advance(now);
        let now = self.now;
        let c = self
            .clients
            .get_mut(&client)
            .ok_or(Refusal::UnknownClient)?;
        c.last_seen = now;
        Ok(())
    }

    /// `client` logs out.
    pub fn handle_disconnect(&mut self, now: Time, client: ClientId) -> Result<(), Refusal> {
        self.advance(now);
        if !self.clients.contains_key(&client) {
            return Err(Refusal::UnknownClient);
        }
        self.remove_client(client, DisconnectReason::Logout);
        Ok(())
    }

    /// `client` asks for the token (also a keep-alive).
    pub fn handle_request(&mut self, now: Time, client: ClientId) -> Result<Grant, Refusal> {
        let c = self.seen(now, client)?;
        if !c.level.may_hold_token() {
            return Err(self.refuse(
                client,
                "request",
                Refusal::Level {
                    needed: Level::Operator,
                    have: c.level,
                },
            ));
        }
        let holder = self.hold.as_ref().map(|h| h.client);
        if holder == Some(client) {
            return Ok(Grant::Held);
        }
        if let Some(id) = self.active_booking_of(&c.user).map(|b| b.id) {
            self.declined.remove(&id);
        }
        if self.active_booking_of(&c.user).is_some() && self.booked_user_may_displace() {
            self.release(ReleaseReason::BookingStart);
            self.grant(client, GrantReason::Booking);
            return Ok(Grant::Granted);
        }
        if holder.is_none() {
            self.grant(client, GrantReason::Free);
            return Ok(Grant::Granted);
        }
        if c.waiting.is_none() {
            let order = self.next_request;
            self.next_request += 1;
            let now = self.now;
            if let Some(c) = self.clients.get_mut(&client) {
                c.waiting = Some((now, order));
            }
            let position = self.position(client).unwrap_or(0);
            self.emit(&c.user, Some(client), EventKind::Queued { position });
        }
        Ok(Grant::Queued {
            position: self.position(client).unwrap_or(0),
        })
    }

    /// `client` releases the token, or leaves the queue (also a keep-alive).
    pub fn handle_release(&mut self, now: Time, client: ClientId) -> Result<(), Refusal> {
        let c = self.seen(now, client)?;
        if self.holds(client) {
            if let Some(id) = self.active_booking_of(&c.user).map(|b| b.id) {
                self.declined.insert(id);
            }
            self.release(ReleaseReason::Explicit);
            self.promote();
            return Ok(());
        }
        if c.waiting.is_some() {
            if let Some(c) = self.clients.get_mut(&client) {
                c.waiting = None;
            }
            self.emit(&c.user, Some(client), EventKind::Withdrawn);
            return Ok(());
        }
        Err(self.refuse(client, "release", Refusal::NotHoldingOrQueued))
    }

    /// The holder asks for more time: a new full limit from now, capped by the next booking of
    /// another user, only while nobody waits. Returns the new deadline.
    pub fn handle_extend(&mut self, now: Time, client: ClientId) -> Result<Time, Refusal> {
        let c = self.seen(now, client)?;
        let Some(hold) = self.hold.as_ref().filter(|h| h.client == client) else {
            return Err(self.refuse(client, "extend", Refusal::NoToken));
        };
        let current = hold.deadline;
        if self.clients.values().any(|c| c.waiting.is_some()) {
            return Err(self.refuse(client, "extend", Refusal::SomeoneWaits));
        }
        let (deadline, then) = self.walk_in_deadline(&c.user);
        if deadline <= current {
            return Err(self.refuse(client, "extend", Refusal::NothingToExtend));
        }
        if let Some(hold) = self.hold.as_mut() {
            hold.limit = self.now.plus(self.config.max_hold_ms);
        }
        self.set_deadline(deadline, then, Some(EventKind::Extended { deadline }));
        Ok(deadline)
    }

    /// An administrator takes the token (also a keep-alive).
    pub fn handle_preempt(&mut self, now: Time, client: ClientId) -> Result<Grant, Refusal> {
        let c = self.seen(now, client)?;
        if c.level < Level::Admin {
            return Err(self.refuse(
                client,
                "preempt",
                Refusal::Level {
                    needed: Level::Admin,
                    have: c.level,
                },
            ));
        }
        if self.holds(client) {
            return Ok(Grant::Held);
        }
        if self.hold.is_some() {
            self.release(ReleaseReason::Preempted);
        }
        self.grant(client, GrantReason::Preemption);
        Ok(Grant::Granted)
    }

    /// Books `[start, end)` for `user`.
    pub fn handle_book(
        &mut self,
        now: Time,
        user: &str,
        level: Level,
        start: Time,
        end: Time,
    ) -> Result<BookingId, Refusal> {
        self.advance(now);
        let checked = self.check_booking(level, start, end);
        let id = match checked {
            Ok(()) => BookingId(self.next_booking),
            Err(refusal) => {
                self.emit(
                    user,
                    None,
                    EventKind::BookingRefused {
                        refusal: refusal.clone(),
                    },
                );
                return Err(refusal);
            }
        };
        self.next_booking += 1;
        self.bookings.insert(
            id,
            Booking {
                id,
                user: user.to_string(),
                start,
                end,
            },
        );
        self.emit(user, None, EventKind::Booked { id, start, end });
        // A walk-in holder must be gone by the slot's start: bring its deadline forward.
        let cut = self.hold.as_ref().is_some_and(|h| {
            start > self.now && start < h.deadline && self.user_of(h.client) != Some(user)
        });
        if cut {
            let announce = EventKind::Curtailed { deadline: start };
            self.set_deadline(start, ReleaseReason::BookingStart, Some(announce));
        }
        self.advance(self.now);
        Ok(id)
    }

    /// Cancels booking `id` on behalf of `user` (its owner, or an administrator). A holder
    /// whose deadline the booking set gets the deadline it would have without it.
    pub fn handle_cancel_booking(
        &mut self,
        now: Time,
        user: &str,
        level: Level,
        id: BookingId,
    ) -> Result<(), Refusal> {
        self.advance(now);
        let checked = match self.bookings.get(&id) {
            None => Err(Refusal::NoSuchBooking { id }),
            Some(b) if b.user != user && level < Level::Admin => {
                Err(Refusal::NotYourBooking { id })
            }
            Some(b) if b.end <= self.now => Err(Refusal::SlotOver { id }),
            Some(b) => Ok(b.clone()),
        };
        let booking = match checked {
            Ok(booking) => booking,
            Err(refusal) => {
                self.emit(
                    user,
                    None,
                    EventKind::BookingRefused {
                        refusal: refusal.clone(),
                    },
                );
                return Err(refusal);
            }
        };
        self.bookings.remove(&id);
        self.started.remove(&id);
        self.declined.remove(&id);
        self.emit(user, None, EventKind::Cancelled { id });
        let Some(hold) = self.hold.clone() else {
            return Ok(());
        };
        let holder = self.user_of(hold.client).unwrap_or_default().to_string();
        let own_slot = hold.then == ReleaseReason::SlotEnd
            && holder == booking.user
            && booking.is_active(self.now);
        let cut_by_it = hold.then == ReleaseReason::BookingStart && hold.deadline == booking.start;
        if !(own_slot || cut_by_it) {
            return Ok(());
        }
        let limit = if own_slot {
            self.now.plus(self.config.max_hold_ms)
        } else {
            hold.limit
        };
        if let Some(h) = self.hold.as_mut() {
            h.limit = limit;
        }
        let (deadline, then) = self.capped(&holder, limit);
        if deadline != hold.deadline {
            let announce = if deadline > hold.deadline {
                EventKind::Extended { deadline }
            } else {
                EventKind::Curtailed { deadline }
            };
            self.set_deadline(deadline, then, Some(announce));
        } else if then != hold.then {
            self.set_deadline(deadline, then, None);
        }
        self.advance(self.now);
        Ok(())
    }

    /// Checks whether `client` may give a command of `class`; the outcome is audited under
    /// `command`. Also a keep-alive.
    pub fn handle_command(
        &mut self,
        now: Time,
        client: ClientId,
        command: &str,
        class: CommandClass,
    ) -> Result<(), Refusal> {
        let c = self.seen(now, client)?;
        let verdict = match class {
            CommandClass::EmergencyStop if c.level < Level::Operator => Err(Refusal::Level {
                needed: Level::Operator,
                have: c.level,
            }),
            CommandClass::EmergencyStop => Ok(()),
            CommandClass::Control if self.holds(client) => Ok(()),
            CommandClass::Control if c.level < Level::Operator => Err(Refusal::Level {
                needed: Level::Operator,
                have: c.level,
            }),
            CommandClass::Control => Err(Refusal::NoToken),
        };
        let kind = match &verdict {
            Ok(()) => EventKind::CommandAuthorized {
                command: command.to_string(),
            },
            Err(refusal) => EventKind::CommandRefused {
                command: command.to_string(),
                refusal: refusal.clone(),
            },
        };
        self.emit(&c.user, Some(client), kind);
        verdict
    }

    /// Processes everything due by `now`.
    pub fn handle_timeout(&mut self, now: Time) {
        self.advance(now);
    }

    // ---- outputs ----

    /// The next audit event, oldest first.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// When [`handle_timeout`](Self::handle_timeout) should next be called.
    pub fn poll_timeout(&self) -> Option<Time> {
        self.next_due().map(|(at, _)| at)
    }

    /// The holder, if any.
    pub fn holder(&self) -> Option<HolderView> {
        let hold = self.hold.as_ref()?;
        Some(HolderView {
            client: hold.client,
            user: self.user_of(hold.client).unwrap_or_default().to_string(),
            since: hold.since,
            deadline: hold.deadline,
            then: hold.then,
        })
    }

    /// The waiting clients, first first.
    pub fn queue(&self) -> Vec<QueueEntry> {
        let mut waiting: Vec<(Level, Time, u64, ClientId)> = self
            .clients
            .iter()
            .filter_map(|(&id, c)| c.waiting.map(|(since, order)| (c.level, since, order, id)))
            .collect();
        waiting.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        waiting
            .into_iter()
            .filter_map(|(level, since, _, id)| {
                Some(QueueEntry {
                    client: id,
                    user: self.clients.get(&id)?.user.clone(),
                    level,
                    since,
                })
            })
            .collect()
    }

    /// `client`'s position in the queue, from 1.
    pub fn position(&self, client: ClientId) -> Option<usize> {
        self.queue()
            .iter()
            .position(|e| e.client == client)
            .map(|p| p + 1)
    }

    /// A connected client.
    pub fn client(&self, client: ClientId) -> Option<ClientView> {
        self.clients.get(&client).map(|c| ClientView {
            client,
            user: c.user.clone(),
            level: c.level,
            connected_at: c.connected_at,
            last_seen: c.last_seen,
        })
    }

    /// The connected clients, by id.
    pub fn clients(&self) -> Vec<ClientView> {
        self.clients
            .keys()
            .filter_map(|&id| self.client(id))
            .collect()
    }

    /// Every booking, by start.
    pub fn bookings(&self) -> Vec<Booking> {
        let mut all: Vec<Booking> = self.bookings.values().cloned().collect();
        all.sort_by_key(|b| b.start);
        all
    }

    /// The booking numbered `id`.
    pub fn booking(&self, id: BookingId) -> Option<&Booking> {
        self.bookings.get(&id)
    }

    /// Whether `client` holds the token.
    pub fn holds(&self, client: ClientId) -> bool {
        self.hold.as_ref().is_some_and(|h| h.client == client)
    }

    // ---- internals ----

    fn emit(&mut self, user: &str, client: Option<ClientId>, kind: EventKind) {
        self.events.push_back(Event {
            at: self.now,
            user: user.to_string(),
            client,
            kind,
        });
    }

    fn refuse(&mut self, client: ClientId, request: &'static str, refusal: Refusal) -> Refusal {
        let user = self.user_of(client).unwrap_or_default().to_string();
        self.emit(
            &user,
            Some(client),
            EventKind::Refused {
                request,
                refusal: refusal.clone(),
            },
        );
        refusal
    }

    /// Advances to `now`, counts it as a keep-alive from `client`, and returns the client.
    fn seen(&mut self, now: Time, client: ClientId) -> Result<Client, Refusal> {
        self.advance(now);
        let now = self.now;
        let c = self
            .clients
            .get_mut(&client)
            .ok_or(Refusal::UnknownClient)?;
        c.last_seen = now;
        Ok(c.clone())
    }

    fn user_of(&self, client: ClientId) -> Option<&str> {
        self.clients.get(&client).map(|c| c.user.as_str())
    }

    fn active_booking_of(&self, user: &str) -> Option<&Booking> {
        self.bookings
            .values()
            .find(|b| b.user == user && b.is_active(self.now))
    }

    fn check_booking(&self, level: Level, start: Time, end: Time) -> Result<(), Refusal> {
        if !level.may_hold_token() {
            return Err(Refusal::Level {
                needed: Level::Operator,
                have: level,
            });
        }
        if end <= start {
            return Err(Refusal::EmptySlot);
        }
        if start < self.now {
            return Err(Refusal::InPast);
        }
        if end.since(start) > self.config.max_booking_ms {
            return Err(Refusal::TooLong {
                max_ms: self.config.max_booking_ms,
            });
        }
        match self
            .bookings
            .values()
            .find(|b| b.start < end && start < b.end)
        {
            Some(b) => Err(Refusal::Overlap { id: b.id }),
            None => Ok(()),
        }
    }

    /// A walk-in hold starting now: the full limit, or up to the next booking of another user.
    fn walk_in_deadline(&self, user: &str) -> (Time, ReleaseReason) {
        self.capped(user, self.now.plus(self.config.max_hold_ms))
    }

    /// `limit`, or the start of the next booking of another user before it.
    fn capped(&self, user: &str, limit: Time) -> (Time, ReleaseReason) {
        let next_booking = self
            .bookings
            .values()
            .filter(|b| b.user != user && b.start > self.now && b.start < limit)
            .map(|b| b.start)
            .min();
        match next_booking {
            Some(start) => (start, ReleaseReason::BookingStart),
            None => (limit, ReleaseReason::HoldLimit),
        }
    }

    fn grant(&mut self, client: ClientId, reason: GrantReason) {
        let Some(c) = self.clients.get_mut(&client) else {
            return;
        };
        c.waiting = None;
        let user = c.user.clone();
        let limit = match self.active_booking_of(&user) {
            Some(b) => b.end,
            None => self.now.plus(self.config.max_hold_ms),
        };
        let (deadline, then) = match self.active_booking_of(&user) {
            Some(b) => (b.end, ReleaseReason::SlotEnd),
            None => self.capped(&user, limit),
        };
        let reason = if then == ReleaseReason::SlotEnd && reason != GrantReason::Preemption {
            GrantReason::Booking
        } else {
            reason
        };
        self.hold = Some(Hold {
            client,
            reason,
            since: self.now,
            deadline,
            then,
            limit,
            pending: Vec::new(),
        });
        self.emit(&user, Some(client), EventKind::Granted { reason, deadline });
        self.set_deadline(deadline, then, None);
    }

    /// Sets the holder's deadline and the warnings still to give; warns at once when the
    /// deadline is already within the largest warning.
    fn set_deadline(&mut self, deadline: Time, then: ReleaseReason, announce: Option<EventKind>) {
        let now = self.now;
        let Some(hold) = self.hold.as_mut() else {
            return;
        };
        hold.deadline = deadline;
        hold.then = then;
        let remaining = deadline.since(now);
        hold.pending = self
            .config
            .warnings_ms
            .iter()
            .copied()
            .filter(|&w| w < remaining)
            .collect();
        let late = self.config.warnings_ms.iter().any(|&w| w >= remaining);
        let client = hold.client;
        let user = self.user_of(client).unwrap_or_default().to_string();
        if let Some(kind) = announce {
            self.emit(&user, Some(client), kind);
        }
        if late {
            self.emit(
                &user,
                Some(client),
                EventKind::Warning {
                    remaining_ms: remaining,
                    then,
                },
            );
        }
    }

    fn release(&mut self, reason: ReleaseReason) {
        if let Some(hold) = self.hold.take() {
            let user = self.user_of(hold.client).unwrap_or_default().to_string();
            self.emit(&user, Some(hold.client), EventKind::Released { reason });
        }
    }

    /// Gives a free token to the first eligible client.
    fn promote(&mut self) {
        if self.hold.is_some() {
            return;
        }
        if self.give_to_booked_user() {
            return;
        }
        if let Some(first) = self.queue().first() {
            self.grant(first.client, GrantReason::Promoted);
        }
    }

    /// During a running slot whose user is connected and does not hold the token, gives it to
    /// that user's oldest eligible client (displacing a walk-in holder). Returns whether it did.
    fn give_to_booked_user(&mut self) -> bool {
        let Some(booking) = self
            .bookings
            .values()
            .find(|b| b.is_active(self.now))
            .cloned()
        else {
            return false;
        };
        if self.declined.contains(&booking.id) || !self.booked_user_may_displace() {
            return false;
        }
        let Some(client) = self
            .clients
            .iter()
            .filter(|(_, c)| c.user == booking.user && c.level.may_hold_token())
            .min_by_key(|(id, c)| (c.connected_at, **id))
            .map(|(&id, _)| id)
        else {
            return false;
        };
        if self.hold.is_some() {
            self.release(ReleaseReason::BookingStart);
        }
        self.grant(client, GrantReason::Booking);
        true
    }

    /// Whether the user of the running slot may take the token from its holder now: not
    /// from one of its own sessions, nor from an administrator who pre-empted.
    fn booked_user_may_displace(&self) -> bool {
        let Some(booking) = self.bookings.values().find(|b| b.is_active(self.now)) else {
            return false;
        };
        match &self.hold {
            None => true,
            Some(h) => {
                h.reason != GrantReason::Preemption
                    && self.user_of(h.client) != Some(booking.user.as_str())
            }
        }
    }

    fn remove_client(&mut self, client: ClientId, reason: DisconnectReason) {
        if self.holds(client) {
            self.release(match reason {
                DisconnectReason::Logout => ReleaseReason::Logout,
                DisconnectReason::TimedOut => ReleaseReason::TimedOut,
            });
        }
        if let Some(c) = self.clients.remove(&client) {
            self.emit(&c.user, Some(client), EventKind::Disconnected { reason });
        }
        self.promote();
    }

    fn next_due(&self) -> Option<(Time, Due)> {
        let lapse = self
            .config
            .keep_alive_ms
            .saturating_add(self.config.grace_ms);
        let expiries = self
            .clients
            .iter()
            .map(|(&id, c)| (c.last_seen.plus(lapse), Due::Expiry(id)));
        let hold = self.hold.iter().flat_map(|h| {
            std::iter::once((h.deadline, Due::HoldDeadline)).chain(
                h.pending
                    .iter()
                    .map(|&w| (h.deadline.plus(-w), Due::Warning(w))),
            )
        });
        let starts = self
            .bookings
            .values()
            .filter(|b| !self.started.contains(&b.id))
            .map(|b| (b.start, Due::BookingStart(b.id)));
        expiries.chain(hold).chain(starts).min()
    }

    /// Processes everything due by `now` in time order, then moves the clock to `now` (never
    /// backwards).
    fn advance(&mut self, now: Time) {
        while let Some((at, due)) = self.next_due() {
            if at > now {
                break;
            }
            self.now = self.now.max(at);
            match due {
                Due::Expiry(client) => self.remove_client(client, DisconnectReason::TimedOut),
                Due::HoldDeadline => {
                    let then = self
                        .hold
                        .as_ref()
                        .map_or(ReleaseReason::HoldLimit, |h| h.then);
                    self.release(then);
                    self.promote();
                }
                Due::BookingStart(id) => {
                    self.started.insert(id);
                    self.start_booking(id);
                }
                Due::Warning(w) => {
                    let now = self.now;
                    if let Some(hold) = self.hold.as_mut() {
                        hold.pending.retain(|&p| p != w);
                        let (client, remaining, then) =
                            (hold.client, hold.deadline.since(now), hold.then);
                        let user = self.user_of(client).unwrap_or_default().to_string();
                        self.emit(
                            &user,
                            Some(client),
                            EventKind::Warning {
                                remaining_ms: remaining,
                                then,
                            },
                        );
                    }
                }
            }
        }
        self.now = self.now.max(now);
    }

    fn start_booking(&mut self, id: BookingId) {
        let Some(booking) = self.bookings.get(&id).cloned() else {
            return;
        };
        if !booking.is_active(self.now) {
            return;
        }
        let holder_is_booked = self
            .hold
            .as_ref()
            .is_some_and(|h| self.user_of(h.client) == Some(booking.user.as_str()));
        let already_to_end = self
            .hold
            .as_ref()
            .is_some_and(|h| h.deadline == booking.end);
        if holder_is_booked && !already_to_end {
            // The booked user already holds the token (a walk-in hold or the slot before):
            // it now lasts to this slot's end.
            if let Some(hold) = self.hold.as_mut() {
                hold.limit = booking.end;
            }
            let announce = EventKind::Extended {
                deadline: booking.end,
            };
            self.set_deadline(booking.end, ReleaseReason::SlotEnd, Some(announce));
        } else if !holder_is_booked {
            self.give_to_booked_user();
        }
    }
}

#[cfg(test)]
mod tests;
