//! Deterministic behaviour of each pipeline stage, driven in virtual time.

mod common;
use common::*;

use ncs_protocol::time::LocalTime;
use netem_relay::{ArrivalOutcome, DropCause, Fate, HeldLimit, Impairment, Profile};

fn reordered(out: &[Out]) -> usize {
    let mut max = None;
    let mut count = 0;
    for r in out {
        match max {
            Some(m) if r.seq < m => count += 1,
            _ => max = Some(r.seq),
        }
    }
    count
}

#[test]
fn loss_pattern_011_is_exact() {
    let p = profile("[loss]\nmodel = \"pattern\"\npattern = \"011\"\n");
    let (out, engine) = run(p, 1, 3000, ms(15.0), 20);
    let seqs: Vec<u64> = out.iter().map(|r| r.seq).collect();
    let expected: Vec<u64> = (0..3000).filter(|s| s % 3 == 0).collect();
    assert_eq!(seqs, expected);
    assert_eq!(engine.stats().dropped.loss_model, 2000);
}

#[test]
fn fifo_of_depth_d_gives_exactly_d_steps() {
    for d in [1usize, 5, 9] {
        let p = profile(&format!("[step-fifo]\ndepth = {d}\n"));
        let (out, engine) = run(p, 1, 1000, ms(10.0), 46);
        // The last d packets wait for arrivals that never come.
        assert_eq!(out.len(), 1000 - d);
        assert_eq!(engine.held(), d);
        for r in &out {
            // Released at the arrival of packet seq + d.
            assert_eq!(
                (r.release - r.arrival).as_nanos(),
                d as i64 * ms(10.0),
                "d {d} seq {}",
                r.seq
            );
        }
    }
}

#[test]
fn fifo_steps_hold_the_last_d_packets_until_more_arrive() {
    let mut e = Impairment::<u64>::new(profile("[step-fifo]\ndepth = 3\n"), 1).unwrap();
    let mut out = Vec::new();
    for i in 0..10u64 {
        let t = LocalTime::from_nanos(i as i64 * ms(10.0));
        let _ = e.handle_arrival(t, vec![0; 8], i);
        while let Some(r) = e.poll_release(t) {
            out.push(r.seq);
        }
    }
    assert_eq!(out, (0..7).collect::<Vec<_>>());
    assert_eq!(e.held(), 3);
    assert_eq!(
        e.next_release_time(),
        None,
        "the step channel moves only on arrivals"
    );
}

#[test]
fn fifo_step_loss_drops_at_most_one_per_arrival() {
    let p = profile("[step-fifo]\ndepth = 3\ndrop-probability = \"50%\"\n");
    let mut e = Impairment::<u64>::new(p, 3).unwrap();
    let mut out = Vec::new();
    let mut previous_drops = 0;
    for i in 0..2000u64 {
        let t = LocalTime::from_nanos(i as i64 * ms(10.0));
        let _ = e.handle_arrival(t, vec![0; 8], i);
        let drops = e.stats().dropped.step_fifo;
        assert!(drops - previous_drops <= 1);
        previous_drops = drops;
        while let Some(r) = e.poll_release(t) {
            out.push(r);
        }
    }
    let drop_rate = e.stats().dropped.step_fifo as f64 / 2000.0;
    assert!((drop_rate - 0.5).abs() < 0.04, "{drop_rate}");
    // Dropping the oldest (the packet due now) leaves every survivor exactly d steps late.
    assert!(out.len() > 900);
    for r in &out {
        assert_eq!(
            (r.release - r.arrival).as_nanos(),
            3 * ms(10.0),
            "seq {}",
            r.seq
        );
    }
    assert_counters_add_up(&e);
}

#[test]
fn fifo_step_loss_of_the_newest_delays_the_survivors() {
    let p =
        profile("[step-fifo]\ndepth = 3\ndrop-probability = \"50%\"\ndrop-selects = \"newest\"\n");
    let (out, e) = run(p, 3, 20_000, ms(10.0), 8);
    // Each survivor waits for 3 *surviving* arrivals: 3 / (1 - p) = 6 steps on average.
    let steps: Vec<f64> = out
        .iter()
        .map(|r| (r.release - r.arrival).as_nanos() as f64 / ms(10.0) as f64)
        .collect();
    let (mean, _) = mean_std(&steps);
    assert!((mean - 6.0).abs() < 0.15, "{mean}");
    assert!(steps.iter().all(|&s| s >= 3.0 && s.fract() == 0.0));
    assert_counters_add_up(&e);
}

#[test]
fn preserve_order_gives_zero_reordering_under_jitter_and_netem_reorders_without_it() {
    let jittery = "[delay]\nbase = \"10ms\"\njitter = \"5ms\"\ndistribution = \"normal\"\n";
    let (out, engine) = run(profile(jittery), 2, 10_000, ms(1.0), 64);
    assert!(
        reordered(&out) > 1000,
        "netem semantics: jitter reorders ({})",
        reordered(&out)
    );
    assert_eq!(engine.stats().reordered_on_output as usize, reordered(&out));

    let (out, engine) = run(
        profile(&format!("{jittery}preserve-order = true\n")),
        2,
        10_000,
        ms(1.0),
        64,
    );
    assert_eq!(reordered(&out), 0);
    assert_eq!(engine.stats().reordered_on_output, 0);
    assert_eq!(out.len(), 10_000);
}

#[test]
fn reorder_gap_sends_every_gapth_packet_at_once() {
    // netem's man page example with 100 %: every 5th packet is reordered reliably.
    let p = profile("[delay]\nbase = \"10ms\"\n[reorder]\nprobability = \"100%\"\ngap = 5\n");
    let (out, engine) = run(p, 1, 1000, ms(1.0), 64);
    for r in &out {
        let delay = (r.release - r.arrival).as_nanos();
        if r.seq % 5 == 4 {
            assert_eq!(delay, 0, "seq {}", r.seq);
        } else {
            assert_eq!(delay, ms(10.0), "seq {}", r.seq);
        }
    }
    assert_eq!(engine.stats().reorder_jumps, 200);
    assert!(engine.stats().reordered_on_output > 0);
}

#[test]
fn reorder_gap_with_probability_keeps_gap_minus_one_delayed_after_each_jump() {
    let p = profile("[delay]\nbase = \"10ms\"\n[reorder]\nprobability = \"25%\"\ngap = 5\n");
    let (mut out, _) = run(p, 3, 20_000, ms(1.0), 64);
    out.sort_by_key(|r| r.seq);
    let jumped: Vec<u64> = out
        .iter()
        .filter(|r| r.release == r.arrival)
        .map(|r| r.seq)
        .collect();
    assert!(
        jumped.windows(2).all(|w| w[1] - w[0] >= 5),
        "at least gap packets between jumps"
    );
    // After a jump, packets 1..=4 are always delayed; from the 5th on each is a candidate with
    // 25 %: the spacing is 4 + Geometric(0.25), mean 4 + 4 = 8.
    let spacing = (jumped[jumped.len() - 1] - jumped[0]) as f64 / (jumped.len() - 1) as f64;
    assert!((spacing - 8.0).abs() < 0.3, "mean spacing {spacing}");
    // Without gap (tc's default gap 1) 25 % of packets jump.
    let p = profile("[delay]\nbase = \"10ms\"\n[reorder]\nprobability = \"25%\"\n");
    let (out, _) = run(p, 3, 20_000, ms(1.0), 64);
    let share = out.iter().filter(|r| r.release == r.arrival).count() as f64 / 20_000.0;
    assert!((share - 0.25).abs() < 0.015, "{share}");
}

#[test]
fn rate_limit_spaces_packets_by_their_size_plus_overhead() {
    // 1 MB/s = 1 ns per ... 1 µs per byte; 986 + 14 bytes = 1 ms per packet.
    let p = profile("[link]\nrate = \"8mbit\"\npacket-overhead = 14\n");
    let mut e = Impairment::<u64>::new(p, 1).unwrap();
    let t0 = LocalTime::from_nanos(0);
    for i in 0..10 {
        let _ = e.handle_arrival(t0, vec![0; 986], i);
    }
    let mut out = Vec::new();
    drain(&mut e, &mut out);
    let releases: Vec<i64> = out.iter().map(|r| r.release.as_nanos()).collect();
    let expected: Vec<i64> = (1..=10).map(|k| k * ms(1.0)).collect();
    assert_eq!(releases, expected);
}

#[test]
fn rate_limit_applies_after_the_delay() {
    let p = profile("[delay]\nbase = \"10ms\"\n[link]\nrate = \"1mbps\"\n");
    let mut e = Impairment::<u64>::new(p, 1).unwrap();
    let _ = e.handle_arrival(LocalTime::from_nanos(0), vec![0; 1000], 0);
    let _ = e.handle_arrival(LocalTime::from_nanos(0), vec![0; 1000], 1);
    let mut out = Vec::new();
    drain(&mut e, &mut out);
    let releases: Vec<i64> = out.iter().map(|r| r.release.as_nanos()).collect();
    assert_eq!(releases, [ms(11.0), ms(12.0)]);
}

#[test]
fn bounded_queue_tail_drops_and_counts() {
    let p = profile("[link]\nrate = \"1mbps\"\nlimit-packets = 4\n");
    let mut e = Impairment::<u64>::new(p, 1).unwrap();
    let t0 = LocalTime::from_nanos(0);
    for i in 0..10 {
        let _ = e.handle_arrival(t0, vec![0; 1000], i);
    }
    let mut out = Vec::new();
    drain(&mut e, &mut out);
    assert_eq!(out.iter().map(|r| r.seq).collect::<Vec<_>>(), [0, 1, 2, 3]);
    assert_eq!(e.stats().dropped.queue_full, 6);
    assert_counters_add_up(&e);

    let p = profile("[link]\nrate = \"1mbps\"\nmax-sojourn = \"2500us\"\n");
    let mut e = Impairment::<u64>::new(p, 1).unwrap();
    for i in 0..10 {
        let _ = e.handle_arrival(t0, vec![0; 1000], i);
    }
    let mut out = Vec::new();
    drain(&mut e, &mut out);
    assert_eq!(
        out.len(),
        3,
        "waits of 0, 1 and 2 ms are allowed, 3 ms is not"
    );
    assert_eq!(e.stats().dropped.rate, 7);
}

/// The attack on a running relay: 30 s of delay, 60 kB datagrams at 20 000/s. Nothing leaves
/// during the flood, so without a bound the engine grows by 1.2 GB/s.
#[test]
fn the_held_limit_bounds_bytes_and_packets_and_counts_the_tail_drops() {
    assert_eq!(
        HeldLimit::DEFAULT,
        HeldLimit {
            packets: 1_000_000,
            bytes: 268_435_456
        }
    );
    let p = profile("[delay]\nbase = \"30s\"\n");
    let fresh = Impairment::<u64>::new(p.clone(), 1).unwrap();
    assert_eq!(fresh.held_limit(), HeldLimit::DEFAULT, "bounded by default");

    // Bytes bind first: ten 60 kB datagrams fit, the eleventh does not.
    let limit = HeldLimit {
        packets: 1000,
        bytes: 10 * 60_000 + 59_999,
    };
    let mut e = Impairment::<u64>::new(p.clone(), 1).unwrap();
    e.set_held_limit(limit);
    for i in 0..2000u64 {
        let t = LocalTime::from_nanos(i as i64 * 50_000);
        let outcome = e.handle_arrival(t, vec![0; 60_000], i);
        if i < 10 {
            assert_eq!(outcome, ArrivalOutcome::Accepted { seq: i, copies: 1 });
        } else {
            assert_eq!(
                outcome,
                ArrivalOutcome::Dropped {
                    seq: i,
                    cause: DropCause::HeldLimit
                }
            );
        }
        assert!(e.poll_release(t).is_none());
        assert!(e.held() <= limit.packets);
        assert!(e.held_bytes() <= limit.bytes);
    }
    assert_eq!((e.held(), e.held_bytes()), (10, 600_000));
    assert_eq!(e.stats().dropped.held_limit, 1990);
    assert_counters_add_up(&e);
    // What was inside leaves on time; then there is room again.
    let mut out = Vec::new();
    drain(&mut e, &mut out);
    assert_eq!(
        out.iter().map(|r| r.seq).collect::<Vec<_>>(),
        (0..10).collect::<Vec<_>>()
    );
    assert_eq!((e.held(), e.held_bytes()), (0, 0));
    let later = LocalTime::from_nanos(ms(40_000.0));
    assert!(matches!(
        e.handle_arrival(later, vec![0; 60_000], 2000),
        ArrivalOutcome::Accepted { .. }
    ));

    // Packets bind first: small datagrams, five at most.
    let limit = HeldLimit {
        packets: 5,
        bytes: 1 << 30,
    };
    let mut e = Impairment::<u64>::new(p, 1).unwrap();
    e.set_held_limit(limit);
    for i in 0..100u64 {
        let _ = e.handle_arrival(LocalTime::from_nanos(i as i64), vec![0; 100], i);
        assert!(e.held() <= limit.packets);
    }
    assert_eq!((e.held(), e.held_bytes()), (5, 500));
    assert_eq!(e.stats().dropped.held_limit, 95);
    assert_counters_add_up(&e);
}

#[test]
fn the_held_limit_counts_each_duplicate_copy() {
    let p = profile("[delay]\nbase = \"1s\"\n[duplicate]\nprobability = \"100%\"\n");
    let mut e = Impairment::<u64>::new(p, 1).unwrap();
    e.set_held_limit(HeldLimit {
        packets: 3,
        bytes: 1 << 20,
    });
    let t = LocalTime::from_nanos(0);
    let outcomes: Vec<ArrivalOutcome> = (0..3)
        .map(|i| e.handle_arrival(t, vec![1; 10], i))
        .collect();
    assert_eq!(
        outcomes,
        [
            ArrivalOutcome::Accepted { seq: 0, copies: 2 },
            ArrivalOutcome::Accepted { seq: 1, copies: 1 },
            ArrivalOutcome::Dropped {
                seq: 2,
                cause: DropCause::HeldLimit
            },
        ]
    );
    assert_eq!(e.stats().dropped.held_limit, 3);
    assert_counters_add_up(&e);
}

/// Copies dropped inside the engine (link queue, step channel, trace) give their bytes back:
/// after everything has left, nothing is counted as held, whatever the path.
#[test]
fn held_bytes_return_to_zero_whatever_the_fate() {
    let mut traced = profile(
        "[delay]\ntrace = { file = \"t.csv\", column = \"owd_ms\", at-end = \"loop\" }\n\
         [duplicate]\nprobability = \"30%\"\n[loss]\nmodel = \"bernoulli\"\nprobability = \"10%\"\n\
         [link]\nrate = \"1mbps\"\nlimit-packets = 3\n",
    );
    traced
        .load_traces(|_| Ok::<_, String>("owd_ms\n1\nlost\n3\n".to_owned()))
        .unwrap();
    let stepped =
        profile("[step-fifo]\ndepth = 2\ndrop-probability = \"20%\"\n[delay]\nbase = \"1ms\"\n");
    for p in [traced, stepped] {
        let mut e = Impairment::<u64>::new(p, 7).unwrap();
        let out = run_engine(&mut e, 500, ms(0.3), |_| 500);
        let s = e.stats().clone();
        assert!(s.dropped.queue_full > 0 || s.dropped.step_fifo > 0, "{s:?}");
        assert!(!out.is_empty());
        assert_counters_add_up(&e);
        // Drained, except what the step channel keeps until more arrives: exactly those
        // copies' bytes are held.
        assert_eq!(e.held_bytes(), e.held() as u64 * 500, "{s:?}");
        assert_eq!(s.dropped.held_limit, 0);
    }
}

#[test]
fn cross_traffic_makes_larger_packets_drop_more() {
    // The thesis's relay nodes: a 2 kB queue, loaded by background traffic (here 95 % of a
    // 1 Mbit/s link in 200-byte packets); sensor packets are 34 bytes, control packets 270.
    let p = profile(
        "[link]\nrate = \"1mbit\"\nlimit-bytes = 2000\ncross-traffic = { rate = \"950kbit\", packet-size = 200 }\n",
    );
    let mut e = Impairment::<u64>::new(p, 11).unwrap();
    let size = |i: u64| if i.is_multiple_of(2) { 34 } else { 270 };
    let n = 20_000;
    let out = run_engine(&mut e, n, ms(10.0), size);
    let mut got = [0u64; 2];
    for r in &out {
        got[(r.seq % 2) as usize] += 1;
    }
    let loss_small = 1.0 - got[0] as f64 / (n / 2) as f64;
    let loss_large = 1.0 - got[1] as f64 / (n / 2) as f64;
    assert!(loss_small > 0.0, "the queue is loaded");
    assert!(
        loss_large > 3.0 * loss_small,
        "large {loss_large} vs small {loss_small}"
    );
    let s = e.stats();
    assert!(s.cross_offered > 100_000 && s.cross_dropped > 0, "{s:?}");
    assert_eq!(s.dropped.queue_full, n - out.len() as u64);
    assert_counters_add_up(&e);
}

#[test]
fn duplicate_plus_loss_delivers_once_as_netem() {
    // With duplication 100 % and loss 100 %: netem's loss cancels the copy, the original goes
    // on, and the copy would be lost anyway: exactly one packet per arrival.
    let p = profile(
        "[duplicate]\nprobability = \"100%\"\n[loss]\nmodel = \"bernoulli\"\nprobability = \"100%\"\n",
    );
    let (out, e) = run(p, 1, 100, ms(1.0), 10);
    assert_eq!(out.len(), 100);
    assert!(out.iter().all(|r| !r.duplicate));
    assert_eq!(e.stats().duplicated, 0);
    assert_counters_add_up(&e);
}

#[test]
fn schedule_every_t_switches_profiles_at_the_boundaries() {
    let s = schedule(
        r#"
        sequence = ["calm", "busy"]
        every = "1s"
        [profiles.calm.delay]
        base = "5ms"
        [profiles.busy.delay]
        base = "50ms"
        "#,
    );
    let mut e = Impairment::<u64>::with_schedule(s, 1, LocalTime::from_nanos(0)).unwrap();
    let out = run_engine(&mut e, 4000, ms(1.0), |_| 20);
    for r in &out {
        let second = r.arrival.as_nanos() / 1_000_000_000;
        let expected = if second % 2 == 0 { ms(5.0) } else { ms(50.0) };
        assert_eq!(
            (r.release - r.arrival).as_nanos(),
            expected,
            "seq {}",
            r.seq
        );
    }
    // Boundaries at 1, 2 and 3 s, and at 4 s while the last packets were still inside.
    assert_eq!(e.stats().profile_switches, 4);
}

#[test]
fn schedule_every_n_packets_and_at_listed_times() {
    let s = schedule(
        r#"
        sequence = ["a", "b", "c"]
        every-packets = 200
        repeat = false
        [profiles.a.delay]
        base = "1ms"
        [profiles.b.delay]
        base = "2ms"
        [profiles.c.delay]
        base = "3ms"
        "#,
    );
    let mut e = Impairment::<u64>::with_schedule(s, 1, LocalTime::from_nanos(0)).unwrap();
    let out = run_engine(&mut e, 1000, ms(10.0), |_| 20);
    for r in &out {
        let expected = ms(1.0 + (r.seq / 200).min(2) as f64);
        assert_eq!(
            (r.release - r.arrival).as_nanos(),
            expected,
            "seq {}",
            r.seq
        );
    }

    let s = schedule(
        r#"
        at = [{ time = "0s", profile = "fast" }, { time = "2s", profile = "slow" }, { time = "3s", profile = "fast" }]
        [profiles.fast.delay]
        base = "1ms"
        [profiles.slow.delay]
        base = "30ms"
        "#,
    );
    let origin = LocalTime::from_nanos(5_000_000_000);
    let mut e = Impairment::<u64>::with_schedule(s, 1, origin).unwrap();
    let mut out = Vec::new();
    for i in 0..500u64 {
        let t = origin + ncs_protocol::time::TimeDelta::from_millis(i as i64 * 10);
        drain_until(&mut e, t, &mut out);
        let _ = e.handle_arrival(t, vec![0; 10], i);
    }
    drain(&mut e, &mut out);
    for r in &out {
        let since = (r.arrival - origin).as_nanos();
        let slow = (2_000_000_000..3_000_000_000).contains(&since);
        let expected = if slow { ms(30.0) } else { ms(1.0) };
        assert_eq!(
            (r.release - r.arrival).as_nanos(),
            expected,
            "seq {}",
            r.seq
        );
    }
}

#[test]
fn live_reconfiguration_applies_to_new_arrivals_only() {
    let mut e = Impairment::<u64>::new(profile("[delay]\nbase = \"100ms\"\n"), 1).unwrap();
    let _ = e.handle_arrival(LocalTime::from_nanos(0), vec![1], 0);
    e.set_profile(
        LocalTime::from_nanos(ms(1.0)),
        profile("[delay]\nbase = \"1ms\"\n"),
    )
    .unwrap();
    let _ = e.handle_arrival(LocalTime::from_nanos(ms(1.0)), vec![2], 1);
    let mut out = Vec::new();
    drain(&mut e, &mut out);
    let got: Vec<(u64, i64)> = out.iter().map(|r| (r.seq, r.release.as_nanos())).collect();
    assert_eq!(got, [(1, ms(2.0)), (0, ms(100.0))]);
}

#[test]
fn trace_replay_with_losses_from_csv() {
    let mut p = profile(
        "[delay]\ntrace = { file = \"path.csv\", column = \"owd_ms\", at-end = \"hold\" }\n",
    );
    p.load_traces(|name| {
        assert_eq!(name, "path.csv");
        Ok::<_, String>("seq,owd_ms\n0,1.5\n1,lost\n2,2.5\n".to_owned())
    })
    .unwrap();
    let (out, e) = run(p, 1, 5, ms(10.0), 10);
    let got: Vec<(u64, i64)> = out
        .iter()
        .map(|r| (r.seq, (r.release - r.arrival).as_nanos()))
        .collect();
    assert_eq!(
        got,
        [(0, ms(1.5)), (2, ms(2.5)), (3, ms(2.5)), (4, ms(2.5))]
    );
    assert_eq!(e.stats().dropped.trace, 1);

    let mut missing = profile("[delay]\ntrace = { file = \"nope.csv\" }\n");
    let err = missing
        .load_traces(|_| Err::<String, _>("No such file or directory"))
        .unwrap_err();
    assert!(err.to_string().contains("nope.csv"), "{err}");
}

#[test]
fn oversize_datagrams_are_counted_and_dropped() {
    let mut e = Impairment::<u64>::new(profile("max-packet-size = 100\n"), 1).unwrap();
    let outcome = e.handle_arrival(LocalTime::from_nanos(0), vec![0; 101], 0);
    assert_eq!(
        outcome,
        netem_relay::ArrivalOutcome::Dropped {
            seq: 0,
            cause: DropCause::Oversize
        }
    );
    assert_eq!(e.stats().dropped.oversize, 1);
}

#[test]
fn ground_truth_log_and_determinism() {
    let text = "[delay]\nbase = \"10ms\"\njitter = \"3ms\"\ndistribution = \"pareto\"\n\
                [loss]\nmodel = \"bernoulli\"\nprobability = \"20%\"\n[duplicate]\nprobability = \"10%\"\n";
    let log_of = |seed| {
        let mut e = Impairment::<u64>::new(profile(text), seed).unwrap();
        e.enable_log(true);
        let _ = run_engine(&mut e, 2000, ms(1.0), |_| 30);
        let mut log = e.take_log();
        log.sort_by_key(|r| (r.seq, r.duplicate));
        (log, e.stats().clone())
    };
    let (a, stats) = log_of(5);
    let (b, _) = log_of(5);
    let (c, _) = log_of(6);
    assert_eq!(a, b, "same seed, same run");
    assert_ne!(a, c, "another seed, another run");
    assert_eq!(a.len() as u64, stats.arrivals + stats.duplicated);
    let forwarded = a.iter().filter(|r| r.fate == Fate::Forwarded).count() as u64;
    assert_eq!(forwarded, stats.forwarded);
    for r in a.iter().filter(|r| r.fate == Fate::Forwarded) {
        assert_eq!(
            r.release_ns.unwrap() - r.arrival_ns,
            r.applied_delay_ns.unwrap()
        );
    }
}

#[test]
fn stats_serialize_as_a_snapshot() {
    let (_, e) = run(Profile::default(), 1, 10, ms(1.0), 10);
    let json = serde_json::to_string(e.stats()).unwrap();
    assert!(json.contains("\"forwarded\":10"), "{json}");
    assert!(json.contains("\"queue-full\":0"), "{json}");
}

#[test]
fn fifo_step_each_entry_drops_independently_per_arrival() {
    let p =
        profile("[step-fifo]\ndepth = 4\ndrop-probability = \"10%\"\ndrop-mode = \"each-entry\"\n");
    let mut e = Impairment::<u64>::new(p, 5).unwrap();
    let mut exposed = 0u64;
    let mut max_drops_at_once = 0;
    for i in 0..20_000u64 {
        let t = LocalTime::from_nanos(i as i64 * ms(10.0));
        let before = e.stats().dropped.step_fifo;
        // Every entry held after the push is exposed to this arrival's drop draw.
        exposed += e.held() as u64 + 1;
        let _ = e.handle_arrival(t, vec![0; 8], i);
        max_drops_at_once = max_drops_at_once.max(e.stats().dropped.step_fifo - before);
        while e.poll_release(t).is_some() {}
    }
    let rate = e.stats().dropped.step_fifo as f64 / exposed as f64;
    assert!((rate - 0.1).abs() < 0.005, "per-entry drop rate {rate}");
    assert!(
        max_drops_at_once > 1,
        "several entries can go at one arrival"
    );
    assert_counters_add_up(&e);
}

#[test]
fn switching_away_from_the_step_channel_flushes_it() {
    let s = schedule(
        r#"
        at = [{ time = "0s", profile = "fifo" }, { time = "1s", profile = "plain" }]
        [profiles.fifo.step-fifo]
        depth = 5
        [profiles.plain.delay]
        base = "2ms"
        "#,
    );
    let mut e = Impairment::<u64>::with_schedule(s, 1, LocalTime::from_nanos(0)).unwrap();
    let mut out = Vec::new();
    for i in 0..10u64 {
        let t = LocalTime::from_nanos(i as i64 * ms(10.0));
        let _ = e.handle_arrival(t, vec![0; 8], i);
        drain_until(&mut e, t, &mut out);
    }
    assert_eq!(out.len(), 5);
    assert_eq!(e.held(), 5, "the last five wait in the channel");
    // The timed switch is a wake-up time because it releases the held packets.
    assert_eq!(
        e.next_release_time(),
        Some(LocalTime::from_nanos(1_000_000_000))
    );
    drain(&mut e, &mut out);
    let tail: Vec<(u64, i64)> = out
        .iter()
        .skip(5)
        .map(|r| (r.seq, r.release.as_nanos()))
        .collect();
    let expected: Vec<(u64, i64)> = (5..10).map(|s| (s, 1_000_000_000 + ms(2.0))).collect();
    assert_eq!(tail, expected);
}

#[test]
fn reconfiguring_forever_keeps_working() {
    let mut e = Impairment::<u64>::new(Profile::default(), 1).unwrap();
    let mut out = Vec::new();
    for i in 0..2000u64 {
        let t = LocalTime::from_nanos(i as i64 * ms(1.0));
        let base = 1 + i % 7;
        e.set_profile(t, profile(&format!("[delay]\nbase = \"{base}ms\"\n")))
            .unwrap();
        let _ = e.handle_arrival(t, vec![0; 8], i);
        drain_until(&mut e, t, &mut out);
    }
    drain(&mut e, &mut out);
    assert_eq!(out.len(), 2000);
    for r in &out {
        assert_eq!(
            (r.release - r.arrival).as_nanos(),
            ms((1 + r.seq % 7) as f64)
        );
    }
    assert_eq!(e.stats().profile_switches, 2000);
}

#[test]
fn long_idle_gaps_do_not_replay_all_cross_traffic() {
    // 1000 background packets/s; one real packet, then another an hour later.
    let p = profile(
        "[link]\nrate = \"10mbit\"\nlimit-bytes = 20000\ncross-traffic = { rate = \"8mbit\", packet-size = 1000 }\n",
    );
    let mut e = Impairment::<u64>::new(p, 1).unwrap();
    let _ = e.handle_arrival(LocalTime::from_nanos(0), vec![0; 100], 0);
    let hour = LocalTime::from_nanos(3_600_000_000_000);
    let _ = e.handle_arrival(hour, vec![0; 100], 1);
    let mut out = Vec::new();
    drain(&mut e, &mut out);
    let offered = e.stats().cross_offered;
    // Only the last ~10 s before the packet are simulated (about 10 000 packets).
    assert!((8_000..12_000).contains(&offered), "{offered}");
    // Both real packets are accounted for.
    assert_eq!(out.len() + e.stats().dropped.queue_full as usize, 2);
}
