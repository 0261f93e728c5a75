//! Once-per-interval reporting of a repeating problem (an unreachable forward address, a full
//! socket buffer): the first occurrence is reported at once, later ones are counted and
//! summarised at most once per interval, so a relay forwarding 50 000 packets/s to a dead port
//! writes one line every few seconds, not 50 000.
//!
//! Sans-IO: the caller passes the time.

use ncs_protocol::time::{LocalTime, TimeDelta};

/// Decides when a repeating event is worth a log line.
#[derive(Debug, Clone)]
pub struct RateLimited {
    interval: TimeDelta,
    last_report: Option<LocalTime>,
    suppressed: u64,
}

impl RateLimited {
    /// At most one report per `interval`.
    pub fn new(interval: TimeDelta) -> Self {
        RateLimited {
            interval,
            last_report: None,
            suppressed: 0,
        }
    }

    /// The event happened at `now`. `Some(n)`: log now, mentioning the `n` occurrences
    /// suppressed since the last report; `None`: stay quiet (counted).
    pub fn occurred(&mut self, now: LocalTime) -> Option<u64> {
        match self.last_report {
            Some(last) if now - last < self.interval => {
                self.suppressed += 1;
                None
            }
            _ => {
                self.last_report = Some(now);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_first_then_once_per_interval_with_the_suppressed_count() {
        let mut r = RateLimited::new(TimeDelta::from_millis(1000));
        let t = |ms: i64| LocalTime::from_nanos(ms * 1_000_000);
        assert_eq!(r.occurred(t(0)), Some(0));
        for ms in 1..1000 {
            assert_eq!(r.occurred(t(ms)), None);
        }
        assert_eq!(r.occurred(t(1000)), Some(999));
        assert_eq!(r.occurred(t(1001)), None);
        assert_eq!(r.occurred(t(5000)), Some(1));
    }
}
