//! The ticker's lateness histogram against HdrHistogram's Rust port (`hdrhistogram`), on the
//! job the histogram has: one `record` per tick in the real-time thread, and a summary (p50,
//! p90, p99, p99.9) when the stats file is written.
//!
//! Both are set up for the same relative precision: ours splits each power-of-two octave into
//! 64 buckets (at most 1.6 % wide); `hdrhistogram` with 2 significant digits keeps 1 %. The
//! samples are lateness-like: a log-normal body around 20 µs with one sample in 500 a stall of
//! 50-100 ms, from a seeded generator (the same samples for both).
//!
//! Run: `cargo bench -p ncs-runtime --bench lateness_histogram`. The figures measured are in
//! `runtime/src/ticker/lateness.rs`'s module docs.

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use hdrhistogram::Histogram;
use ncs_protocol::time::TimeDelta;
use ncs_runtime::ticker::LatenessHistogram;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, LogNormal};

const SAMPLES: usize = 100_000;

fn lateness_samples() -> Vec<i64> {
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    // Median 20 µs, a factor of ~2 spread.
    let body = LogNormal::new((20_000.0f64).ln(), 0.7).unwrap_or_else(|e| panic!("{e}"));
    (0..SAMPLES)
        .map(|_| {
            if rng.random_range(0..500) == 0 {
                rng.random_range(50_000_000..100_000_000)
            } else {
                body.sample(&mut rng) as i64
            }
        })
        .collect()
}

fn hdr() -> Histogram<u64> {
    Histogram::<u64>::new_with_bounds(1, i64::MAX as u64, 2).unwrap_or_else(|e| panic!("{e}"))
}

fn benches(c: &mut Criterion) {
    let samples = lateness_samples();
    let mut group = c.benchmark_group("record 100k samples");
    group.bench_function("ours (LatenessHistogram)", |b| {
        b.iter_batched_ref(
            LatenessHistogram::new,
            |h| {
                for &ns in &samples {
                    h.record(TimeDelta::from_nanos(ns));
                }
            },
            BatchSize::LargeInput,
        )
    });
    group.bench_function("hdrhistogram (2 significant digits)", |b| {
        b.iter_batched_ref(
            hdr,
            |h| {
                for &ns in &samples {
                    h.saturating_record(ns as u64);
                }
            },
            BatchSize::LargeInput,
        )
    });
    group.finish();

    let mut ours = LatenessHistogram::new();
    let mut theirs = hdr();
    for &ns in &samples {
        ours.record(TimeDelta::from_nanos(ns));
        theirs.saturating_record(ns as u64);
    }
    let mut group = c.benchmark_group("summary (p50, p90, p99, p99.9)");
    group.bench_function("ours (LatenessHistogram)", |b| {
        b.iter(|| std::hint::black_box(ours.summary()))
    });
    group.bench_function("hdrhistogram (2 significant digits)", |b| {
        b.iter(|| {
            std::hint::black_box([0.5, 0.9, 0.99, 0.999].map(|q| theirs.value_at_quantile(q)))
        })
    });
    group.finish();

    let summary = ours.summary();
    eprintln!(
        "p50: ours {:?} ns, hdrhistogram {} ns; p99.9: ours {:?} ns, hdrhistogram {} ns; \
         counters: ours 3776 (fixed), hdrhistogram {}",
        summary.p50_ns,
        theirs.value_at_quantile(0.5),
        summary.p999_ns,
        theirs.value_at_quantile(0.999),
        theirs.distinct_values(),
    );
}

criterion_group!(lateness, benches);
criterion_main!(lateness);
