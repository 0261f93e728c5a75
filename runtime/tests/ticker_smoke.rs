//! Real-time smoke test of the ticker: it really sleeps, so it asserts behaviour only (indices,
//! deadlines, counters), never timing: this VM stalls for 50-100 ms at times.

use std::time::Duration;

use ncs_protocol::time::{ClockMapping, RefTime, TimeDelta};
use ncs_runtime::clock::now_local;
use ncs_runtime::ticker::{OverrunPolicy, Ticker, TickerConfig};

const PERIOD: TimeDelta = TimeDelta::from_millis(2);

fn start_soon() -> RefTime {
    // Identity mapping: reference time is local time; start 5 ms from now.
    RefTime::from_nanos((now_local() + TimeDelta::from_millis(5)).as_nanos())
}

#[test]
fn fifty_ticks_at_two_milliseconds() {
    let epoch = start_soon();
    let config = TickerConfig::new(epoch, PERIOD).with_spin(TimeDelta::from_micros(100));
    let mut ticker = Ticker::new(config, ClockMapping::IDENTITY).unwrap();
    let mut last_k = None;
    let mut ran = 0u64;
    let mut skipped = 0u64;
    while ran < 50 {
        let tick = ticker.wait();
        // Never early, deadlines on the grid, indices strictly increasing with skips counted.
        assert!(tick.woke_local >= tick.deadline_local, "{tick:?}");
        assert_eq!(tick.lateness, tick.woke_local - tick.deadline_local);
        assert_eq!(
            tick.deadline_ref,
            epoch + PERIOD.saturating_mul(tick.k as i64)
        );
        assert_eq!(tick.deadline_local.as_nanos(), tick.deadline_ref.as_nanos());
        match last_k {
            // Tick 0 is 5 ms away when the ticker starts; a VM stall longer than that makes
            // the first tick a later one, which is correct too.
            None => assert!(tick.deadline_ref >= epoch),
            Some(prev) => assert_eq!(tick.k, prev + 1 + tick.skipped, "{tick:?}"),
        }
        last_k = Some(tick.k);
        ran += 1;
        skipped += tick.skipped;
    }
    let stats = ticker.stats();
    assert_eq!(stats.ticks, 50);
    assert_eq!(stats.skipped, skipped);
    // Ticks slept for and ticks run at once after a stall: every tick is in one histogram.
    assert_eq!(stats.lateness.count + stats.overdue_lateness.count, 50);
    assert!(stats.overruns <= stats.ticks);
}

#[test]
fn slow_work_is_an_overrun_and_skips_instead_of_bursting() {
    let epoch = start_soon();
    for policy in [OverrunPolicy::LatestDue, OverrunPolicy::NextFuture] {
        let config = TickerConfig::new(epoch, PERIOD).with_overrun_policy(policy);
        let mut ticker = Ticker::new(config, ClockMapping::IDENTITY).unwrap();
        let first = ticker.wait();
        // Work for three periods and a half: at least two deadlines pass.
        std::thread::sleep(Duration::from_millis(7));
        let next = ticker.wait();
        assert!(next.overrun, "{policy:?} {next:?}");
        assert!(next.skipped >= 2, "{policy:?} {next:?}");
        assert_eq!(next.k, first.k + 1 + next.skipped);
        assert!(ticker.stats().overruns >= 1);
    }
}

#[test]
fn mapping_update_from_another_thread_is_used_for_the_next_tick() {
    let epoch = start_soon();
    let mut ticker = Ticker::new(TickerConfig::new(epoch, PERIOD), ClockMapping::IDENTITY).unwrap();
    let handle = ticker.mapping_handle();
    let first = ticker.wait();
    // The reference is 1 ms behind this clock: local deadlines move 1 ms later.
    let behind = ClockMapping {
        anchor_local: first.woke_local,
        anchor_ref: RefTime::from_nanos(first.woke_local.as_nanos()) - TimeDelta::from_millis(1),
        rate_error: 0.0,
    };
    std::thread::spawn(move || handle.set(behind).unwrap())
        .join()
        .unwrap();
    let tick = ticker.wait();
    assert_eq!(ticker.schedule().mapping(), &behind);
    assert_eq!(tick.deadline_local, behind.to_local(tick.deadline_ref));
    assert_eq!(
        tick.deadline_local.as_nanos() - tick.deadline_ref.as_nanos(),
        TimeDelta::from_millis(1).as_nanos()
    );
    // A broken mapping is refused and the running one stays.
    let bad = ClockMapping {
        rate_error: f64::NAN,
        ..behind
    };
    assert!(ticker.mapping_handle().set(bad).is_err());
    ticker.wait();
    assert_eq!(ticker.schedule().mapping(), &behind);
}
