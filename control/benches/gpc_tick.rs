//! One controller tick of the thesis's 2×2 model with `H2 = 20` (`Hu = 19`, reached through a
//! reported controller-to-actuator delay of 15 steps), with and without horizon changes.
//!
//! * `tick/h2-20`: steady horizon; sensor data two steps old, so the estimator fills 2 samples.
//! * `tick/h2-20-alternating`: `Hu` alternates 19 ↔ 18 every tick; both gains are cached.
//! * `tick/h2-20-rebuild`: the same with a one-entry gain cache, so every tick rebuilds the gain
//!   (the cost of a horizon change the first time it is seen).
//! * `tick/h2-20-rls`: steady horizon with online identification on (sine reference, so the
//!   loop stays excited): every tick runs one RLS update (28 parameters), installs the new
//!   model and rebuilds the gain.
//!
//! After criterion's report, a plain loop prints the median and p99 of each variant.

// A bench that cannot build its controller has nothing to measure.
#![allow(clippy::expect_used)]

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group};
use ncs_control::carima::{Carima, Simulator};
use ncs_control::gpc_ncs::{GpcNcs, GpcNcsConfig};
use ncs_control::reference::{ReferenceConfig, ReferenceList};

const H: ncs_protocol::time::TimeDelta = ncs_protocol::time::TimeDelta::from_millis(10);

/// (name, gain cache entries, alternate the horizon, RLS on).
const VARIANTS: [(&str, usize, bool, bool); 4] = [
    ("h2-20", 24, false, false),
    ("h2-20-alternating", 24, true, false),
    ("h2-20-rebuild", 1, true, false),
    ("h2-20-rls", 24, false, true),
];

/// The controller in a loop with the nominal plant: the plant applies the first element of
/// each plan at once (a stand-in for the buffered actuator), the sensor data reach the
/// controller two steps late, and the reported delay selects `Hu = 19` (`H2 = 20`).
struct Driver {
    ctrl: GpcNcs,
    plant: Simulator,
    outputs: [[f64; 2]; 8],
    applied: [[f64; 2]; 8],
    k: u64,
    alternate: bool,
}

impl Driver {
    fn new(gain_cache: usize, alternate: bool, rls: bool) -> Self {
        let mut config = GpcNcsConfig::default();
        config.gpc.gain_cache = gain_cache;
        config.rls.enabled = rls;
        if rls {
            // Keep the loop excited: on the default reference the plant comes to rest after
            // step 1450, the information matrix decays below positive definiteness and RLS
            // freezes (counted as rejected updates), which would measure idle ticks.
            config.reference = ReferenceList::All(ReferenceConfig::Sine {
                amplitude: 5.0,
                period: ncs_protocol::time::TimeDelta::from_millis(3000),
                phase: 0.0,
                offset: 0.0,
            });
        }
        let mut d = Self {
            ctrl: GpcNcs::new(&config, H).expect("config"),
            plant: Simulator::new(Carima::manipulator_nominal()),
            outputs: [[0.0; 2]; 8],
            applied: [[0.0; 2]; 8],
            k: 0,
            alternate,
        };
        for _ in 0..300 {
            d.step();
        }
        d
    }

    fn step(&mut self) -> f64 {
        let k = self.k;
        self.k += 1;
        let y = self.plant.output();
        self.outputs[(k % 8) as usize] = [y[0] * 25.0, y[1] * 25.0];
        if k >= 2 {
            let j = k - 2;
            let _ = self.ctrl.handle_sample(j, &self.outputs[(j % 8) as usize]);
            let tau_steps = if self.alternate && k.is_multiple_of(2) {
                14
            } else {
                15
            };
            if j >= 1 {
                let _ = self.ctrl.handle_actuator_report(
                    j - 1,
                    &self.applied[((j - 1) % 8) as usize],
                    Some(H.saturating_mul(tau_steps)),
                );
            }
        }
        let u = match self.ctrl.tick(k) {
            Some(plan) => [plan.inputs[0], plan.inputs[1]],
            None => self.applied[((k + 7) % 8) as usize],
        };
        self.applied[(k % 8) as usize] = u;
        self.plant.advance(&[u[0] / 42.0, u[1] / 42.0]);
        u[0]
    }
}

fn bench_tick(c: &mut Criterion) {
    let mut group = c.benchmark_group("tick");
    for (name, cache, alternate, rls) in VARIANTS {
        let mut d = Driver::new(cache, alternate, rls);
        assert!(matches!(d.ctrl.last_tick_info().h2, 19 | 20));
        group.bench_function(name, |b| b.iter(|| black_box(d.step())));
    }
    group.finish();
}

criterion_group!(benches, bench_tick);

fn percentiles() {
    for (name, cache, alternate, rls) in VARIANTS {
        let mut d = Driver::new(cache, alternate, rls);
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
        let counters = d.ctrl.counters();
        println!(
            "custom loop {name}: n={n} median {:.2} us, p99 {:.2} us, max {:.2} us \
             (last Hu={}, H2={}; plans {} of {} ticks; gain rebuilds {}; rls updates {})",
            pick(0.5),
            pick(0.99),
            pick(1.0),
            info.hu,
            info.h2,
            counters.plans,
            counters.ticks,
            counters.gain_rebuilds,
            counters.rls_updates
        );
    }
}

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    percentiles();
}
