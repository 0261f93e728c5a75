//! `clocksync`: serve the reference clock, or probe a server and report the estimated mapping.
//!
//! A thin shell: sockets, clocks, threads and output here; every decision in
//! the library's cores.
#![forbid(unsafe_code)]

mod demo;
mod probe;
mod report;
mod serve;
mod sim_clock;
mod wire;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use ncs_protocol::Key;
use ncs_protocol::time::TimeDelta;
use ncs_runtime::clock::now_local;
use ncs_runtime::socket::{UdpConfig, bind_udp};

use clocksync::client::{ClientConfig, Schedule};
use clocksync::estimator::{EstimatorConfig, Method};

use crate::probe::{ProbeError, bind_for, probe};
use report::ProbeReport;
use sim_clock::SimClock;
use wire::{ClientWire, ServerWire};

const SIGN_CONVENTIONS: &str = "\
Sign conventions: the estimate is the mapping t_ref = anchor_ref + rate * (t_local - at_local), \
where t_ref is the server's (reference) CLOCK_MONOTONIC and t_local the client's. \
offset_ns = t_ref - t_local at at_local_ns: positive when the reference clock is ahead. \
rate > 1 (rate_error_ppm > 0) when the reference clock runs faster than the local one. \
--sim-* distorts the client's own readings: local' = local + offset + drift * (local - start), \
so on one host the true offset is about -offset and the true rate 1/(1 + drift).";

/// One time base for every node: least-squares offset and drift against a reference clock.
#[derive(Debug, Parser)]
#[command(version, about, after_help = SIGN_CONVENTIONS)]
struct Cli {
    /// Log filter (tracing-subscriber syntax); RUST_LOG overrides it.
    #[arg(long, default_value = "warn", global = true)]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Answer clock requests: this host's monotonic clock becomes the reference.
    Serve {
        /// Address to listen on, e.g. 0.0.0.0:7010.
        #[arg(long)]
        listen: SocketAddr,
        #[command(flatten)]
        key: KeyArgs,
        /// Stamp requests in user space after recvmsg instead of asking the kernel
        /// (SO_TIMESTAMPNS); for measuring what kernel stamps are worth.
        #[arg(long)]
        user_rx_timestamps: bool,
    },
    /// Run one burst of requests against a server and print the estimated mapping.
    #[command(after_help = SIGN_CONVENTIONS)]
    Probe {
        /// The server, e.g. 127.0.0.1:7010.
        #[arg(long)]
        server: SocketAddr,
        #[command(flatten)]
        burst: BurstArgs,
        /// Synthetic offset added to this client's clock readings (ns).
        #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
        sim_offset_ns: i64,
        /// Synthetic drift applied to this client's clock readings (ppm).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        sim_drift_ppm: f64,
        /// Print the report as one JSON object.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        key: KeyArgs,
        /// Stamp replies in user space after recvmsg instead of asking the kernel
        /// (SO_TIMESTAMPNS); the report's rx_timestamps then says "user".
        #[arg(long)]
        user_rx_timestamps: bool,
    },
    /// Server and probe in one process on loopback, with a synthetic clock error; prints the
    /// estimate next to the truth.
    #[command(after_help = SIGN_CONVENTIONS)]
    Demo {
        #[command(flatten)]
        burst: BurstArgs,
        /// Synthetic offset of the client's clock (ns).
        #[arg(long, default_value_t = 5_000_000, allow_negative_numbers = true)]
        sim_offset_ns: i64,
        /// Synthetic drift of the client's clock (ppm).
        #[arg(long, default_value_t = 100.0, allow_negative_numbers = true)]
        sim_drift_ppm: f64,
        /// Print the report as one JSON object.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Args)]
struct BurstArgs {
    /// Request/reply exchanges in the burst.
    #[arg(long, default_value_t = 100)]
    samples: usize,
    /// Mean time between requests, a duration with its unit (e.g. `10ms`); slots are
    /// interval x requests-per-slot apart.
    #[arg(long, default_value = "10ms", value_parser = ncs_protocol::duration_text::parse_duration)]
    interval: TimeDelta,
    /// Requests sent back to back in each slot, each one a sample (2: warm-path pairs, see
    /// docs/clocksync.md; 1: the thesis's single requests).
    #[arg(long, default_value_t = ClientConfig::default().requests_per_slot)]
    requests_per_slot: usize,
    /// The error bound (ns) the estimate must guarantee (uncertainty_ns, a bound from the round
    /// trips and the minimum-delay envelopes); the report says whether it does.
    #[arg(long, default_value_t = 5_000.0)]
    required_uncertainty_ns: f64,
    /// Fraction of the exchanges, fastest round trips first, that enter the fit (0 < f <= 1).
    #[arg(long, default_value_t = EstimatorConfig::default().keep_fastest_fraction)]
    keep_fastest: f64,
    /// The estimator: the thesis's least-squares line (round-trip gated), or per-direction
    /// minimum-delay envelopes (better when the jitter has a floor; see docs/clocksync.md).
    #[arg(long, value_enum, default_value_t = MethodArg::LeastSquares)]
    method: MethodArg,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum MethodArg {
    LeastSquares,
    MinDelay,
}

impl From<MethodArg> for Method {
    fn from(m: MethodArg) -> Method {
        match m {
            MethodArg::LeastSquares => Method::LeastSquares,
            MethodArg::MinDelay => Method::MinimumDelay,
        }
    }
}

#[derive(Debug, Args)]
struct KeyArgs {
    /// Pre-shared key file (64 hex digits, mode 0600): authenticate every packet.
    #[arg(long)]
    key_file: Option<PathBuf>,
}

impl KeyArgs {
    fn load(&self) -> anyhow::Result<Option<Key>> {
        self.key_file
            .as_deref()
            .map(|path| {
                ncs_runtime::key_file::load(path)
                    .with_context(|| format!("loading key {}", path.display()))
            })
            .transpose()
    }
}

impl BurstArgs {
    fn client_config(&self) -> anyhow::Result<ClientConfig> {
        anyhow::ensure!(
            self.interval > TimeDelta::ZERO,
            "--interval must be a positive duration, e.g. 10ms"
        );
        Ok(ClientConfig {
            samples: self.samples,
            interval_ns: self.interval.as_nanos(),
            requests_per_slot: self.requests_per_slot,
            schedule: Schedule::Once,
            estimator: EstimatorConfig {
                required_uncertainty_ns: self.required_uncertainty_ns,
                keep_fastest_fraction: self.keep_fastest,
                method: self.method.into(),
                ..EstimatorConfig::default()
            },
            ..ClientConfig::default()
        })
    }
}

/// A configuration problem: the key file is missing, unreadable, malformed or readable by
/// others (exit 78).
#[derive(Debug)]
struct ConfigProblem(anyhow::Error);

impl std::fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#}", self.0)
    }
}

impl std::error::Error for ConfigProblem {}

/// A flag's value that cannot work (exit 64, as a flag clap refuses).
#[derive(Debug)]
struct UsageProblem(anyhow::Error);

impl std::fmt::Display for UsageProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#}", self.0)
    }
}

impl std::error::Error for UsageProblem {}

/// The sysexits code of a failure, as every ncs binary gives it (`docs/exit-codes.md`): bad
/// flags 64, a bad key file 78, a server that does not answer or an address that cannot be
/// bound 69, the server's socket failing while it serves 74, anything else 70.
fn exit_code(error: &anyhow::Error) -> u8 {
    use ncs_shell::ExitStatus as _;
    use ncs_shell::exit::{EXIT_CONFIG, EXIT_IOERR, EXIT_SOFTWARE, EXIT_UNAVAILABLE, EXIT_USAGE};
    for cause in error.chain() {
        if cause.downcast_ref::<UsageProblem>().is_some() {
            return EXIT_USAGE;
        }
        if cause.downcast_ref::<ConfigProblem>().is_some() {
            return EXIT_CONFIG;
        }
        if cause.downcast_ref::<ProbeError>().is_some() {
            return EXIT_UNAVAILABLE;
        }
        if let Some(socket) = cause.downcast_ref::<ncs_runtime::socket::SocketError>() {
            return socket.exit_code();
        }
        if let Some(io) = cause.downcast_ref::<ncs_shell::io_error::IoError>() {
            return io.exit_code();
        }
        if cause.downcast_ref::<std::io::Error>().is_some() {
            return EXIT_IOERR;
        }
    }
    EXIT_SOFTWARE
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() {
                ncs_shell::exit::EXIT_USAGE
            } else {
                0
            };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    ncs_runtime::logging::init(&cli.log);
    // Launched by a launcher that asks for it: SIGTERM when the launcher ends.
    if let Err(error) = ncs_shell::signal::exit_with_parent_from_env() {
        let failure = ncs_shell::Failure::from_error(error);
        ncs_runtime::logging::print_error(format_args!("clocksync: error: {failure}"));
        return ExitCode::from(failure.code());
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            ncs_runtime::logging::print_error(format_args!("clocksync: error: {error:#}"));
            ExitCode::from(exit_code(&error))
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Serve {
            listen,
            key,
            user_rx_timestamps,
        } => {
            // The key first: a server that says it listens is one that can answer.
            let wire = ServerWire::new(key.load().map_err(ConfigProblem)?);
            // SIGINT/SIGTERM end the loop (within a read timeout) and the process exits 0, as
            // every daemon a launcher stops.
            let stop =
                ncs_shell::signal::shutdown_flag().context("installing the signal handler")?;
            let mut config = UdpConfig::new(listen);
            config.kernel_rx_timestamps = !user_rx_timestamps;
            config.read_timeout = Some(std::time::Duration::from_millis(100));
            let endpoint = bind_udp(&config).with_context(|| format!("binding {listen}"))?;
            tracing::info!(
                address = %endpoint.local_addr().context("reading the bound address")?,
                rx_timestamps = endpoint.rx_timestamps().as_str(),
                "Listening"
            );
            serve::serve(&endpoint, wire, &stop)
        }
        Command::Probe {
            server,
            burst,
            sim_offset_ns,
            sim_drift_ppm,
            json,
            key,
            user_rx_timestamps,
        } => {
            let config = burst.client_config().map_err(UsageProblem)?;
            let wire = ClientWire::new(key.load().map_err(ConfigProblem)?);
            let endpoint = bind_for(server, !user_rx_timestamps)?;
            let sim = SimClock::new(now_local(), sim_offset_ns, sim_drift_ppm);
            let outcome = probe(&endpoint, server, config, wire, sim)?;
            print_report(
                &ProbeReport::new(&outcome, burst.required_uncertainty_ns),
                json,
            )
        }
        Command::Demo {
            burst,
            sim_offset_ns,
            sim_drift_ppm,
            json,
        } => {
            let config = burst.client_config().map_err(UsageProblem)?;
            let outcome = demo::demo(config, sim_offset_ns, sim_drift_ppm)?;
            let report = ProbeReport::new(&outcome, burst.required_uncertainty_ns);
            if !json {
                ncs_shell::outln!(
                    "clocksync demo: server and client on loopback; the client's clock is off by \
                     {sim_offset_ns} ns and drifts {sim_drift_ppm} ppm.\n"
                );
            }
            print_report(&report, json)
        }
    }
}

fn print_report(report: &ProbeReport, json: bool) -> anyhow::Result<()> {
    if json {
        ncs_shell::outln!(
            "{}",
            serde_json::to_string(report).context("serialising the report")?
        );
    } else {
        ncs_shell::out!("{}", report.human());
    }
    Ok(())
}
