//! The client and server cores on a simulated network, in virtual time.
//!
//! A deterministic discrete-event loop: true time `T` (ns), the server's clock reads `T` (it is
//! the reference), the client's clock reads `T + offset + drift · T`. One-way delays are drawn
//! from a seeded ChaCha RNG. Because the truth is known exactly, every test can compare the
//! estimate with it.

// Test helpers outside `#[test]` functions: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used)]

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::net::SocketAddr;

use clocksync::client::{Client, ClientAction, ClientConfig, Schedule};
use clocksync::estimator::{Estimate, EstimatorConfig, Method};
use clocksync::messages::{TimeReply, TimeRequest};
use clocksync::server::Server;
use ncs_protocol::time::{LocalTime, RefTime};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One direction of the network.
#[derive(Clone, Copy, Debug)]
struct Path {
    /// Fixed part of every one-way delay.
    base_ns: i64,
    /// Jitter in [0, max_jitter_ns]: with probability `uniform_share` uniform over the whole
    /// range, otherwise exponential with mean `exp_mean_ns`, truncated at the maximum.
    max_jitter_ns: i64,
    exp_mean_ns: f64,
    uniform_share: f64,
    /// Probability of a stall of 50–100 ms on top (a descheduled VM, a queue).
    stall_probability: f64,
    loss_probability: f64,
}

impl Path {
    /// The network of the requirement: 1 ms of symmetric jitter per direction, stalls, loss.
    fn jittery() -> Self {
        Path {
            base_ns: 200_000,
            max_jitter_ns: 1_000_000,
            exp_mean_ns: 100_000.0,
            uniform_share: 0.2,
            stall_probability: 0.03,
            loss_probability: 0.01,
        }
    }

    /// A quiet LAN: 20 µs mean jitter, no stalls.
    fn quiet() -> Self {
        Path {
            base_ns: 50_000,
            max_jitter_ns: 200_000,
            exp_mean_ns: 20_000.0,
            uniform_share: 0.0,
            stall_probability: 0.0,
            loss_probability: 0.0,
        }
    }

    /// A delay, or `None` for a lost packet.
    fn draw(&self, rng: &mut ChaCha8Rng) -> Option<i64> {
        if rng.random::<f64>() < self.loss_probability {
            return None;
        }
        let jitter = if rng.random::<f64>() < self.uniform_share {
            rng.random_range(0..=self.max_jitter_ns)
        } else {
            let u: f64 = rng.random();
            ((-self.exp_mean_ns * (1.0 - u).ln()) as i64).min(self.max_jitter_ns)
        };
        let stall = if rng.random::<f64>() < self.stall_probability {
            rng.random_range(50_000_000..=100_000_000)
        } else {
            0
        };
        Some(self.base_ns + jitter + stall)
    }
}

/// The client's clock: `local = T + offset + drift · T`, with a drift that may change at
/// `drift_change_at` (a temperature step). Piecewise linear and continuous.
#[derive(Clone, Copy, Debug)]
struct ClientClock {
    offset_ns: i64,
    drift: f64,
    drift_change_at: i64,
    drift_after: f64,
}

impl ClientClock {
    fn steady(offset_ns: i64, drift: f64) -> Self {
        ClientClock {
            offset_ns,
            drift,
            drift_change_at: i64::MAX,
            drift_after: drift,
        }
    }

    fn local(&self, t: i64) -> LocalTime {
        let skew = if t <= self.drift_change_at {
            self.drift * t as f64
        } else {
            self.drift * self.drift_change_at as f64
                + self.drift_after * (t - self.drift_change_at) as f64
        };
        LocalTime::from_nanos(t + self.offset_ns + skew.round() as i64)
    }

    /// True time at which the client clock reads `local` (inverse of [`Self::local`]).
    fn true_time(&self, local: LocalTime) -> f64 {
        let l = (local.as_nanos() - self.offset_ns) as f64;
        let at_change = self.drift_change_at as f64 * (1.0 + self.drift);
        if l <= at_change {
            l / (1.0 + self.drift)
        } else {
            self.drift_change_at as f64 + (l - at_change) / (1.0 + self.drift_after)
        }
    }

    /// The true offset (reference − local) at a local instant, ns.
    fn true_offset(&self, local: LocalTime) -> f64 {
        self.true_time(local) - local.as_nanos() as f64
    }

    /// The true `m − 1` (d reference / d local − 1) at true time `t`.
    fn true_rate_error(&self, t: i64) -> f64 {
        let d = if t <= self.drift_change_at {
            self.drift
        } else {
            self.drift_after
        };
        1.0 / (1.0 + d) - 1.0
    }
}

enum Event {
    AtServer(TimeRequest),
    AtClient(TimeReply),
}

/// What a run produced.
struct Run {
    /// Every estimate, with the true time it was made at.
    estimates: Vec<(i64, Estimate)>,
    not_answering: usize,
    /// Published reference time sampled at every event: (true time, published ns).
    published: Vec<(i64, i64)>,
    client: Client,
}

fn client_addr() -> SocketAddr {
    "192.0.2.2:5000".parse().unwrap()
}
fn server_addr() -> SocketAddr {
    "192.0.2.1:4000".parse().unwrap()
}

fn simulate(
    seed: u64,
    config: ClientConfig,
    clock: ClientClock,
    up: Path,
    down: Path,
    until_ns: i64,
) -> Run {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut server = Server::new();
    let mut client = Client::new(config, server_addr(), clock.local(0)).unwrap();
    // (true time, tie-breaking sequence) → event.
    let mut queue: BinaryHeap<Reverse<(i64, u64)>> = BinaryHeap::new();
    let mut events: Vec<Option<Event>> = Vec::new();
    let mut estimates = Vec::new();
    let mut not_answering = 0;
    let mut published = Vec::new();
    let mut now = 0i64;
    loop {
        // The next timer, converted from the client's clock to true time (rounded up, so the
        // client's clock has reached its deadline when it is called).
        let timer = client
            .poll_timeout()
            .map(|local| clock.true_time(local).ceil() as i64);
        let packet = queue.peek().map(|Reverse((t, _))| *t);
        let next = match (timer, packet) {
            (None, None) => break,
            (Some(a), Some(b)) => a.min(b),
            (Some(a), None) => a,
            (None, Some(b)) => b,
        };
        if next > until_ns {
            break;
        }
        now = now.max(next);
        if packet == Some(next) {
            let Some(Reverse((_, index))) = queue.pop() else {
                unreachable!()
            };
            match events[index as usize].take() {
                Some(Event::AtServer(request)) => {
                    let pending =
                        server.handle_request(RefTime::from_nanos(now), client_addr(), request);
                    let turnaround = rng.random_range(5_000..=30_000);
                    let reply = pending.stamp(RefTime::from_nanos(now + turnaround));
                    if let Some(delay) = down.draw(&mut rng) {
                        events.push(Some(Event::AtClient(reply)));
                        queue.push(Reverse((now + turnaround + delay, events.len() as u64 - 1)));
                    }
                }
                Some(Event::AtClient(reply)) => {
                    // Bad replies are counted by the core; the test inspects the counters.
                    let _ = client.handle_reply(clock.local(now), server_addr(), &reply);
                }
                None => unreachable!(),
            }
        } else {
            client.handle_timeout(clock.local(now));
        }
        while let Some(action) = client.poll_action() {
            match action {
                ClientAction::Send(request) => {
                    if let Some(delay) = up.draw(&mut rng) {
                        events.push(Some(Event::AtServer(request)));
                        queue.push(Reverse((now + delay, events.len() as u64 - 1)));
                    }
                }
                ClientAction::NewEstimate { estimate, .. } => {
                    estimates.push((now, *estimate));
                }
                ClientAction::EstimateFailed(error) => panic!("estimate failed: {error}"),
                ClientAction::ServerNotAnswering { .. } => not_answering += 1,
            }
        }
        if let Some(r) = client.to_ref(clock.local(now)) {
            published.push((now, r.as_nanos()));
        }
    }
    Run {
        estimates,
        not_answering,
        published,
        client,
    }
}

/// Offset error of an estimate at its anchor (where it is reported), ns.
fn offset_error(estimate: &Estimate, clock: &ClientClock) -> f64 {
    let m = estimate.mapping;
    let estimated = (m.anchor_ref.as_nanos() - m.anchor_local.as_nanos()) as f64;
    estimated - clock.true_offset(m.anchor_local)
}

fn once() -> ClientConfig {
    ClientConfig {
        schedule: Schedule::Once,
        ..ClientConfig::default()
    }
}

const OFFSET: i64 = 5_000_000;
const DRIFT: f64 = 100e-6;

/// The requirement: 1 ms of symmetric jitter on each one-way delay, plus 3 % stalls of
/// 50–100 ms and 1 % loss; 100 samples; the gated estimate is within 20 µs of the truth.
#[test]
fn gating_keeps_the_offset_within_20_us_despite_1_ms_jitter_and_stalls() {
    for method in [Method::LeastSquares, Method::MinimumDelay] {
        within_20_us_on_the_jittery_network(method);
    }
}

fn within_20_us_on_the_jittery_network(method: Method) {
    let clock = ClientClock::steady(OFFSET, DRIFT);
    let config = ClientConfig {
        estimator: EstimatorConfig {
            method,
            ..EstimatorConfig::default()
        },
        ..once()
    };
    let mut worst: f64 = 0.0;
    for seed in 0..20 {
        let run = simulate(
            seed,
            config.clone(),
            clock,
            Path::jittery(),
            Path::jittery(),
            5_000_000_000,
        );
        assert_eq!(
            run.estimates.len(),
            1,
            "seed {seed}: {:?} na={}",
            run.client.counters(),
            run.not_answering
        );
        let (_, estimate) = &run.estimates[0];
        let error = offset_error(estimate, &clock);
        worst = worst.max(error.abs());
        assert!(
            error.abs() <= 20_000.0,
            "seed {seed}: offset error {error:.0} ns"
        );
        // The least-squares statistical uncertainty is honest (2σ, so allow a little), and
        // the bound holds for either method.
        if method == Method::LeastSquares {
            assert!(
                error.abs() <= 1.5 * estimate.quality.statistical_uncertainty_ns,
                "seed {seed}: error {error:.0} ns vs statistical uncertainty {:.0} ns",
                estimate.quality.statistical_uncertainty_ns
            );
        }
        assert!(error.abs() <= estimate.quality.uncertainty_ns);
        // ... and the bound is far above 20 µs: this clock cannot *guarantee* it, and says so.
        assert!(!estimate.quality.meets_requirement);
        assert!(estimate.quality.samples_rejected() > 0);
        let c = run.client.counters();
        assert_eq!(c.requests_sent, 100);
        assert_eq!(
            c.replies_accepted + c.timeouts + c.stale + c.invalid_timestamps,
            c.requests_sent,
            "seed {seed}: every request accounted for: {c:?}"
        );
    }
    assert!(worst > 0.0);
    eprintln!("{method:?}: worst |offset error| over 20 seeds {worst:.0} ns");
}

/// The same network without the gate and the outlier test: the plain least-squares fit of
/// the thesis is several times worse. (This is what makes the previous test mean something.)
/// Stalls longer than the request spacing mostly arrive after a newer reply and are dropped as
/// stale by the client core in both cases; what remains is the 1 ms jitter and the stalls that
/// are not overtaken.
#[test]
fn without_gating_the_same_network_is_several_times_worse() {
    let clock = ClientClock::steady(OFFSET, DRIFT);
    let plain = ClientConfig {
        estimator: EstimatorConfig {
            keep_fastest_fraction: 1.0,
            outlier_threshold: 1e12,
            ..EstimatorConfig::default()
        },
        ..once()
    };
    let (mut plain_sq, mut gated_sq, mut plain_worst) = (0.0f64, 0.0f64, 0.0f64);
    for seed in 0..20 {
        let run = simulate(
            seed,
            plain.clone(),
            clock,
            Path::jittery(),
            Path::jittery(),
            5_000_000_000,
        );
        let gated = simulate(
            seed,
            once(),
            clock,
            Path::jittery(),
            Path::jittery(),
            5_000_000_000,
        );
        let p = offset_error(&run.estimates[0].1, &clock);
        let g = offset_error(&gated.estimates[0].1, &clock);
        plain_sq += p * p;
        gated_sq += g * g;
        plain_worst = plain_worst.max(p.abs());
    }
    let (plain_rms, gated_rms) = ((plain_sq / 20.0).sqrt(), (gated_sq / 20.0).sqrt());
    eprintln!(
        "plain: RMS {plain_rms:.0} ns, worst {plain_worst:.0} ns; gated: RMS {gated_rms:.0} ns"
    );
    assert!(plain_worst > 100_000.0, "plain worst {plain_worst:.0} ns");
    assert!(
        plain_rms > 3.0 * gated_rms,
        "plain RMS {plain_rms:.0} ns vs gated RMS {gated_rms:.0} ns"
    );
}

/// Flat jitter (uniform over [0, 1 ms] each way, plus the stalls and loss): the fastest
/// round trips are no more symmetric than the others, so the gate cannot help least squares;
/// the minimum-delay envelopes can, because the delay has a floor.
#[test]
fn minimum_delay_beats_least_squares_under_flat_jitter() {
    let clock = ClientClock::steady(OFFSET, DRIFT);
    let flat = Path {
        uniform_share: 1.0,
        ..Path::jittery()
    };
    let rms_and_worst = |method: Method| {
        let config = ClientConfig {
            estimator: EstimatorConfig {
                method,
                ..EstimatorConfig::default()
            },
            ..once()
        };
        let (mut sq, mut worst) = (0.0f64, 0.0f64);
        for seed in 0..20 {
            let run = simulate(seed, config.clone(), clock, flat, flat, 5_000_000_000);
            let estimate = &run.estimates[0].1;
            let error = offset_error(estimate, &clock);
            assert!(
                error.abs() <= estimate.quality.uncertainty_ns,
                "{method:?} seed {seed}"
            );
            sq += error * error;
            worst = worst.max(error.abs());
        }
        ((sq / 20.0).sqrt(), worst)
    };
    let (ls_rms, ls_worst) = rms_and_worst(Method::LeastSquares);
    let (md_rms, md_worst) = rms_and_worst(Method::MinimumDelay);
    eprintln!(
        "flat jitter: least squares RMS {ls_rms:.0} worst {ls_worst:.0} ns; \
         minimum delay RMS {md_rms:.0} worst {md_worst:.0} ns"
    );
    assert!(md_rms < ls_rms / 2.0, "{md_rms:.0} vs {ls_rms:.0}");
    assert!(md_worst < 40_000.0, "{md_worst:.0}");
}

/// A path asymmetry is invisible to two-way methods: the estimate is off by
/// half of it, and the reported asymmetry bound covers that.
#[test]
fn asymmetry_biases_by_half_and_is_bounded() {
    let clock = ClientClock::steady(OFFSET, DRIFT);
    let mut up = Path::quiet();
    up.base_ns += 40_000;
    let run = simulate(7, once(), clock, up, Path::quiet(), 5_000_000_000);
    let (_, estimate) = &run.estimates[0];
    let error = offset_error(estimate, &clock);
    // Up 40 µs slower: the server's stamps look late, so the offset is overestimated by 20 µs.
    assert!((error - 20_000.0).abs() < 3_000.0, "error {error:.0} ns");
    assert!(error.abs() <= estimate.quality.asymmetry_bound_ns);
    assert!(error.abs() <= estimate.quality.uncertainty_ns);
    // Invisible to the scatter: the statistical uncertainty is far smaller than the error.
    assert!(estimate.quality.statistical_uncertainty_ns < 5_000.0);
}

/// Periodic mode on a quiet network: every burst is accurate, and published reference time
/// never runs backwards when an estimate replaces the previous one.
#[test]
fn periodic_re_estimation_is_accurate_and_monotone() {
    let clock = ClientClock::steady(OFFSET, DRIFT);
    let config = ClientConfig {
        schedule: Schedule::Periodic {
            every_ns: 20_000_000_000,
        },
        ..ClientConfig::default()
    };
    let run = simulate(
        3,
        config,
        clock,
        Path::quiet(),
        Path::quiet(),
        65_000_000_000,
    );
    assert_eq!(run.estimates.len(), 4);
    for (t, estimate) in &run.estimates {
        let error = offset_error(estimate, &clock);
        assert!(error.abs() < 5_000.0, "at {t}: {error:.0} ns");
        let rate_error = estimate.mapping.rate_error - clock.true_rate_error(*t);
        assert!(
            rate_error.abs() < 10e-6,
            "at {t}: rate error {rate_error:e}"
        );
    }
    assert_monotone(&run.published);
}

/// The client's oscillator changes rate by 30 ppm (a temperature step) at 30 s. Continuous
/// mode (a 1 s sliding window, refit every second) recovers within a few seconds, and
/// published time stays monotone through the transient.
#[test]
fn drift_step_is_recovered_in_continuous_mode() {
    let clock = ClientClock {
        offset_ns: OFFSET,
        drift: DRIFT,
        drift_change_at: 30_000_000_000,
        drift_after: DRIFT + 30e-6,
    };
    let config = ClientConfig {
        schedule: Schedule::Continuous {
            refit_every_ns: 1_000_000_000,
        },
        ..ClientConfig::default()
    };
    let run = simulate(
        11,
        config,
        clock,
        Path::quiet(),
        Path::quiet(),
        45_000_000_000,
    );
    assert!(run.estimates.len() >= 40);
    // Before the step, and well after it: accurate offset and rate.
    for (t, estimate) in run
        .estimates
        .iter()
        .filter(|(t, _)| *t < 30_000_000_000 || *t > 33_000_000_000)
    {
        let error = offset_error(estimate, &clock);
        assert!(error.abs() < 5_000.0, "at {t}: {error:.0} ns");
        let rate_error = estimate.mapping.rate_error - clock.true_rate_error(*t);
        assert!(
            rate_error.abs() < 10e-6,
            "at {t}: rate error {rate_error:e}"
        );
    }
    assert_monotone(&run.published);
    // And the published clock (not only the estimate) is back on the truth at the end.
    let (t, published) = *run.published.last().unwrap();
    let truth = t as f64;
    assert!(
        (published as f64 - truth).abs() < 10_000.0,
        "published {published} vs true {truth}"
    );
}

/// A server that never answers: reported once, within the bound, and the client stops.
/// (Single requests: the burst lasts longer than the 1 s bound, which fires first; with pairs
/// the burst ends at 0.6 s and the empty burst is reported instead.)
#[test]
fn dead_server_is_reported() {
    let clock = ClientClock::steady(OFFSET, DRIFT);
    let mut dead = Path::quiet();
    dead.loss_probability = 1.0;
    for requests_per_slot in [1, 2] {
        let config = ClientConfig {
            requests_per_slot,
            ..once()
        };
        let run = simulate(1, config, clock, dead, Path::quiet(), 10_000_000_000);
        assert_eq!(run.not_answering, 1);
        assert!(run.estimates.is_empty());
        assert!(run.client.is_finished());
        assert_eq!(run.client.counters().outages, 1);
        assert_eq!(run.client.counters().estimate_failures, 0);
    }
}

fn assert_monotone(published: &[(i64, i64)]) {
    for pair in published.windows(2) {
        let ((t0, r0), (t1, r1)) = (pair[0], pair[1]);
        assert!(
            r1 >= r0,
            "reference time ran backwards by {} ns between true {t0} and {t1}",
            r0 - r1
        );
    }
}
