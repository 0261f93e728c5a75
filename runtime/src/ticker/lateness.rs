//! A log-linear histogram of wake-up lateness (actual wake minus deadline).
//!
//! Why not store every sample: a 1 kHz ticker makes 3.6 million samples an hour, and the daemon
//! must be able to report p99.9 at any time without allocating in the loop. Why not fixed linear
//! buckets: lateness spans five decades on a VM (20 µs typical, 100 ms stalls), and what matters
//! is the relative precision at every scale.
//!
//! Layout (HdrHistogram's idea, in its simplest form): values below 2^[`SUB_BITS`] ns are
//! exact; above, each power-of-two octave is split into 2^`SUB_BITS` equal buckets, so a
//! bucket is at most 1/64 (1.6 %) of its value wide. A percentile is reported as the *upper*
//! edge of the bucket it falls in (a conservative bound, never below the true value), clamped
//! to the exact recorded min and max. The whole `u64` range fits in 3776 buckets (30 KiB),
//! allocated once.
//!
//! Negative lateness (woken before the deadline; `clock_nanosleep` does not do that, but a
//! caller may record other quantities) is counted in `early` and only affects `min`; a
//! percentile that falls among the early samples is reported as `min`.
//!
//! Why not the `hdrhistogram` crate, which does the same job: measured against it
//! (`cargo bench -p ncs-runtime --bench lateness_histogram`, 100 000 lateness-like samples,
//! 2026-12-24 on the project's 2-core VM, both at about the same precision: 1.6 % buckets here,
//! 2 significant digits there), recording costs 2.35 ns a sample here and 2.05 ns there, a
//! p50/p90/p99/p99.9 summary 1.0 µs here and 1.6 µs there, with 3776 counters here and 7296
//! there, and both give the same p99.9 (73.4 ms). Neither cost matters at 1 kHz. This one is
//! kept because it takes negative values (the early count above), which `hdrhistogram` does
//! not, and because its serialized form is what every stats file already holds.
#![forbid(unsafe_code)]

use serde::{Deserialize, Serialize};

use ncs_protocol::time::TimeDelta;

/// log2 of the number of buckets per octave.
pub const SUB_BITS: u32 = 6;
const SUB_COUNT: u64 = 1 << SUB_BITS;
/// Octaves above the exact range, up to and including the top bit of a `u64`.
const OCTAVES: usize = (64 - SUB_BITS as usize) + 1;
const BUCKETS: usize = OCTAVES * SUB_COUNT as usize;

/// Index of the bucket holding `v`.
fn bucket_of(v: u64) -> usize {
    if v < SUB_COUNT {
        return v as usize;
    }
    let msb = 63 - v.leading_zeros(); // >= SUB_BITS
    let shift = msb - SUB_BITS;
    let octave = (shift + 1) as usize;
    // `v >> shift` is in [SUB_COUNT, 2 * SUB_COUNT): the top SUB_BITS + 1 bits of v.
    octave * SUB_COUNT as usize + ((v >> shift) - SUB_COUNT) as usize
}

/// Smallest and largest value that fall into bucket `index`.
fn bucket_range(index: usize) -> (u64, u64) {
    let sub = index as u64 % SUB_COUNT;
    let octave = index as u64 / SUB_COUNT;
    if octave == 0 {
        return (sub, sub);
    }
    let shift = octave - 1;
    let low = (SUB_COUNT + sub) << shift;
    let width = 1u64 << shift;
    (low, low + (width - 1))
}

/// Wake-up lateness statistics of a ticker. See the module docs for the bucket layout.
#[derive(Clone, PartialEq, Eq)]
pub struct LatenessHistogram {
    counts: Vec<u64>,
    total: u64,
    early: u64,
    sum_ns: i128,
    min_ns: i64,
    max_ns: i64,
}

impl std::fmt::Debug for LatenessHistogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LatenessHistogram")
            .field("summary", &self.summary())
            .finish()
    }
}

impl Default for LatenessHistogram {
    fn default() -> Self {
        Self::new()
    }
}

/// Percentiles and extremes of a [`LatenessHistogram`], in nanoseconds: what the ticker
/// reports in snapshots and what the `ticker_latency` example prints. Fields are `None` while
/// nothing has been recorded.
#[derive(Clone, Copy, PartialEq, Debug, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct LatenessSummary {
    /// Samples recorded.
    pub count: u64,
    /// Samples below zero.
    pub early: u64,
    /// Smallest sample (exact).
    pub min_ns: Option<i64>,
    /// Mean (exact).
    pub mean_ns: Option<f64>,
    /// Median (upper bucket edge, within 1.6 %).
    pub p50_ns: Option<i64>,
    /// 90th percentile.
    pub p90_ns: Option<i64>,
    /// 99th percentile.
    pub p99_ns: Option<i64>,
    /// 99.9th percentile.
    pub p999_ns: Option<i64>,
    /// Largest sample (exact).
    pub max_ns: Option<i64>,
}

impl LatenessHistogram {
    /// An empty histogram (allocates its buckets once, here).
    pub fn new() -> Self {
        LatenessHistogram {
            counts: vec![0; BUCKETS],
            total: 0,
            early: 0,
            sum_ns: 0,
            min_ns: i64::MAX,
            max_ns: i64::MIN,
        }
    }

    /// Adds one sample. Never allocates.
    pub fn record(&mut self, lateness: TimeDelta) {
        self.record_n(lateness, 1);
    }

    /// Adds `n` samples of the same value (e.g. when importing another tool's histogram).
    pub fn record_n(&mut self, lateness: TimeDelta, n: u64) {
        if n == 0 {
            return;
        }
        let ns = lateness.as_nanos();
        self.total = self.total.saturating_add(n);
        self.sum_ns += i128::from(ns) * i128::from(n);
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
        match u64::try_from(ns) {
            Ok(v) => self.counts[bucket_of(v)] = self.counts[bucket_of(v)].saturating_add(n),
            Err(_) => self.early = self.early.saturating_add(n),
        }
    }

    /// Adds all samples of `other` (for merging per-thread or per-run histograms).
    pub fn merge(&mut self, other: &LatenessHistogram) {
        for (mine, theirs) in self.counts.iter_mut().zip(&other.counts) {
            *mine += theirs;
        }
        self.total += other.total;
        self.early += other.early;
        self.sum_ns += other.sum_ns;
        self.min_ns = self.min_ns.min(other.min_ns);
        self.max_ns = self.max_ns.max(other.max_ns);
    }

    /// Forgets all samples (keeps the allocation).
    pub fn clear(&mut self) {
        self.counts.fill(0);
        self.total = 0;
        self.early = 0;
        self.sum_ns = 0;
        self.min_ns = i64::MAX;
        self.max_ns = i64::MIN;
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// Smallest sample, exact.
    pub fn min(&self) -> Option<TimeDelta> {
        (self.total > 0).then_some(TimeDelta::from_nanos(self.min_ns))
    }

    /// Largest sample, exact.
    pub fn max(&self) -> Option<TimeDelta> {
        (self.total > 0).then_some(TimeDelta::from_nanos(self.max_ns))
    }

    /// Mean of the samples, exact (up to the float conversion).
    pub fn mean_ns(&self) -> Option<f64> {
        (self.total > 0).then(|| self.sum_ns as f64 / self.total as f64)
    }

    /// The `q`-quantile, `q` in `[0, 1]` (0.99 for p99): the smallest bucket upper edge such
    /// that at least `ceil(q * count)` samples are at or below it, clamped to `[min, max]`.
    /// `None` when empty or when `q` is not in `[0, 1]`.
    pub fn quantile(&self, q: f64) -> Option<TimeDelta> {
        if self.total == 0 || !(0.0..=1.0).contains(&q) {
            return None;
        }
        // Rank of the sample we want, 1-based; at least the first sample.
        let rank = ((q * self.total as f64).ceil() as u64).clamp(1, self.total);
        if rank <= self.early {
            return self.min();
        }
        let mut seen = self.early;
        for (index, &n) in self.counts.iter().enumerate() {
            seen += n;
            if seen >= rank {
                let (_, high) = bucket_range(index);
                let high = i64::try_from(high).unwrap_or(i64::MAX);
                return Some(TimeDelta::from_nanos(high.clamp(self.min_ns, self.max_ns)));
            }
        }
        self.max()
    }

    /// The usual percentiles in one struct (serde-serializable).
    pub fn summary(&self) -> LatenessSummary {
        let ns = |q: f64| self.quantile(q).map(TimeDelta::as_nanos);
        LatenessSummary {
            count: self.total,
            early: self.early,
            min_ns: self.min().map(TimeDelta::as_nanos),
            mean_ns: self.mean_ns(),
            p50_ns: ns(0.5),
            p90_ns: ns(0.9),
            p99_ns: ns(0.99),
            p999_ns: ns(0.999),
            max_ns: self.max().map(TimeDelta::as_nanos),
        }
    }

    /// Non-empty buckets as `(lowest value, highest value, count)`, in increasing order (for
    /// plots; the early samples are not included).
    pub fn buckets(&self) -> impl Iterator<Item = (u64, u64, u64)> + '_ {
        self.counts
            .iter()
            .enumerate()
            .filter(|&(_, &n)| n > 0)
            .map(|(index, &n)| {
                let (low, high) = bucket_range(index);
                (low, high, n)
            })
    }
}

/// The serialized form: the exact header and the non-empty buckets only, as
/// `[bucket index, count]` pairs (a 1 kHz hour of samples fits in a few hundred pairs).
#[derive(Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
struct HistogramSnapshot {
    sub_bits: u32,
    count: u64,
    early: u64,
    sum_ns: i128,
    min_ns: i64,
    max_ns: i64,
    buckets: Vec<(u32, u64)>,
}

/// Why a serialized histogram was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HistogramDecodeError {
    /// It was written with a different bucket resolution.
    #[error("histogram uses {found} sub-bucket bits, this build uses {SUB_BITS}")]
    SubBits {
        /// The resolution found.
        found: u32,
    },
    /// A bucket index beyond the last bucket.
    #[error("bucket index {0} out of range")]
    BucketIndex(u32),
    /// The bucket counts do not add up to the total.
    #[error("bucket counts add up to {buckets}, header says {count}")]
    CountMismatch {
        /// Sum of the bucket counts plus `early`.
        buckets: u64,
        /// The header's count.
        count: u64,
    },
}

impl Serialize for LatenessHistogram {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        HistogramSnapshot {
            sub_bits: SUB_BITS,
            count: self.total,
            early: self.early,
            sum_ns: self.sum_ns,
            min_ns: self.min_ns,
            max_ns: self.max_ns,
            buckets: self
                .counts
                .iter()
                .enumerate()
                .filter(|&(_, &n)| n > 0)
                .map(|(index, &n)| (index as u32, n))
                .collect(),
        }
        .serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for LatenessHistogram {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let snapshot = HistogramSnapshot::deserialize(deserializer)?;
        LatenessHistogram::try_from(snapshot).map_err(serde::de::Error::custom)
    }
}

impl TryFrom<HistogramSnapshot> for LatenessHistogram {
    type Error = HistogramDecodeError;
    fn try_from(s: HistogramSnapshot) -> Result<Self, Self::Error> {
        if s.sub_bits != SUB_BITS {
            return Err(HistogramDecodeError::SubBits { found: s.sub_bits });
        }
        let mut h = LatenessHistogram::new();
        let mut sum = s.early;
        for (index, n) in s.buckets {
            let slot = h
                .counts
                .get_mut(index as usize)
                .ok_or(HistogramDecodeError::BucketIndex(index))?;
            *slot = slot.saturating_add(n);
            sum = sum.saturating_add(n);
        }
        if sum != s.count {
            return Err(HistogramDecodeError::CountMismatch {
                buckets: sum,
                count: s.count,
            });
        }
        h.total = s.count;
        h.early = s.early;
        h.sum_ns = s.sum_ns;
        h.min_ns = s.min_ns;
        h.max_ns = s.max_ns;
        Ok(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ns(v: i64) -> TimeDelta {
        TimeDelta::from_nanos(v)
    }

    #[test]
    fn buckets_tile_the_range_without_gaps() {
        // Every bucket starts right after the previous one ends, and values map back into
        // the bucket that claims them.
        let mut expected_low = 0u64;
        for index in 0..BUCKETS {
            let (low, high) = bucket_range(index);
            assert_eq!(low, expected_low, "bucket {index}");
            assert!(high >= low);
            assert_eq!(bucket_of(low), index);
            assert_eq!(bucket_of(high), index);
            expected_low = high.wrapping_add(1);
        }
        assert_eq!(expected_low, 0, "the last bucket ends at u64::MAX");
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
    }

    #[test]
    fn bucket_width_is_within_relative_precision() {
        for index in SUB_COUNT as usize..BUCKETS {
            let (low, high) = bucket_range(index);
            assert!((high - low) as f64 / low as f64 <= 1.0 / SUB_COUNT as f64);
        }
    }

    #[test]
    fn small_values_are_exact() {
        let mut h = LatenessHistogram::new();
        for v in 1..=50 {
            h.record(ns(v));
        }
        assert_eq!(h.quantile(0.5), Some(ns(25)));
        assert_eq!(h.quantile(0.99), Some(ns(50)));
        assert_eq!(h.quantile(0.0), Some(ns(1)));
        assert_eq!(h.min(), Some(ns(1)));
        assert_eq!(h.max(), Some(ns(50)));
        assert_eq!(h.mean_ns(), Some(25.5));
    }

    #[test]
    fn percentiles_of_a_uniform_microsecond_spread() {
        // 1..=100_000 ns: the true p50 is 50 000, p99 99 000, p99.9 99 900.
        let mut h = LatenessHistogram::new();
        for v in 1..=100_000 {
            h.record(ns(v));
        }
        let s = h.summary();
        let close = |got: Option<i64>, truth: i64| {
            let got = got.unwrap() as f64;
            assert!(got >= truth as f64, "{got} below {truth}");
            assert!(
                (got - truth as f64) / truth as f64 <= 1.0 / 64.0,
                "{got} vs {truth}"
            );
        };
        close(s.p50_ns, 50_000);
        close(s.p90_ns, 90_000);
        close(s.p99_ns, 99_000);
        close(s.p999_ns, 99_900);
        assert_eq!(s.max_ns, Some(100_000));
        assert_eq!(s.count, 100_000);
    }

    #[test]
    fn a_rare_stall_shows_in_the_tail_only() {
        // 9990 wakes at 20 µs and 10 stalls of 80 ms: p99 stays at 20 µs, p99.9 sees no stall
        // either (exactly 0.1 % are stalls), the max is the stall.
        let mut h = LatenessHistogram::new();
        for _ in 0..9_990 {
            h.record(TimeDelta::from_micros(20));
        }
        for _ in 0..10 {
            h.record(TimeDelta::from_millis(80));
        }
        let p99 = h.quantile(0.99).unwrap();
        assert!(p99 >= TimeDelta::from_micros(20) && p99 < TimeDelta::from_micros(21));
        assert!(h.quantile(0.999).unwrap() < TimeDelta::from_micros(21));
        assert!(h.quantile(0.9995).unwrap() >= TimeDelta::from_millis(80));
        assert_eq!(h.max(), Some(TimeDelta::from_millis(80)));
    }

    #[test]
    fn record_n_equals_n_records() {
        let mut a = LatenessHistogram::new();
        let mut b = LatenessHistogram::new();
        for _ in 0..7 {
            a.record(ns(23_000));
        }
        b.record_n(ns(23_000), 7);
        b.record_n(ns(5), 0);
        assert_eq!(a, b);
    }

    #[test]
    fn percentile_never_exceeds_the_exact_max() {
        let mut h = LatenessHistogram::new();
        h.record(ns(1_000_001));
        assert_eq!(h.quantile(1.0), Some(ns(1_000_001)));
        assert_eq!(h.quantile(0.5), Some(ns(1_000_001)));
    }

    #[test]
    fn empty_and_bad_quantiles_are_none() {
        let mut h = LatenessHistogram::new();
        assert_eq!(h.quantile(0.5), None);
        assert_eq!(h.summary().p99_ns, None);
        h.record(ns(5));
        assert_eq!(h.quantile(1.5), None);
        assert_eq!(h.quantile(f64::NAN), None);
    }

    #[test]
    fn early_samples_count_below_everything() {
        let mut h = LatenessHistogram::new();
        h.record(ns(-300));
        h.record(ns(10));
        h.record(ns(20));
        h.record(ns(30));
        assert_eq!(h.summary().early, 1);
        assert_eq!(h.quantile(0.25), Some(ns(-300)));
        assert_eq!(h.quantile(0.5), Some(ns(10)));
        assert_eq!(h.min(), Some(ns(-300)));
    }

    #[test]
    fn merge_equals_recording_everything_in_one() {
        let mut a = LatenessHistogram::new();
        let mut b = LatenessHistogram::new();
        let mut both = LatenessHistogram::new();
        for v in 0..1000 {
            let d = ns(v * 997 % 50_000);
            if v % 3 == 0 {
                a.record(d)
            } else {
                b.record(d)
            }
            both.record(d);
        }
        a.merge(&b);
        assert_eq!(a, both);
        a.clear();
        assert_eq!(a, LatenessHistogram::new());
    }

    #[test]
    fn serde_round_trip_is_exact_and_sparse() {
        let mut h = LatenessHistogram::new();
        for v in [5, 70, 20_000, 20_100, 3_000_000, -4] {
            h.record(ns(v));
        }
        let json = serde_json::to_string(&h).unwrap();
        assert!(json.len() < 300, "sparse: {json}");
        let back: LatenessHistogram = serde_json::from_str(&json).unwrap();
        assert_eq!(back, h);
    }

    #[test]
    fn corrupt_snapshots_are_refused() {
        let bad_index = r#"{"sub-bits":6,"count":1,"early":0,"sum-ns":1,"min-ns":1,"max-ns":1,"buckets":[[99999,1]]}"#;
        assert!(serde_json::from_str::<LatenessHistogram>(bad_index).is_err());
        let bad_count = r#"{"sub-bits":6,"count":2,"early":0,"sum-ns":1,"min-ns":1,"max-ns":1,"buckets":[[1,1]]}"#;
        assert!(serde_json::from_str::<LatenessHistogram>(bad_count).is_err());
        let bad_bits = r#"{"sub-bits":5,"count":1,"early":0,"sum-ns":1,"min-ns":1,"max-ns":1,"buckets":[[1,1]]}"#;
        assert!(serde_json::from_str::<LatenessHistogram>(bad_bits).is_err());
    }
}
