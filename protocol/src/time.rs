//! Timescales and the mapping between them.
//!
//! Every node has its own monotonic clock (`CLOCK_MONOTONIC`), and the loop needs one common
//! time base: *reference time*, the monotonic clock of the reference node (the clocksync
//! server). Mixing the two up is the classic bug of networked control code (a delay computed
//! from a local stamp minus a reference stamp is off by the clock offset), so they are distinct
//! types: a [`LocalTime`] cannot be subtracted from a [`RefTime`].
//!
//! ```compile_fail
//! use ncs_protocol::time::{LocalTime, RefTime};
//! let a = LocalTime::from_nanos(1);
//! let b = RefTime::from_nanos(2);
//! let _ = b - a; // different timescales: does not compile
//! ```
//!
//! Both are signed nanosecond counts in an `i64`, which spans ±292 years: no wrap-around can
//! occur for monotonic clocks (they count from boot), so plain `i64` arithmetic is used, with
//! saturation where a value comes from the network.

use core::fmt;
use core::marker::PhantomData;
use core::ops::{Add, AddAssign, Neg, Sub, SubAssign};

use serde::{Deserialize, Serialize};

/// A timescale marker.
pub trait Timescale: Copy + Eq + Ord + fmt::Debug + Default {
    /// Short name used in `Debug` output.
    const NAME: &'static str;
}

/// The reference node's monotonic clock: the one time base of a run.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug, Default, Hash)]
pub struct Reference;
impl Timescale for Reference {
    const NAME: &'static str = "ref";
}

/// This node's own monotonic clock.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug, Default, Hash)]
pub struct Local;
impl Timescale for Local {
    const NAME: &'static str = "local";
}

/// A signed span of time in nanoseconds, the same on every timescale.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct TimeDelta(i64);

impl TimeDelta {
    /// Zero length.
    pub const ZERO: TimeDelta = TimeDelta(0);

    /// From nanoseconds.
    pub const fn from_nanos(ns: i64) -> Self {
        TimeDelta(ns)
    }
    /// From microseconds (saturating).
    pub const fn from_micros(us: i64) -> Self {
        TimeDelta(us.saturating_mul(1_000))
    }
    /// From milliseconds (saturating).
    pub const fn from_millis(ms: i64) -> Self {
        TimeDelta(ms.saturating_mul(1_000_000))
    }
    /// From seconds as a float, rounded to the nearest nanosecond (saturating; NaN gives zero).
    pub fn from_secs_f64(s: f64) -> Self {
        // `as` saturates on overflow and maps NaN to 0, which is what we want here.
        TimeDelta((s * 1e9).round() as i64)
    }
    /// Nanoseconds.
    pub const fn as_nanos(self) -> i64 {
        self.0
    }
    /// Seconds as a float.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }
    /// Milliseconds as a float.
    pub fn as_millis_f64(self) -> f64 {
        self.0 as f64 * 1e-6
    }
    /// Absolute value (saturating).
    pub const fn abs(self) -> Self {
        TimeDelta(self.0.saturating_abs())
    }
    /// Multiply by an integer count (saturating), e.g. `period * k`.
    pub const fn saturating_mul(self, n: i64) -> Self {
        TimeDelta(self.0.saturating_mul(n))
    }
}

impl fmt::Debug for TimeDelta {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}ns", self.0)
    }
}

impl Add for TimeDelta {
    type Output = TimeDelta;
    fn add(self, rhs: TimeDelta) -> TimeDelta {
        TimeDelta(self.0.saturating_add(rhs.0))
    }
}
impl Sub for TimeDelta {
    type Output = TimeDelta;
    fn sub(self, rhs: TimeDelta) -> TimeDelta {
        TimeDelta(self.0.saturating_sub(rhs.0))
    }
}
impl Neg for TimeDelta {
    type Output = TimeDelta;
    fn neg(self) -> TimeDelta {
        TimeDelta(self.0.saturating_neg())
    }
}

impl From<core::time::Duration> for TimeDelta {
    fn from(d: core::time::Duration) -> Self {
        TimeDelta(i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
    }
}

/// A point in time on timescale `S`, in nanoseconds.
#[derive(Serialize, Deserialize)]
#[serde(transparent)]
pub struct Timestamp<S: Timescale> {
    ns: i64,
    #[serde(skip)]
    scale: PhantomData<S>,
}

/// A point in reference time.
pub type RefTime = Timestamp<Reference>;
/// A point on this node's monotonic clock.
pub type LocalTime = Timestamp<Local>;

impl<S: Timescale> Timestamp<S> {
    /// From a nanosecond count on this timescale.
    pub const fn from_nanos(ns: i64) -> Self {
        Timestamp {
            ns,
            scale: PhantomData,
        }
    }
    /// The nanosecond count.
    pub const fn as_nanos(self) -> i64 {
        self.ns
    }
    /// Seconds as a float (for traces and plots).
    pub fn as_secs_f64(self) -> f64 {
        self.ns as f64 * 1e-9
    }
}

impl<S: Timescale> Clone for Timestamp<S> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<S: Timescale> Copy for Timestamp<S> {}
impl<S: Timescale> PartialEq for Timestamp<S> {
    fn eq(&self, other: &Self) -> bool {
        self.ns == other.ns
    }
}
impl<S: Timescale> Eq for Timestamp<S> {}
impl<S: Timescale> PartialOrd for Timestamp<S> {
    fn partial_cmp(&self, other: &Self) -> Option<core::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl<S: Timescale> Ord for Timestamp<S> {
    fn cmp(&self, other: &Self) -> core::cmp::Ordering {
        self.ns.cmp(&other.ns)
    }
}
impl<S: Timescale> core::hash::Hash for Timestamp<S> {
    fn hash<H: core::hash::Hasher>(&self, state: &mut H) {
        self.ns.hash(state);
    }
}
impl<S: Timescale> Default for Timestamp<S> {
    fn default() -> Self {
        Self::from_nanos(0)
    }
}
impl<S: Timescale> fmt::Debug for Timestamp<S> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}({}ns)", S::NAME, self.ns)
    }
}

impl<S: Timescale> Sub for Timestamp<S> {
    type Output = TimeDelta;
    fn sub(self, rhs: Self) -> TimeDelta {
        TimeDelta(self.ns.saturating_sub(rhs.ns))
    }
}
impl<S: Timescale> Add<TimeDelta> for Timestamp<S> {
    type Output = Self;
    fn add(self, rhs: TimeDelta) -> Self {
        Self::from_nanos(self.ns.saturating_add(rhs.0))
    }
}
impl<S: Timescale> Sub<TimeDelta> for Timestamp<S> {
    type Output = Self;
    fn sub(self, rhs: TimeDelta) -> Self {
        Self::from_nanos(self.ns.saturating_sub(rhs.0))
    }
}
impl<S: Timescale> AddAssign<TimeDelta> for Timestamp<S> {
    fn add_assign(&mut self, rhs: TimeDelta) {
        *self = *self + rhs;
    }
}
impl<S: Timescale> SubAssign<TimeDelta> for Timestamp<S> {
    fn sub_assign(&mut self, rhs: TimeDelta) {
        *self = *self - rhs;
    }
}

/// An affine map from this node's clock to reference time:
/// `t_ref = anchor_ref + (1 + rate_error) * (t_local - anchor_local)`.
///
/// This is the thesis's `t^CS = m * t^CC + c` (Nilsson 1998), stored in the numerically robust
/// centred form: the rate is kept as `rate_error = m - 1` so that a drift of a few ppm is not lost
/// in the rounding of `1 + ε`, and the anchor is a recent point so that the products stay small.
/// The mapping is what clocksync estimates; clocks themselves are never stepped or slewed.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct ClockMapping {
    /// A local instant, usually the centre of the fit window.
    pub anchor_local: LocalTime,
    /// The reference time at `anchor_local`.
    pub anchor_ref: RefTime,
    /// `m - 1`: positive when the reference clock runs faster than the local one.
    pub rate_error: f64,
}

impl ClockMapping {
    /// The identity map (this node is the reference, or nothing is known yet).
    pub const IDENTITY: ClockMapping = ClockMapping {
        anchor_local: LocalTime::from_nanos(0),
        anchor_ref: RefTime::from_nanos(0),
        rate_error: 0.0,
    };

    /// The rate `m = d t_ref / d t_local`.
    pub fn rate(&self) -> f64 {
        1.0 + self.rate_error
    }

    /// Reference time at a local instant.
    pub fn to_ref(&self, local: LocalTime) -> RefTime {
        let dt = (local - self.anchor_local).as_nanos();
        let correction = (self.rate_error * dt as f64).round() as i64;
        self.anchor_ref + TimeDelta::from_nanos(dt.saturating_add(correction))
    }

    /// The local instant at which reference time reads `reference` (inverse of [`Self::to_ref`]).
    pub fn to_local(&self, reference: RefTime) -> LocalTime {
        let dt = (reference - self.anchor_ref).as_nanos() as f64;
        // dt_local = dt_ref / (1 + eps), written so that small eps keeps full precision.
        let dt_local = dt - dt * self.rate_error / (1.0 + self.rate_error);
        self.anchor_local + TimeDelta::from_nanos(dt_local.round() as i64)
    }

    /// Offset `t_ref - t_local` at a local instant (positive when the reference is ahead).
    pub fn offset_at(&self, local: LocalTime) -> TimeDelta {
        TimeDelta::from_nanos(
            self.to_ref(local)
                .as_nanos()
                .saturating_sub(local.as_nanos()),
        )
    }

    /// Convert a local span into a reference span.
    pub fn delta_to_ref(&self, d: TimeDelta) -> TimeDelta {
        let ns = d.as_nanos();
        TimeDelta::from_nanos(ns.saturating_add((self.rate_error * ns as f64).round() as i64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mapping_round_trips_and_keeps_ppm_precision() {
        let m = ClockMapping {
            anchor_local: LocalTime::from_nanos(1_000_000_000_000),
            anchor_ref: RefTime::from_nanos(1_000_005_000_000),
            rate_error: 100e-6,
        };
        let t = LocalTime::from_nanos(1_010_000_000_000); // 10 s after the anchor
        let r = m.to_ref(t);
        // 10 s at +100 ppm gains 1 ms on top of the 5 ms offset.
        assert_eq!(r.as_nanos(), 1_010_006_000_000);
        assert_eq!(m.to_local(r), t);
        assert_eq!(m.offset_at(t), TimeDelta::from_millis(6));
    }

    #[test]
    fn identity_is_identity() {
        let t = LocalTime::from_nanos(123_456_789);
        assert_eq!(ClockMapping::IDENTITY.to_ref(t).as_nanos(), t.as_nanos());
        assert_eq!(
            ClockMapping::IDENTITY
                .to_local(RefTime::from_nanos(42))
                .as_nanos(),
            42
        );
    }

    #[test]
    fn arithmetic_saturates_instead_of_wrapping() {
        let t = RefTime::from_nanos(i64::MAX - 1);
        assert_eq!((t + TimeDelta::from_nanos(10)).as_nanos(), i64::MAX);
        assert_eq!(TimeDelta::from_secs_f64(f64::NAN), TimeDelta::ZERO);
    }
}
