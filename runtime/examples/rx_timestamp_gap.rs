//! How much earlier is a kernel receive timestamp than a user-space one? Sends datagrams over
//! loopback to a reader thread blocked in `recv` and records, per datagram, `read_at - at`: the
//! time between the kernel's `SO_TIMESTAMPNS` stamp and the reader's own clock read after
//! `recvmsg` returned (the reader's wake-up and scheduling delay, which kernel stamps remove
//! from clock synchronisation). Prints JSON percentiles (docs/realtime.md).
//!
//! ```text
//! cargo run --release -p ncs-runtime --example rx_timestamp_gap -- --count 2000 --interval-us 1000
//! ```

use std::time::Duration;

use clap::Parser;
use ncs_runtime::process::{RealtimeRequest, apply_realtime};
use ncs_runtime::socket::{RxTimestampSource, UdpConfig, bind_udp};
use ncs_runtime::ticker::LatenessHistogram;

/// Measure the gap between kernel and user-space receive timestamps on loopback.
#[derive(Parser, Debug)]
struct Args {
    /// Datagrams to send.
    #[arg(long, default_value_t = 2000)]
    count: u32,
    /// Pause between datagrams, in microseconds.
    #[arg(long, default_value_t = 1000)]
    interval_us: u64,
    /// Run the reader thread `SCHED_FIFO` at this priority.
    #[arg(long)]
    fifo: Option<u8>,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    ncs_runtime::logging::init(ncs_runtime::logging::DEFAULT_FILTER);
    let args = Args::parse();
    let mut config = UdpConfig::new("127.0.0.1:0".parse()?);
    config.read_timeout = Some(Duration::from_secs(2));
    let reader = bind_udp(&config)?;
    let to = reader.local_addr()?;
    let sender = bind_udp(&UdpConfig::new("127.0.0.1:0".parse()?))?;
    let fifo = args.fifo;
    let count = args.count;
    let handle = std::thread::spawn(move || {
        let report = apply_realtime(&RealtimeRequest {
            fifo_priority: fifo,
            ..RealtimeRequest::default()
        });
        let mut gap = LatenessHistogram::new();
        let mut user_only = 0u64;
        let mut buf = [0u8; 64];
        for _ in 0..count {
            match reader.recv(&mut buf) {
                Ok(r) if r.source == RxTimestampSource::Kernel => gap.record(r.read_at - r.at),
                Ok(_) => user_only += 1,
                Err(_) => break, // timeout: the sender is done or datagrams were lost
            }
        }
        (gap, user_only, report, reader.rx_timestamps())
    });
    for i in 0..args.count {
        sender.send_to(&i.to_le_bytes(), to)?;
        std::thread::sleep(Duration::from_micros(args.interval_us));
    }
    let (gap, user_only, report, configured) =
        handle.join().map_err(|_| "reader thread panicked")?;
    let s = gap.summary();
    let us = |ns: Option<i64>| ns.map(|v| (v as f64 / 100.0).round() / 10.0);
    let output = serde_json::json!({
        "count": args.count,
        "interval_us": args.interval_us,
        "configured": configured,
        "reader_realtime": report.to_string(),
        "kernel_stamped": s.count,
        "user_only": user_only,
        "gap_us": {
            "min": us(s.min_ns),
            "mean": s.mean_ns.map(|v| (v / 100.0).round() / 10.0),
            "p50": us(s.p50_ns),
            "p99": us(s.p99_ns),
            "p999": us(s.p999_ns),
            "max": us(s.max_ns),
        },
    });
    println!("{}", serde_json::to_string_pretty(&output)?);
    Ok(())
}
