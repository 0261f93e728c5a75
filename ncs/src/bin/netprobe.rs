//! `netprobe`: measure a UDP path, then replay it through the relay.
//!
//! - `netprobe reflect --listen ADDR`: answers every probe, stamping when it arrived (kernel
//!   receive stamp) and when it left; prints `{"node":"netprobe-reflect","listen":...}` once
//!   bound; runs until SIGINT/SIGTERM.
//! - `netprobe probe --target [NAME=]ADDR ... --rate HZ --count N --size BYTES`: sends
//!   time-stamped probes to every target side by side (one per target per tick, order
//!   rotating), waits `--linger` after the last one, prints the JSON report
//!   ([`netem_relay::probe::ProbeReport`]) on stdout, and writes `--json FILE` and one CSV per
//!   target into `--csv-dir` (a delay trace the relay replays, column `owd_fwd_ms`).
//!
//! One-way delays (`--one-way`): `shared` when prober and reflector run on one host (they read
//! the same `CLOCK_MONOTONIC`), `offset:NS` with the reflector's offset from clocksync, `none`
//! for round trips only; `auto` (default) is `shared` when every target is a loopback address.
//!
//! The probe logic is the sans-IO [`netem_relay::probe::ProbeSession`]; this file owns the
//! socket, the clock and the pacing (absolute-deadline sleeps with a short spin).
#![forbid(unsafe_code)]

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use ncs_protocol::time::TimeDelta;
use ncs_runtime::clock::now_local;
use ncs_runtime::socket::{UdpConfig, bind_udp};
use ncs_runtime::ticker::{set_minimal_timer_slack, sleep_until};
use ncs_shell::exit::{EXIT_CANTCREAT, EXIT_OSERR, EXIT_SOFTWARE};
use ncs_shell::signal::shutdown_flag;
use ncs_shell::{Failure, daemon_main, realtime};
use netem_relay::probe::{OneWayBasis, ProbeConfig, ProbeSession, reflect};
use netem_relay::units::{Span, parse_for_key};

/// Measures delay, loss, duplication and reordering of a UDP path.
#[derive(Parser, Debug)]
#[command(name = "netprobe", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Answer probes.
    Reflect(ReflectArgs),
    /// Send probes and report.
    Probe(ProbeArgs),
}

#[derive(Args, Debug)]
struct ReflectArgs {
    /// Run with SCHED_FIFO at this priority (1-99) and locked memory.
    #[arg(long)]
    realtime_priority: Option<u8>,
    /// Pin every thread to these CPUs (comma-separated), e.g. `0`.
    #[arg(long, value_delimiter = ',')]
    cpu: Vec<usize>,
    /// Address to answer on.
    #[arg(long)]
    listen: SocketAddr,
    /// SO_RCVBUF/SO_SNDBUF, bytes.
    #[arg(long, default_value_t = 4 << 20)]
    socket_buffer: usize,
}

#[derive(Args, Debug)]
struct ProbeArgs {
    /// A target, `ADDR` or `NAME=ADDR` (repeat to compare paths side by side).
    #[arg(long = "target", required = true)]
    targets: Vec<String>,
    /// Probes per second per target.
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Probes per target.
    #[arg(long, default_value_t = 1000)]
    count: u64,
    /// Datagram size in bytes (at least 40).
    #[arg(long, default_value_t = 64)]
    size: usize,
    /// Wait this long for replies after the last probe.
    #[arg(long, default_value = "1s")]
    linger: String,
    /// `auto`, `shared`, `none` or `offset:NS` (reflector clock minus prober clock).
    #[arg(long, default_value = "auto")]
    one_way: String,
    /// Local address to send from.
    #[arg(long, default_value = "0.0.0.0:0")]
    bind: SocketAddr,
    /// Write the JSON report here too.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write `NAME.csv` per target here.
    #[arg(long)]
    csv_dir: Option<PathBuf>,
    /// SO_RCVBUF/SO_SNDBUF, bytes.
    #[arg(long, default_value_t = 4 << 20)]
    socket_buffer: usize,
    /// Run with SCHED_FIFO at this priority (1-99) and locked memory; reported, not fatal,
    /// when refused.
    #[arg(long)]
    realtime_priority: Option<u8>,
    /// Pin every thread to these CPUs (comma-separated), e.g. `0`.
    #[arg(long, value_delimiter = ',')]
    cpu: Vec<usize>,
    /// Busy-wait before each send deadline, a duration with its unit (e.g. `30us`).
    #[arg(long, default_value = "30us", value_parser = ncs_protocol::duration_text::parse_duration)]
    spin: TimeDelta,
}

fn main() -> ExitCode {
    daemon_main("netprobe", |cli: Cli| match &cli.command {
        Command::Reflect(args) => reflect_main(args),
        Command::Probe(args) => {
            let plan = plan(args).map_err(Failure::usage)?;
            probe_main(args, plan)
        }
    })
}

fn reflect_main(args: &ReflectArgs) -> Result<(), Failure> {
    let shutdown = shutdown_flag().map_err(Failure::from_error)?;
    realtime::apply_requested(args.realtime_priority, &args.cpu);
    let mut config = UdpConfig::new(args.listen);
    config.recv_buffer_bytes = Some(args.socket_buffer);
    config.send_buffer_bytes = Some(args.socket_buffer);
    config.read_timeout = Some(Duration::from_millis(100));
    let socket = bind_udp(&config).map_err(Failure::context(format!("binding {}", args.listen)))?;
    let bound = socket
        .local_addr()
        .map_err(|e| Failure::with_code(EXIT_OSERR, format!("reading the bound address: {e}")))?;
    ncs_shell::outln!(
        "{}",
        serde_json::json!({"node": "netprobe-reflect", "listen": bound.to_string()})
    );
    let (mut answered, mut invalid) = (0u64, 0u64);
    let mut buf = vec![0u8; 65_536];
    while !shutdown.load(Ordering::Relaxed) {
        let received = match socket.recv(&mut buf) {
            Ok(r) => r,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(error) => {
                tracing::debug!(%error, "Receive error");
                continue;
            }
        };
        let datagram = &mut buf[..received.len];
        if received.truncated
            || reflect(datagram, received.at.as_nanos(), now_local().as_nanos()).is_err()
        {
            invalid += 1;
            continue;
        }
        match socket.send_to(datagram, received.from) {
            Ok(_) => answered += 1,
            Err(error) => tracing::debug!(%error, "Send error"),
        }
    }
    eprintln!(
        "{}",
        serde_json::json!({"answered": answered, "invalid": invalid})
    );
    Ok(())
}

struct Plan {
    names: Vec<String>,
    addrs: Vec<SocketAddr>,
    config: ProbeConfig,
    linger: Duration,
}

fn plan(args: &ProbeArgs) -> Result<Plan, String> {
    let mut names = Vec::new();
    let mut addrs = Vec::new();
    for (i, t) in args.targets.iter().enumerate() {
        let (name, addr) = match t.split_once('=') {
            Some((n, a)) => (n.to_owned(), a),
            None => (format!("target{i}"), t.as_str()),
        };
        let addr: SocketAddr = addr
            .parse()
            .map_err(|_| format!("--target {t}: expected [NAME=]IP:PORT"))?;
        if names.contains(&name) {
            return Err(format!("--target {t}: duplicate name `{name}`"));
        }
        names.push(name);
        addrs.push(addr);
    }
    if !(args.rate.is_finite() && args.rate > 0.0 && args.rate <= 1e6) {
        return Err(format!(
            "--rate {}: expected 0 < rate <= 1000000 probes/s",
            args.rate
        ));
    }
    let interval = TimeDelta::from_nanos((1e9 / args.rate).round() as i64);
    let linger = parse_for_key::<Span>("--linger", &args.linger).map_err(|e| e.to_string())?;
    let one_way = match args.one_way.as_str() {
        "auto" if addrs.iter().all(|a| a.ip().is_loopback()) => OneWayBasis::SharedClock,
        "auto" | "none" => OneWayBasis::None,
        "shared" => OneWayBasis::SharedClock,
        other => match other
            .strip_prefix("offset:")
            .and_then(|n| n.parse::<i64>().ok())
        {
            Some(ns) => OneWayBasis::Offset(TimeDelta::from_nanos(ns)),
            None => {
                return Err(format!(
                    "--one-way {other}: expected auto, shared, none or offset:NS"
                ));
            }
        },
    };
    let config = ProbeConfig {
        targets: names.clone(),
        interval,
        count: args.count,
        size: args.size,
        one_way,
    };
    ProbeSession::new(config.clone(), now_local()).map_err(|e| e.to_string())?;
    Ok(Plan {
        names,
        addrs,
        config,
        linger: Duration::from_nanos(linger.as_delta().as_nanos().max(0) as u64),
    })
}

fn probe_main(args: &ProbeArgs, plan: Plan) -> Result<(), Failure> {
    let shutdown = shutdown_flag().map_err(Failure::from_error)?;
    realtime::apply_requested(args.realtime_priority, &args.cpu);
    let mut udp = UdpConfig::new(args.bind);
    udp.recv_buffer_bytes = Some(args.socket_buffer);
    udp.send_buffer_bytes = Some(args.socket_buffer);
    udp.read_timeout = Some(Duration::from_millis(50));
    let socket =
        Arc::new(bind_udp(&udp).map_err(Failure::context(format!("binding {}", args.bind)))?);
    // Start a little later, so the receive thread is up before the first probe.
    let start = now_local() + TimeDelta::from_millis(20);
    let session = Arc::new(Mutex::new(
        ProbeSession::new(plan.config.clone(), start)
            .map_err(|e| Failure::with_code(EXIT_SOFTWARE, e))?,
    ));
    let done = Arc::new(AtomicBool::new(false));
    let receiver = {
        let (socket, session, done) =
            (Arc::clone(&socket), Arc::clone(&session), Arc::clone(&done));
        std::thread::Builder::new()
            .name("netprobe-rx".into())
            .spawn(move || {
                let mut buf = vec![0u8; 65_536];
                while !done.load(Ordering::Relaxed) {
                    match socket.recv(&mut buf) {
                        Ok(r) => {
                            let mut s = session.lock().unwrap_or_else(|e| e.into_inner());
                            let _ = s.handle_reply(r.at, &buf[..r.len]);
                        }
                        Err(_) => continue,
                    }
                }
            })
            .map_err(|e| {
                Failure::with_code(EXIT_OSERR, format!("starting the receive thread: {e}"))
            })?
    };
    let _ = set_minimal_timer_slack();
    let spin = args.spin;
    let mut buf = Vec::with_capacity(plan.config.size);
    let mut send_errors = 0u64;
    loop {
        if shutdown.load(Ordering::Relaxed) {
            break;
        }
        let next = session
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .next_send_time();
        let Some(next) = next else { break };
        sleep_until(next, spin);
        let due = session
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .poll_send(now_local());
        for probe in due {
            let now = now_local();
            session
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .emit(probe, now, &mut buf);
            if socket.send_to(&buf, plan.addrs[probe.target]).is_err() {
                send_errors += 1;
            }
        }
    }
    // Linger for late replies, but stop early once everything came back.
    let until = std::time::Instant::now() + plan.linger;
    while std::time::Instant::now() < until && !shutdown.load(Ordering::Relaxed) {
        let s = session.lock().unwrap_or_else(|e| e.into_inner());
        if s.received() >= s.sent() * plan.names.len() as u64 {
            break;
        }
        drop(s);
        std::thread::sleep(Duration::from_millis(10));
    }
    done.store(true, Ordering::Relaxed);
    let _ = receiver.join();
    let session = session.lock().unwrap_or_else(|e| e.into_inner());
    let report = session.report();
    let serialising = |e: serde_json::Error| {
        Failure::with_code(EXIT_SOFTWARE, format!("serialising the report: {e}"))
    };
    let mut json = serde_json::to_value(&report).map_err(serialising)?;
    json["send-errors"] = send_errors.into();
    let text = serde_json::to_string_pretty(&json).map_err(serialising)?;
    ncs_shell::outln!("{text}");
    // An output file or directory that cannot be made: EX_CANTCREAT.
    let cannot_create = |path: &std::path::Path| {
        let path = path.display().to_string();
        move |e: std::io::Error| Failure::with_code(EXIT_CANTCREAT, format!("writing {path}: {e}"))
    };
    if let Some(path) = &args.json {
        std::fs::write(path, text + "\n").map_err(cannot_create(path))?;
    }
    if let Some(dir) = &args.csv_dir {
        std::fs::create_dir_all(dir).map_err(cannot_create(dir))?;
        for (i, name) in plan.names.iter().enumerate() {
            let mut csv = String::new();
            session.write_csv(i, &mut csv);
            let path = dir.join(format!("{name}.csv"));
            std::fs::write(&path, csv).map_err(cannot_create(&path))?;
        }
    }
    Ok(())
}
