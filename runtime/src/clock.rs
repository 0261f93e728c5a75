//! This node's clocks, read with `clock_gettime`.
//!
//! All timestamps in ncs are `CLOCK_MONOTONIC` nanoseconds ([`LocalTime`]): it never steps, so
//! intervals and the clocksync mapping stay valid however NTP or an operator sets the wall clock.
//! `CLOCK_REALTIME` is read only to convert kernel socket timestamps, which Linux takes on the
//! realtime clock (see [`crate::socket`]).
//!
//! Shells that use tokio timers should read `tokio::time::Instant` instead;
//! this clock is for the real-time thread and for packet timestamps, which must be on the same
//! timescale as the clocksync mapping.

use ncs_protocol::time::{LocalTime, TimeDelta};

/// Reads a POSIX clock in nanoseconds.
fn read_clock_ns(clock: libc::clockid_t) -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; `clock_gettime` only writes into it.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    // CLOCK_MONOTONIC and CLOCK_REALTIME always exist on Linux, and the pointer is valid, so
    // the only documented errors (EINVAL, EFAULT) cannot happen; keep a defined value anyway.
    debug_assert_eq!(rc, 0, "clock_gettime failed");
    timespec_to_ns(&ts)
}

/// A `timespec` as nanoseconds (saturating; 292 years of range).
// `time_t` and `c_long` are `i64` on 64-bit Linux but not on every target: keep the
// conversion, which is a no-op here.
#[allow(clippy::useless_conversion)]
pub(crate) fn timespec_to_ns(ts: &libc::timespec) -> i64 {
    i64::from(ts.tv_sec)
        .saturating_mul(1_000_000_000)
        .saturating_add(i64::from(ts.tv_nsec))
}

/// Now, on this node's monotonic clock (`CLOCK_MONOTONIC`, nanoseconds since boot).
pub fn now_local() -> LocalTime {
    LocalTime::from_nanos(read_clock_ns(libc::CLOCK_MONOTONIC))
}

/// Now, on the wall clock (`CLOCK_REALTIME`, nanoseconds since 1970), as a raw count: no ncs
/// timescale uses it.
pub fn now_realtime_ns() -> i64 {
    read_clock_ns(libc::CLOCK_REALTIME)
}

/// `CLOCK_REALTIME - CLOCK_MONOTONIC`, sampled now.
///
/// The two reads are a few tens of nanoseconds apart; the monotonic one is taken on both sides
/// of the realtime one and averaged, so the sampling itself adds no bias.
pub fn realtime_minus_monotonic() -> TimeDelta {
    let before = read_clock_ns(libc::CLOCK_MONOTONIC);
    let realtime = read_clock_ns(libc::CLOCK_REALTIME);
    let after = read_clock_ns(libc::CLOCK_MONOTONIC);
    let monotonic = before + (after - before) / 2;
    TimeDelta::from_nanos(realtime.saturating_sub(monotonic))
}

/// Converts a `CLOCK_REALTIME` stamp to this node's monotonic clock, given an offset sampled
/// with [`realtime_minus_monotonic`] close to the stamp.
pub fn realtime_to_local(realtime_ns: i64, realtime_minus_monotonic: TimeDelta) -> LocalTime {
    LocalTime::from_nanos(realtime_ns.saturating_sub(realtime_minus_monotonic.as_nanos()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_does_not_go_backwards() {
        let mut last = now_local();
        for _ in 0..1000 {
            let now = now_local();
            assert!(now >= last);
            last = now;
        }
    }

    #[test]
    fn realtime_converts_to_monotonic_near_now() {
        let offset = realtime_minus_monotonic();
        let local = realtime_to_local(now_realtime_ns(), offset);
        let now = now_local();
        // Same instant on both scales, up to the reads' spacing and any VM stall: loose bound,
        // this is a units/sign check, not a timing test.
        assert!(
            (now - local).abs() < TimeDelta::from_millis(500),
            "{local:?} vs {now:?}"
        );
    }
}
