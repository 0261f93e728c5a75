//! Counters, the applied-delay histogram and the per-packet ground-truth log.
//!
//! Every decision the engine makes lands in exactly one counter, so the counters add up:
//! `arrivals + duplicated = forwarded + dropped.total() + held`, where `held` is what is still
//! inside the engine. Tests and the daemon's stats endpoint rely on that identity.

use serde::Serialize;

/// Why a packet was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DropCause {
    /// The loss model (Bernoulli, Gilbert-Elliott, 4-state, pattern).
    LossModel,
    /// A replayed delay trace recorded this packet as lost.
    Trace,
    /// The FIFO step channel's drop process.
    StepFifo,
    /// Tail drop: the link queue was full (bytes or packets).
    QueueFull,
    /// Longer than `max-packet-size`.
    Oversize,
    /// The link could not send it within `max-sojourn`.
    Rate,
    /// The engine already held its bound of packets or payload bytes ([`crate::HeldLimit`]):
    /// the relay's memory bound, not a modelled queue.
    HeldLimit,
}

/// Drop counts by cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct DropCounts {
    /// See [`DropCause::LossModel`].
    pub loss_model: u64,
    /// See [`DropCause::Trace`].
    pub trace: u64,
    /// See [`DropCause::StepFifo`].
    pub step_fifo: u64,
    /// See [`DropCause::QueueFull`].
    pub queue_full: u64,
    /// See [`DropCause::Oversize`].
    pub oversize: u64,
    /// See [`DropCause::Rate`].
    pub rate: u64,
    /// See [`DropCause::HeldLimit`].
    pub held_limit: u64,
}

impl DropCounts {
    /// All drops.
    pub fn total(&self) -> u64 {
        self.loss_model
            + self.trace
            + self.step_fifo
            + self.queue_full
            + self.oversize
            + self.rate
            + self.held_limit
    }
    pub(crate) fn count(&mut self, cause: DropCause) {
        let slot = match cause {
            DropCause::LossModel => &mut self.loss_model,
            DropCause::Trace => &mut self.trace,
            DropCause::StepFifo => &mut self.step_fifo,
            DropCause::QueueFull => &mut self.queue_full,
            DropCause::Oversize => &mut self.oversize,
            DropCause::Rate => &mut self.rate,
            DropCause::HeldLimit => &mut self.held_limit,
        };
        *slot += 1;
    }
}

/// A log-linear histogram of non-negative nanosecond values (32 sub-buckets per power of two,
/// so a bucket is at most 3 % wide), with exact count, mean, standard deviation, min and max.
#[derive(Debug, Clone, PartialEq)]
pub struct DelayHistogram {
    buckets: Vec<u64>,
    count: u64,
    mean: f64,
    m2: f64,
    min: i64,
    max: i64,
}

const SUB_BITS: u32 = 5;
const SUB: u64 = 1 << SUB_BITS;

fn bucket_of(v: u64) -> usize {
    if v < SUB {
        return v as usize;
    }
    let exponent = 63 - v.leading_zeros(); // >= SUB_BITS
    let shift = exponent - SUB_BITS;
    let mantissa = (v >> shift) - SUB; // 0..SUB
    (SUB + u64::from(shift) * SUB + mantissa) as usize
}

fn bucket_bounds(index: usize) -> (u64, u64) {
    let i = index as u64;
    if i < SUB {
        return (i, i + 1);
    }
    let shift = (i - SUB) / SUB;
    let mantissa = (i - SUB) % SUB;
    let lo = (SUB + mantissa) << shift;
    (lo, lo + (1 << shift))
}

impl Default for DelayHistogram {
    fn default() -> Self {
        DelayHistogram {
            buckets: Vec::new(),
            count: 0,
            mean: 0.0,
            m2: 0.0,
            min: i64::MAX,
            max: i64::MIN,
        }
    }
}

impl DelayHistogram {
    /// Record one value (negative values count as zero in the buckets).
    pub fn record(&mut self, ns: i64) {
        let index = bucket_of(ns.max(0) as u64);
        if index >= self.buckets.len() {
            self.buckets.resize(index + 1, 0);
        }
        self.buckets[index] += 1;
        self.count += 1;
        // Welford's update: stable for 10^9 samples of similar magnitude.
        let x = ns as f64;
        let delta = x - self.mean;
        self.mean += delta / self.count as f64;
        self.m2 += delta * (x - self.mean);
        self.min = self.min.min(ns);
        self.max = self.max.max(ns);
    }
    /// Number of values.
    pub fn count(&self) -> u64 {
        self.count
    }
    /// Exact mean in ns (0 when empty).
    pub fn mean(&self) -> f64 {
        self.mean
    }
    /// Exact population standard deviation in ns.
    pub fn std_dev(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            (self.m2 / self.count as f64).sqrt()
        }
    }
    /// Smallest value.
    pub fn min(&self) -> Option<i64> {
        (self.count > 0).then_some(self.min)
    }
    /// Largest value.
    pub fn max(&self) -> Option<i64> {
        (self.count > 0).then_some(self.max)
    }
    /// The `q`-quantile (0..=1), as the midpoint of its bucket (within 1.6 %).
    pub fn quantile(&self, q: f64) -> Option<f64> {
        if self.count == 0 {
            return None;
        }
        let target = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &n) in self.buckets.iter().enumerate() {
            seen += n;
            if seen >= target {
                let (lo, hi) = bucket_bounds(i);
                return Some((lo as f64 + hi as f64) / 2.0);
            }
        }
        None
    }
    /// Non-empty buckets as `(lower ns, upper ns, count)`.
    pub fn buckets(&self) -> impl Iterator<Item = (u64, u64, u64)> + '_ {
        self.buckets
            .iter()
            .enumerate()
            .filter(|(_, n)| **n > 0)
            .map(|(i, &n)| {
                let (lo, hi) = bucket_bounds(i);
                (lo, hi, n)
            })
    }
}

impl Serialize for DelayHistogram {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut s = serializer.serialize_struct("DelayHistogram", 7)?;
        s.serialize_field("count", &self.count)?;
        s.serialize_field("mean-ns", &self.mean())?;
        s.serialize_field("std-ns", &self.std_dev())?;
        s.serialize_field("min-ns", &self.min())?;
        s.serialize_field("max-ns", &self.max())?;
        s.serialize_field("p50-ns", &self.quantile(0.5))?;
        let buckets: Vec<(u64, u64, u64)> = self.buckets().collect();
        s.serialize_field("buckets", &buckets)?;
        s.end()
    }
}

/// The counters of one direction of one flow.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct Stats {
    /// Packets handed to [`crate::Impairment::handle_arrival`].
    pub arrivals: u64,
    /// Extra copies made by duplication.
    pub duplicated: u64,
    /// Packets with a flipped bit.
    pub corrupted: u64,
    /// Packets sent at once by the reorder stage.
    pub reorder_jumps: u64,
    /// Packets released.
    pub forwarded: u64,
    /// Bytes released.
    pub forwarded_bytes: u64,
    /// Drops by cause.
    pub dropped: DropCounts,
    /// Released packets whose sequence number is below one released before them.
    pub reordered_on_output: u64,
    /// Cross-traffic packets offered to the link.
    pub cross_offered: u64,
    /// Cross-traffic packets tail-dropped.
    pub cross_dropped: u64,
    /// Profile changes applied (schedule switches and live reconfigurations; periodic
    /// boundaries passed while no packet was inside are skipped, not counted).
    pub profile_switches: u64,
    /// Applied delays (release minus arrival) of released packets.
    pub delay: DelayHistogram,
}

/// The final fate of one packet copy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fate {
    /// Released at `release`.
    Forwarded,
    /// Dropped for this cause.
    Dropped(DropCause),
}

/// One line of the ground-truth log: what happened to one packet copy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct LogRecord {
    /// Arrival sequence number within the flow (copies share it).
    pub seq: u64,
    /// True for the extra copy made by duplication.
    pub duplicate: bool,
    /// Arrival time (ns on the caller's timescale).
    pub arrival_ns: i64,
    /// Release time, for forwarded copies.
    pub release_ns: Option<i64>,
    /// Fate.
    pub fate: Fate,
    /// Release minus arrival, for forwarded copies.
    pub applied_delay_ns: Option<i64>,
    /// Payload length.
    pub len: usize,
    /// A bit was flipped.
    pub corrupted: bool,
    /// The profile in force at arrival: its index among the schedule's profiles in name
    /// order (0 without a schedule), or `n + k` for the k-th live reconfiguration.
    pub profile: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_cover_values_tightly() {
        for v in [
            0u64,
            1,
            31,
            32,
            33,
            1000,
            999_999,
            10_000_000,
            123_456_789_012,
        ] {
            let (lo, hi) = bucket_bounds(bucket_of(v));
            assert!(lo <= v && v < hi, "{v} not in [{lo}, {hi})");
            assert!(
                (hi - lo) as f64 <= (v as f64 / 32.0).max(1.0),
                "{v}: bucket too wide"
            );
        }
    }

    #[test]
    fn moments_and_quantiles() {
        let mut h = DelayHistogram::default();
        for v in 1..=1000 {
            h.record(v * 1000);
        }
        assert_eq!(h.count(), 1000);
        assert!((h.mean() - 500_500.0).abs() < 1e-6);
        let p50 = h.quantile(0.5).unwrap();
        assert!((p50 / 500_000.0 - 1.0).abs() < 0.02, "{p50}");
        assert_eq!(h.min(), Some(1000));
        assert_eq!(h.max(), Some(1_000_000));
    }
}
