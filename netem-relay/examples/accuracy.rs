//! Emulation accuracy of the engine, measured: the numbers published in `docs/netem-relay.md`.
//!
//! Every run is seeded, so the output is reproducible bit for bit:
//! `cargo run --release -p netem-relay --example accuracy`.

use ncs_protocol::time::{Local, LocalTime};
use netem_relay::{Impairment, Profile, Released};

type Out = Released<u64, Local>;

fn profile(text: &str) -> Profile {
    match toml::from_str::<Profile>(text) {
        Ok(p) => p,
        Err(e) => panic!("bad profile in the example: {e}"),
    }
}

/// `n` packets every `period_ns` of `size(i)` bytes; returns released packets and the engine.
fn run(
    p: &Profile,
    seed: u64,
    n: u64,
    period_ns: i64,
    size: impl Fn(u64) -> usize,
) -> (Vec<Out>, Impairment<u64>) {
    let mut e = match Impairment::<u64>::new(p.clone(), seed) {
        Ok(e) => e,
        Err(err) => panic!("bad profile in the example: {err}"),
    };
    let mut out = Vec::new();
    for i in 0..n {
        let t = LocalTime::from_nanos(i as i64 * period_ns);
        while let Some(next) = e.next_release_time().filter(|&x| x <= t) {
            let before = out.len();
            while let Some(r) = e.poll_release(next) {
                out.push(r);
            }
            if out.len() == before && e.next_release_time() == Some(next) {
                break;
            }
        }
        let _ = e.handle_arrival(t, vec![0; size(i)], i);
        while let Some(r) = e.poll_release(t) {
            out.push(r);
        }
    }
    while let Some(next) = e.next_release_time() {
        let before = out.len();
        while let Some(r) = e.poll_release(next) {
            out.push(r);
        }
        if out.len() == before && e.next_release_time() == Some(next) {
            break;
        }
    }
    (out, e)
}

fn delays(out: &[Out]) -> Vec<f64> {
    out.iter()
        .map(|r| (r.release - r.arrival).as_nanos() as f64)
        .collect()
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    (
        m,
        (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}

fn loss_and_burst(out: &[Out], n: u64) -> (f64, f64) {
    let mut got = vec![false; n as usize];
    for r in out {
        got[r.seq as usize] = true;
    }
    let (mut bursts, mut lost, mut run) = (0u64, 0u64, 0u64);
    for &g in &got {
        if g {
            if run > 0 {
                bursts += 1;
            }
            run = 0;
        } else {
            lost += 1;
            run += 1;
        }
    }
    (lost as f64 / n as f64, lost as f64 / bursts.max(1) as f64)
}

fn reordered(out: &[Out]) -> u64 {
    let (mut max, mut count) = (None, 0);
    for r in out {
        match max {
            Some(m) if r.seq < m => count += 1,
            _ => max = Some(r.seq),
        }
    }
    count
}

const MS: f64 = 1e6;

fn main() {
    println!("## delay: normal(10 ms, 1 ms), 10 000 packets, 1 ms apart");
    let p = profile("[delay]\nbase = \"10ms\"\njitter = \"1ms\"\ndistribution = \"normal\"\n");
    for seed in 1..=5 {
        let (out, _) = run(&p, seed, 10_000, MS as i64, |_| 100);
        let (m, s) = mean_std(&delays(&out));
        println!(
            "seed {seed}: mean {:.4} ms ({:+.3} %), std {:.4} ms ({:+.2} %)",
            m / MS,
            (m / (10.0 * MS) - 1.0) * 100.0,
            s / MS,
            (s / MS - 1.0) * 100.0
        );
    }

    println!(
        "\n## jitter distributions: std / jitter over 100 000 packets (base 50 ms, jitter 2 ms)"
    );
    for d in ["uniform", "normal", "pareto", "paretonormal", "laplace"] {
        let p = profile(&format!(
            "[delay]\nbase = \"50ms\"\njitter = \"2ms\"\ndistribution = \"{d}\"\n"
        ));
        let (out, _) = run(&p, 3, 100_000, (0.1 * MS) as i64, |_| 64);
        let (m, s) = mean_std(&delays(&out));
        println!(
            "{d:<13} mean {:+.4} ms from base, std/jitter {:.4}",
            m / MS - 50.0,
            s / (2.0 * MS)
        );
    }

    println!("\n## AR(1) delay correlation (normal, jitter 2 ms), 40 000 packets");
    for rho in [0.25, 0.5, 0.9] {
        let p = profile(&format!(
            "[delay]\nbase = \"20ms\"\njitter = \"2ms\"\ndistribution = \"normal\"\ncorrelation = \"{}%\"\n",
            rho * 100.0
        ));
        let (mut out, _) = run(&p, 4, 40_000, MS as i64, |_| 64);
        out.sort_by_key(|r| r.seq);
        let d = delays(&out);
        let (m, s) = mean_std(&d);
        let lag1 = d.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum::<f64>()
            / (d.len() - 1) as f64
            / (s * s);
        println!(
            "rho {rho:.2}: measured lag-1 {lag1:.4}, std/jitter {:.4}",
            s / (2.0 * MS)
        );
    }

    println!("\n## loss, 10 000 packets unless noted");
    for seed in 1..=3 {
        let p = profile("[loss]\nmodel = \"bernoulli\"\nprobability = \"10%\"\n");
        let (out, _) = run(&p, seed, 10_000, MS as i64, |_| 100);
        println!(
            "bernoulli 10 %, seed {seed}: {:.2} %",
            (1.0 - out.len() as f64 / 10_000.0) * 100.0
        );
    }
    let p =
        profile("[loss]\nmodel = \"bernoulli\"\nprobability = \"10%\"\ncorrelation = \"25%\"\n");
    let (out, _) = run(&p, 1, 100_000, MS as i64, |_| 100);
    println!(
        "bernoulli 10 % with netem correlation 25 % (100 000): {:.2} %  <- netem's artefact, reproduced",
        (1.0 - out.len() as f64 / 100_000.0) * 100.0
    );
    let p = profile("[loss]\nmodel = \"gilbert-elliott\"\nmean-loss = \"5%\"\nmean-burst = 3.0\n");
    let (out, _) = run(&p, 5, 100_000, MS as i64, |_| 50);
    let (loss, burst) = loss_and_burst(&out, 100_000);
    println!(
        "gilbert-elliott mean-loss 5 %, mean-burst 3 (100 000): loss {:.2} %, burst {burst:.3}",
        loss * 100.0
    );
    let text = "[loss]\nmodel = \"four-state\"\np13 = \"3%\"\np31 = \"40%\"\np32 = \"30%\"\np23 = \"60%\"\np14 = \"2%\"\n";
    let p = profile(text);
    let netem_relay::profile::LossConfig::FourState(fs) = &p.loss else {
        return;
    };
    let expected = fs.params().stationary_loss();
    let (out, _) = run(&p, 7, 100_000, MS as i64, |_| 50);
    println!(
        "4-state p13 3 % p31 40 % p32 30 % p23 60 % p14 2 % (100 000): {:.2} % (stationary {:.2} %)",
        (1.0 - out.len() as f64 / 100_000.0) * 100.0,
        expected * 100.0
    );

    println!("\n## FIFO step channel, h = 10 ms, 10 000 arrivals");
    for d in [1, 5, 9] {
        let p = profile(&format!("[step-fifo]\ndepth = {d}\n"));
        let (out, _) = run(&p, 1, 10_000, 10 * MS as i64, |_| 270);
        let off = out
            .iter()
            .filter(|r| (r.release - r.arrival).as_nanos() != d * 10 * MS as i64)
            .count();
        println!(
            "depth {d}: {} released, {off} not exactly {d} steps",
            out.len()
        );
    }
    for (d, loss) in [(3, 0.5), (3, 0.9), (6, 0.5)] {
        let p = profile(&format!(
            "[step-fifo]\ndepth = {d}\ndrop-probability = {loss}\n"
        ));
        let n = 200_000u64;
        let (out, _) = run(&p, 2, n, 10 * MS as i64, |_| 270);
        // Effective delay at tick k: k minus the newest sample index received so far.
        let mut newest_at = vec![None; n as usize];
        for r in &out {
            let k = (r.release.as_nanos() / (10 * MS as i64)) as usize;
            newest_at[k] = Some(newest_at[k].map_or(r.seq, |s: u64| s.max(r.seq)));
        }
        let (mut newest, mut sum, mut count, mut max) = (None::<u64>, 0u64, 0u64, 0u64);
        for (k, got) in newest_at.iter().enumerate() {
            if let Some(s) = got {
                newest = Some(newest.map_or(*s, |n| n.max(*s)));
            }
            if let Some(s) = newest {
                let eff = k as u64 - s;
                sum += eff;
                count += 1;
                max = max.max(eff);
            }
        }
        println!(
            "depth {d}, drop {:.0} %: mean effective delay {:.2} steps (i.i.d. theory d + p/(1-p) = {:.2}), max {max}",
            loss * 100.0,
            sum as f64 / count as f64,
            d as f64 + loss / (1.0 - loss)
        );
    }

    println!("\n## ordering under jitter, 10 000 packets");
    for (period_ms, jitter) in [(10.0, "1ms"), (1.0, "5ms")] {
        for preserve in [false, true] {
            let p = profile(&format!(
                "[delay]\nbase = \"10ms\"\njitter = \"{jitter}\"\ndistribution = \"normal\"\npreserve-order = {preserve}\n"
            ));
            let (out, _) = run(&p, 2, 10_000, (period_ms * MS) as i64, |_| 64);
            let (m, _) = mean_std(&delays(&out));
            println!(
                "period {period_ms} ms, jitter {jitter}, preserve-order {preserve:<5}: {} reordered, mean delay {:.3} ms",
                reordered(&out),
                m / MS
            );
        }
    }

    println!("\n## size-dependent loss: 1 Mbit/s link, 2000-byte queue, 950 kbit/s cross traffic");
    let p = profile(
        "[link]\nrate = \"1mbit\"\nlimit-bytes = 2000\ncross-traffic = { rate = \"950kbit\", packet-size = 200 }\n",
    );
    let n = 20_000u64;
    let (out, e) = run(
        &p,
        11,
        n,
        10 * MS as i64,
        |i| if i % 2 == 0 { 34 } else { 270 },
    );
    let small = out.iter().filter(|r| r.seq % 2 == 0).count() as f64;
    let large = out.len() as f64 - small;
    println!(
        "34-byte packets lost {:.2} %, 270-byte packets lost {:.2} %, cross traffic lost {:.2} %",
        (1.0 - small / (n / 2) as f64) * 100.0,
        (1.0 - large / (n / 2) as f64) * 100.0,
        e.stats().cross_dropped as f64 / e.stats().cross_offered as f64 * 100.0
    );
}
