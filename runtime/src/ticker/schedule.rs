//! The ticker's schedule and overrun policy, as a sans-IO core.
//!
//! Tick `k` is due at `epoch + k * period` in **reference time**, so that every node of a run
//! ticks at the same instants whatever its own clock's offset and drift; the clocksync
//! [`ClockMapping`] turns that into a deadline on this node's monotonic clock. The mapping can be
//! replaced at any time ([`Schedule::set_mapping`]); the next planned tick uses the new one. Tick
//! indices only ever increase, whatever the mapping does, so a tick is never run twice.
//!
//! Driving it (this is what [`super::Ticker::wait`] does, with a real clock):
//!
//! 1. `let planned = schedule.plan(now)`: which tick is next and its local deadline;
//! 2. sleep until `planned.deadline_local` (at once if it has passed);
//! 3. `let tick = schedule.fire(planned, woke)`: records the lateness and advances.
//!
//! [`Planned`] is a token that is not `Clone`: each plan is fired once.
//!
//! ## Overruns
//!
//! An **overrun** is a tick whose deadline had already passed when the caller came back for it:
//! the previous tick's work (or the wake-up for it) finished after the next deadline. The ticker
//! never catches up with a burst of back-to-back ticks; the ticks whose deadlines have passed
//! are **skipped** (not run, counted in [`Tick::skipped`]), according to [`OverrunPolicy`]:
//!
//! - [`OverrunPolicy::LatestDue`] (default): run the most recent tick whose deadline has passed,
//!   at once (late, with its true lateness), and skip the older ones. A control loop keeps its
//!   sampling as regular as it can: after a 1.1-period overrun the next tick runs 0.1 period late
//!   instead of disappearing.
//! - [`OverrunPolicy::NextFuture`]: skip every tick whose deadline has passed and wait for the
//!   first one still ahead (what `cyclictest` does), so every tick that runs is on time.
//!
//! A tick whose deadline equals "now" is due, not late: it is neither an overrun nor skipped.
//!
//! ## Lateness
//!
//! Lateness is `woke - deadline_local`. Two histograms keep it apart by cause:
//!
//! - [`Schedule::lateness`]: the **wake-up lateness** of ticks whose deadline was still ahead
//!   when they were planned, so the ticker slept for them. This is what `cyclictest` measures,
//!   and the two can be compared directly.
//! - [`Schedule::overdue_lateness`]: ticks already **overdue** when planned (run at once under
//!   [`OverrunPolicy::LatestDue`], or a [`Schedule::start_at`] index in the past). Their
//!   lateness says how far behind the work was, not how late the kernel woke us, and mixing it
//!   in would inflate the wake-up percentiles by up to one period after every stall.
#![forbid(unsafe_code)]

use ncs_protocol::time::{ClockMapping, LocalTime, RefTime, TimeDelta};
use serde::{Deserialize, Serialize};

use super::lateness::{LatenessHistogram, LatenessSummary};

/// Largest `|rate_error|` accepted in a mapping. Crystals drift by tens of ppm; anything near
/// 50 % is a broken estimate, and refusing it keeps the deadline arithmetic monotonic.
pub const MAX_RATE_ERROR: f64 = 0.5;

/// Why a ticker or schedule could not be set up, or a mapping was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TickerError {
    /// The period must be positive.
    #[error("ticker period must be positive, got {0:?}")]
    NonPositivePeriod(TimeDelta),
    /// The spin time must be at least zero and shorter than the period.
    #[error("spin time must be in [0, period), got {spin:?} with a period of {period:?}")]
    BadSpin {
        /// The spin requested.
        spin: TimeDelta,
        /// The period.
        period: TimeDelta,
    },
    /// A clock mapping whose rate is not finite or implausible (see [`MAX_RATE_ERROR`]).
    #[error(
        "clock mapping refused: rate error {rate_error} is not finite or beyond ±{MAX_RATE_ERROR}"
    )]
    InvalidMapping {
        /// The mapping's `rate_error`.
        rate_error: f64,
    },
}

/// What to do when tick deadlines have passed before the caller came back (see the module docs).
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OverrunPolicy {
    /// Run the most recent tick whose deadline has passed, at once; skip the older ones.
    #[default]
    LatestDue,
    /// Skip every tick whose deadline has passed; wait for the first one still ahead.
    NextFuture,
}

/// Checks that a mapping can drive a schedule.
pub fn validate_mapping(mapping: &ClockMapping) -> Result<(), TickerError> {
    if mapping.rate_error.is_finite() && mapping.rate_error.abs() <= MAX_RATE_ERROR {
        Ok(())
    } else {
        Err(TickerError::InvalidMapping {
            rate_error: mapping.rate_error,
        })
    }
}

/// The next tick to run, returned by [`Schedule::plan`] and consumed by [`Schedule::fire`].
/// Not `Clone`: each plan is fired once.
#[derive(Debug, PartialEq)]
#[must_use = "a planned tick must be slept for and fired"]
pub struct Planned {
    /// Tick index.
    pub k: u64,
    /// When it is due, in reference time (`epoch + k * period`).
    pub deadline_ref: RefTime,
    /// When it is due on this node's clock, through the current mapping.
    pub deadline_local: LocalTime,
    /// Ticks passed over since the last one run (0 unless this is an overrun).
    pub skipped: u64,
    /// Whether the next tick's deadline had passed when this plan was made.
    pub overrun: bool,
    /// Whether this tick's own deadline had passed when this plan was made (it runs at once).
    pub overdue: bool,
}

/// One tick, as run: what the periodic work gets.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct Tick {
    /// Tick index: due at `epoch + k * period` in reference time.
    pub k: u64,
    /// Deadline in reference time.
    pub deadline_ref: RefTime,
    /// Deadline on this node's clock.
    pub deadline_local: LocalTime,
    /// When the ticker woke up for it, on this node's clock.
    pub woke_local: LocalTime,
    /// `woke_local - deadline_local`.
    pub lateness: TimeDelta,
    /// Ticks skipped just before this one (overrun policy).
    pub skipped: u64,
    /// Whether the tick after the previous one run was already late when planned.
    pub overrun: bool,
    /// Whether this tick's own deadline had passed when it was planned: it ran at once, late
    /// by design (see the module docs).
    pub overdue: bool,
}

/// Counters and lateness percentiles of a schedule: the ticker's serde snapshot.
#[derive(Clone, Copy, PartialEq, Debug, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct TickerStats {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks planned after their deadline had passed.
    pub overruns: u64,
    /// Ticks skipped in total.
    pub skipped: u64,
    /// Wake-up lateness of the ticks slept for (comparable to `cyclictest`).
    pub lateness: LatenessSummary,
    /// Lateness of the ticks run at once because they were already overdue.
    pub overdue_lateness: LatenessSummary,
}

/// The sans-IO schedule: tick deadlines in reference time, mapped to local deadlines, plus the
/// overrun policy and statistics. Never reads a clock.
#[derive(Debug, Clone)]
pub struct Schedule {
    epoch: RefTime,
    period: TimeDelta,
    policy: OverrunPolicy,
    mapping: ClockMapping,
    /// The tick after the last one fired; `None` before the first.
    next_k: Option<u64>,
    ticks: u64,
    overruns: u64,
    skipped: u64,
    lateness: LatenessHistogram,
    overdue_lateness: LatenessHistogram,
}

impl Schedule {
    /// A schedule with tick `k` due at `epoch + k * period` (reference time).
    pub fn new(
        epoch: RefTime,
        period: TimeDelta,
        policy: OverrunPolicy,
        mapping: ClockMapping,
    ) -> Result<Self, TickerError> {
        if period <= TimeDelta::ZERO {
            return Err(TickerError::NonPositivePeriod(period));
        }
        validate_mapping(&mapping)?;
        Ok(Schedule {
            epoch,
            period,
            policy,
            mapping,
            next_k: None,
            ticks: 0,
            overruns: 0,
            skipped: 0,
            lateness: LatenessHistogram::new(),
            overdue_lateness: LatenessHistogram::new(),
        })
    }

    /// Makes the first tick run `k` (instead of the first one due at or after the first
    /// [`Self::plan`]); for a node that joins a run and must not run ticks it missed. Has no
    /// effect on indices already run: `k` below the next index is ignored.
    pub fn start_at(&mut self, k: u64) {
        self.next_k = Some(self.next_k.map_or(k, |n| n.max(k)));
    }

    /// The period, in reference time.
    pub fn period(&self) -> TimeDelta {
        self.period
    }

    /// The epoch: when tick 0 is due, in reference time.
    pub fn epoch(&self) -> RefTime {
        self.epoch
    }

    /// The mapping in use.
    pub fn mapping(&self) -> &ClockMapping {
        &self.mapping
    }

    /// Replaces the mapping; the next [`Self::plan`] uses it. A refused mapping leaves the
    /// current one in place.
    pub fn set_mapping(&mut self, mapping: ClockMapping) -> Result<(), TickerError> {
        validate_mapping(&mapping)?;
        self.mapping = mapping;
        Ok(())
    }

    /// When tick `k` is due in reference time.
    pub fn deadline_ref(&self, k: u64) -> RefTime {
        let k = i64::try_from(k).unwrap_or(i64::MAX);
        self.epoch + self.period.saturating_mul(k)
    }

    /// When tick `k` is due on this node's clock, through the current mapping.
    pub fn deadline_local(&self, k: u64) -> LocalTime {
        self.mapping.to_local(self.deadline_ref(k))
    }

    /// The tick whose reference deadline is the last at or before local instant `now` (by
    /// division), or `None` when `now` is before tick 0. Rounding in the mapping can put it one
    /// off; callers correct with [`Self::deadline_local`].
    fn index_near(&self, now: LocalTime) -> Option<u64> {
        let since_epoch = (self.mapping.to_ref(now) - self.epoch).as_nanos();
        if since_epoch < 0 {
            return None;
        }
        u64::try_from(since_epoch / self.period.as_nanos()).ok()
    }

    /// Smallest `k >= from` with `deadline_local(k) >= now`.
    fn first_at_or_after(&self, now: LocalTime, from: u64) -> u64 {
        let mut k = self.index_near(now).unwrap_or(0).max(from);
        // The mapping is monotonic (rate > 0.5), and the division above is exact in reference
        // time, so `k` is within one step of the answer: these loops run at most twice.
        while k > from && self.deadline_local(k - 1) >= now {
            k -= 1;
        }
        while self.deadline_local(k) < now && k < u64::MAX {
            k += 1;
        }
        k
    }

    /// Largest `k >= from` with `deadline_local(k) <= now`, given `deadline_local(from) <= now`.
    fn last_at_or_before(&self, now: LocalTime, from: u64) -> u64 {
        let mut k = self.index_near(now).unwrap_or(0).max(from);
        while k > from && self.deadline_local(k) > now {
            k -= 1;
        }
        while k < u64::MAX && self.deadline_local(k + 1) <= now {
            k += 1;
        }
        k
    }

    /// The next tick to run, seen from local instant `now`. Pure: planning twice without
    /// firing gives the same answer (unless the mapping changed in between).
    ///
    /// The first tick is the first one due at or after `now` (or the one set with
    /// [`Self::start_at`], if its deadline has not passed). After that, tick `n` follows tick
    /// `n - 1` unless its deadline has passed (an overrun), in which case the policy decides.
    pub fn plan(&self, now: LocalTime) -> Planned {
        let (k, skipped, overrun) = match self.next_k {
            None => (self.first_at_or_after(now, 0), 0, false),
            Some(n) if self.deadline_local(n) >= now => (n, 0, false),
            Some(n) => {
                let k = match self.policy {
                    OverrunPolicy::LatestDue => self.last_at_or_before(now, n),
                    OverrunPolicy::NextFuture => self.first_at_or_after(now, n),
                };
                // A first tick forced by `start_at` that is already late is not an overrun of
                // a previous tick's work, but the skipped ones are still counted.
                (k, k - n, self.ticks > 0)
            }
        };
        let deadline_local = self.deadline_local(k);
        Planned {
            k,
            deadline_ref: self.deadline_ref(k),
            deadline_local,
            skipped,
            overrun,
            overdue: deadline_local < now,
        }
    }

    /// Records that `planned` ran, having woken at local instant `woke`; advances to the next
    /// tick.
    pub fn fire(&mut self, planned: Planned, woke: LocalTime) -> Tick {
        let lateness = woke - planned.deadline_local;
        if planned.overdue {
            self.overdue_lateness.record(lateness);
        } else {
            self.lateness.record(lateness);
        }
        self.ticks += 1;
        self.skipped += planned.skipped;
        self.overruns += u64::from(planned.overrun);
        self.next_k = Some(planned.k.saturating_add(1));
        Tick {
            k: planned.k,
            deadline_ref: planned.deadline_ref,
            deadline_local: planned.deadline_local,
            woke_local: woke,
            lateness,
            skipped: planned.skipped,
            overrun: planned.overrun,
            overdue: planned.overdue,
        }
    }

    /// Wake-up lateness of the ticks slept for so far.
    pub fn lateness(&self) -> &LatenessHistogram {
        &self.lateness
    }

    /// Lateness of the ticks run at once because they were already overdue.
    pub fn overdue_lateness(&self) -> &LatenessHistogram {
        &self.overdue_lateness
    }

    /// Counters and lateness percentiles so far.
    pub fn stats(&self) -> TickerStats {
        TickerStats {
            ticks: self.ticks,
            overruns: self.overruns,
            skipped: self.skipped,
            lateness: self.lateness.summary(),
            overdue_lateness: self.overdue_lateness.summary(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn local(ns: i64) -> LocalTime {
        LocalTime::from_nanos(ns)
    }

    fn schedule(policy: OverrunPolicy) -> Schedule {
        Schedule::new(
            RefTime::from_nanos(100 * MS),
            TimeDelta::from_millis(10),
            policy,
            ClockMapping::IDENTITY,
        )
        .unwrap()
    }

    /// Plans and fires at the planned deadline plus `late` nanoseconds; returns the tick.
    fn run(s: &mut Schedule, now: i64, late: i64) -> Tick {
        let p = s.plan(local(now));
        let woke = p.deadline_local.max(local(now)) + TimeDelta::from_nanos(late);
        s.fire(p, woke)
    }

    #[test]
    fn deadlines_follow_the_epoch_and_period() {
        let mut s = schedule(OverrunPolicy::LatestDue);
        // Started well before the epoch: tick 0 at the epoch, then every 10 ms.
        let mut now = 0;
        for k in 0..5u64 {
            let t = run(&mut s, now, 1_000);
            assert_eq!(t.k, k);
            assert_eq!(t.deadline_ref.as_nanos(), 100 * MS + k as i64 * 10 * MS);
            assert_eq!(t.lateness, TimeDelta::from_micros(1));
            assert_eq!((t.skipped, t.overrun), (0, false));
            now = t.woke_local.as_nanos() + 2 * MS; // 2 ms of work
        }
        assert_eq!(s.stats().ticks, 5);
        assert_eq!(s.stats().overruns, 0);
    }

    #[test]
    fn joining_late_starts_at_the_next_due_tick_without_counting_skips() {
        let s = schedule(OverrunPolicy::LatestDue);
        // 100 ms + 3 * 10 ms + 1 ns: tick 3 has just passed; tick 4 is next.
        let p = s.plan(local(130 * MS + 1));
        assert_eq!((p.k, p.skipped, p.overrun), (4, 0, false));
        // Exactly on a deadline: that tick is due, not missed.
        let p = s.plan(local(130 * MS));
        assert_eq!(p.k, 3);
    }

    #[test]
    fn start_at_forces_the_first_index() {
        let mut s = schedule(OverrunPolicy::NextFuture);
        s.start_at(50);
        let t = run(&mut s, 0, 0);
        assert_eq!(t.k, 50);
        assert_eq!(t.deadline_ref.as_nanos(), 600 * MS);
        s.start_at(10); // cannot go back
        assert_eq!(run(&mut s, 0, 0).k, 51);
    }

    #[test]
    fn overrun_with_latest_due_runs_the_newest_late_tick() {
        let mut s = schedule(OverrunPolicy::LatestDue);
        let t0 = run(&mut s, 0, 0); // tick 0 at 100 ms
        assert_eq!(t0.k, 0);
        // The work of tick 0 took 35 ms: ticks 1, 2, 3 (110, 120, 130 ms) have passed.
        let now = 135 * MS;
        let p = s.plan(local(now));
        assert_eq!((p.k, p.skipped, p.overrun, p.overdue), (3, 2, true, true));
        let t = s.fire(p, local(now));
        assert_eq!(t.lateness, TimeDelta::from_millis(5));
        // Back on schedule: tick 4 at 140 ms, on time.
        let t = run(&mut s, 136 * MS, 0);
        assert_eq!((t.k, t.skipped, t.overrun), (4, 0, false));
        let stats = s.stats();
        assert_eq!((stats.ticks, stats.overruns, stats.skipped), (3, 1, 2));
        // The overdue tick's 5 ms are kept out of the wake-up lateness.
        assert_eq!(stats.lateness.count, 2);
        assert_eq!(stats.lateness.max_ns, Some(0));
        assert_eq!(stats.overdue_lateness.count, 1);
        assert_eq!(stats.overdue_lateness.max_ns, Some(5 * MS));
    }

    #[test]
    fn overrun_with_next_future_skips_to_a_tick_still_ahead() {
        let mut s = schedule(OverrunPolicy::NextFuture);
        run(&mut s, 0, 0);
        let p = s.plan(local(135 * MS));
        assert_eq!((p.k, p.skipped, p.overrun, p.overdue), (4, 3, true, false));
        assert_eq!(p.deadline_local, local(140 * MS));
        let t = s.fire(p, local(140 * MS));
        assert_eq!(t.lateness, TimeDelta::ZERO);
        assert_eq!(s.stats().skipped, 3);
        // Slept for: a wake-up like any other.
        assert_eq!(s.stats().lateness.count, 2);
        assert_eq!(s.stats().overdue_lateness.count, 0);
    }

    #[test]
    fn slight_overrun_is_counted_but_skips_nothing_with_latest_due() {
        let mut s = schedule(OverrunPolicy::LatestDue);
        run(&mut s, 0, 0);
        // Came back 1 µs after tick 1's deadline.
        let p = s.plan(local(110 * MS + 1_000));
        assert_eq!((p.k, p.skipped, p.overrun), (1, 0, true));
    }

    #[test]
    fn lateness_is_recorded_for_every_tick() {
        let mut s = schedule(OverrunPolicy::LatestDue);
        let mut now = 0;
        for late_us in [10, 20, 30, 40] {
            let t = run(&mut s, now, late_us * 1000);
            now = t.woke_local.as_nanos();
        }
        let h = s.lateness();
        assert_eq!(h.count(), 4);
        assert_eq!(h.min(), Some(TimeDelta::from_micros(10)));
        assert_eq!(h.max(), Some(TimeDelta::from_micros(40)));
    }

    #[test]
    fn deadlines_map_through_offset_and_rate_error() {
        // The reference is 5 ms ahead at local 1 s and runs 100 ppm fast: a reference period
        // of 10 ms lasts 10 ms / 1.0001 of local time.
        let mapping = ClockMapping {
            anchor_local: local(1_000 * MS),
            anchor_ref: RefTime::from_nanos(1_005 * MS),
            rate_error: 100e-6,
        };
        let s = Schedule::new(
            RefTime::from_nanos(1_005 * MS),
            TimeDelta::from_millis(10),
            OverrunPolicy::LatestDue,
            mapping,
        )
        .unwrap();
        assert_eq!(s.deadline_local(0), local(1_000 * MS));
        // 10 000 ticks = 100 s of reference time = 100 s / 1.0001 local: 9.999 ms shorter.
        let d = s.deadline_local(10_000) - s.deadline_local(0);
        assert_eq!(d.as_nanos(), (100e9 / 1.0001_f64).round() as i64);
        // Consistent both ways: every local deadline maps back to its reference deadline.
        for k in [1, 77, 12_345, 1_000_000] {
            let back = mapping.to_ref(s.deadline_local(k));
            assert!((back - s.deadline_ref(k)).abs() <= TimeDelta::from_nanos(1));
        }
        // Planning from local time finds the right index despite the rate error.
        let p = s.plan(s.deadline_local(12_345));
        assert_eq!(p.k, 12_345);
        let p = s.plan(s.deadline_local(12_345) + TimeDelta::from_nanos(1));
        assert_eq!(p.k, 12_346);
    }

    #[test]
    fn a_new_mapping_moves_the_next_deadline_but_never_repeats_a_tick() {
        let mut s = schedule(OverrunPolicy::LatestDue);
        let t = run(&mut s, 0, 0);
        assert_eq!(t.k, 0);
        // The reference turns out to be 25 ms *behind*: local deadlines move 25 ms later, and
        // reference time went "backwards" for this node. Tick 0 must not run again.
        s.set_mapping(ClockMapping {
            anchor_local: local(0),
            anchor_ref: RefTime::from_nanos(-25 * MS),
            rate_error: 0.0,
        })
        .unwrap();
        let p = s.plan(local(101 * MS));
        assert_eq!(p.k, 1);
        assert_eq!(p.deadline_local, local(135 * MS));
        // And 25 ms ahead: ticks 1 and 2 (now due at 85 and 95 ms local) have passed.
        s.set_mapping(ClockMapping {
            anchor_local: local(0),
            anchor_ref: RefTime::from_nanos(25 * MS),
            rate_error: 0.0,
        })
        .unwrap();
        let p = s.plan(local(101 * MS));
        assert_eq!((p.k, p.skipped, p.overrun), (2, 1, true));
        assert_eq!(p.deadline_local, local(95 * MS));
    }

    #[test]
    fn bad_configuration_is_refused() {
        let e = Schedule::new(
            RefTime::from_nanos(0),
            TimeDelta::ZERO,
            OverrunPolicy::LatestDue,
            ClockMapping::IDENTITY,
        );
        assert_eq!(
            e.unwrap_err(),
            TickerError::NonPositivePeriod(TimeDelta::ZERO)
        );
        let mut s = schedule(OverrunPolicy::LatestDue);
        for rate_error in [f64::NAN, f64::INFINITY, -0.9, 3.0] {
            let m = ClockMapping {
                rate_error,
                ..ClockMapping::IDENTITY
            };
            assert!(s.set_mapping(m).is_err());
        }
        assert_eq!(s.mapping(), &ClockMapping::IDENTITY);
    }

    #[test]
    fn planning_is_pure_until_fired() {
        let s = schedule(OverrunPolicy::LatestDue);
        assert_eq!(s.plan(local(5)), s.plan(local(5)));
        assert_eq!(s.stats().ticks, 0);
    }

    #[test]
    fn huge_indices_saturate_instead_of_wrapping() {
        let s = schedule(OverrunPolicy::LatestDue);
        assert_eq!(s.deadline_ref(u64::MAX).as_nanos(), i64::MAX);
        let p = s.plan(local(i64::MAX));
        assert!(p.k > 0);
    }
}
