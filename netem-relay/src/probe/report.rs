//! The statistics of a probing run, per target (serde, for the JSON report).

use std::collections::BTreeMap;

use ncs_protocol::time::TimeDelta;
use serde::Serialize;

use super::Record;

/// Distribution of one delay, exact (from every sample, sorted).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct DelaySummary {
    /// Samples.
    pub count: usize,
    /// Mean.
    pub mean_ns: f64,
    /// Standard deviation (population).
    pub std_ns: f64,
    /// Smallest.
    pub min_ns: i64,
    /// Median (nearest rank).
    pub p50_ns: i64,
    /// 90th percentile.
    pub p90_ns: i64,
    /// 99th percentile.
    pub p99_ns: i64,
    /// 99.9th percentile.
    pub p999_ns: i64,
    /// Largest.
    pub max_ns: i64,
}

impl DelaySummary {
    /// The summary of `values` (`None` when empty).
    pub fn of(mut values: Vec<i64>) -> Option<DelaySummary> {
        if values.is_empty() {
            return None;
        }
        values.sort_unstable();
        let n = values.len();
        let mean = values.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
        let var = values
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / n as f64;
        // Nearest rank: the smallest value with at least q of the samples at or below it.
        let q = |q: f64| values[((q * n as f64).ceil() as usize).clamp(1, n) - 1];
        Some(DelaySummary {
            count: n,
            mean_ns: mean,
            std_ns: var.sqrt(),
            min_ns: values[0],
            p50_ns: q(0.5),
            p90_ns: q(0.9),
            p99_ns: q(0.99),
            p999_ns: q(0.999),
            max_ns: values[n - 1],
        })
    }
}

/// One target's results.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct TargetReport {
    /// Target name.
    pub name: String,
    /// Probes sent.
    pub sent: u64,
    /// Probes answered (first copies).
    pub received: u64,
    /// Probes not answered (so far).
    pub lost: u64,
    /// `lost / sent`.
    pub loss_fraction: f64,
    /// Extra copies received.
    pub duplicates: u64,
    /// Replies that arrived after a reply to a later probe.
    pub reordered: u64,
    /// Round trip.
    pub rtt: Option<DelaySummary>,
    /// Prober to reflector (when the clocks are related).
    pub owd_forward: Option<DelaySummary>,
    /// Reflector to prober.
    pub owd_reverse: Option<DelaySummary>,
    /// Forward one-way delays in probe intervals (rounded) and how many probes had each: a
    /// d-step FIFO shows a single entry `d`.
    pub forward_steps: BTreeMap<i64, u64>,
    /// For each probe `k`, how many later probes had been sent when it reached the reflector,
    /// and how many probes had each count: the step delay counted in packets rather than
    /// time, immune to timing noise (a d-step FIFO releases `k` on the arrival of `k + d`, so
    /// every probe shows `d`, or `d + 1` when the next probe left before the relay's send).
    pub forward_steps_by_sends: BTreeMap<i64, u64>,
}

pub(super) fn target_report(
    name: &str,
    records: &[Record],
    reordered: u64,
    interval: TimeDelta,
) -> TargetReport {
    let answered: Vec<&Record> = records.iter().filter(|r| r.copies > 0).collect();
    let sent = records.len() as u64;
    let received = answered.len() as u64;
    let duplicates = answered.iter().map(|r| u64::from(r.copies - 1)).sum();
    let mut forward_steps = BTreeMap::new();
    let mut forward_steps_by_sends = BTreeMap::new();
    let step = interval.as_nanos().max(1) as f64;
    // Send stamps increase with the sequence number (one sender, one clock).
    let sends: Vec<i64> = records.iter().map(|r| r.send_ns).collect();
    for (k, r) in records.iter().enumerate() {
        if r.copies == 0 {
            continue;
        }
        if let Some(f) = r.forward_ns {
            *forward_steps
                .entry((f as f64 / step).round() as i64)
                .or_insert(0) += 1;
            let reached = r.send_ns.saturating_add(f);
            let sent_before = sends.partition_point(|&s| s <= reached) as i64;
            *forward_steps_by_sends
                .entry(sent_before - (k as i64 + 1))
                .or_insert(0) += 1;
        }
    }
    TargetReport {
        name: name.to_owned(),
        sent,
        received,
        lost: sent - received,
        loss_fraction: if sent == 0 {
            0.0
        } else {
            (sent - received) as f64 / sent as f64
        },
        duplicates,
        reordered,
        rtt: DelaySummary::of(answered.iter().filter_map(|r| r.rtt_ns).collect()),
        owd_forward: DelaySummary::of(answered.iter().filter_map(|r| r.forward_ns).collect()),
        owd_reverse: DelaySummary::of(answered.iter().filter_map(|r| r.reverse_ns).collect()),
        forward_steps,
        forward_steps_by_sends,
    }
}

/// The whole run.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct ProbeReport {
    /// Probe interval.
    pub interval_ns: i64,
    /// Datagram size.
    pub size: usize,
    /// How one-way delays were obtained.
    pub one_way: String,
    /// Datagrams that were not replies to our probes.
    pub invalid_replies: u64,
    /// Per target, in the order given.
    pub targets: Vec<TargetReport>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_quantiles() {
        let s = DelaySummary::of((1..=1000).collect()).unwrap();
        assert_eq!(
            (s.min_ns, s.p50_ns, s.p90_ns, s.p99_ns, s.p999_ns, s.max_ns),
            (1, 500, 900, 990, 999, 1000)
        );
        assert!((s.mean_ns - 500.5).abs() < 1e-9);
        assert_eq!(DelaySummary::of(vec![]), None);
    }
}
