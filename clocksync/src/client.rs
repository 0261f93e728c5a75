//! The client core: schedules requests, matches replies, estimates, publishes a blended clock.
//!
//! Drive it like quinn's `Connection`: the shell owns the socket and the clock, and
//!
//! 1. calls [`Client::handle_timeout`] when [`Client::poll_timeout`] says so (and once at
//!    start), reading the local clock right before the call;
//! 2. calls [`Client::handle_reply`] for every datagram that decodes as a reply, with its
//!    receive timestamp (kernel if possible) and source address;
//! 3. after either, drains [`Client::poll_action`] and executes the actions: `Send` the request
//!    *immediately* (its `client_send` stamp is the `now` it was created with), log or report
//!    the others.
//!
//! ```no_run
//! # use clocksync::client::{Client, ClientAction, ClientConfig};
//! # use ncs_protocol::time::LocalTime;
//! # fn now() -> LocalTime { LocalTime::from_nanos(0) }
//! # fn send(_: &clocksync::messages::TimeRequest) {}
//! # let server = "127.0.0.1:1234".parse().unwrap();
//! let mut client = Client::new(ClientConfig::default(), server, now())?;
//! loop {
//!     client.handle_timeout(now());
//!     // ... wait for a reply until client.poll_timeout(); on one:
//!     //     client.handle_reply(rx_stamp, from, &reply) (errors are counted; log and go on)
//!     while let Some(action) = client.poll_action() {
//!         match action {
//!             ClientAction::Send(request) => send(&request),
//!             ClientAction::NewEstimate { .. } => { /* publish client.clock() */ }
//!             ClientAction::EstimateFailed(_) | ClientAction::ServerNotAnswering { .. } => {}
//!         }
//!     }
//!     # break;
//! }
//! # Ok::<(), clocksync::client::ConfigError>(())
//! ```
//!
//! Replies are matched to requests by the echoed send stamp `t1`, as the wire protocol does
//! (`ncs_protocol::ClockReply` carries no other id): the core makes every `t1` it issues
//! strictly larger than the previous one, so it identifies its request uniquely, and a forger
//! would have to guess it to the nanosecond.
//!
//! Bad input never panics and never corrupts the window: each kind of bad reply is a
//! [`ReplyError`] variant, counted in [`ClientCounters`], and dropped. Why a reply that arrives
//! after a newer one is dropped although its four stamps are self-consistent: with requests
//! 10 ms apart it was overtaken, so its round trip is long and the gate would reject it anyway,
//! and accepting out-of-order replies would let a replayed old reply in.

use std::collections::{BTreeMap, VecDeque};
use std::net::SocketAddr;

use ncs_protocol::time::{LocalTime, RefTime, TimeDelta};
use serde::{Deserialize, Serialize};

use crate::blend::{BlendConfig, BlendedClock, Installed};
use crate::estimator::{Estimate, EstimateError, EstimatorConfig, estimate};
use crate::messages::{TimeReply, TimeRequest};
use crate::sample::{Sample, SampleError};

/// When to (re-)estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum Schedule {
    /// One burst, one estimate, then done (the `probe` command).
    Once,
    /// A burst every `every_ns` (the thesis: 100 samples every 10 minutes).
    Periodic {
        /// Time from the start of one burst to the start of the next.
        every_ns: i64,
    },
    /// Requests forever; refit over a sliding window of the last `samples` exchanges.
    Continuous {
        /// Time between refits.
        refit_every_ns: i64,
    },
}

/// Client tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ClientConfig {
    /// Exchanges per burst (or the sliding window's length).
    #[serde(default = "default_samples")]
    pub samples: usize,
    /// Mean time between requests: slots are `interval × requests-per-slot` apart, so that
    /// `samples` requests always span about `samples × interval` (the thesis: 100 requests,
    /// thesis §2.2.2; 10 ms apart, a window of about 1 s, is this project's choice).
    #[serde(default = "default_interval_ns")]
    pub interval_ns: i64,
    /// Requests sent back to back in each slot (each one a sample). With 2 (the default), the
    /// second request of a pair finds the client's sending path warm (caches, a CPU just out
    /// of idle), as the server's reply always does, which removes a systematic path asymmetry
    /// of several µs on this VM; 1 is the thesis's plain schedule. See `docs/clocksync.md`.
    #[serde(default = "default_requests_per_slot")]
    pub requests_per_slot: usize,
    /// A reply later than this after its request is dropped (100 ms; not in the thesis, this
    /// project's choice).
    #[serde(default = "default_reply_timeout_ns")]
    pub reply_timeout_ns: i64,
    /// With requests outstanding and no valid reply for this long, the server is reported as
    /// not answering (in [`Schedule::Once`] that ends the client).
    #[serde(default = "default_give_up_after_ns")]
    pub give_up_after_ns: i64,
    /// When to estimate.
    #[serde(default = "default_schedule")]
    pub schedule: Schedule,
    /// The estimator.
    #[serde(default)]
    pub estimator: EstimatorConfig,
    /// How new estimates replace old ones.
    #[serde(default)]
    pub blend: BlendConfig,
    /// A new estimate that disagrees with the one in force by more than this many times the
    /// sum of their error bounds (at the new estimate's instant) is refused and counted, and
    /// the one in force stays: two honest estimates agree within their bounds, so one of
    /// them is wrong, and the new one, from a single window of replies, is the one a forger
    /// can make. At least 1. The allowed band grows as the estimate in force ages (its bound
    /// grows with its rate bound), so this catches a forged shift soon after a good estimate,
    /// not a forger who keeps at it: only the key keeps forged replies out.
    #[serde(default = "default_consistency_factor")]
    pub consistency_factor: f64,
}

fn default_samples() -> usize {
    100
}
fn default_interval_ns() -> i64 {
    10_000_000
}
fn default_requests_per_slot() -> usize {
    2
}
fn default_reply_timeout_ns() -> i64 {
    100_000_000
}
fn default_give_up_after_ns() -> i64 {
    1_000_000_000
}
fn default_consistency_factor() -> f64 {
    10.0
}
fn default_schedule() -> Schedule {
    Schedule::Periodic {
        every_ns: 600_000_000_000,
    }
}

impl Default for ClientConfig {
    fn default() -> Self {
        ClientConfig {
            samples: default_samples(),
            interval_ns: default_interval_ns(),
            requests_per_slot: default_requests_per_slot(),
            reply_timeout_ns: default_reply_timeout_ns(),
            give_up_after_ns: default_give_up_after_ns(),
            schedule: default_schedule(),
            estimator: EstimatorConfig::default(),
            blend: BlendConfig::default(),
            consistency_factor: default_consistency_factor(),
        }
    }
}

/// A client configuration that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A duration that must be positive is not.
    #[error("`{0}` must be positive")]
    NotPositive(&'static str),
    /// `consistency-factor` is below 1 or not a number.
    #[error("consistency-factor = {0}: expected a number of at least 1")]
    ConsistencyFactor(f64),
    /// Fewer samples per burst than the estimator needs.
    #[error("samples = {samples} is below the estimator's min-samples = {min}")]
    TooFewSamples {
        /// Configured samples.
        samples: usize,
        /// The estimator's minimum.
        min: usize,
    },
}

impl ClientConfig {
    /// Semantic checks (parse errors are serde's).
    pub fn check(&self) -> Result<(), ConfigError> {
        let positive = [
            ("interval-ns", self.interval_ns),
            ("reply-timeout-ns", self.reply_timeout_ns),
            ("give-up-after-ns", self.give_up_after_ns),
        ];
        for (name, v) in positive {
            if v <= 0 {
                return Err(ConfigError::NotPositive(name));
            }
        }
        match self.schedule {
            Schedule::Periodic { every_ns } if every_ns <= 0 => {
                return Err(ConfigError::NotPositive("schedule.every-ns"));
            }
            Schedule::Continuous { refit_every_ns } if refit_every_ns <= 0 => {
                return Err(ConfigError::NotPositive("schedule.refit-every-ns"));
            }
            _ => {}
        }
        if self.requests_per_slot == 0 {
            return Err(ConfigError::NotPositive("requests-per-slot"));
        }
        if self.consistency_factor.is_nan() || self.consistency_factor < 1.0 {
            return Err(ConfigError::ConsistencyFactor(self.consistency_factor));
        }
        let min = self.estimator.min_samples.max(3);
        if self.samples < min {
            return Err(ConfigError::TooFewSamples {
                samples: self.samples,
                min,
            });
        }
        Ok(())
    }
}

/// Why a reply was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ReplyError {
    /// It came from another address than the server's.
    #[error("reply from {from}, expected the server at {expected}")]
    WrongSource {
        /// Where it came from.
        from: SocketAddr,
        /// The server.
        expected: SocketAddr,
    },
    /// Its echoed `t1` matches no request sent (or one too old to remember).
    #[error("reply to t1 = {0:?} matches no request")]
    NoMatchingRequest(LocalTime),
    /// A second reply to one request.
    #[error("duplicate reply to t1 = {0:?}")]
    Duplicate(LocalTime),
    /// It arrived after its request had timed out.
    #[error("reply to t1 = {0:?} arrived after its timeout")]
    Late(LocalTime),
    /// A reply to a newer request was already accepted.
    #[error("reply to t1 = {t1:?} arrived after the reply to the newer t1 = {newest:?}")]
    Stale {
        /// This reply's request.
        t1: LocalTime,
        /// The newest request answered.
        newest: LocalTime,
    },
    /// The four timestamps are inconsistent.
    #[error("reply to t1 = {t1:?}: {error}")]
    InvalidTimestamps {
        /// The reply's request.
        t1: LocalTime,
        /// What is wrong.
        error: SampleError,
    },
}

/// Counters of the client, as a serde snapshot.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct ClientCounters {
    /// Requests sent.
    pub requests_sent: u64,
    /// Replies that became samples.
    pub replies_accepted: u64,
    /// [`ReplyError::WrongSource`].
    pub wrong_source: u64,
    /// [`ReplyError::NoMatchingRequest`].
    pub no_matching_request: u64,
    /// [`ReplyError::Duplicate`].
    pub duplicate: u64,
    /// [`ReplyError::Late`].
    pub late: u64,
    /// [`ReplyError::Stale`].
    pub stale: u64,
    /// [`ReplyError::InvalidTimestamps`].
    pub invalid_timestamps: u64,
    /// Requests that got no reply within the timeout.
    pub timeouts: u64,
    /// Estimates published.
    pub estimates: u64,
    /// Estimation attempts that failed (those refused as inconsistent included).
    pub estimate_failures: u64,
    /// New estimates refused because they disagreed with the one in force
    /// ([`EstimateError::Inconsistent`]).
    pub estimates_inconsistent: u64,
    /// Times the server was reported as not answering.
    pub outages: u64,
}

/// What the shell must do.
#[derive(Debug, Clone, PartialEq)]
#[must_use]
pub enum ClientAction {
    /// Send this request to the server now.
    Send(TimeRequest),
    /// A new estimate was made and installed in [`Client::clock`].
    NewEstimate {
        /// The estimate.
        estimate: Box<Estimate>,
        /// Whether it is being blended in.
        installed: Installed,
    },
    /// A burst (or refit) ended without a usable estimate; the previous one stays in force.
    EstimateFailed(EstimateError),
    /// Requests are outstanding and no valid reply has come for `silent_for`.
    ServerNotAnswering {
        /// Time since the last valid reply (or since the first request).
        silent_for: TimeDelta,
    },
}

/// What became of a request that is no longer in flight.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Resolved {
    Answered,
    TimedOut,
}

/// A request waiting for its reply.
#[derive(Debug, Clone, Copy, PartialEq)]
struct InFlight {
    t1: LocalTime,
    deadline: LocalTime,
}

/// How many resolved requests are remembered (to tell duplicates and late replies from
/// unknown ones).
const TRACKED_REQUESTS: usize = 1024;

/// The client core.
#[derive(Debug)]
pub struct Client {
    config: ClientConfig,
    server: SocketAddr,
    /// Requests in flight, oldest first. `t1` strictly increases and the timeout is constant,
    /// so deadlines increase too: expiry and the next deadline look only at the front. The
    /// work done between the shell's clock read and its send must not grow with history (it
    /// would bias `t1` by a growing amount: an apparent drift).
    in_flight: VecDeque<InFlight>,
    /// Resolved requests by `t1`, bounded to [`TRACKED_REQUESTS`].
    resolved: BTreeMap<LocalTime, Resolved>,
    last_t1: Option<LocalTime>,
    newest_answered: Option<LocalTime>,
    samples: VecDeque<Sample>,
    /// Requests still to send in this burst (`None`: unlimited, continuous mode).
    burst_remaining: Option<usize>,
    burst_started: LocalTime,
    next_send: Option<LocalTime>,
    /// The grid instant of the current slot, and requests sent in it so far.
    slot_scheduled: LocalTime,
    slot_sent: usize,
    next_burst: Option<LocalTime>,
    next_refit: Option<LocalTime>,
    /// Start of the current silence: the last valid reply, or the first request after one.
    silent_since: Option<LocalTime>,
    outage_reported: bool,
    finished: bool,
    clock: BlendedClock,
    latest: Option<Estimate>,
    actions: VecDeque<ClientAction>,
    counters: ClientCounters,
}

impl Client {
    /// A client for `server`, whose first request goes out at `now`.
    pub fn new(
        config: ClientConfig,
        server: SocketAddr,
        now: LocalTime,
    ) -> Result<Self, ConfigError> {
        config.check()?;
        let (burst_remaining, next_refit) = match config.schedule {
            Schedule::Continuous { .. } => {
                let fill = TimeDelta::from_nanos(config.interval_ns)
                    .saturating_mul(config.samples as i64)
                    + TimeDelta::from_nanos(config.reply_timeout_ns);
                (None, Some(now + fill))
            }
            _ => (Some(config.samples), None),
        };
        Ok(Client {
            clock: BlendedClock::new(config.blend.clone()),
            config,
            server,
            in_flight: VecDeque::new(),
            resolved: BTreeMap::new(),
            last_t1: None,
            newest_answered: None,
            samples: VecDeque::new(),
            burst_remaining,
            burst_started: now,
            next_send: Some(now),
            slot_scheduled: now,
            slot_sent: 0,
            next_burst: None,
            next_refit,
            silent_since: None,
            outage_reported: false,
            finished: false,
            latest: None,
            actions: VecDeque::new(),
            counters: ClientCounters::default(),
        })
    }

    /// The next instant [`Self::handle_timeout`] must be called, or `None` when finished.
    pub fn poll_timeout(&self) -> Option<LocalTime> {
        if self.finished {
            return None;
        }
        let deadline = self.in_flight.front().map(|r| r.deadline);
        let give_up = match (self.silent_since, self.outage_reported) {
            (Some(since), false) => {
                Some(since + TimeDelta::from_nanos(self.config.give_up_after_ns))
            }
            _ => None,
        };
        [
            self.next_send,
            self.next_burst,
            self.next_refit,
            give_up,
            deadline,
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// Advance to `now`: expire requests, send due ones, finish bursts, refit.
    pub fn handle_timeout(&mut self, now: LocalTime) {
        if self.finished {
            return;
        }
        self.expire(now);
        self.check_silence(now);
        if self.finished {
            return;
        }
        if self.next_burst.is_some_and(|t| t <= now) {
            self.next_burst = None;
            self.burst_started = now;
            self.burst_remaining = Some(self.config.samples);
            self.next_send = Some(now);
            self.slot_scheduled = now;
            self.slot_sent = 0;
            // Each burst may report its own outage.
            self.outage_reported = false;
        }
        if self.next_send.is_some_and(|t| t <= now) {
            self.send(now);
        }
        self.check_burst_complete(now);
        if self.next_refit.is_some_and(|t| t <= now) {
            if let Schedule::Continuous { refit_every_ns } = self.config.schedule {
                self.next_refit = Some(now + TimeDelta::from_nanos(refit_every_ns));
            }
            self.refit(now);
        }
    }

    /// A reply arrived at `received` (local clock, as close to the wire as possible) from
    /// `from`. Accepted replies become samples; everything else is counted and returned.
    pub fn handle_reply(
        &mut self,
        received: LocalTime,
        from: SocketAddr,
        reply: &TimeReply,
    ) -> Result<(), ReplyError> {
        let result = self.match_reply(received, from, reply);
        if let Err(error) = &result {
            let counter = match error {
                ReplyError::WrongSource { .. } => &mut self.counters.wrong_source,
                ReplyError::NoMatchingRequest(_) => &mut self.counters.no_matching_request,
                ReplyError::Duplicate(_) => &mut self.counters.duplicate,
                ReplyError::Late(_) => &mut self.counters.late,
                ReplyError::Stale { .. } => &mut self.counters.stale,
                ReplyError::InvalidTimestamps { .. } => &mut self.counters.invalid_timestamps,
            };
            *counter += 1;
        } else {
            self.counters.replies_accepted += 1;
        }
        // Any reply that resolved a request (accepted, stale, late) may have been the last one.
        self.check_burst_complete(received);
        result
    }

    /// The next action for the shell, if any.
    pub fn poll_action(&mut self) -> Option<ClientAction> {
        self.actions.pop_front()
    }

    /// The published local-to-reference map (blended across estimates).
    pub fn clock(&self) -> &BlendedClock {
        &self.clock
    }

    /// Reference time at a local instant, once an estimate exists.
    pub fn to_ref(&self, local: LocalTime) -> Option<RefTime> {
        self.clock.to_ref(local)
    }

    /// The latest estimate.
    pub fn latest_estimate(&self) -> Option<&Estimate> {
        self.latest.as_ref()
    }

    /// Counters snapshot.
    pub fn counters(&self) -> &ClientCounters {
        &self.counters
    }

    /// True when nothing more will happen ([`Schedule::Once`] after its burst, or after the
    /// server was reported as not answering in that mode).
    pub fn is_finished(&self) -> bool {
        self.finished
    }

    fn match_reply(
        &mut self,
        received: LocalTime,
        from: SocketAddr,
        reply: &TimeReply,
    ) -> Result<(), ReplyError> {
        if from != self.server {
            return Err(ReplyError::WrongSource {
                from,
                expected: self.server,
            });
        }
        let t1 = reply.client_send;
        let Ok(index) = self.in_flight.binary_search_by_key(&t1, |r| r.t1) else {
            return Err(match self.resolved.get(&t1) {
                Some(Resolved::Answered) => ReplyError::Duplicate(t1),
                Some(Resolved::TimedOut) => ReplyError::Late(t1),
                None => ReplyError::NoMatchingRequest(t1),
            });
        };
        let deadline = self.in_flight[index].deadline;
        self.in_flight.remove(index);
        if received > deadline {
            self.resolve(t1, Resolved::TimedOut);
            return Err(ReplyError::Late(t1));
        }
        self.resolve(t1, Resolved::Answered);
        if let Some(newest) = self.newest_answered
            && t1 < newest
        {
            return Err(ReplyError::Stale { t1, newest });
        }
        let sample = Sample::new(t1, reply.server_receive, reply.server_send, received)
            .map_err(|error| ReplyError::InvalidTimestamps { t1, error })?;
        self.newest_answered = Some(t1);
        self.silent_since = None;
        self.outage_reported = false;
        self.samples.push_back(sample);
        if self.samples.len() > self.config.samples {
            self.samples.pop_front();
        }
        Ok(())
    }

    fn send(&mut self, now: LocalTime) {
        let slot_interval = TimeDelta::from_nanos(self.config.interval_ns)
            .saturating_mul(self.config.requests_per_slot as i64);
        // `t1` identifies the request: keep it strictly increasing even if the shell calls
        // twice with the same `now` (a 1 ns nudge, far below anything measured).
        let t1 = match self.last_t1 {
            Some(last) if last >= now => last + TimeDelta::from_nanos(1),
            _ => now,
        };
        self.last_t1 = Some(t1);
        let request = TimeRequest { client_send: t1 };
        self.in_flight.push_back(InFlight {
            t1,
            deadline: t1 + TimeDelta::from_nanos(self.config.reply_timeout_ns),
        });
        self.counters.requests_sent += 1;
        self.silent_since.get_or_insert(now);
        self.actions.push_back(ClientAction::Send(request));

        if let Some(remaining) = &mut self.burst_remaining {
            *remaining = remaining.saturating_sub(1);
        }
        self.slot_sent += 1;
        self.next_send = if self.burst_remaining == Some(0) {
            None
        } else if self.slot_sent < self.config.requests_per_slot {
            // The next request of this slot: due at once (the shell reads the clock again).
            Some(now)
        } else {
            self.slot_sent = 0;
            // Keep the 10 ms grid, but after a stall do not fire a catch-up volley.
            let next = self.slot_scheduled + slot_interval;
            self.slot_scheduled = if next <= now {
                now + slot_interval
            } else {
                next
            };
            Some(self.slot_scheduled)
        };
    }

    fn expire(&mut self, now: LocalTime) {
        while let Some(oldest) = self.in_flight.front().copied()
            && oldest.deadline <= now
        {
            self.in_flight.pop_front();
            self.resolve(oldest.t1, Resolved::TimedOut);
        }
    }

    /// Remember what became of a request (bounded), counting timeouts.
    fn resolve(&mut self, t1: LocalTime, how: Resolved) {
        if how == Resolved::TimedOut {
            self.counters.timeouts += 1;
        }
        self.resolved.insert(t1, how);
        while self.resolved.len() > TRACKED_REQUESTS {
            self.resolved.pop_first();
        }
    }

    fn check_silence(&mut self, now: LocalTime) {
        let Some(since) = self.silent_since else {
            return;
        };
        let silent_for = now - since;
        if self.outage_reported || silent_for < TimeDelta::from_nanos(self.config.give_up_after_ns)
        {
            return;
        }
        self.report_outage(silent_for);
        match self.config.schedule {
            Schedule::Once => self.finished = true,
            Schedule::Periodic { .. } => {
                // Abandon this burst; the next one starts on schedule.
                self.end_burst(now, false);
            }
            Schedule::Continuous { .. } => {}
        }
    }

    fn check_burst_complete(&mut self, now: LocalTime) {
        let all_sent = self.burst_remaining == Some(0);
        if all_sent && self.in_flight.is_empty() && !self.finished {
            self.end_burst(now, true);
        }
    }

    fn report_outage(&mut self, silent_for: TimeDelta) {
        self.outage_reported = true;
        self.counters.outages += 1;
        self.actions
            .push_back(ClientAction::ServerNotAnswering { silent_for });
    }

    fn end_burst(&mut self, now: LocalTime, fit: bool) {
        if fit {
            if self.samples.is_empty() {
                // Not one valid reply in the whole burst: a silent server, not a bad fit.
                if !self.outage_reported {
                    self.report_outage(now - self.burst_started);
                }
            } else {
                self.refit(now);
            }
        }
        self.samples.clear();
        self.next_send = None;
        // Mark the burst as over so that it is not ended twice.
        self.burst_remaining = None;
        while let Some(abandoned) = self.in_flight.pop_front() {
            self.resolve(abandoned.t1, Resolved::TimedOut);
        }
        match self.config.schedule {
            Schedule::Once => self.finished = true,
            Schedule::Periodic { every_ns } => {
                let next = self.burst_started + TimeDelta::from_nanos(every_ns);
                self.next_burst = Some(next.max(now));
            }
            Schedule::Continuous { .. } => {}
        }
        self.silent_since = None;
    }

    fn refit(&mut self, now: LocalTime) {
        let window: Vec<Sample> = self.samples.iter().copied().collect();
        match estimate(&window, &self.config.estimator).and_then(|e| self.consistent(now, e)) {
            Ok(estimate) => {
                let installed = self.clock.install(now, estimate.mapping);
                self.counters.estimates += 1;
                self.latest = Some(estimate.clone());
                self.actions.push_back(ClientAction::NewEstimate {
                    estimate: Box::new(estimate),
                    installed,
                });
            }
            Err(error) => {
                self.counters.estimate_failures += 1;
                if matches!(error, EstimateError::Inconsistent { .. }) {
                    self.counters.estimates_inconsistent += 1;
                }
                self.actions.push_back(ClientAction::EstimateFailed(error));
            }
        }
    }

    /// `new` if it agrees with the estimate in force at `now` within the consistency factor
    /// times both bounds (always, for the first estimate).
    fn consistent(&self, now: LocalTime, new: Estimate) -> Result<Estimate, EstimateError> {
        let Some(current) = &self.latest else {
            return Ok(new);
        };
        let disagreement_ns =
            (new.mapping.to_ref(now) - current.mapping.to_ref(now)).as_nanos() as f64;
        let factor = self.config.consistency_factor;
        let allowed_ns = factor * (new.uncertainty_at(now) + current.uncertainty_at(now));
        if disagreement_ns.abs() > allowed_ns {
            return Err(EstimateError::Inconsistent {
                disagreement_ns: disagreement_ns.abs(),
                allowed_ns,
                factor,
            });
        }
        Ok(new)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SERVER: &str = "10.0.0.1:4000";
    const OFFSET: i64 = 7_000_000;

    fn server() -> SocketAddr {
        SERVER.parse().unwrap()
    }

    /// One burst of single requests every 10 ms (the thesis's schedule).
    fn once(samples: usize) -> ClientConfig {
        ClientConfig {
            samples,
            requests_per_slot: 1,
            schedule: Schedule::Once,
            ..ClientConfig::default()
        }
    }

    fn t(ns: i64) -> LocalTime {
        LocalTime::from_nanos(ns)
    }

    /// An honest reply: reference = local + OFFSET, 100 µs each way, 10 µs turnaround.
    fn reply_to(request: &TimeRequest) -> (TimeReply, LocalTime) {
        let t1 = request.client_send.as_nanos();
        let t2 = t1 + 100_000 + OFFSET;
        let reply = TimeReply {
            client_send: request.client_send,
            server_receive: RefTime::from_nanos(t2),
            server_send: RefTime::from_nanos(t2 + 10_000),
        };
        (reply, t(t1 + 210_000))
    }

    fn drain_sends(client: &mut Client) -> Vec<TimeRequest> {
        let mut sent = Vec::new();
        while let Some(a) = client.poll_action() {
            if let ClientAction::Send(r) = a {
                sent.push(r);
            }
        }
        sent
    }

    /// Run a burst to completion, answering every request with `answer`.
    fn run_burst(client: &mut Client, mut answer: impl FnMut(&mut Client, &TimeRequest)) {
        while let Some(deadline) = client.poll_timeout() {
            client.handle_timeout(deadline);
            for r in &drain_sends(client) {
                answer(client, r);
            }
            if client.is_finished() {
                break;
            }
        }
    }

    #[test]
    fn sends_on_a_grid_and_estimates_once() {
        let mut client = Client::new(once(10), server(), t(0)).unwrap();
        let mut sent = Vec::new();
        run_burst(&mut client, |c, r| {
            sent.push(*r);
            let (reply, at) = reply_to(r);
            c.handle_reply(at, server(), &reply).unwrap();
        });
        assert_eq!(sent.len(), 10);
        assert_eq!(sent[0].client_send, t(0));
        assert_eq!(sent[9].client_send, t(90_000_000));
        assert!(client.is_finished());
        assert_eq!(client.poll_timeout(), None);
        let e = client.latest_estimate().unwrap();
        assert_eq!(
            e.mapping.offset_at(e.mapping.anchor_local).as_nanos(),
            OFFSET
        );
        assert_eq!(client.counters().replies_accepted, 10);
        assert_eq!(
            client.to_ref(t(1_000_000_000)),
            Some(RefTime::from_nanos(1_000_000_000 + OFFSET))
        );
    }

    #[test]
    fn every_bad_reply_is_counted_and_dropped() {
        let mut client = Client::new(once(10), server(), t(0)).unwrap();
        client.handle_timeout(t(0));
        let r0 = drain_sends(&mut client)[0];
        client.handle_timeout(t(10_000_000));
        let r1 = drain_sends(&mut client)[0];
        let (good0, at0) = reply_to(&r0);
        let (good1, at1) = reply_to(&r1);

        // From the wrong address.
        let intruder: SocketAddr = "10.0.0.2:4000".parse().unwrap();
        assert!(matches!(
            client.handle_reply(at0, intruder, &good0),
            Err(ReplyError::WrongSource { .. })
        ));
        // A t1 never sent (a forger one nanosecond off).
        let mut forged = good1;
        forged.client_send = t(10_000_001);
        assert_eq!(
            client.handle_reply(at1, server(), &forged),
            Err(ReplyError::NoMatchingRequest(t(10_000_001)))
        );
        // Reply 1 first, then reply 0: 0 is stale.
        client.handle_reply(at1, server(), &good1).unwrap();
        assert_eq!(
            client.handle_reply(at0, server(), &good0),
            Err(ReplyError::Stale {
                t1: t(0),
                newest: t(10_000_000)
            })
        );
        // A duplicate of 1 and a second copy of the stale 0.
        assert_eq!(
            client.handle_reply(at1, server(), &good1),
            Err(ReplyError::Duplicate(t(10_000_000)))
        );
        assert_eq!(
            client.handle_reply(at0, server(), &good0),
            Err(ReplyError::Duplicate(t(0)))
        );
        // Inconsistent timestamps (server sent before it received).
        client.handle_timeout(t(20_000_000));
        let r2 = drain_sends(&mut client)[0];
        let (mut bad, at2) = reply_to(&r2);
        bad.server_send = RefTime::from_nanos(bad.server_receive.as_nanos() - 1);
        assert!(matches!(
            client.handle_reply(at2, server(), &bad),
            Err(ReplyError::InvalidTimestamps {
                error: SampleError::ServerTurnaroundNegative(_),
                ..
            })
        ));
        // Past its timeout.
        client.handle_timeout(t(30_000_000));
        let r3 = drain_sends(&mut client)[0];
        let (late, _) = reply_to(&r3);
        assert_eq!(
            client.handle_reply(t(30_000_000 + 100_000_001), server(), &late),
            Err(ReplyError::Late(t(30_000_000)))
        );
        assert_eq!(
            client.handle_reply(t(30_000_000 + 100_000_002), server(), &late),
            Err(ReplyError::Late(t(30_000_000)))
        );

        let c = client.counters();
        assert_eq!(c.wrong_source, 1);
        assert_eq!(c.no_matching_request, 1);
        assert_eq!(c.stale, 1);
        assert_eq!(c.duplicate, 2);
        assert_eq!(c.invalid_timestamps, 1);
        assert_eq!(c.late, 2);
        assert_eq!(c.timeouts, 1);
        assert_eq!(c.replies_accepted, 1);
    }

    #[test]
    fn send_stamps_stay_unique_when_now_repeats() {
        let config = ClientConfig {
            interval_ns: 1,
            ..once(5)
        };
        let mut client = Client::new(config, server(), t(0)).unwrap();
        let mut sent = Vec::new();
        for _ in 0..5 {
            client.handle_timeout(t(0));
            sent.extend(drain_sends(&mut client));
            // The shell comes back early, at the same instant (coarse clock).
            client.next_send = Some(t(0));
        }
        let stamps: Vec<i64> = sent.iter().map(|r| r.client_send.as_nanos()).collect();
        assert_eq!(stamps, [0, 1, 2, 3, 4]);
    }

    #[test]
    fn silent_server_is_reported_within_the_bound() {
        let mut client = Client::new(once(100), server(), t(0)).unwrap();
        let mut reported_at = None;
        while let Some(deadline) = client.poll_timeout() {
            client.handle_timeout(deadline);
            while let Some(a) = client.poll_action() {
                if let ClientAction::ServerNotAnswering { silent_for } = a {
                    assert_eq!(silent_for, TimeDelta::from_millis(1000));
                    reported_at = Some(deadline);
                }
            }
        }
        assert_eq!(reported_at, Some(t(1_000_000_000)));
        assert!(client.is_finished());
        assert_eq!(client.counters().outages, 1);
        assert!(client.counters().timeouts >= 90);
        assert_eq!(client.latest_estimate(), None);
    }

    #[test]
    fn lost_replies_time_out_and_the_rest_still_estimate() {
        let mut client = Client::new(once(20), server(), t(0)).unwrap();
        run_burst(&mut client, |c, r| {
            // Every fourth request is lost.
            if (r.client_send.as_nanos() / 10_000_000) % 4 != 0 {
                let (reply, at) = reply_to(r);
                c.handle_reply(at, server(), &reply).unwrap();
            }
        });
        assert_eq!(client.counters().timeouts, 5);
        assert_eq!(client.counters().replies_accepted, 15);
        assert!(client.latest_estimate().is_some());
    }

    #[test]
    fn too_few_replies_fail_the_estimate_but_not_the_client() {
        let mut client = Client::new(once(10), server(), t(0)).unwrap();
        let mut failed = false;
        while let Some(deadline) = client.poll_timeout() {
            client.handle_timeout(deadline);
            let mut sends = Vec::new();
            while let Some(a) = client.poll_action() {
                match a {
                    ClientAction::Send(r) => sends.push(r),
                    ClientAction::EstimateFailed(EstimateError::TooFewSamples { .. }) => {
                        failed = true
                    }
                    _ => {}
                }
            }
            for r in sends.iter().filter(|r| r.client_send < t(20_000_000)) {
                let (reply, at) = reply_to(r);
                client.handle_reply(at, server(), &reply).unwrap();
            }
        }
        assert!(failed);
        assert_eq!(client.counters().estimate_failures, 1);
    }

    #[test]
    fn periodic_schedule_starts_the_next_burst_on_time() {
        let config = ClientConfig {
            samples: 10,
            requests_per_slot: 1,
            schedule: Schedule::Periodic {
                every_ns: 60_000_000_000,
            },
            ..ClientConfig::default()
        };
        let mut client = Client::new(config, server(), t(0)).unwrap();
        let mut sends = Vec::new();
        while let Some(deadline) = client.poll_timeout() {
            if deadline > t(61_000_000_000) {
                break;
            }
            client.handle_timeout(deadline);
            let mut pending = Vec::new();
            while let Some(a) = client.poll_action() {
                if let ClientAction::Send(r) = a {
                    pending.push(r);
                }
            }
            for r in &pending {
                let (reply, at) = reply_to(r);
                client.handle_reply(at, server(), &reply).unwrap();
                sends.push(*r);
            }
        }
        assert_eq!(sends.len(), 20);
        assert_eq!(sends[10].client_send, t(60_000_000_000));
        assert_eq!(client.counters().estimates, 2);
    }

    /// Runs a continuous client (a 200 ms window of 20 exchanges, refitted every 200 ms) for
    /// 2 s; from 1 s on the server's reference is `shift_ns` further ahead. Returns the client
    /// and the estimate failures it reported.
    fn shifted_server(shift_ns: i64) -> (Client, Vec<EstimateError>) {
        let config = ClientConfig {
            samples: 20,
            requests_per_slot: 1,
            schedule: Schedule::Continuous {
                refit_every_ns: 200_000_000,
            },
            ..ClientConfig::default()
        };
        let mut client = Client::new(config, server(), t(0)).unwrap();
        let mut failures = Vec::new();
        while let Some(deadline) = client.poll_timeout() {
            if deadline > t(2_000_000_000) {
                break;
            }
            client.handle_timeout(deadline);
            let mut sends = Vec::new();
            while let Some(action) = client.poll_action() {
                match action {
                    ClientAction::Send(r) => sends.push(r),
                    ClientAction::EstimateFailed(error) => failures.push(error),
                    _ => {}
                }
            }
            for r in &sends {
                let (mut reply, at) = reply_to(r);
                if r.client_send >= t(1_000_000_000) {
                    let shift = TimeDelta::from_nanos(shift_ns);
                    reply.server_receive += shift;
                    reply.server_send += shift;
                }
                client.handle_reply(at, server(), &reply).unwrap();
            }
        }
        (client, failures)
    }

    #[test]
    fn an_estimate_far_outside_both_bounds_is_refused_and_the_old_one_kept() {
        // Replies 50 ms ahead, as forged ones on loopback once moved a clock.
        let (client, refused) = shifted_server(50_000_000);
        assert!(refused.len() >= 2, "{refused:?}");
        for error in &refused {
            assert!(
                matches!(
                    error,
                    EstimateError::Inconsistent { disagreement_ns, allowed_ns, .. }
                        if disagreement_ns > allowed_ns
                ),
                "{error}"
            );
        }
        // Windows wholly after the shift fit well and are refused for exactly their 50 ms;
        // the window across it fits badly and is refused too.
        assert!(
            refused
                .iter()
                .filter(|e| matches!(
                    e,
                    EstimateError::Inconsistent { disagreement_ns, .. }
                        if (disagreement_ns - 50e6).abs() < 1e5
                ))
                .count()
                >= 2
        );
        let c = client.counters();
        assert!(c.estimates >= 3, "{c:?}");
        assert_eq!(c.estimates_inconsistent, refused.len() as u64);
        // The estimate from before the shift is still the one in force.
        let at = t(2_000_000_000);
        let mapped = client.to_ref(at).unwrap().as_nanos();
        assert!(
            (mapped - (at.as_nanos() + OFFSET)).abs() < 1_000,
            "{mapped}"
        );
        // A shift within the bounds (2 µs against bounds of about 100 µs) is followed.
        let (client, refused) = shifted_server(2_000);
        assert!(refused.is_empty(), "{refused:?}");
        assert_eq!(client.counters().estimates_inconsistent, 0);
    }

    #[test]
    fn pairs_go_out_back_to_back_on_the_grid() {
        let config = ClientConfig {
            requests_per_slot: 2,
            ..once(6)
        };
        let mut client = Client::new(config, server(), t(0)).unwrap();
        let mut stamps = Vec::new();
        while let Some(deadline) = client.poll_timeout() {
            // The shell reads the clock a little after the deadline each time.
            client.handle_timeout(deadline + TimeDelta::from_nanos(500));
            for r in drain_sends(&mut client) {
                stamps.push(r.client_send.as_nanos());
                let (reply, at) = reply_to(&r);
                client.handle_reply(at, server(), &reply).unwrap();
            }
        }
        assert_eq!(
            stamps,
            [500, 1_000, 20_000_500, 20_001_000, 40_000_500, 40_001_000]
        );
        assert_eq!(client.counters().replies_accepted, 6);
    }

    #[test]
    fn history_is_bounded_and_old_replies_become_unknown() {
        let config = ClientConfig {
            samples: 2000,
            interval_ns: 1_000,
            reply_timeout_ns: 100_000_000,
            ..once(2000)
        };
        let mut client = Client::new(config, server(), t(0)).unwrap();
        let mut replies = Vec::new();
        for i in 0..1500 {
            client.handle_timeout(t(i * 1_000));
            for r in drain_sends(&mut client) {
                let (reply, at) = reply_to(&r);
                client.handle_reply(at, server(), &reply).unwrap();
                replies.push((reply, at));
            }
        }
        assert_eq!(client.counters().replies_accepted, 1500);
        assert!(client.resolved.len() <= TRACKED_REQUESTS);
        // The newest are remembered (duplicate), the oldest are forgotten (no match).
        let (newest, at) = replies[1499];
        assert_eq!(
            client.handle_reply(at, server(), &newest),
            Err(ReplyError::Duplicate(newest.client_send))
        );
        let (oldest, at) = replies[0];
        assert_eq!(
            client.handle_reply(at, server(), &oldest),
            Err(ReplyError::NoMatchingRequest(oldest.client_send))
        );
    }

    #[test]
    fn a_stall_does_not_cause_a_catch_up_volley() {
        let mut client = Client::new(once(10), server(), t(0)).unwrap();
        client.handle_timeout(t(0));
        assert_eq!(drain_sends(&mut client).len(), 1);
        // The shell was descheduled for 85 ms.
        client.handle_timeout(t(85_000_000));
        assert_eq!(drain_sends(&mut client).len(), 1);
        assert_eq!(client.poll_timeout(), Some(t(95_000_000)));
    }

    #[test]
    fn bad_configs_are_refused() {
        let c = ClientConfig {
            interval_ns: 0,
            ..ClientConfig::default()
        };
        assert_eq!(c.check(), Err(ConfigError::NotPositive("interval-ns")));
        let c = ClientConfig {
            consistency_factor: 0.5,
            ..ClientConfig::default()
        };
        assert_eq!(c.check(), Err(ConfigError::ConsistencyFactor(0.5)));
        let c = ClientConfig {
            samples: 2,
            ..ClientConfig::default()
        };
        assert!(matches!(c.check(), Err(ConfigError::TooFewSamples { .. })));
        let c = ClientConfig {
            schedule: Schedule::Continuous { refit_every_ns: 0 },
            ..ClientConfig::default()
        };
        assert!(Client::new(c, server(), t(0)).is_err());
    }
}
