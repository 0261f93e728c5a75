//! One controller tick of the thesis's 2×2 model with `H2 = 20` (`Hu = 19`, reached through a
//! reported controller-to-actuator delay of 15 steps), with and without horizon changes.
//!
//! * `tick/h2-20`: steady horizon; sensor data two steps old, so the estimator fills 2 samples.
//! * `tick/h2-20-alternating`: `Hu` alternates 19 ↔ 18 every tick; both gains are cached.
//! * `tick/h2-20-rebuild`: the same with a one-entry gain cache, so every tick rebuilds the gain
//!   (the cost of a horizon change the first time it is seen).
//!
//! After criterion's report, a plain loop prints the median and p99 of each variant.

// A bench that cannot build its controller has nothing to measure.
#![allow(clippy::expect_used)]

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group};
use ncs_control::gpc_ncs::{GpcNcs, GpcNcsConfig};

const H: i64 = 10_000_000;

struct Driver {
    ctrl: GpcNcs,
    k: u64,
    alternate: bool,
}

impl Driver {
    fn new(gain_cache: usize, alternate: bool) -> Self {
        let mut config = GpcNcsConfig::default();
        config.gpc.gain_cache = gain_cache;
        let mut d = Self {
            ctrl: GpcNcs::new(&config, H).expect("config"),
            k: 0,
            alternate,
        };
        for _ in 0..200 {
            d.step();
        }
        d
    }

    fn step(&mut self) -> f64 {
        let k = self.k;
        self.k += 1;
        if k >= 2 {
            let j = k - 2;
            let t = j as f64 * 0.01;
            let _ = self
                .ctrl
                .on_sensor(j, &[5.0 * (2.0 * t).sin(), 3.0 * (1.3 * t).cos()]);
            let tau_steps = if self.alternate && k.is_multiple_of(2) {
                14
            } else {
                15
            };
            let _ = self
                .ctrl
                .on_actuator_report(j - 1, &[1.0, -1.0], Some(tau_steps * H));
        }
        match self.ctrl.tick(k) {
            Some(plan) => plan.inputs[0],
            None => f64::NAN,
        }
    }
}

fn bench_tick(c: &mut Criterion) {
    let mut group = c.benchmark_group("tick");
    for (name, cache, alternate) in [
        ("h2-20", 8, false),
        ("h2-20-alternating", 8, true),
        ("h2-20-rebuild", 1, true),
    ] {
        let mut d = Driver::new(cache, alternate);
        assert!(matches!(d.ctrl.last_tick_info().h2, 19 | 20));
        group.bench_function(name, |b| b.iter(|| black_box(d.step())));
    }
    group.finish();
}

criterion_group!(benches, bench_tick);

fn percentiles() {
    for (name, cache, alternate) in [
        ("h2-20", 8, false),
        ("h2-20-alternating", 8, true),
        ("h2-20-rebuild", 1, true),
    ] {
        let mut d = Driver::new(cache, alternate);
        let n = 20_000;
        let mut ns: Vec<u128> = Vec::with_capacity(n);
        for _ in 0..n {
            let t0 = Instant::now();
            black_box(d.step());
            ns.push(t0.elapsed().as_nanos());
        }
        ns.sort_unstable();
        let pick = |q: f64| ns[((n as f64 - 1.0) * q) as usize] as f64 / 1000.0;
        let info = d.ctrl.last_tick_info();
        println!(
            "custom loop {name}: n={n} median {:.2} us, p99 {:.2} us, max {:.2} us (last Hu={}, H2={}, gain rebuilds {})",
            pick(0.5),
            pick(0.99),
            pick(1.0),
            info.hu,
            info.h2,
            d.ctrl.counters().gain_rebuilds
        );
    }
}

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    percentiles();
}
