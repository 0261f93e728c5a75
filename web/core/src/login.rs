//! The login rate limit: after too many failed logins for one key (a user name, a peer
//! address) within a window, further attempts are refused for a while, right or wrong.

use std::collections::HashMap;

use crate::time::Time;

/// The limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoginLimits {
    /// Failures within `window_ms` that lock the key.
    pub max_failures: u32,
    /// The window the failures are counted in, in milliseconds.
    pub window_ms: i64,
    /// How long a locked key stays locked after its last failure, in milliseconds.
    pub lockout_ms: i64,
}

impl Default for LoginLimits {
    fn default() -> LoginLimits {
        LoginLimits {
            max_failures: 5,
            window_ms: 60_000,
            lockout_ms: 60_000,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Record {
    failures: u32,
    window_start: Time,
    locked_until: Option<Time>,
}

/// Failed logins by key. Memory is bounded: records whose window and lockout are over are
/// dropped when the table grows past `capacity`.
#[derive(Debug, Clone)]
pub struct LoginLimiter {
    limits: LoginLimits,
    capacity: usize,
    records: HashMap<String, Record>,
}

impl LoginLimiter {
    /// A limiter keeping at most about `capacity` keys.
    pub fn new(limits: LoginLimits, capacity: usize) -> LoginLimiter {
        LoginLimiter {
            limits,
            capacity: capacity.max(1),
            records: HashMap::new(),
        }
    }

    /// `Err(milliseconds to wait)` while `key` is locked at `now`.
    pub fn check(&self, now: Time, key: &str) -> Result<(), i64> {
        match self.records.get(key).and_then(|r| r.locked_until) {
            Some(until) if now < until => Err(until.since(now)),
            _ => Ok(()),
        }
    }

    /// Counts a failed attempt for `key`; returns whether the key is now locked.
    pub fn record_failure(&mut self, now: Time, key: &str) -> bool {
        if self.records.len() >= self.capacity {
            self.prune(now);
        }
        let limits = self.limits;
        let record = self.records.entry(key.to_string()).or_insert(Record {
            failures: 0,
            window_start: now,
            locked_until: None,
        });
        if now.since(record.window_start) >= limits.window_ms {
            record.failures = 0;
            record.window_start = now;
        }
        record.failures = record.failures.saturating_add(1);
        if record.failures >= limits.max_failures {
            record.locked_until = Some(now.plus(limits.lockout_ms));
        }
        record.locked_until.is_some_and(|until| now < until)
    }

    /// A successful login clears `key`'s failures.
    pub fn record_success(&mut self, key: &str) {
        self.records.remove(key);
    }

    /// Keys with a record.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// Whether no key has a record.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    fn prune(&mut self, now: Time) {
        let limits = self.limits;
        self.records.retain(|_, r| {
            now.since(r.window_start) < limits.window_ms
                || r.locked_until.is_some_and(|until| now < until)
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(s: i64) -> Time {
        Time::from_millis(s * 1000)
    }

    #[test]
    fn five_failures_in_a_minute_lock_the_key_for_a_minute() {
        let mut limiter = LoginLimiter::new(LoginLimits::default(), 100);
        for i in 0..4 {
            assert!(!limiter.record_failure(t(i), "ann"));
            assert_eq!(limiter.check(t(i), "ann"), Ok(()));
        }
        assert!(limiter.record_failure(t(4), "ann"));
        assert_eq!(limiter.check(t(5), "ann"), Err(59_000));
        assert_eq!(
            limiter.check(t(5), "bob"),
            Ok(()),
            "other keys are not affected"
        );
        assert_eq!(limiter.check(t(64), "ann"), Ok(()));
    }

    #[test]
    fn failures_spread_over_more_than_the_window_do_not_lock() {
        let mut limiter = LoginLimiter::new(LoginLimits::default(), 100);
        for i in 0..20 {
            assert!(!limiter.record_failure(t(i * 20), "ann"), "failure {i}");
        }
    }

    #[test]
    fn a_success_clears_the_count() {
        let mut limiter = LoginLimiter::new(LoginLimits::default(), 100);
        for i in 0..4 {
            limiter.record_failure(t(i), "ann");
        }
        limiter.record_success("ann");
        assert!(!limiter.record_failure(t(5), "ann"));
    }

    #[test]
    fn stale_records_are_pruned_at_capacity() {
        let mut limiter = LoginLimiter::new(LoginLimits::default(), 10);
        for i in 0..10 {
            limiter.record_failure(t(0), &format!("user{i}"));
        }
        assert_eq!(limiter.len(), 10);
        limiter.record_failure(t(1000), "late");
        assert_eq!(limiter.len(), 1);
    }
}
