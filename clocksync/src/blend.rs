//! Replacing one estimate by the next without a jump in reference time.
//!
//! The thesis replaces its mapping every 10 minutes; each new fit differs from the old one by
//! the old one's error (µs), so reference time as seen by the node would jump, possibly
//! backwards. A controller that timestamps packets or schedules ticks in reference time must
//! never see time run backwards (a tick would repeat, a measured delay could be negative).
//!
//! So a new mapping is *slewed in*: from the moment it is installed, the published time moves
//! linearly in weight from the old mapping to the new one over a blend interval `D`,
//!
//! ```text
//! r(t) = old(t) + w(t) · (new(t) − old(t)),   w(t) = clamp((t − t_install) / D, 0, 1)
//! ```
//!
//! which is continuous at both ends. Its slope is `old' + (new − old)/D + w·(new' − old')`, so
//! it stays positive (time never runs backwards) as long as the correction rate `|δ|/D` is
//! below one; we make `D` long enough that it is at most `max_slew` (500 ppm by default, the
//! bound ntpd uses for its own slews), which keeps a 10 ms control period within 5 µs of
//! nominal during a blend. The first mapping (nothing was published before) is installed at
//! once. The system clock itself is never touched.

use ncs_protocol::time::{ClockMapping, LocalTime, RefTime, TimeDelta};
use serde::{Deserialize, Serialize};

/// Tunables of the blend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct BlendConfig {
    /// Shortest blend (ns); small corrections still take this long.
    #[serde(default = "default_min_blend_ns")]
    pub min_blend_ns: i64,
    /// Largest correction rate `|δ| / D` (dimensionless; 500e-6 = 500 ppm). Must be in (0, 1).
    #[serde(default = "default_max_slew")]
    pub max_slew: f64,
}

fn default_min_blend_ns() -> i64 {
    1_000_000_000
}
fn default_max_slew() -> f64 {
    500e-6
}

impl Default for BlendConfig {
    fn default() -> Self {
        BlendConfig {
            min_blend_ns: default_min_blend_ns(),
            max_slew: default_max_slew(),
        }
    }
}

/// What installing a mapping did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Installed {
    /// Nothing was published before: the mapping is used at once.
    First,
    /// The new mapping is being slewed in.
    Blending {
        /// `new(t) − old(t)` at the install instant.
        correction: TimeDelta,
        /// How long the blend takes (local time).
        duration: TimeDelta,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    Unset,
    Steady(ClockMapping),
    Blending {
        /// The previous published function, linearised at `start` (continuous there).
        from: ClockMapping,
        to: ClockMapping,
        start: LocalTime,
        /// `to(start) − from(start)`, ns.
        correction: f64,
        /// D, ns (> 0).
        duration: f64,
    },
}

/// The published local-to-reference map, continuous and monotone across replacements.
#[derive(Debug, Clone, PartialEq)]
pub struct BlendedClock {
    config: BlendConfig,
    state: State,
}

impl BlendedClock {
    /// A clock that knows nothing yet. A `max_slew` outside (0, 1) is clamped into it (a slew
    /// of 100 % or more could stop or reverse time).
    pub fn new(mut config: BlendConfig) -> Self {
        if !(config.max_slew > 0.0 && config.max_slew < 1.0) {
            config.max_slew = default_max_slew();
        }
        config.min_blend_ns = config.min_blend_ns.max(1);
        BlendedClock {
            config,
            state: State::Unset,
        }
    }

    /// Publish `new` from local instant `now` on, blending from what was published before.
    pub fn install(&mut self, now: LocalTime, new: ClockMapping) -> Installed {
        let Some(current) = self.to_ref_exact(now) else {
            self.state = State::Steady(new);
            return Installed::First;
        };
        let from = ClockMapping {
            anchor_local: now,
            anchor_ref: RefTime::from_nanos(current.round() as i64),
            rate_error: self.rate_error_at(now),
        };
        // Keep the sub-nanosecond part of `current` so the blend starts exactly where the
        // previous function was (continuity to well below a nanosecond).
        let correction = new_minus(now, &new, current);
        let duration =
            (correction.abs() / self.config.max_slew).max(self.config.min_blend_ns as f64);
        self.state = State::Blending {
            from,
            to: new,
            start: now,
            correction,
            duration,
        };
        Installed::Blending {
            correction: TimeDelta::from_nanos(correction.round() as i64),
            duration: TimeDelta::from_nanos(duration.round() as i64),
        }
    }

    /// Reference time at a local instant, or `None` before the first mapping.
    pub fn to_ref(&self, local: LocalTime) -> Option<RefTime> {
        self.to_ref_exact(local)
            .map(|ns| RefTime::from_nanos(ns.round() as i64))
    }

    /// The mapping in force once any blend has finished (the latest estimate).
    pub fn target(&self) -> Option<ClockMapping> {
        match self.state {
            State::Unset => None,
            State::Steady(m) => Some(m),
            State::Blending { to, .. } => Some(to),
        }
    }

    /// Whether a blend is still running at `local`.
    pub fn is_blending_at(&self, local: LocalTime) -> bool {
        match self.state {
            State::Blending {
                start, duration, ..
            } => {
                let u = (local - start).as_nanos() as f64;
                u >= 0.0 && u < duration
            }
            _ => false,
        }
    }

    /// The published time as an exact real number of ns (rounded only by [`Self::to_ref`]):
    /// rounding a monotone real function keeps it monotone.
    fn to_ref_exact(&self, local: LocalTime) -> Option<f64> {
        match self.state {
            State::Unset => None,
            State::Steady(m) => Some(exact(&m, local)),
            State::Blending {
                from,
                to,
                start,
                correction,
                duration,
            } => {
                let u = (local - start).as_nanos() as f64;
                if u >= duration {
                    return Some(exact(&to, local));
                }
                if u <= 0.0 {
                    return Some(exact(&from, local));
                }
                // r − from(start) = u(1 + ε_from) + (u/D)(δ + u(ε_to − ε_from)), evaluated
                // relative to the start so that every term is small.
                let w = u / duration;
                let rate_gap = to.rate_error - from.rate_error;
                let rel = u * (1.0 + from.rate_error) + w * (correction + u * rate_gap);
                Some(from.anchor_ref.as_nanos() as f64 + rel)
            }
        }
    }

    /// Slope of the published function minus one, at `local`.
    fn rate_error_at(&self, local: LocalTime) -> f64 {
        match self.state {
            State::Unset => 0.0,
            State::Steady(m) => m.rate_error,
            State::Blending {
                from,
                to,
                start,
                correction,
                duration,
            } => {
                let u = (local - start).as_nanos() as f64;
                if u >= duration {
                    to.rate_error
                } else if u <= 0.0 {
                    from.rate_error
                } else {
                    let rate_gap = to.rate_error - from.rate_error;
                    from.rate_error + correction / duration + 2.0 * u * rate_gap / duration
                }
            }
        }
    }
}

/// `m(local)` as a real number: `anchor_ref + (1 + ε)(local − anchor_local)`.
fn exact(m: &ClockMapping, local: LocalTime) -> f64 {
    let dt = (local - m.anchor_local).as_nanos() as f64;
    m.anchor_ref.as_nanos() as f64 + dt + m.rate_error * dt
}

/// `new(now) − current`, computed without adding large numbers first.
fn new_minus(now: LocalTime, new: &ClockMapping, current: f64) -> f64 {
    let dt = (now - new.anchor_local).as_nanos() as f64;
    (new.anchor_ref.as_nanos() as f64 - current) + dt + new.rate_error * dt
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mapping(anchor: i64, offset: i64, rate_error: f64) -> ClockMapping {
        ClockMapping {
            anchor_local: LocalTime::from_nanos(anchor),
            anchor_ref: RefTime::from_nanos(anchor + offset),
            rate_error,
        }
    }

    fn assert_monotone_and_continuous(clock: &BlendedClock, from: i64, to: i64, step: i64) {
        let mut prev = clock.to_ref(LocalTime::from_nanos(from)).unwrap();
        let mut t = from + step;
        while t <= to {
            let r = clock.to_ref(LocalTime::from_nanos(t)).unwrap();
            let d = (r - prev).as_nanos();
            assert!(d >= 0, "time ran backwards by {d} ns at local {t}");
            // Slope at most 1 + 100 ppm rate + 500 ppm slew, plus rounding.
            assert!(
                d as f64 <= step as f64 * (1.0 + 700e-6) + 1.0,
                "jump of {d} ns over {step} ns at local {t}"
            );
            prev = r;
            t += step;
        }
    }

    #[test]
    fn first_install_is_immediate() {
        let mut c = BlendedClock::new(BlendConfig::default());
        assert_eq!(c.to_ref(LocalTime::from_nanos(5)), None);
        let m = mapping(0, 5_000_000, 0.0);
        assert_eq!(c.install(LocalTime::from_nanos(0), m), Installed::First);
        assert_eq!(
            c.to_ref(LocalTime::from_nanos(10)),
            Some(RefTime::from_nanos(5_000_010))
        );
    }

    /// The new estimate is 40 µs *behind* the old one: a plain replacement would make
    /// reference time jump back 40 µs. The blend must not, at any resolution.
    #[test]
    fn backward_correction_never_runs_time_backwards() {
        let mut c = BlendedClock::new(BlendConfig::default());
        let start = 1_000_000_000_000i64;
        c.install(LocalTime::from_nanos(0), mapping(0, 5_000_000, 100e-6));
        let old = c.to_ref(LocalTime::from_nanos(start)).unwrap();
        let new = mapping(start, (old.as_nanos() - start) - 40_000, 99e-6);
        let installed = c.install(LocalTime::from_nanos(start), new);
        let Installed::Blending {
            correction,
            duration,
        } = installed
        else {
            panic!("expected a blend, got {installed:?}");
        };
        assert_eq!(correction, TimeDelta::from_nanos(-40_000));
        // 40 µs at 500 ppm takes 80 ms, less than the 1 s minimum.
        assert_eq!(duration, TimeDelta::from_nanos(1_000_000_000));
        // Continuous at the install instant.
        assert_eq!(c.to_ref(LocalTime::from_nanos(start)), Some(old));
        // Nanosecond resolution around both ends, coarse in between.
        assert_monotone_and_continuous(&c, start - 5_000, start + 5_000, 1);
        assert_monotone_and_continuous(&c, start, start + 2_000_000_000, 997);
        let end = start + 1_000_000_000;
        assert_monotone_and_continuous(&c, end - 5_000, end + 5_000, 1);
        // After the blend: exactly the new mapping.
        let after = LocalTime::from_nanos(end + 10);
        assert_eq!(c.to_ref(after), Some(new.to_ref(after)));
        assert!(!c.is_blending_at(after));
        assert!(c.is_blending_at(LocalTime::from_nanos(start + 1)));
        assert_eq!(c.target(), Some(new));
    }

    /// A large correction (5 ms) is slewed at the configured rate, not squeezed into 1 s.
    #[test]
    fn large_correction_respects_max_slew() {
        let mut c = BlendedClock::new(BlendConfig::default());
        c.install(LocalTime::from_nanos(0), mapping(0, 0, 0.0));
        let installed = c.install(
            LocalTime::from_nanos(1_000),
            mapping(1_000, -5_000_000, 0.0),
        );
        assert_eq!(
            installed,
            Installed::Blending {
                correction: TimeDelta::from_nanos(-5_000_000),
                duration: TimeDelta::from_nanos(10_000_000_000)
            }
        );
        assert_monotone_and_continuous(&c, 0, 12_000_000_000, 9_973);
    }

    /// A new estimate arriving in the middle of a blend starts from the blended value.
    #[test]
    fn replacement_during_a_blend_stays_continuous() {
        let mut c = BlendedClock::new(BlendConfig::default());
        c.install(LocalTime::from_nanos(0), mapping(0, 1_000_000, 0.0));
        c.install(
            LocalTime::from_nanos(1_000_000),
            mapping(0, 1_030_000, 20e-6),
        );
        let mid = LocalTime::from_nanos(400_000_000);
        let before = c.to_ref(mid).unwrap();
        c.install(mid, mapping(0, 990_000, -30e-6));
        assert_eq!(c.to_ref(mid), Some(before));
        assert_monotone_and_continuous(&c, 0, 3_000_000_000, 1_009);
        assert_monotone_and_continuous(&c, 399_990_000, 400_010_000, 1);
    }

    #[test]
    fn nonsense_slew_is_clamped() {
        let mut c = BlendedClock::new(BlendConfig {
            min_blend_ns: 0,
            max_slew: 2.0,
        });
        c.install(LocalTime::from_nanos(0), mapping(0, 0, 0.0));
        c.install(LocalTime::from_nanos(0), mapping(0, -1_000_000, 0.0));
        assert_monotone_and_continuous(&c, 0, 3_000_000_000, 1_001);
    }
}
