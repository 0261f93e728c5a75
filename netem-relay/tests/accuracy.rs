//! Statistical accuracy of the engine over 10 000+ packets, seeded (deterministic).
//!
//! These are the emulation-accuracy targets of the relay (issue 5), checked on the engine
//! alone; `docs/netem-relay.md` publishes the measured values.

mod common;
use common::*;

#[test]
fn normal_delay_mean_within_1_percent_and_std_within_5_percent() {
    let p = profile("[delay]\nbase = \"10ms\"\njitter = \"1ms\"\ndistribution = \"normal\"\n");
    for seed in [1, 2, 3] {
        let (out, engine) = run(p.clone(), seed, 20_000, ms(1.0), 100);
        assert_eq!(out.len(), 20_000);
        let (mean, std) = mean_std(&delays_ns(&out));
        assert!(
            (mean / ms(10.0) as f64 - 1.0).abs() < 0.01,
            "seed {seed}: mean {mean}"
        );
        assert!(
            (std / ms(1.0) as f64 - 1.0).abs() < 0.05,
            "seed {seed}: std {std}"
        );
        // The engine's own histogram agrees with what the receiver measured.
        let h = &engine.stats().delay;
        assert!((h.mean() - mean).abs() < 1.0);
        assert!((h.std_dev() - std).abs() < 1.0);
    }
}

#[test]
fn every_distribution_has_netems_mean_and_spread() {
    // (distribution, std of X per unit jitter)
    let cases = [
        ("uniform", 1.0 / 3f64.sqrt()),
        ("normal", 1.0),
        ("laplace", 1.0),
        ("pareto", 2.0 / 3f64.sqrt()),
    ];
    for (name, unit_std) in cases {
        let p = profile(&format!(
            "[delay]\nbase = \"50ms\"\njitter = \"2ms\"\ndistribution = \"{name}\"\n"
        ));
        let (out, _) = run(p, 9, 40_000, ms(0.5), 64);
        let (mean, std) = mean_std(&delays_ns(&out));
        assert!(
            (mean / ms(50.0) as f64 - 1.0).abs() < 0.002,
            "{name}: mean {mean}"
        );
        let tol = if name == "pareto" { 0.06 } else { 0.03 };
        assert!(
            (std / (ms(2.0) as f64 * unit_std) - 1.0).abs() < tol,
            "{name}: std {std}"
        );
    }
}

#[test]
fn ar1_correlation_measures_rho_and_keeps_the_variance() {
    for rho in [0.5, 0.8] {
        let p = profile(&format!(
            "[delay]\nbase = \"20ms\"\njitter = \"2ms\"\ndistribution = \"normal\"\ncorrelation = \"{}%\"\n",
            rho * 100.0
        ));
        let (mut out, _) = run(p, 4, 40_000, ms(1.0), 64);
        out.sort_by_key(|r| r.seq);
        let d = delays_ns(&out);
        let (mean, std) = mean_std(&d);
        let lag1 = d
            .windows(2)
            .map(|w| (w[0] - mean) * (w[1] - mean))
            .sum::<f64>()
            / (d.len() - 1) as f64
            / (std * std);
        assert!((lag1 - rho).abs() < 0.02, "rho {rho}: measured {lag1}");
        assert!(
            (std / ms(2.0) as f64 - 1.0).abs() < 0.05,
            "rho {rho}: std {std}"
        );
    }
}

#[test]
fn bernoulli_ten_percent_loss_measures_ten_plus_minus_one() {
    let p = profile("[loss]\nmodel = \"bernoulli\"\nprobability = \"10%\"\n");
    for seed in [1, 2, 3] {
        let (out, engine) = run(p.clone(), seed, 20_000, ms(1.0), 100);
        let loss = 1.0 - out.len() as f64 / 20_000.0;
        assert!((loss - 0.10).abs() < 0.01, "seed {seed}: loss {loss}");
        assert_eq!(engine.stats().dropped.loss_model, 20_000 - out.len() as u64);
        assert_counters_add_up(&engine);
    }
}

/// Loss runs seen by the receiver: lengths of gaps in the received sequence numbers.
fn loss_bursts(out: &[Out], n: u64) -> (f64, f64) {
    let mut received = vec![false; n as usize];
    for r in out {
        received[r.seq as usize] = true;
    }
    let lost = received.iter().filter(|&&r| !r).count();
    let mut bursts = Vec::new();
    let mut run = 0;
    for &r in &received {
        if !r {
            run += 1;
        } else if run > 0 {
            bursts.push(run);
            run = 0;
        }
    }
    let mean_burst = bursts.iter().sum::<usize>() as f64 / bursts.len() as f64;
    (lost as f64 / n as f64, mean_burst)
}

#[test]
fn gilbert_elliott_mean_loss_and_burst_length() {
    let p = profile("[loss]\nmodel = \"gilbert-elliott\"\nmean-loss = \"5%\"\nmean-burst = 3.0\n");
    let n = 100_000;
    let (out, _) = run(p, 5, n, ms(1.0), 50);
    let (loss, burst) = loss_bursts(&out, n);
    assert!((loss - 0.05).abs() < 0.005, "loss {loss}");
    assert!((burst - 3.0).abs() < 0.2, "burst {burst}");

    // netem's parameterisation, with losses also in the good state.
    let p = profile(
        "[loss]\nmodel = \"gilbert-elliott\"\np = \"2%\"\nr = \"20%\"\nloss-in-bad = \"50%\"\nloss-in-good = \"1%\"\n",
    );
    let (out, _) = run(p, 6, n, ms(1.0), 50);
    let (loss, _) = loss_bursts(&out, n);
    let expected = (0.2 * 0.01 + 0.02 * 0.5) / (0.02 + 0.2);
    assert!((loss - expected).abs() < 0.005, "loss {loss} vs {expected}");
}

#[test]
fn four_state_model_stationary_loss() {
    let p = profile(
        "[loss]\nmodel = \"four-state\"\np13 = \"3%\"\np31 = \"40%\"\np32 = \"30%\"\np23 = \"60%\"\np14 = \"2%\"\n",
    );
    let netem_relay::profile::LossConfig::FourState(fs) = &p.loss else {
        unreachable!()
    };
    let expected = fs.params().stationary_loss();
    let n = 100_000;
    let (out, _) = run(p, 7, n, ms(1.0), 50);
    let loss = 1.0 - out.len() as f64 / n as f64;
    assert!((loss - expected).abs() < 0.005, "loss {loss} vs {expected}");
}

#[test]
fn duplication_and_corruption_rates() {
    let p = profile("[duplicate]\nprobability = \"5%\"\n[corrupt]\nprobability = \"5%\"\n");
    let n = 20_000;
    let (out, engine) = run(p, 8, n, ms(1.0), 100);
    let s = engine.stats();
    let dup_rate = s.duplicated as f64 / n as f64;
    assert!((dup_rate - 0.05).abs() < 0.006, "dup {dup_rate}");
    assert_eq!(out.len() as u64, n + s.duplicated);
    assert_eq!(
        out.iter().filter(|r| r.duplicate).count() as u64,
        s.duplicated
    );
    let corrupted: Vec<_> = out.iter().filter(|r| r.corrupted).collect();
    let rate = corrupted.len() as f64 / out.len() as f64;
    assert!((rate - 0.05).abs() < 0.006, "corrupt {rate}");
    // Each corrupted packet differs from what was sent in exactly one bit.
    for r in &corrupted {
        let sent = (r.seq % 251) as u8;
        let flipped: u32 = r.payload.iter().map(|b| (b ^ sent).count_ones()).sum();
        assert_eq!(flipped, 1, "seq {}", r.seq);
    }
    for r in out.iter().filter(|r| !r.corrupted) {
        assert!(r.payload.iter().all(|&b| b == (r.seq % 251) as u8));
    }
    assert_counters_add_up(&engine);
}
