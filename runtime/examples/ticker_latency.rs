//! Runs a periodic ticker (1 kHz by default) for a while and prints its wake-up lateness
//! percentiles as JSON, to compare with `cyclictest` on the same machine (see docs/realtime.md).
//!
//! ```text
//! cargo run --release -p ncs-runtime --example ticker_latency -- --seconds 10 --fifo 80 --mlock
//! ```
//!
//! The loop does no work: like `cyclictest`, it measures how late the thread wakes up after an
//! absolute-deadline `clock_nanosleep`, which is the floor for any periodic task on this host.

use clap::Parser;
use ncs_protocol::time::{ClockMapping, RefTime, TimeDelta};
use ncs_runtime::clock::now_local;
use ncs_runtime::process::{RealtimeRequest, apply_realtime};
use ncs_runtime::ticker::{LatenessSummary, OverrunPolicy, Ticker, TickerConfig};
use serde::Serialize;

/// Measure a periodic ticker's wake-up lateness.
#[derive(Parser, Debug)]
struct Args {
    /// How long to run, in seconds.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Tick period in microseconds (1000: 1 kHz, as `cyclictest -i 1000`).
    #[arg(long, default_value_t = 1000)]
    period_us: i64,
    /// Run the ticker thread `SCHED_FIFO` at this priority.
    #[arg(long)]
    fifo: Option<u8>,
    /// Lock all memory (`mlockall`).
    #[arg(long)]
    mlock: bool,
    /// Pin the ticker thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Busy-wait this many microseconds before each deadline.
    #[arg(long, default_value_t = 0)]
    spin_us: i64,
    /// Overrun policy: `latest-due` or `next-future`.
    #[arg(long, default_value = "latest-due", value_parser = parse_policy)]
    policy: OverrunPolicy,
    /// Include the non-empty histogram buckets (`[low_ns, high_ns, count]`) in the output.
    #[arg(long)]
    histogram: bool,
}

fn parse_policy(s: &str) -> Result<OverrunPolicy, String> {
    match s {
        "latest-due" => Ok(OverrunPolicy::LatestDue),
        "next-future" => Ok(OverrunPolicy::NextFuture),
        other => Err(format!(
            "unknown policy {other:?} (latest-due, next-future)"
        )),
    }
}

/// Lateness in microseconds, rounded to 0.1 µs, for humans.
#[derive(Serialize)]
struct MicrosSummary {
    min: Option<f64>,
    mean: Option<f64>,
    p50: Option<f64>,
    p99: Option<f64>,
    p999: Option<f64>,
    max: Option<f64>,
}

#[derive(Serialize)]
struct Output {
    seconds: f64,
    period_us: i64,
    spin_us: i64,
    policy: OverrunPolicy,
    realtime: ncs_runtime::process::RealtimeReport,
    realtime_summary: String,
    elapsed_s: f64,
    ticks: u64,
    overruns: u64,
    skipped: u64,
    /// Wake-up lateness of the ticks slept for (what cyclictest measures).
    lateness_us: MicrosSummary,
    /// Lateness of ticks run at once because they were overdue (latest-due policy, after stalls).
    overdue_lateness_us: MicrosSummary,
    stats: ncs_runtime::ticker::TickerStats,
    #[serde(skip_serializing_if = "Option::is_none")]
    histogram: Option<Vec<(u64, u64, u64)>>,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    ncs_runtime::logging::init(ncs_runtime::logging::DEFAULT_FILTER);
    let args = Args::parse();
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        return Err("--seconds must be positive".into());
    }
    let report = apply_realtime(&RealtimeRequest {
        fifo_priority: args.fifo,
        lock_memory: args.mlock,
        cpu_affinity: args.cpu.map(|c| vec![c]),
    });
    eprintln!("realtime: {report}");

    let period = TimeDelta::from_micros(args.period_us);
    // This host is its own reference: identity mapping; start 10 ms from now.
    let start = now_local() + TimeDelta::from_millis(10);
    let epoch = RefTime::from_nanos(start.as_nanos());
    let config = TickerConfig::new(epoch, period)
        .with_spin(TimeDelta::from_micros(args.spin_us))
        .with_overrun_policy(args.policy);
    let mut ticker = Ticker::new(config, ClockMapping::IDENTITY)?;
    let end = start + TimeDelta::from_secs_f64(args.seconds);
    loop {
        let tick = ticker.wait();
        if tick.woke_local >= end {
            break;
        }
    }
    let elapsed = now_local() - start;

    let stats = ticker.stats();
    let us = |ns: Option<i64>| ns.map(|v| (v as f64 / 100.0).round() / 10.0);
    let micros = |l: LatenessSummary| MicrosSummary {
        min: us(l.min_ns),
        mean: l.mean_ns.map(|v| (v / 100.0).round() / 10.0),
        p50: us(l.p50_ns),
        p99: us(l.p99_ns),
        p999: us(l.p999_ns),
        max: us(l.max_ns),
    };
    let output = Output {
        seconds: args.seconds,
        period_us: args.period_us,
        spin_us: args.spin_us,
        policy: args.policy,
        realtime_summary: report.to_string(),
        realtime: report,
        elapsed_s: elapsed.as_secs_f64(),
        ticks: stats.ticks,
        overruns: stats.overruns,
        skipped: stats.skipped,
        lateness_us: micros(stats.lateness),
        overdue_lateness_us: micros(stats.overdue_lateness),
        stats,
        histogram: args
            .histogram
            .then(|| ticker.lateness().buckets().collect()),
    };
    println!("{}", serde_json::to_string_pretty(&output)?);
    Ok(())
}
