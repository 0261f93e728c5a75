//! The impairment engine of one direction of one flow: a sans-IO, seeded discrete-event model.
//!
//! Pipeline per arrival, in netem's order:
//! `oversize check -> duplicate -> loss -> corruption -> held limit -> [FIFO steps] ->
//! reorder/delay -> [link: rate + bounded queue, shared with cross traffic] -> release queue`.
//!
//! The held limit ([`HeldLimit`]) bounds what the engine keeps in memory: every packet copy
//! waits inside it until its release, so a long delay at a high rate (30 s at 20 000
//! datagrams/s of 60 kB is 36 GB) would otherwise grow without bound until the allocator
//! fails. It sits where netem checks its `limit` (after corruption, before the delay is
//! drawn) and drops at the tail, counted as `held-limit`; unlike the link's `limit-packets`
//! it is a resource bound of the process, not part of the modelled network, so it is on by
//! default ([`HeldLimit::DEFAULT`]) and set apart from the profile
//! ([`Impairment::set_held_limit`]).
//!
//! Duplication and loss interact exactly as in `netem_enqueue`: a duplicated packet whose loss
//! draw fires is delivered once (the loss only cancels the copy), and the copy of a packet that
//! survived goes through loss, corruption and the rest again on its own (it is never duplicated
//! again).
//!
//! Time is whatever the caller says it is (`Timestamp<S>`, nanoseconds), so the same engine runs
//! behind the relay's real-time release thread and inside the virtual-time testbed. The engine
//! is lazy: events inside it (packets leaving the delay stage for the link, cross traffic,
//! schedule switches) are processed in time order when the caller next hands it a `now`. Packets
//! waiting for release sit in a binary heap keyed by `(release time, arrival seq, copy)`, so
//! ties leave in arrival order.

use core::cmp::Ordering;
use core::marker::PhantomData;
use std::collections::{BinaryHeap, VecDeque};

use ncs_protocol::time::{Local, Timescale, Timestamp};
use rand::Rng;

use crate::correlated::CorrelatedChance;
use crate::delay::{DelayModel, DelaySample};
use crate::link::Link;
use crate::loss::LossModel;
use crate::profile::{ConfigError, Profile, ScheduleConfig, StepDropMode, StepDropSelect};
use crate::rng::{StageRng, Stream, stream};
use crate::schedule::Scheduler;
use crate::stats::{DropCause, Fate, LogRecord, Stats};

/// How much cross-traffic history can matter to the link: after an idle gap longer than this,
/// the background process restarts this long before the next event (see `Link`).
const CROSS_MEMORY_NS: i64 = 10_000_000_000;

/// The most an engine holds at once: packet copies, and payload bytes, inside it (step FIFO,
/// delay line, link and release queues together). An arrival beyond either bound is dropped
/// (cause [`DropCause::HeldLimit`]); what is inside keeps its release time.
///
/// The byte bound counts payload bytes only. Each held copy also costs about 100 bytes of
/// bookkeeping (its heap entry and metadata; up to twice that while a heap's storage grows),
/// so the default's 1 000 000 packets add at most about 200 MB to its 256 MiB of payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct HeldLimit {
    /// Packet copies held at most.
    pub packets: usize,
    /// Payload bytes held at most.
    pub bytes: u64,
}

impl HeldLimit {
    /// 1 000 000 packets and 256 MiB of payload: far above any experiment of the thesis
    /// (100 ms of delay at 50 000 datagrams/s holds 5 000), and small enough that a relay
    /// on a small host fails by dropping, counted, instead of by running out of memory.
    pub const DEFAULT: HeldLimit = HeldLimit {
        packets: 1_000_000,
        bytes: 256 << 20,
    };
}

impl Default for HeldLimit {
    fn default() -> Self {
        HeldLimit::DEFAULT
    }
}

/// A packet inside the engine.
#[derive(Debug)]
struct InFlight<M> {
    payload: Vec<u8>,
    meta: M,
    seq: u64,
    duplicate: bool,
    corrupted: bool,
    arrival: i64,
    profile: usize,
}

/// A packet waiting in a time-ordered heap.
#[derive(Debug)]
struct Timed<M> {
    time: i64,
    packet: InFlight<M>,
}

impl<M> Timed<M> {
    fn key(&self) -> (i64, u64, bool) {
        (self.time, self.packet.seq, self.packet.duplicate)
    }
}
impl<M> PartialEq for Timed<M> {
    fn eq(&self, other: &Self) -> bool {
        self.key() == other.key()
    }
}
impl<M> Eq for Timed<M> {}
impl<M> PartialOrd for Timed<M> {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl<M> Ord for Timed<M> {
    fn cmp(&self, other: &Self) -> Ordering {
        // BinaryHeap is a max-heap: reverse, so the earliest (time, seq) is on top.
        other.key().cmp(&self.key())
    }
}

/// netem's reorder-with-gap counter.
#[derive(Debug, Clone)]
struct Reorder {
    chance: CorrelatedChance,
    enabled: bool,
    gap: u32,
    counter: u32,
}

impl Reorder {
    /// True when this packet is sent at once (netem: "put at the front of the queue").
    fn jumps(&mut self) -> bool {
        // netem_enqueue: `gap == 0 || counter < gap - 1 || reorder < crandom` => delay it;
        // the random draw is made only for candidates.
        if !self.enabled || self.counter < self.gap - 1 || !self.chance.happens() {
            self.counter = self.counter.saturating_add(1);
            false
        } else {
            self.counter = 0;
            true
        }
    }
}

/// The per-profile decision state (each profile keeps its own streams and chains, so switching
/// away and back resumes them).
#[derive(Debug, Clone)]
struct ProfileState {
    profile: Profile,
    duplicate: CorrelatedChance,
    loss: LossModel,
    corrupt: CorrelatedChance,
    reorder: Reorder,
    delay: DelayModel,
    index: usize,
    seed: u64,
}

impl ProfileState {
    fn new(profile: Profile, seed: u64, index: usize) -> Result<Self, ConfigError> {
        profile.check()?;
        let s = |which| stream(seed, index, which);
        Ok(ProfileState {
            duplicate: CorrelatedChance::new(
                profile.duplicate.probability.fraction(),
                profile.duplicate.correlation.fraction(),
                s(Stream::Duplicate),
            ),
            loss: LossModel::new(&profile.loss, s(Stream::Loss))?,
            corrupt: CorrelatedChance::new(
                profile.corrupt.probability.fraction(),
                profile.corrupt.correlation.fraction(),
                s(Stream::Corrupt),
            ),
            reorder: Reorder {
                chance: CorrelatedChance::new(
                    profile.reorder.probability.fraction(),
                    profile.reorder.correlation.fraction(),
                    s(Stream::Reorder),
                ),
                enabled: !profile.reorder.probability.is_zero(),
                gap: profile.reorder.gap.max(1),
                counter: 0,
            },
            delay: DelayModel::new(&profile.delay, s(Stream::Delay))?,
            profile,
            index,
            seed,
        })
    }

    fn cross_rng(&self) -> StageRng {
        stream(self.seed, self.index, Stream::CrossTraffic)
    }
}

/// What happened to an arriving packet right away.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub enum ArrivalOutcome {
    /// Accepted into the pipeline as `copies` copies (2 when duplicated and both within the
    /// held limit). A copy can still be dropped later by the step channel or the link queue;
    /// the counters and the log say so.
    Accepted {
        /// Arrival sequence number within this flow direction.
        seq: u64,
        /// Copies accepted.
        copies: u8,
    },
    /// Dropped on arrival.
    Dropped {
        /// Arrival sequence number.
        seq: u64,
        /// Why.
        cause: DropCause,
    },
}

/// A packet leaving the engine.
#[derive(Debug)]
pub struct Released<M, S: Timescale = Local> {
    /// The (possibly corrupted) datagram.
    pub payload: Vec<u8>,
    /// The caller's metadata given at arrival.
    pub meta: M,
    /// Arrival sequence number (copies share it).
    pub seq: u64,
    /// Arrival time.
    pub arrival: Timestamp<S>,
    /// The scheduled release time (the caller may be late; this is the model's time).
    pub release: Timestamp<S>,
    /// True for a duplicate copy.
    pub duplicate: bool,
    /// True when a bit was flipped.
    pub corrupted: bool,
}

/// The impairment engine for one direction of one flow.
///
/// Drive it with:
/// 1. [`Impairment::handle_arrival`] for every received datagram (never blocks, never sleeps);
/// 2. [`Impairment::poll_release`] until it returns `None`, whenever the time is at or after
///    [`Impairment::next_release_time`], and after each arrival;
/// 3. sleep until `next_release_time()` (or the next arrival).
///
/// ```
/// use ncs_protocol::time::LocalTime;
/// use netem_relay::{Impairment, Profile};
///
/// let profile: Profile = toml::from_str("[delay]\nbase = \"10ms\"").unwrap();
/// let mut relay = Impairment::<(), ncs_protocol::time::Local>::new(profile, 42).unwrap();
/// let t0 = LocalTime::from_nanos(0);
/// let _ = relay.handle_arrival(t0, vec![1, 2, 3], ());
/// assert!(relay.poll_release(t0).is_none());
/// let due = relay.next_release_time().unwrap();
/// assert_eq!(due.as_nanos(), 10_000_000);
/// let out = relay.poll_release(due).unwrap();
/// assert_eq!(out.payload, [1, 2, 3]);
/// ```
#[derive(Debug)]
pub struct Impairment<M = (), S: Timescale = Local> {
    profiles: Vec<ProfileState>,
    scheduler: Scheduler,
    active: usize,
    step_fifo: VecDeque<InFlight<M>>,
    step_rng: StageRng,
    delay_line: BinaryHeap<Timed<M>>,
    link: Link,
    release: BinaryHeap<Timed<M>>,
    last_entry: i64,
    clock: i64,
    started: bool,
    next_seq: u64,
    max_released_seq: Option<u64>,
    stats: Stats,
    log: Option<Vec<LogRecord>>,
    seed: u64,
    next_profile_id: usize,
    held_limit: HeldLimit,
    /// Payload bytes of every copy inside (`held()` counts the copies).
    held_bytes: u64,
    scale: PhantomData<S>,
}

impl<M: Clone, S: Timescale> Impairment<M, S> {
    /// An engine applying one profile, seeded.
    pub fn new(profile: Profile, seed: u64) -> Result<Self, ConfigError> {
        let state = ProfileState::new(profile, seed, 0)?;
        Ok(Self::from_parts(vec![state], Scheduler::Fixed, 0, seed))
    }

    /// An engine following a schedule of profiles; schedule times count from `origin`.
    pub fn with_schedule(
        schedule: ScheduleConfig,
        seed: u64,
        origin: Timestamp<S>,
    ) -> Result<Self, ConfigError> {
        schedule.check()?;
        let names: Vec<String> = schedule.profiles.keys().cloned().collect();
        let mut states = Vec::with_capacity(names.len());
        for (index, name) in names.iter().enumerate() {
            let profile = schedule.profiles[name].clone();
            states.push(ProfileState::new(profile, seed, index)?);
        }
        let (scheduler, first) = Scheduler::new(&schedule, &names, origin.as_nanos())?;
        Ok(Self::from_parts(states, scheduler, first, seed))
    }

    fn from_parts(
        profiles: Vec<ProfileState>,
        scheduler: Scheduler,
        active: usize,
        seed: u64,
    ) -> Self {
        let next_profile_id = profiles.len();
        let mut link = Link::default();
        let cross = profiles[active].cross_rng();
        link.configure(profiles[active].profile.link.as_ref(), || cross);
        Impairment {
            profiles,
            scheduler,
            active,
            step_fifo: VecDeque::new(),
            step_rng: stream(seed, 0, Stream::StepFifo),
            delay_line: BinaryHeap::new(),
            link,
            release: BinaryHeap::new(),
            last_entry: i64::MIN,
            clock: i64::MIN,
            started: false,
            next_seq: 0,
            max_released_seq: None,
            stats: Stats::default(),
            log: None,
            seed,
            next_profile_id,
            held_limit: HeldLimit::DEFAULT,
            held_bytes: 0,
            scale: PhantomData,
        }
    }

    /// Keep a per-packet ground-truth log (see [`Impairment::take_log`]).
    pub fn enable_log(&mut self, enabled: bool) {
        self.log = enabled.then(Vec::new);
    }

    /// The log records since the last call (empty unless enabled).
    pub fn take_log(&mut self) -> Vec<LogRecord> {
        self.log.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// The counters.
    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    /// Packets (copies) still inside the engine.
    pub fn held(&self) -> usize {
        self.step_fifo.len() + self.delay_line.len() + self.release.len()
    }

    /// Payload bytes of the copies still inside the engine.
    pub fn held_bytes(&self) -> u64 {
        self.held_bytes
    }

    /// The bound on what the engine holds.
    pub fn held_limit(&self) -> HeldLimit {
        self.held_limit
    }

    /// Changes the bound on what the engine holds (default [`HeldLimit::DEFAULT`]). A bound
    /// below what is inside evicts nothing: arrivals are dropped until enough has left.
    pub fn set_held_limit(&mut self, limit: HeldLimit) {
        self.held_limit = limit;
    }

    /// The profile in force.
    pub fn profile(&self) -> &Profile {
        &self.profiles[self.active].profile
    }

    /// Replace the schedule by one profile from `now` on (live reconfiguration). Packets
    /// already inside keep their release times.
    pub fn set_profile(&mut self, now: Timestamp<S>, profile: Profile) -> Result<(), ConfigError> {
        // Fresh random streams for the new profile; the old profiles are no longer reachable
        // (the schedule is gone), so they are dropped: reconfiguring forever costs no memory.
        let state = ProfileState::new(profile, self.seed, self.next_profile_id)?;
        let t = self.observe(now);
        self.sync(t);
        self.next_profile_id += 1;
        self.profiles = vec![state];
        self.scheduler = Scheduler::Fixed;
        self.active = 0;
        self.stats.profile_switches += 1;
        self.apply_profile(t);
        Ok(())
    }

    /// A datagram arrived at `now`.
    pub fn handle_arrival(
        &mut self,
        now: Timestamp<S>,
        payload: Vec<u8>,
        meta: M,
    ) -> ArrivalOutcome {
        let t = self.observe(now);
        self.sync(t);
        let seq = self.next_seq;
        self.next_seq += 1;
        self.stats.arrivals += 1;
        if let Some(next) = self.scheduler.on_arrival(seq) {
            self.switch_to(next, t);
        }
        let p = self.active;
        let packet = InFlight {
            payload,
            meta,
            seq,
            duplicate: false,
            corrupted: false,
            arrival: t,
            profile: self.profiles[p].index,
        };
        if packet.payload.len() > self.profiles[p].profile.max_packet_size {
            self.drop_packet(&packet, DropCause::Oversize);
            return ArrivalOutcome::Dropped {
                seq,
                cause: DropCause::Oversize,
            };
        }
        let state = &mut self.profiles[p];
        let duplicated = state.duplicate.happens();
        let lost = state.loss.is_lost();
        if lost && !duplicated {
            self.drop_packet(&packet, DropCause::LossModel);
            return ArrivalOutcome::Dropped {
                seq,
                cause: DropCause::LossModel,
            };
        }
        // A duplicate whose original drew a loss is simply not made (netem: `--count`).
        let copy = (duplicated && !lost).then(|| InFlight {
            payload: packet.payload.clone(),
            meta: packet.meta.clone(),
            duplicate: true,
            ..packet
        });
        let mut accepted: [Option<InFlight<M>>; 2] = [Some(packet), None];
        if let Some(copy) = copy {
            self.stats.duplicated += 1;
            if self.profiles[p].loss.is_lost() {
                self.drop_packet(&copy, DropCause::LossModel);
            } else {
                accepted[1] = Some(copy);
            }
        }
        for packet in accepted.iter_mut().flatten() {
            self.maybe_corrupt(packet);
        }
        let step_channel = self.profiles[p].profile.step_fifo.is_some();
        let mut entered: u8 = 0;
        for packet in accepted.into_iter().flatten() {
            if !self.has_room_for(packet.payload.len()) {
                self.drop_packet(&packet, DropCause::HeldLimit);
                continue;
            }
            self.held_bytes += packet.payload.len() as u64;
            entered += 1;
            if step_channel {
                self.step_fifo.push_back(packet);
            } else {
                self.delay_stage(packet, t);
            }
        }
        if entered == 0 {
            return ArrivalOutcome::Dropped {
                seq,
                cause: DropCause::HeldLimit,
            };
        }
        if step_channel {
            self.step_channel(t);
        }
        ArrivalOutcome::Accepted {
            seq,
            copies: entered,
        }
    }

    /// The next packet due at or before `now`, if any. Call until `None`.
    pub fn poll_release(&mut self, now: Timestamp<S>) -> Option<Released<M, S>> {
        let t = self.observe(now);
        self.sync(t);
        if self.release.peek().is_none_or(|top| top.time > t) {
            return None;
        }
        let Timed { time, packet } = self.release.pop()?;
        self.held_bytes = self.held_bytes.saturating_sub(packet.payload.len() as u64);
        let delay = time.saturating_sub(packet.arrival);
        self.stats.forwarded += 1;
        self.stats.forwarded_bytes += packet.payload.len() as u64;
        self.stats.delay.record(delay);
        match self.max_released_seq {
            Some(max) if packet.seq < max => self.stats.reordered_on_output += 1,
            _ => self.max_released_seq = Some(packet.seq),
        }
        if let Some(log) = &mut self.log {
            log.push(LogRecord {
                seq: packet.seq,
                duplicate: packet.duplicate,
                arrival_ns: packet.arrival,
                release_ns: Some(time),
                fate: Fate::Forwarded,
                applied_delay_ns: Some(delay),
                len: packet.payload.len(),
                corrupted: packet.corrupted,
                profile: packet.profile,
            });
        }
        Some(Released {
            payload: packet.payload,
            meta: packet.meta,
            seq: packet.seq,
            arrival: Timestamp::from_nanos(packet.arrival),
            release: Timestamp::from_nanos(time),
            duplicate: packet.duplicate,
            corrupted: packet.corrupted,
        })
    }

    /// When to call [`Impairment::poll_release`] next: no packet leaves before this time (one
    /// may leave later, when this is the time a packet reaches the link and must queue).
    pub fn next_release_time(&self) -> Option<Timestamp<S>> {
        let mut next = self.release.peek().map(|t| t.time);
        let mut consider = |t: Option<i64>| {
            if let Some(t) = t {
                next = Some(next.map_or(t, |n| n.min(t)));
            }
        };
        consider(self.delay_line.peek().map(|t| t.time));
        if !self.step_fifo.is_empty() {
            // A timed switch to a profile without the step channel flushes it.
            consider(self.scheduler.next_switch_time());
        }
        next.map(Timestamp::from_nanos)
    }

    // --- internals -----------------------------------------------------------------------

    /// Take a caller's `now`, never letting the model's clock run backwards.
    fn observe(&mut self, now: Timestamp<S>) -> i64 {
        let t = now.as_nanos().max(self.clock);
        if !self.started {
            self.started = true;
            self.link.start_cross(t);
        }
        self.clock = t;
        t
    }

    /// Run the internal events (timed switches, link entries, cross traffic) up to `t`.
    fn sync(&mut self, t: i64) {
        if self.delay_line.is_empty() && self.step_fifo.is_empty() {
            // Nothing inside can feel the profiles in between: jump to the last boundary,
            // so a long idle period (or a virtual-time jump) costs one switch, not thousands.
            self.scheduler.fast_forward(t);
        }
        loop {
            match self.scheduler.next_switch_time() {
                Some(switch) if switch <= t => {
                    self.advance_link(switch);
                    if let Some(next) = self.scheduler.take_switch() {
                        self.switch_to(next, switch);
                    }
                }
                _ => break,
            }
        }
        self.advance_link(t);
    }

    fn advance_link(&mut self, t: i64) {
        loop {
            let packet_at = self.delay_line.peek().map(|p| p.time).filter(|&pt| pt <= t);
            // Cross traffic is simulated as time passes (cheap, amortised), but a long jump
            // (idle relay, virtual time) restarts it shortly before the next point that
            // matters instead of replaying hours of background packets nobody can observe.
            let horizon = packet_at.unwrap_or(t);
            self.link.skip_stale_cross(horizon, CROSS_MEMORY_NS);
            let cross_at = self.link.next_cross().filter(|&ct| ct <= horizon);
            match (packet_at, cross_at) {
                (Some(pt), Some(ct)) if ct < pt => self.cross_arrival(),
                (None, Some(_)) => self.cross_arrival(),
                (Some(_), _) => {
                    let Some(Timed { time, packet }) = self.delay_line.pop() else {
                        break;
                    };
                    match self.link.offer(time, packet.payload.len()) {
                        Ok(depart) => self.release.push(Timed {
                            time: depart,
                            packet,
                        }),
                        Err(cause) => self.discard_held(&packet, cause),
                    }
                }
                (None, None) => break,
            }
        }
    }

    fn cross_arrival(&mut self) {
        self.stats.cross_offered += 1;
        if self.link.offer_cross() {
            self.stats.cross_dropped += 1;
        }
    }

    fn switch_to(&mut self, index: usize, t: i64) {
        if index == self.active {
            return;
        }
        self.stats.profile_switches += 1;
        self.active = index;
        self.apply_profile(t);
    }

    /// Install the active profile's link, and flush what its absence of stages releases.
    fn apply_profile(&mut self, t: i64) {
        let index = self.active;
        let state = &self.profiles[index];
        let cross = state.cross_rng();
        let had_link = self.link.is_active();
        self.link.configure(state.profile.link.as_ref(), || cross);
        self.link.start_cross(t);
        if had_link && !self.link.is_active() {
            // No link any more: whatever waited to enter it leaves at its entry time.
            while let Some(waiting) = self.delay_line.pop() {
                self.release.push(waiting);
            }
        }
        if self.profiles[index].profile.step_fifo.is_none() {
            while let Some(held) = self.step_fifo.pop_front() {
                self.delay_stage(held, t);
            }
        }
    }

    fn maybe_corrupt(&mut self, packet: &mut InFlight<M>) {
        let state = &mut self.profiles[self.active];
        if state.corrupt.happens() && !packet.payload.is_empty() {
            let rng = state.corrupt.rng();
            let byte = rng.random_range(0..packet.payload.len());
            let bit = rng.random_range(0..8u32);
            packet.payload[byte] ^= 1 << bit;
            packet.corrupted = true;
            self.stats.corrupted += 1;
        }
    }

    /// The thesis's FIFO step channel, after the arrival was pushed.
    fn step_channel(&mut self, t: i64) {
        let Some(config) = self.profiles[self.active].profile.step_fifo else {
            return;
        };
        let p = config.drop_probability.fraction();
        if p > 0.0 {
            match config.drop_mode {
                StepDropMode::AtMostOnePerArrival => {
                    if !self.step_fifo.is_empty() && self.step_rng.random::<f64>() < p {
                        let index = match config.drop_selects {
                            StepDropSelect::Newest => self.step_fifo.len() - 1,
                            StepDropSelect::Oldest => 0,
                            StepDropSelect::Random => {
                                self.step_rng.random_range(0..self.step_fifo.len())
                            }
                        };
                        if let Some(dropped) = self.step_fifo.remove(index) {
                            self.discard_held(&dropped, DropCause::StepFifo);
                        }
                    }
                }
                StepDropMode::EachEntry => {
                    let mut kept = VecDeque::with_capacity(self.step_fifo.len());
                    while let Some(entry) = self.step_fifo.pop_front() {
                        if self.step_rng.random::<f64>() < p {
                            self.discard_held(&entry, DropCause::StepFifo);
                        } else {
                            kept.push_back(entry);
                        }
                    }
                    self.step_fifo = kept;
                }
            }
        }
        while self.step_fifo.len() > config.depth {
            if let Some(oldest) = self.step_fifo.pop_front() {
                self.delay_stage(oldest, t);
            }
        }
    }

    /// Reorder and delay a packet leaving the earlier stages at `t`.
    fn delay_stage(&mut self, packet: InFlight<M>, t: i64) {
        let state = &mut self.profiles[self.active];
        let preserve = state.profile.delay.preserve_order;
        let mut entry = if state.reorder.jumps() {
            self.stats.reorder_jumps += 1;
            t
        } else {
            match state.delay.sample() {
                DelaySample::Delay(d) => t.saturating_add(d),
                DelaySample::Lost => {
                    self.discard_held(&packet, DropCause::Trace);
                    return;
                }
            }
        };
        if preserve {
            entry = entry.max(self.last_entry);
        }
        self.last_entry = self.last_entry.max(entry);
        let timed = Timed {
            time: entry,
            packet,
        };
        if self.link.is_active() {
            self.delay_line.push(timed);
        } else {
            self.release.push(timed);
        }
    }

    /// Whether one more copy of `len` payload bytes stays within the held limit.
    fn has_room_for(&self, len: usize) -> bool {
        self.held() < self.held_limit.packets
            && self.held_bytes.saturating_add(len as u64) <= self.held_limit.bytes
    }

    /// Drops a copy that was inside the engine (counted in `held_bytes`).
    fn discard_held(&mut self, packet: &InFlight<M>, cause: DropCause) {
        self.held_bytes = self.held_bytes.saturating_sub(packet.payload.len() as u64);
        self.drop_packet(packet, cause);
    }

    /// Counts (and logs) a dropped copy; [`Impairment::discard_held`] for one that was inside.
    fn drop_packet(&mut self, packet: &InFlight<M>, cause: DropCause) {
        self.stats.dropped.count(cause);
        if let Some(log) = &mut self.log {
            log.push(LogRecord {
                seq: packet.seq,
                duplicate: packet.duplicate,
                arrival_ns: packet.arrival,
                release_ns: None,
                fate: Fate::Dropped(cause),
                applied_delay_ns: None,
                len: packet.payload.len(),
                corrupted: packet.corrupted,
                profile: packet.profile,
            });
        }
    }
}
