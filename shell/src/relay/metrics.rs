//! The stats snapshot as Prometheus text (exposition format 0.0.4), for `GET /metrics`.
//!
//! Counters carry `flow` and `path` (`forward`/`reverse`) labels; engine drops also `cause`.
//! Delays are exported as summaries in seconds (mean, count, quantiles from the engine's
//! log-linear histogram, at most 3 % wide).

use std::fmt::Write as _;

use super::forwarder::{DirectionSnapshot, RelaySnapshot};
use netem_relay::DelayHistogram;

fn counter(out: &mut String, name: &str, help: &str, samples: &[(String, u64)]) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} counter");
    for (labels, value) in samples {
        let _ = writeln!(out, "{name}{{{labels}}} {value}");
    }
}

fn summary(out: &mut String, name: &str, help: &str, samples: &[(String, &DelayHistogram)]) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} summary");
    for (labels, h) in samples {
        for q in [0.5, 0.9, 0.99] {
            if let Some(v) = h.quantile(q) {
                let _ = writeln!(out, "{name}{{{labels},quantile=\"{q}\"}} {}", v / 1e9);
            }
        }
        let sum = h.mean() * h.count() as f64 / 1e9;
        let _ = writeln!(out, "{name}_sum{{{labels}}} {sum}");
        let _ = writeln!(out, "{name}_count{{{labels}}} {}", h.count());
    }
}

fn escape(value: &str) -> String {
    value
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// Renders every counter of the snapshot.
pub fn render(snapshot: &RelaySnapshot) -> String {
    let mut paths: Vec<(String, &DirectionSnapshot)> = Vec::new();
    for flow in &snapshot.flows {
        let name = escape(&flow.name);
        paths.push((
            format!("flow=\"{name}\",path=\"forward\""),
            &flow.forward_path,
        ));
        paths.push((
            format!("flow=\"{name}\",path=\"reverse\""),
            &flow.reverse_path,
        ));
    }
    let mut out = String::new();
    let each = |f: fn(&DirectionSnapshot) -> u64| -> Vec<(String, u64)> {
        paths.iter().map(|(l, d)| (l.clone(), f(d))).collect()
    };
    counter(
        &mut out,
        "netem_relay_received_total",
        "Datagrams received from end nodes.",
        &each(|d| d.received()),
    );
    counter(
        &mut out,
        "netem_relay_delivered_total",
        "Datagrams delivered to end nodes.",
        &each(|d| d.delivered()),
    );
    counter(
        &mut out,
        "netem_relay_bounces_sent_total",
        "Juggling bounces sent to the peer hop.",
        &each(|d| d.bounces_sent()),
    );
    counter(
        &mut out,
        "netem_relay_bounces_received_total",
        "Juggling bounces received from the peer hop.",
        &each(|d| d.bounces_received()),
    );
    counter(
        &mut out,
        "netem_relay_oversize_total",
        "Datagrams over the relay's maximum size, dropped.",
        &each(|d| d.oversize()),
    );
    counter(
        &mut out,
        "netem_relay_send_errors_total",
        "Failed sends of released datagrams.",
        &each(|d| d.send_errors()),
    );
    counter(
        &mut out,
        "netem_relay_engine_arrivals_total",
        "Crossings of the impairment engine.",
        &each(|d| d.engine.arrivals),
    );
    counter(
        &mut out,
        "netem_relay_engine_forwarded_total",
        "Packets released by the engine.",
        &each(|d| d.engine.forwarded),
    );
    counter(
        &mut out,
        "netem_relay_engine_duplicated_total",
        "Copies made by duplication.",
        &each(|d| d.engine.duplicated),
    );
    counter(
        &mut out,
        "netem_relay_engine_corrupted_total",
        "Packets with a flipped bit.",
        &each(|d| d.engine.corrupted),
    );
    counter(
        &mut out,
        "netem_relay_engine_reordered_total",
        "Packets released after a later one.",
        &each(|d| d.engine.reordered_on_output),
    );
    let mut drops = Vec::new();
    for (labels, d) in &paths {
        let c = &d.engine.dropped;
        for (cause, n) in [
            ("loss-model", c.loss_model),
            ("trace", c.trace),
            ("step-fifo", c.step_fifo),
            ("queue-full", c.queue_full),
            ("oversize", c.oversize),
            ("rate", c.rate),
        ] {
            drops.push((format!("{labels},cause=\"{cause}\""), n));
        }
    }
    counter(
        &mut out,
        "netem_relay_engine_dropped_total",
        "Packets dropped by the engine, by cause.",
        &drops,
    );
    let _ = writeln!(
        out,
        "# HELP netem_relay_held Packet copies inside the engine."
    );
    let _ = writeln!(out, "# TYPE netem_relay_held gauge");
    for (labels, d) in &paths {
        let _ = writeln!(out, "netem_relay_held{{{labels}}} {}", d.held);
    }
    let delays: Vec<(String, &DelayHistogram)> = paths
        .iter()
        .map(|(l, d)| (l.clone(), &d.engine.delay))
        .collect();
    summary(
        &mut out,
        "netem_relay_applied_delay_seconds",
        "Delay applied by the engine (release minus arrival).",
        &delays,
    );
    let lateness: Vec<(String, &DelayHistogram)> = paths
        .iter()
        .map(|(l, d)| (l.clone(), &d.send_lateness))
        .collect();
    summary(
        &mut out,
        "netem_relay_send_lateness_seconds",
        "Actual send time minus release time.",
        &lateness,
    );
    if let Some(j) = &snapshot.juggle {
        let _ = writeln!(out, "# TYPE netem_relay_juggle_bad_header_total counter");
        let _ = writeln!(out, "netem_relay_juggle_bad_header_total {}", j.bad_header);
        let _ = writeln!(out, "# TYPE netem_relay_juggle_unknown_flow_total counter");
        let _ = writeln!(
            out,
            "netem_relay_juggle_unknown_flow_total {}",
            j.unknown_flow
        );
    }
    out
}
