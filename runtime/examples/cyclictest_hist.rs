//! Reads a `cyclictest --histfile` (1 µs buckets, `<us> <count>` per line, `#` comments) and
//! prints the same JSON summary as `ticker_latency`, computed by the same
//! [`LatenessHistogram`], so the two tools' percentiles follow one rule (docs/realtime.md).
//!
//! ```text
//! cyclictest -m -p 80 -i 1000 -l 10000 -q -h 200000 --histfile=/tmp/cyc.txt
//! cargo run --release -p ncs-runtime --example cyclictest_hist -- /tmp/cyc.txt
//! ```
//!
//! A bucket `n` holds latencies in `[n, n + 1)` µs and is imported as `n` µs; cyclictest's
//! overflow count (latencies beyond `-h`) is reported, not imported.

use std::path::PathBuf;

use clap::Parser;
use ncs_protocol::time::TimeDelta;
use ncs_runtime::ticker::LatenessHistogram;

/// Percentiles of a cyclictest histogram file.
#[derive(Parser, Debug)]
struct Args {
    /// The file written by `cyclictest -h N --histfile=FILE`.
    histfile: PathBuf,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let text = std::fs::read_to_string(&args.histfile)?;
    let mut histogram = LatenessHistogram::new();
    let mut overflows = None;
    for (number, line) in text.lines().enumerate() {
        let line = line.trim();
        if let Some(comment) = line.strip_prefix('#') {
            if let Some(n) = comment.trim().strip_prefix("Histogram Overflows:") {
                overflows = n
                    .split_whitespace()
                    .next()
                    .and_then(|n| n.parse::<u64>().ok());
            }
            continue;
        }
        if line.is_empty() {
            continue;
        }
        let mut fields = line.split_whitespace();
        let parse = |f: Option<&str>| f.and_then(|f| f.parse::<i64>().ok());
        let (Some(us), Some(count)) = (parse(fields.next()), parse(fields.next())) else {
            return Err(format!(
                "{}:{}: expected `<us> <count>`",
                args.histfile.display(),
                number + 1
            )
            .into());
        };
        histogram.record_n(TimeDelta::from_micros(us), u64::try_from(count)?);
    }
    let summary = histogram.summary();
    let us = |ns: Option<i64>| ns.map(|v| (v as f64 / 100.0).round() / 10.0);
    let output = serde_json::json!({
        "source": args.histfile.display().to_string(),
        "samples": summary.count,
        "overflows": overflows,
        "lateness_us": {
            "min": us(summary.min_ns),
            "mean": summary.mean_ns.map(|v| (v / 100.0).round() / 10.0),
            "p50": us(summary.p50_ns),
            "p99": us(summary.p99_ns),
            "p999": us(summary.p999_ns),
            "max": us(summary.max_ns),
        },
    });
    println!("{}", serde_json::to_string_pretty(&output)?);
    Ok(())
}
