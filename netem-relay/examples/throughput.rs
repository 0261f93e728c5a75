//! Engine throughput: push 1 000 000 datagrams of 100 bytes through a 100 ms delay profile in
//! virtual time (one arrival every 10 µs, so ~10 000 packets are in flight), releasing as time
//! goes, and report packets per second of wall time.
//!
//! The relay daemon must sustain 50 000 packets/s; the engine should be far faster so that the
//! socket work dominates. Run with `cargo run --release -p netem-relay --example throughput`.

use std::time::Instant;

use ncs_protocol::time::LocalTime;
use netem_relay::{Impairment, Profile};

fn measure(name: &str, profile_toml: &str, n: u64) {
    let profile: Profile = match toml::from_str(profile_toml) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("{name}: bad profile: {e}");
            return;
        }
    };
    let mut engine = match Impairment::<u64>::new(profile, 1) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("{name}: {e}");
            return;
        }
    };
    let period_ns = 10_000;
    let mut released = 0u64;
    let mut checksum = 0u64;
    let payload = vec![0u8; 100];
    let start = Instant::now();
    for i in 0..n {
        let now = LocalTime::from_nanos(i as i64 * period_ns);
        let _ = engine.handle_arrival(now, payload.clone(), i);
        while let Some(out) = engine.poll_release(now) {
            released += 1;
            checksum = checksum.wrapping_add(out.meta);
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    let s = engine.stats();
    println!(
        "{name:<48} {n} packets in {elapsed:.3} s = {:>10.0} packets/s  (released {released}, in flight {}, dropped {}, mean delay {:.3} ms, checksum {checksum})",
        n as f64 / elapsed,
        engine.held(),
        s.dropped.total(),
        s.delay.mean() / 1e6,
    );
}

/// The cost of cross traffic after an idle period: it is simulated lazily, so the first packet
/// after `idle_s` seconds pays for every background packet of the gap.
fn idle_catch_up(idle_s: i64) {
    let profile: Profile = match toml::from_str(
        "[link]\nrate = \"10mbit\"\nlimit-bytes = 20000\ncross-traffic = { rate = \"8mbit\", packet-size = 1000 }\n",
    ) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("bad profile: {e}");
            return;
        }
    };
    let Ok(mut engine) = Impairment::<u64>::new(profile, 1) else {
        return;
    };
    let _ = engine.handle_arrival(LocalTime::from_nanos(0), vec![0; 100], 0);
    let later = LocalTime::from_nanos(idle_s * 1_000_000_000);
    let start = Instant::now();
    let _ = engine.handle_arrival(later, vec![0; 100], 1);
    while engine.poll_release(later).is_some() {}
    let elapsed = start.elapsed().as_secs_f64();
    let cross = engine.stats().cross_offered;
    println!(
        "first packet after {idle_s} s idle with 8 Mbit/s cross traffic: {:.3} ms for {cross} background packets ({:.1} ns each)",
        elapsed * 1e3,
        elapsed * 1e9 / cross.max(1) as f64
    );
}

fn main() {
    let n = 1_000_000;
    measure("constant 100 ms", "[delay]\nbase = \"100ms\"\n", n);
    measure(
        "100 ms + normal 10 ms jitter, preserve-order",
        "[delay]\nbase = \"100ms\"\njitter = \"10ms\"\ndistribution = \"normal\"\npreserve-order = true\n",
        n,
    );
    measure(
        "jitter + GE loss + dup + 100 Mbit link, 1 MB queue",
        "[delay]\nbase = \"100ms\"\njitter = \"10ms\"\ndistribution = \"paretonormal\"\ncorrelation = \"50%\"\n\
         [loss]\nmodel = \"gilbert-elliott\"\nmean-loss = \"1%\"\nmean-burst = 2.0\n\
         [duplicate]\nprobability = \"1%\"\n\
         [link]\nrate = \"100mbit\"\nlimit-bytes = 1000000\n",
        n,
    );
    idle_catch_up(60);
}
