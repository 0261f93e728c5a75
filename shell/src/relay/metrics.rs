//! The stats snapshot as Prometheus text (exposition format 0.0.4), for `GET /metrics`.
//!
//! Counters carry `flow` and `path` (`forward`/`reverse`) labels; engine drops also `cause`,
//! as do the juggling socket's and the control socket's refusals. Counters and the `held` and
//! `held_bytes` gauges are encoded by `prometheus-client`, from a collector that
//! reads one [`RelaySnapshot`] per scrape (the relay's counters live in its engines, not in
//! registered metric objects). Delays are exported as summaries in seconds (mean, count,
//! quantiles from the engine's log-linear histogram, at most 3 % wide); `prometheus-client`
//! has no summary type, so those lines are written here, after the crate's text.

use std::fmt::Write as _;

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{
    DescriptorEncoder, EncodeLabelSet, EncodeMetric as _, prometheus_text,
};
use prometheus_client::metrics::MetricType;
use prometheus_client::metrics::counter::ConstCounter;
use prometheus_client::metrics::gauge::ConstGauge;
use prometheus_client::registry::Registry;

use super::snapshot::{DirectionSnapshot, RelaySnapshot};
use netem_relay::DelayHistogram;

/// One direction of one flow.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
struct PathLabels {
    flow: String,
    path: &'static str,
}

/// A refusal cause (juggling or control socket).
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
struct CauseLabels {
    cause: &'static str,
}

/// One drop cause in one direction of one flow.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
struct DropLabels {
    flow: String,
    path: &'static str,
    cause: &'static str,
}

/// A per-direction counter: name (without `_total`, which the encoder adds), help, value.
type PathCounter = (&'static str, &'static str, fn(&DirectionSnapshot) -> u64);

const PATH_COUNTERS: [PathCounter; 12] = [
    (
        "netem_relay_received",
        "Datagrams received from end nodes.",
        DirectionSnapshot::received,
    ),
    (
        "netem_relay_delivered",
        "Datagrams delivered to end nodes.",
        DirectionSnapshot::delivered,
    ),
    (
        "netem_relay_bounces_sent",
        "Juggling bounces sent to the peer hop.",
        DirectionSnapshot::bounces_sent,
    ),
    (
        "netem_relay_bounces_received",
        "Juggling bounces received from the peer hop.",
        DirectionSnapshot::bounces_received,
    ),
    (
        "netem_relay_oversize",
        "Datagrams over the relay's maximum size, dropped.",
        DirectionSnapshot::oversize,
    ),
    (
        "netem_relay_send_errors",
        "Failed sends of released datagrams.",
        DirectionSnapshot::send_errors,
    ),
    (
        "netem_relay_kernel_drops",
        "Datagrams the kernel dropped at the socket this path receives on (receive buffer full).",
        DirectionSnapshot::kernel_drops,
    ),
    (
        "netem_relay_engine_arrivals",
        "Crossings of the impairment engine.",
        |d| d.engine.arrivals,
    ),
    (
        "netem_relay_engine_forwarded",
        "Packets released by the engine.",
        |d| d.engine.forwarded,
    ),
    (
        "netem_relay_engine_duplicated",
        "Copies made by duplication.",
        |d| d.engine.duplicated,
    ),
    (
        "netem_relay_engine_corrupted",
        "Packets with a flipped bit.",
        |d| d.engine.corrupted,
    ),
    (
        "netem_relay_engine_reordered",
        "Packets released after a later one.",
        |d| d.engine.reordered_on_output,
    ),
];

/// Every flow direction of a snapshot with its labels, in configuration order.
fn paths(snapshot: &RelaySnapshot) -> Vec<(PathLabels, &DirectionSnapshot)> {
    let mut paths = Vec::with_capacity(2 * snapshot.flows.len());
    for flow in &snapshot.flows {
        for (path, direction) in [
            ("forward", &flow.forward_path),
            ("reverse", &flow.reverse_path),
        ] {
            let labels = PathLabels {
                flow: flow.name.clone(),
                path,
            };
            paths.push((labels, direction));
        }
    }
    paths
}

/// The counters and gauges of one snapshot, encoded on each scrape.
#[derive(Debug)]
struct SnapshotCollector(RelaySnapshot);

impl Collector for SnapshotCollector {
    fn encode(&self, mut encoder: DescriptorEncoder<'_>) -> Result<(), std::fmt::Error> {
        let paths = paths(&self.0);
        for (name, help, value) in PATH_COUNTERS {
            let mut metric = encoder.encode_descriptor(name, help, None, MetricType::Counter)?;
            for (labels, direction) in &paths {
                ConstCounter::new(value(direction)).encode(metric.encode_family(labels)?)?;
            }
        }
        let mut metric = encoder.encode_descriptor(
            "netem_relay_engine_dropped",
            "Packets dropped by the engine, by cause.",
            None,
            MetricType::Counter,
        )?;
        for (labels, direction) in &paths {
            let c = &direction.engine.dropped;
            for (cause, n) in [
                ("loss-model", c.loss_model),
                ("trace", c.trace),
                ("step-fifo", c.step_fifo),
                ("queue-full", c.queue_full),
                ("oversize", c.oversize),
                ("rate", c.rate),
                ("held-limit", c.held_limit),
            ] {
                let labels = DropLabels {
                    flow: labels.flow.clone(),
                    path: labels.path,
                    cause,
                };
                ConstCounter::new(n).encode(metric.encode_family(&labels)?)?;
            }
        }
        let mut metric = encoder.encode_descriptor(
            "netem_relay_held",
            "Packet copies inside the engine.",
            None,
            MetricType::Gauge,
        )?;
        for (labels, direction) in &paths {
            let held = i64::try_from(direction.held).unwrap_or(i64::MAX);
            ConstGauge::new(held).encode(metric.encode_family(labels)?)?;
        }
        let mut metric = encoder.encode_descriptor(
            "netem_relay_held_bytes",
            "Payload bytes inside the engine.",
            None,
            MetricType::Gauge,
        )?;
        for (labels, direction) in &paths {
            let bytes = i64::try_from(direction.held_bytes).unwrap_or(i64::MAX);
            ConstGauge::new(bytes).encode(metric.encode_family(labels)?)?;
        }
        if let Some(j) = &self.0.juggle {
            for (name, help, value) in [
                (
                    "netem_relay_juggle_bad_header",
                    "Juggling datagrams without a valid hop header.",
                    j.bad_header,
                ),
                (
                    "netem_relay_juggle_unknown_flow",
                    "Hop headers naming a flow this hop does not have.",
                    j.unknown_flow,
                ),
                (
                    "netem_relay_juggle_kernel_drops",
                    "Datagrams the kernel dropped at the juggling socket (receive buffer full).",
                    j.kernel_drops,
                ),
            ] {
                let metric = encoder.encode_descriptor(name, help, None, MetricType::Counter)?;
                ConstCounter::new(value).encode(metric)?;
            }
            let mut metric = encoder.encode_descriptor(
                "netem_relay_juggle_refused",
                "Datagrams on the juggling socket refused for their sender or header, by cause.",
                None,
                MetricType::Counter,
            )?;
            for (cause, n) in [
                ("not-from-peer", j.not_from_peer),
                ("too-many-bounces", j.too_many_bounces),
                ("unknown-end", j.unknown_end),
            ] {
                ConstCounter::new(n).encode(metric.encode_family(&CauseLabels { cause })?)?;
            }
        }
        if let Some(c) = &self.0.control {
            let mut metric = encoder.encode_descriptor(
                "netem_relay_control_refused",
                "Control requests refused for their credentials, by cause.",
                None,
                MetricType::Counter,
            )?;
            for (cause, n) in [
                ("missing-token", c.missing_token),
                ("wrong-token", c.wrong_token),
                ("no-token-configured", c.no_token_configured),
            ] {
                ConstCounter::new(n).encode(metric.encode_family(&CauseLabels { cause })?)?;
            }
        }
        Ok(())
    }
}

/// Writes one summary family: quantiles 0.5, 0.9 and 0.99, `_sum` and `_count` per label set.
fn summary(
    out: &mut String,
    name: &str,
    help: &str,
    samples: &[(String, &DelayHistogram)],
) -> std::fmt::Result {
    writeln!(out, "# HELP {name} {help}")?;
    writeln!(out, "# TYPE {name} summary")?;
    for (labels, h) in samples {
        for q in [0.5, 0.9, 0.99] {
            if let Some(v) = h.quantile(q) {
                writeln!(out, "{name}{{{labels},quantile=\"{q}\"}} {}", v / 1e9)?;
            }
        }
        let sum = h.mean() * h.count() as f64 / 1e9;
        writeln!(out, "{name}_sum{{{labels}}} {sum}")?;
        writeln!(out, "{name}_count{{{labels}}} {}", h.count())?;
    }
    Ok(())
}

/// A label value with `\`, `"` and newlines escaped, as the text format requires.
fn escape(value: &str) -> String {
    value
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// Renders every counter of the snapshot.
pub fn render(snapshot: &RelaySnapshot) -> Result<String, std::fmt::Error> {
    let mut registry = Registry::default();
    registry.register_collector(Box::new(SnapshotCollector(snapshot.clone())));
    let mut out = String::new();
    prometheus_text::encode(&mut out, &registry)?;
    let labelled =
        |f: fn(&DirectionSnapshot) -> &DelayHistogram| -> Vec<(String, &DelayHistogram)> {
            paths(snapshot)
                .into_iter()
                .map(|(l, d)| {
                    let labels = format!("flow=\"{}\",path=\"{}\"", escape(&l.flow), l.path);
                    (labels, f(d))
                })
                .collect()
        };
    summary(
        &mut out,
        "netem_relay_applied_delay_seconds",
        "Delay applied by the engine (release minus arrival).",
        &labelled(|d| &d.engine.delay),
    )?;
    summary(
        &mut out,
        "netem_relay_send_lateness_seconds",
        "Actual send time minus release time.",
        &labelled(|d| &d.send_lateness),
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::relay::snapshot::{ControlSnapshot, Counters, FlowSnapshot, JuggleSnapshot};

    fn direction(received: u64, delivered: u64, held: usize) -> DirectionSnapshot {
        DirectionSnapshot {
            juggle: 0,
            held,
            held_bytes: 100 * held as u64,
            held_limit: netem_relay::HeldLimit::DEFAULT,
            counters: Counters {
                received,
                delivered,
                ..Counters::default()
            },
            engine: netem_relay::Stats::default(),
            send_lateness: DelayHistogram::default(),
        }
    }

    fn snapshot(name: &str) -> RelaySnapshot {
        let addr = std::net::SocketAddr::from(([127, 0, 0, 1], 9));
        let mut forward_path = direction(7, 5, 2);
        forward_path.engine.dropped.rate = 3;
        forward_path.engine.dropped.held_limit = 4;
        forward_path.counters.kernel_drops = 6;
        RelaySnapshot {
            uptime_s: 1.0,
            flows: vec![FlowSnapshot {
                name: name.to_owned(),
                id: 0,
                listen: Some(addr),
                forward: addr,
                last_sender: None,
                forward_path,
                reverse_path: direction(4, 4, 0),
            }],
            juggle: Some(JuggleSnapshot {
                bind: Some(addr),
                peer: addr,
                received: 0,
                not_from_peer: 13,
                bad_header: 11,
                unknown_flow: 12,
                too_many_bounces: 14,
                unknown_end: 15,
                oversize: 0,
                kernel_drops: 16,
            }),
            control: Some(ControlSnapshot {
                access: "token",
                missing_token: 17,
                wrong_token: 18,
                no_token_configured: 0,
            }),
        }
    }

    #[test]
    fn counters_keep_their_total_names_and_labels() {
        let text = render(&snapshot("up")).unwrap();
        for line in [
            "# HELP netem_relay_received_total Datagrams received from end nodes.",
            "# TYPE netem_relay_received_total counter",
            "netem_relay_received_total{flow=\"up\",path=\"forward\"} 7",
            "netem_relay_received_total{flow=\"up\",path=\"reverse\"} 4",
            "netem_relay_delivered_total{flow=\"up\",path=\"forward\"} 5",
            "netem_relay_engine_dropped_total{flow=\"up\",path=\"forward\",cause=\"rate\"} 3",
            "netem_relay_engine_dropped_total{flow=\"up\",path=\"reverse\",cause=\"loss-model\"} 0",
            "# TYPE netem_relay_held gauge",
            "netem_relay_held{flow=\"up\",path=\"forward\"} 2",
            "# TYPE netem_relay_applied_delay_seconds summary",
            "netem_relay_applied_delay_seconds_count{flow=\"up\",path=\"forward\"} 0",
            "# TYPE netem_relay_send_lateness_seconds summary",
            "netem_relay_juggle_bad_header_total 11",
            "netem_relay_juggle_unknown_flow_total 12",
            "netem_relay_engine_dropped_total{flow=\"up\",path=\"forward\",cause=\"held-limit\"} 4",
            "netem_relay_kernel_drops_total{flow=\"up\",path=\"forward\"} 6",
            "# TYPE netem_relay_held_bytes gauge",
            "netem_relay_held_bytes{flow=\"up\",path=\"forward\"} 200",
            "netem_relay_juggle_refused_total{cause=\"not-from-peer\"} 13",
            "netem_relay_juggle_refused_total{cause=\"too-many-bounces\"} 14",
            "netem_relay_juggle_refused_total{cause=\"unknown-end\"} 15",
            "netem_relay_juggle_kernel_drops_total 16",
            "netem_relay_control_refused_total{cause=\"missing-token\"} 17",
            "netem_relay_control_refused_total{cause=\"wrong-token\"} 18",
            "netem_relay_control_refused_total{cause=\"no-token-configured\"} 0",
        ] {
            assert!(
                text.lines().any(|l| l == line),
                "{line:?} missing in\n{text}"
            );
        }
        let families = text.lines().filter(|l| l.starts_with("# TYPE")).count();
        // Path counters, engine drops, the two gauges, four juggling families, the control
        // refusals and the two summaries.
        assert_eq!(families, 12 + 1 + 2 + 4 + 1 + 2, "{text}");
    }

    #[test]
    fn label_values_are_escaped_alike_in_counters_and_summaries() {
        let text = render(&snapshot("a\"b\\c")).unwrap();
        let labels = "flow=\"a\\\"b\\\\c\",path=\"forward\"";
        assert!(
            text.contains(&format!("netem_relay_received_total{{{labels}}} 7")),
            "{text}"
        );
        assert!(
            text.contains(&format!(
                "netem_relay_send_lateness_seconds_count{{{labels}}} 0"
            )),
            "{text}"
        );
    }
}
