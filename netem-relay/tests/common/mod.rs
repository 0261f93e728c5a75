//! Helpers shared by the integration tests: drive an engine in virtual time.
// Test helpers: not every test uses every helper, and a failed setup should panic loudly.
#![allow(dead_code, clippy::unwrap_used)]

use ncs_protocol::time::{Local, LocalTime};
use netem_relay::{Impairment, Profile, Released, ScheduleConfig};

pub type Out = Released<u64, Local>;

pub fn profile(text: &str) -> Profile {
    let p: Profile = toml::from_str(text).unwrap();
    p.check().unwrap();
    p
}

pub fn schedule(text: &str) -> ScheduleConfig {
    toml::from_str(text).unwrap()
}

pub fn ms(x: f64) -> i64 {
    (x * 1e6).round() as i64
}

/// Send `n` packets of `size` bytes every `period_ns`, releasing as time goes, then drain.
pub fn run_engine(
    engine: &mut Impairment<u64>,
    n: u64,
    period_ns: i64,
    size: impl Fn(u64) -> usize,
) -> Vec<Out> {
    let mut out = Vec::new();
    for i in 0..n {
        let t = LocalTime::from_nanos(i as i64 * period_ns);
        drain_until(engine, t, &mut out);
        let _ = engine.handle_arrival(t, vec![(i % 251) as u8; size(i)], i);
        while let Some(r) = engine.poll_release(t) {
            out.push(r);
        }
    }
    drain(engine, &mut out);
    out
}

/// Release everything due up to `t`, visiting each internal event time in order.
pub fn drain_until(engine: &mut Impairment<u64>, t: LocalTime, out: &mut Vec<Out>) {
    while let Some(next) = engine.next_release_time() {
        if next > t {
            break;
        }
        let mut any = false;
        while let Some(r) = engine.poll_release(next) {
            out.push(r);
            any = true;
        }
        if !any && engine.next_release_time() == Some(next) {
            break;
        }
    }
    while let Some(r) = engine.poll_release(t) {
        out.push(r);
    }
}

/// Release everything still inside, stepping through the engine's own event times (never
/// jumping past the last one).
pub fn drain(engine: &mut Impairment<u64>, out: &mut Vec<Out>) {
    while let Some(next) = engine.next_release_time() {
        let before = out.len();
        while let Some(r) = engine.poll_release(next) {
            out.push(r);
        }
        if out.len() == before && engine.next_release_time() == Some(next) {
            break;
        }
    }
}

pub fn run(
    profile: Profile,
    seed: u64,
    n: u64,
    period_ns: i64,
    size: usize,
) -> (Vec<Out>, Impairment<u64>) {
    let mut engine = Impairment::<u64>::new(profile, seed).unwrap();
    let out = run_engine(&mut engine, n, period_ns, |_| size);
    (out, engine)
}

pub fn delays_ns(out: &[Out]) -> Vec<f64> {
    out.iter()
        .map(|r| (r.release - r.arrival).as_nanos() as f64)
        .collect()
}

pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

pub fn assert_counters_add_up(engine: &Impairment<u64>) {
    let s = engine.stats();
    assert_eq!(
        s.arrivals + s.duplicated,
        s.forwarded + s.dropped.total() + engine.held() as u64,
        "{s:?}"
    );
}
