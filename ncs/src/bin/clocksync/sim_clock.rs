//! A synthetic clock error for checking the estimator against ground truth on one host.
//!
//! On one machine both ends read the same `CLOCK_MONOTONIC`, so the true mapping is the
//! identity and any estimate can be checked exactly. `--sim-offset-ns` and `--sim-drift-ppm`
//! distort every reading of the *client's* clock (send stamps, receive stamps, timers):
//!
//! ```text
//! local' = local + offset + drift · (local − start)
//! ```
//!
//! so the estimator must find `t_ref = local = start + (local' − start − offset) / (1 + drift)`:
//! a true rate `m = 1 / (1 + drift)` and a true offset `t_ref − local'` that moves with time.

use ncs_protocol::time::{LocalTime, TimeDelta};

/// The distortion. With zero offset and drift it is the identity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimClock {
    start: LocalTime,
    offset_ns: i64,
    drift: f64,
}

impl SimClock {
    /// Distort readings from `start` on by `offset_ns` and `drift_ppm`.
    pub fn new(start: LocalTime, offset_ns: i64, drift_ppm: f64) -> Self {
        SimClock {
            start,
            offset_ns,
            drift: drift_ppm * 1e-6,
        }
    }

    /// Whether any distortion is applied.
    pub fn is_active(&self) -> bool {
        self.offset_ns != 0 || self.drift != 0.0
    }

    /// The distorted reading of a raw monotonic reading.
    pub fn read(&self, raw: LocalTime) -> LocalTime {
        let since = (raw - self.start).as_nanos() as f64;
        raw + TimeDelta::from_nanos(self.offset_ns)
            + TimeDelta::from_nanos((self.drift * since).round() as i64)
    }

    /// A span of distorted time as a span of real time (for sleeping until a deadline).
    pub fn real_span(&self, simulated: TimeDelta) -> TimeDelta {
        TimeDelta::from_nanos((simulated.as_nanos() as f64 / (1.0 + self.drift)).round() as i64)
    }

    /// The true rate `m = d t_ref / d local'`.
    pub fn true_rate(&self) -> f64 {
        1.0 / (1.0 + self.drift)
    }

    /// The true offset `t_ref − local'` at a distorted reading, in (fractional) ns.
    pub fn true_offset_ns(&self, simulated: LocalTime) -> f64 {
        let since = (simulated - self.start).as_nanos() as f64 - self.offset_ns as f64;
        let reference = self.start.as_nanos() as f64 + since / (1.0 + self.drift);
        reference - simulated.as_nanos() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_inverts_the_distortion() {
        let start = LocalTime::from_nanos(1_000_000_000_000);
        let sim = SimClock::new(start, 5_000_000, 100.0);
        let raw = start + TimeDelta::from_millis(10_000);
        let distorted = sim.read(raw);
        // 10 s at +100 ppm: 1 ms on top of the 5 ms offset.
        assert_eq!((distorted - raw).as_nanos(), 6_000_000);
        // The true offset at the distorted reading takes us back to the raw (= reference) time.
        assert!((sim.true_offset_ns(distorted) + 6_000_000.0).abs() < 1e-3);
        assert!((sim.true_rate() - 1.0 / 1.0001).abs() < 1e-15);
        assert!(sim.is_active());
        assert!(!SimClock::new(start, 0, 0.0).is_active());
    }
}
