//! A periodic ticker on absolute deadlines, for the real-time thread of a daemon.
//!
//! Why not tokio's timer: it has millisecond granularity and wakes on a shared reactor. Why
//! absolute deadlines: a relative sleep (`sleep(period)`) accumulates every wake-up delay and
//! drifts; `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` wakes for tick `k` at its deadline
//! however late tick `k - 1` was. An optional spin (busy-wait for the last few microseconds)
//! trades one core's time for a lower, steadier wake-up latency.
//!
//! The ticker also sets its thread's *timer slack* to 1 ns (`PR_SET_TIMERSLACK`) on its first
//! wait: Linux lets a normal (non-real-time) thread's timers fire up to 50 µs late by default
//! so that wake-ups can be batched, which shows up directly as lateness (measured in
//! docs/realtime.md). `SCHED_FIFO` threads have no slack anyway.
//!
//! The schedule (reference-time deadlines, overrun policy, statistics) is the sans-IO
//! [`Schedule`]; this module only reads the clock and sleeps. The schedule's mapping can be
//! updated from another thread through a [`MappingHandle`] while the ticker sleeps; the update
//! is picked up when the next tick is planned.

mod lateness;
mod schedule;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use ncs_protocol::time::{ClockMapping, LocalTime, RefTime, TimeDelta};
use serde::{Deserialize, Serialize};

pub use lateness::{HistogramDecodeError, LatenessHistogram, LatenessSummary};
pub use schedule::{
    MAX_RATE_ERROR, OverrunPolicy, Planned, Schedule, Tick, TickerError, TickerStats,
    validate_mapping,
};

use crate::clock::now_local;

/// How a [`Ticker`] runs.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct TickerConfig {
    /// When tick 0 is due, in reference time (the run's `Start { epoch, .. }`).
    pub epoch: RefTime,
    /// Tick period, in reference time.
    pub period: TimeDelta,
    /// Busy-wait for this long before each deadline instead of sleeping (0: never spin).
    #[serde(default)]
    pub spin: TimeDelta,
    /// What to do after an overrun.
    #[serde(default)]
    pub overrun_policy: OverrunPolicy,
}

impl TickerConfig {
    /// Ticks every `period` from `epoch`, no spin, the default overrun policy.
    pub fn new(epoch: RefTime, period: TimeDelta) -> Self {
        TickerConfig {
            epoch,
            period,
            spin: TimeDelta::ZERO,
            overrun_policy: OverrunPolicy::default(),
        }
    }

    /// With a spin of `spin` before each deadline.
    pub fn with_spin(self, spin: TimeDelta) -> Self {
        TickerConfig { spin, ..self }
    }

    /// With another overrun policy.
    pub fn with_overrun_policy(self, overrun_policy: OverrunPolicy) -> Self {
        TickerConfig {
            overrun_policy,
            ..self
        }
    }
}

/// A mapping shared between the ticker thread and whoever estimates it (the clocksync task).
#[derive(Debug)]
struct SharedMapping {
    /// Bumped on every update, so the ticker only locks when something changed.
    version: AtomicU64,
    mapping: Mutex<ClockMapping>,
}

impl SharedMapping {
    fn lock(&self) -> MutexGuard<'_, ClockMapping> {
        // A writer that panicked mid-update (impossible with `panic = "abort"`) leaves a whole
        // `ClockMapping` behind anyway: it is `Copy` and written in one assignment.
        self.mapping.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Updates a running ticker's clock mapping from another thread. Cheap to clone.
#[derive(Debug, Clone)]
pub struct MappingHandle(Arc<SharedMapping>);

impl MappingHandle {
    /// A handle holding `mapping`, before any ticker exists: the daemon's time base, which
    /// the clocksync task updates and tickers follow ([`Ticker::with_mapping_handle`]).
    pub fn new(mapping: ClockMapping) -> Result<Self, TickerError> {
        validate_mapping(&mapping)?;
        Ok(MappingHandle(Arc::new(SharedMapping {
            version: AtomicU64::new(0),
            mapping: Mutex::new(mapping),
        })))
    }

    /// Replaces the mapping; the ticker uses it from the next tick it plans. Refused (and the
    /// old one kept) if invalid.
    pub fn set(&self, mapping: ClockMapping) -> Result<(), TickerError> {
        validate_mapping(&mapping)?;
        *self.0.lock() = mapping;
        self.0.version.fetch_add(1, Ordering::Release);
        Ok(())
    }

    /// The latest mapping set.
    pub fn get(&self) -> ClockMapping {
        *self.0.lock()
    }
}

/// A periodic ticker: [`Ticker::wait`] blocks until the next tick's deadline and returns it.
#[derive(Debug)]
pub struct Ticker {
    schedule: Schedule,
    spin: TimeDelta,
    shared: Arc<SharedMapping>,
    seen_version: u64,
    /// The thread whose timer slack was last set (slack is per thread).
    slack_set_for: Option<std::thread::ThreadId>,
}

impl Ticker {
    /// A ticker with the given schedule, mapping reference time to this node's clock with
    /// `mapping` (use [`ClockMapping::IDENTITY`] on the reference node).
    pub fn new(config: TickerConfig, mapping: ClockMapping) -> Result<Self, TickerError> {
        Self::with_mapping_handle(config, MappingHandle::new(mapping)?)
    }

    /// A ticker that follows the mapping in `handle`: every update made through it (or any
    /// clone of it) is used from the next tick planned.
    pub fn with_mapping_handle(
        config: TickerConfig,
        handle: MappingHandle,
    ) -> Result<Self, TickerError> {
        if config.spin < TimeDelta::ZERO || config.spin >= config.period {
            if config.period <= TimeDelta::ZERO {
                return Err(TickerError::NonPositivePeriod(config.period));
            }
            return Err(TickerError::BadSpin {
                spin: config.spin,
                period: config.period,
            });
        }
        let MappingHandle(shared) = handle;
        // Read the version before the mapping: an update racing with this constructor is then
        // picked up again at the first wait rather than lost.
        let seen_version = shared.version.load(Ordering::Acquire);
        let mapping = *shared.lock();
        let schedule = Schedule::new(config.epoch, config.period, config.overrun_policy, mapping)?;
        Ok(Ticker {
            schedule,
            spin: config.spin,
            shared,
            seen_version,
            slack_set_for: None,
        })
    }

    /// A handle to update the mapping from another thread.
    pub fn mapping_handle(&self) -> MappingHandle {
        MappingHandle(Arc::clone(&self.shared))
    }

    /// Replaces the mapping from the ticker's own thread (same effect as
    /// [`MappingHandle::set`]).
    pub fn set_mapping(&mut self, mapping: ClockMapping) -> Result<(), TickerError> {
        self.mapping_handle().set(mapping)
    }

    /// Makes the first tick `k` (see [`Schedule::start_at`]).
    pub fn start_at(&mut self, k: u64) {
        self.schedule.start_at(k);
    }

    /// Sleeps until the next tick is due and returns it. Never returns early; returns at once
    /// (late) after an overrun, per the overrun policy.
    pub fn wait(&mut self) -> Tick {
        self.ensure_timer_slack();
        self.refresh_mapping();
        let planned = self.schedule.plan(now_local());
        sleep_until(planned.deadline_local, self.spin);
        let woke = now_local();
        self.schedule.fire(planned, woke)
    }

    fn ensure_timer_slack(&mut self) {
        let thread = std::thread::current().id();
        if self.slack_set_for != Some(thread) {
            if let Err(error) = set_minimal_timer_slack() {
                tracing::warn!(
                    ?error,
                    "Could not reduce timer slack; wake-ups may be 50 µs late"
                );
            }
            self.slack_set_for = Some(thread);
        }
    }

    fn refresh_mapping(&mut self) {
        let version = self.shared.version.load(Ordering::Acquire);
        if version != self.seen_version {
            let mapping = *self.shared.lock();
            // Validated by `MappingHandle::set`, so this cannot fail.
            if self.schedule.set_mapping(mapping).is_ok() {
                self.seen_version = version;
            }
        }
    }

    /// The schedule (deadlines, mapping, counters).
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// Lateness of the ticks run so far.
    pub fn lateness(&self) -> &LatenessHistogram {
        self.schedule.lateness()
    }

    /// Counters and lateness percentiles so far (serde snapshot).
    pub fn stats(&self) -> TickerStats {
        self.schedule.stats()
    }
}

/// Sets the calling thread's timer slack to 1 ns (the smallest value; 0 means "default").
pub fn set_minimal_timer_slack() -> std::io::Result<()> {
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument and touches no memory.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The calling thread's timer slack in nanoseconds.
pub fn timer_slack_ns() -> std::io::Result<u64> {
    // SAFETY: PR_GET_TIMERSLACK takes no argument and returns the slack as its result.
    let rc = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
    u64::try_from(rc).map_err(|_| std::io::Error::last_os_error())
}

/// Sleeps on `CLOCK_MONOTONIC` until `deadline - spin`, then busy-waits until `deadline`.
pub fn sleep_until(deadline: LocalTime, spin: TimeDelta) {
    let wake = deadline - spin.max(TimeDelta::ZERO);
    clock_nanosleep_until(wake);
    if spin > TimeDelta::ZERO {
        while now_local() < deadline {
            std::hint::spin_loop();
        }
    }
}

/// `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`, resumed after signals. Returns at once
/// for a deadline in the past.
fn clock_nanosleep_until(deadline: LocalTime) {
    let ns = deadline.as_nanos().max(0);
    let ts = libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec that outlives the call; with TIMER_ABSTIME the
        // remaining-time pointer is unused, so null is allowed.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number (not -1/errno). EINTR: a signal arrived;
        // sleep again to the same absolute deadline. Anything else (EINVAL, impossible for a
        // normalised non-negative timespec) must not turn into a busy loop: give up.
        if rc != libc::EINTR {
            if rc != 0 {
                tracing::warn!(error = rc, "clock_nanosleep failed");
            }
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleep_until_never_returns_early() {
        for spin_us in [0, 200] {
            let deadline = now_local() + TimeDelta::from_millis(2);
            sleep_until(deadline, TimeDelta::from_micros(spin_us));
            assert!(now_local() >= deadline);
        }
        // A deadline in the past returns at once (no hang).
        sleep_until(LocalTime::from_nanos(0), TimeDelta::ZERO);
        sleep_until(LocalTime::from_nanos(-5), TimeDelta::ZERO);
    }

    #[test]
    fn waiting_reduces_the_threads_timer_slack() {
        std::thread::spawn(|| {
            let now = RefTime::from_nanos(now_local().as_nanos());
            let config = TickerConfig::new(now, TimeDelta::from_millis(1));
            let mut ticker = Ticker::new(config, ClockMapping::IDENTITY).unwrap();
            ticker.wait();
            assert_eq!(timer_slack_ns().unwrap(), 1);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_handle_made_first_drives_the_ticker() {
        let handle = MappingHandle::new(ClockMapping::IDENTITY).unwrap();
        let now = RefTime::from_nanos(now_local().as_nanos());
        let config = TickerConfig::new(now, TimeDelta::from_millis(1));
        let mut ticker = Ticker::with_mapping_handle(config, handle.clone()).unwrap();
        let shifted = ClockMapping {
            anchor_ref: RefTime::from_nanos(-2_000_000),
            ..ClockMapping::IDENTITY
        };
        handle.set(shifted).unwrap();
        let tick = ticker.wait();
        assert_eq!(ticker.schedule().mapping(), &shifted);
        assert_eq!(tick.deadline_local, shifted.to_local(tick.deadline_ref));
        assert_eq!(ticker.mapping_handle().get(), shifted);
        let bad = ClockMapping {
            rate_error: f64::INFINITY,
            ..ClockMapping::IDENTITY
        };
        assert!(MappingHandle::new(bad).is_err());
    }

    #[test]
    fn bad_spin_is_refused() {
        let c = TickerConfig::new(RefTime::from_nanos(0), TimeDelta::from_millis(1));
        let e = Ticker::new(
            c.with_spin(TimeDelta::from_millis(1)),
            ClockMapping::IDENTITY,
        );
        assert!(matches!(e, Err(TickerError::BadSpin { .. })));
        let e = Ticker::new(
            c.with_spin(TimeDelta::from_micros(-1)),
            ClockMapping::IDENTITY,
        );
        assert!(matches!(e, Err(TickerError::BadSpin { .. })));
        let e = Ticker::new(
            TickerConfig::new(RefTime::from_nanos(0), TimeDelta::from_nanos(-1)),
            ClockMapping::IDENTITY,
        );
        assert!(matches!(e, Err(TickerError::NonPositivePeriod(_))));
    }

    #[test]
    fn config_reads_from_kebab_case_with_defaults() {
        let c: TickerConfig = serde_json::from_str(r#"{"epoch": 0, "period": 1000000}"#).unwrap();
        assert_eq!(
            c,
            TickerConfig::new(RefTime::from_nanos(0), TimeDelta::from_millis(1))
        );
        let c: TickerConfig = serde_json::from_str(
            r#"{"epoch": 0, "period": 1000000, "spin": 50000, "overrun-policy": "next-future"}"#,
        )
        .unwrap();
        assert_eq!(c.overrun_policy, OverrunPolicy::NextFuture);
        assert!(serde_json::from_str::<TickerConfig>(r#"{"epoch":0,"period":1,"x":1}"#).is_err());
    }
}
