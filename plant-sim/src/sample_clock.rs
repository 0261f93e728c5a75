//! The sample grid of a discrete-time model inside a continuously stepped simulator.
//!
//! The simulator may step at 1 kHz while a model is defined at h = 10 ms (the thesis's ARX
//! models), or step irregularly. Rather than reject such steps, a discrete model keeps its own
//! grid `0, h, 2h, ...` and, for a step over `[t0, t1)` with input `u` held:
//!
//! * **latches** `u` as its sample `u[k]` at every grid instant `k h` in `[t0, t1)` (the input
//!   in effect at that instant), and
//! * **updates** its state `x[k] -> x[k+1]` at every grid instant `(k+1) h` in `(t0, t1]`, using
//!   the sample latched at `k h`.
//!
//! At an instant inside the step both happen, the update first. So the outputs at time `t` are
//! those of sample `floor(t / h)`, and a model stepped with `dt = h` behaves exactly like the
//! textbook recursion `x[k+1] = f(x[k], u[k])`. Time is integer nanoseconds, so grids of 10 ms
//! or 1 ms never drift.

use ncs_protocol::time::TimeDelta;

/// What a step over `[t0, t1)` means for a grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Span {
    /// `t0` is a grid instant: latch before anything else.
    pub latch_at_start: bool,
    /// Number of grid instants in `(t0, t1]`: state updates to perform.
    pub updates: u64,
    /// `t1` is a grid instant: do not latch after the last update (the next step's input is
    /// the one in effect at `t1`).
    pub ends_on_instant: bool,
    /// Grid index of the first update instant (its time is `first_update * period`).
    pub first_update: i64,
}

impl Span {
    /// Whether to latch after update number `i` (0-based).
    pub fn latch_after(&self, i: u64) -> bool {
        i + 1 < self.updates || !self.ends_on_instant
    }
}

/// A grid with a fixed period and the current time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct SampleClock {
    period_ns: i64,
    now_ns: i64,
}

impl SampleClock {
    /// A grid with `period` (> 0, checked by the model's constructor), at time zero.
    pub fn new(period: TimeDelta) -> Self {
        SampleClock {
            period_ns: period.as_nanos().max(1),
            now_ns: 0,
        }
    }

    /// Current time.
    pub fn now(&self) -> TimeDelta {
        TimeDelta::from_nanos(self.now_ns)
    }

    /// Time of grid instant `index`.
    pub fn instant(&self, index: i64) -> TimeDelta {
        TimeDelta::from_nanos(index.saturating_mul(self.period_ns))
    }

    /// Plan a step of `dt` (>= 0) without advancing.
    pub fn plan(&self, dt: TimeDelta) -> Span {
        let t0 = self.now_ns;
        let t1 = t0.saturating_add(dt.as_nanos().max(0));
        let p = self.period_ns;
        // t0, t1 >= 0, so integer division is floor division.
        let k0 = t0 / p;
        let k1 = t1 / p;
        Span {
            latch_at_start: t0 % p == 0 && t1 > t0,
            updates: u64::try_from(k1 - k0).unwrap_or(0),
            ends_on_instant: t1 % p == 0,
            first_update: k0 + 1,
        }
    }

    /// Advance the time by `dt` (after the model has carried out the plan).
    pub fn advance(&mut self, dt: TimeDelta) {
        self.now_ns = self.now_ns.saturating_add(dt.as_nanos().max(0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: i64) -> TimeDelta {
        TimeDelta::from_millis(v)
    }

    #[test]
    fn whole_period_steps_latch_then_update() {
        let c = SampleClock::new(ms(10));
        let s = c.plan(ms(10));
        assert!(s.latch_at_start);
        assert_eq!(s.updates, 1);
        assert!(s.ends_on_instant);
        assert!(!s.latch_after(0));
        assert_eq!(s.first_update, 1);
    }

    #[test]
    fn fine_steps_update_only_on_grid() {
        let mut c = SampleClock::new(ms(10));
        let mut updates = 0;
        let mut latches = 0;
        for _ in 0..30 {
            let s = c.plan(ms(1));
            latches += u64::from(s.latch_at_start);
            for i in 0..s.updates {
                updates += 1;
                latches += u64::from(s.latch_after(i));
            }
            c.advance(ms(1));
        }
        assert_eq!(updates, 3);
        assert_eq!(latches, 3);
        assert_eq!(c.now(), ms(30));
    }

    #[test]
    fn long_step_latches_between_updates() {
        let mut c = SampleClock::new(ms(10));
        c.advance(ms(5));
        let s = c.plan(ms(30)); // [5, 35): instants 10, 20, 30
        assert!(!s.latch_at_start);
        assert_eq!(s.updates, 3);
        assert!(!s.ends_on_instant);
        assert!((0..3).all(|i| s.latch_after(i)));
        assert_eq!(c.instant(s.first_update), ms(10));
    }

    #[test]
    fn zero_step_does_nothing() {
        let c = SampleClock::new(ms(10));
        let s = c.plan(TimeDelta::ZERO);
        assert!(!s.latch_at_start);
        assert_eq!(s.updates, 0);
    }
}
