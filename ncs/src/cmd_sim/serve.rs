//! `ncs sim FILE --serve ADDR`: the run paced at real time (or `--speed X` times faster), with
//! the web service's pages for it.
//!
//! `ncs` starts the `ncs-web` binary (`serve --virtual-time --until-stdin-closes`, the run
//! directory's `experiment.toml` for the run id, key, law and plant name, telemetry on a free
//! loopback port) and sends it the controller's and the actuator's telemetry windows as their
//! daemons do: each window of the testbed's controller ([`Simulation::poll_telemetry`]) and
//! actuator ([`Simulation::poll_actuator_telemetry`]), the daemons' own windowing cores, as an
//! authenticated `Telemetry` or `ActuatorTelemetry` packet from that node's id to the
//! supervisor's, over loopback UDP into the service's real receiver. So the page, `/ws`
//! and the receiver are the very ones of a run of the daemons, and the `ncs` package, which
//! also holds the daemons, takes on none of the web service's dependencies (SQLite, password
//! hashing, the WebSocket stack).
//!
//! The pacing is the shell's: every few milliseconds the run is advanced to `epoch + speed *
//! (wall time since the epoch was reached)` ([`Simulation::run_until`]); the simulation itself
//! reads no clock, so its run directory is the one `ncs sim` writes without `--serve`. The
//! packets are stamped with this host's `CLOCK_MONOTONIC`, the clock the receiver checks their
//! freshness against; the windows' points keep the run's own reference time.
//!
//! The service ends when `ncs` closes its standard input: after Ctrl-C (SIGINT or SIGTERM),
//! or when `ncs` ends however it ends. Ctrl-C during the run ends the pacing: the rest of the
//! run is simulated at full speed so that the run directory is complete.

use std::io::{BufRead as _, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ncs_experiment::{Experiment, Role};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{BUFFER_LEN, Codec, Key, Message, node_id};
use ncs_shell::exit_code::{EXIT_CONFIG, EXIT_OSERR, EXIT_UNAVAILABLE};
use ncs_testbed::engine::{self, RunSummary, Simulation};

/// The environment variable naming the `ncs-web` binary.
pub const NCS_WEB_ENV: &str = "NCS_WEB";
/// How long the service may take to announce its addresses.
const START_TIMEOUT: Duration = Duration::from_secs(30);
/// How long the service may take to end once its standard input is closed.
const STOP_TIMEOUT: Duration = Duration::from_secs(10);
/// Wall time between two slices of the run.
const SLICE: Duration = Duration::from_millis(5);

/// What `--serve` asks for.
#[derive(Debug, Clone)]
pub(super) struct ServeRequest {
    /// Where the pages are served.
    pub listen: SocketAddr,
    /// Virtual seconds per wall-clock second.
    pub speed: f64,
    /// The web service's user database.
    pub db: PathBuf,
}

/// A failure of `--serve`: the exit code and what to print.
#[derive(Debug)]
pub(super) struct ServeError {
    pub code: u8,
    pub message: String,
}

impl ServeError {
    fn new(code: u8, message: impl Into<String>) -> ServeError {
        ServeError {
            code,
            message: message.into(),
        }
    }
}

/// The `ncs-web` binary: `NCS_WEB`, else the one next to this executable, else `ncs-web` on
/// the `PATH`.
fn web_binary() -> PathBuf {
    if let Some(path) = std::env::var_os(NCS_WEB_ENV) {
        return PathBuf::from(path);
    }
    std::env::current_exe()
        .ok()
        .and_then(|exe| Some(exe.parent()?.join("ncs-web")))
        .filter(|path| path.is_file())
        .unwrap_or_else(|| PathBuf::from("ncs-web"))
}

/// Refuses a database that does not exist or holds no user (nobody could log in).
fn check_users(binary: &Path, db: &Path) -> Result<(), ServeError> {
    let add = format!(
        "ncs-web user add NAME --level 2 --password-file FILE --db {}",
        db.display()
    );
    if !db.is_file() {
        return Err(ServeError::new(
            EXIT_CONFIG,
            format!(
                "--db {}: no such user database (make one with: {add})",
                db.display()
            ),
        ));
    }
    let output = Command::new(binary)
        .args(["user", "list", "--db"])
        .arg(db)
        .stdin(Stdio::null())
        .stderr(Stdio::inherit())
        .output()
        .map_err(|e| {
            ServeError::new(
                EXIT_UNAVAILABLE,
                format!(
                    "cannot run the web service {} ({e}): install it (scripts/install.sh) or \
                     name it with {NCS_WEB_ENV}",
                    binary.display()
                ),
            )
        })?;
    if !output.status.success() {
        return Err(ServeError::new(
            EXIT_CONFIG,
            format!(
                "--db {}: {} user list failed",
                db.display(),
                binary.display()
            ),
        ));
    }
    if output.stdout.iter().all(u8::is_ascii_whitespace) {
        return Err(ServeError::new(
            EXIT_CONFIG,
            format!(
                "--db {}: no user, so nobody could log in (add one with: {add})",
                db.display()
            ),
        ));
    }
    Ok(())
}

/// The running `ncs-web serve`.
#[derive(Debug)]
pub(super) struct WebService {
    child: Child,
    stdin: Option<ChildStdin>,
    /// The page's URL, as the service printed it.
    pub url: String,
    /// The service's telemetry receiver.
    pub telemetry: SocketAddr,
}

impl WebService {
    /// Starts the service for the run whose resolved experiment is `experiment` and waits
    /// for it to announce its addresses.
    fn start(
        binary: &Path,
        request: &ServeRequest,
        experiment: &Path,
    ) -> Result<WebService, ServeError> {
        let mut command = Command::new(binary);
        if std::env::var_os("RUST_LOG").is_none() {
            // Its warnings and errors, as ncs's own; not its start-up notes.
            command.env("RUST_LOG", "warn");
        }
        let mut child = command
            .arg("serve")
            .arg("--db")
            .arg(&request.db)
            .arg("--listen")
            .arg(request.listen.to_string())
            .arg("--experiment")
            .arg(experiment)
            .args([
                "--telemetry",
                "127.0.0.1:0",
                "--virtual-time",
                "--until-stdin-closes",
            ])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| {
                ServeError::new(
                    EXIT_UNAVAILABLE,
                    format!("cannot start the web service {} ({e})", binary.display()),
                )
            })?;
        let stdin = child.stdin.take();
        let Some(stdout) = child.stdout.take() else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(ServeError::new(
                EXIT_UNAVAILABLE,
                "no pipe from the web service",
            ));
        };
        // Its announcements come over the channel; anything it prints later goes through.
        let (lines, announced) = mpsc::channel();
        std::thread::spawn(move || {
            let mut url_seen = false;
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if url_seen {
                    ncs_shell::outln!("ncs-web: {line}");
                } else {
                    url_seen = line.starts_with("http://");
                    if lines.send(line).is_err() {
                        break;
                    }
                }
            }
        });
        let mut service = WebService {
            child,
            stdin,
            url: String::new(),
            telemetry: SocketAddr::from(([127, 0, 0, 1], 0)),
        };
        let deadline = Instant::now() + START_TIMEOUT;
        let mut telemetry = None;
        while service.url.is_empty() {
            let left = deadline.saturating_duration_since(Instant::now());
            match announced.recv_timeout(left) {
                Ok(line) => {
                    if let Some(addr) = line.strip_prefix("telemetry ") {
                        telemetry = addr.trim().parse::<SocketAddr>().ok();
                    } else if line.starts_with("http://") {
                        service.url = line;
                    }
                }
                Err(_) => {
                    let why = match service.child.try_wait() {
                        Ok(Some(status)) => format!("it exited ({status})"),
                        _ => format!("it announced nothing within {START_TIMEOUT:?}"),
                    };
                    service.stop();
                    return Err(ServeError::new(
                        EXIT_UNAVAILABLE,
                        format!("the web service {} did not start: {why}", binary.display()),
                    ));
                }
            }
        }
        match telemetry {
            Some(addr) => service.telemetry = addr,
            None => {
                service.stop();
                return Err(ServeError::new(
                    EXIT_UNAVAILABLE,
                    "the web service announced no telemetry receiver",
                ));
            }
        }
        Ok(service)
    }

    /// The service's exit status, once it has ended.
    fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Closes its standard input and waits for it to end (killed after [`STOP_TIMEOUT`]).
    pub(super) fn stop(&mut self) {
        drop(self.stdin.take());
        let deadline = Instant::now() + STOP_TIMEOUT;
        while Instant::now() < deadline {
            if self.exited().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        tracing::warn!("The web service did not end in time: killed");
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for WebService {
    fn drop(&mut self) {
        if self.exited().is_none() {
            self.stop();
        }
    }
}

/// The nodes' telemetry to the service: a codec per sender (the controller's and the
/// actuator's node ids, the run's key, destination the supervisor's id) and a socket of its
/// own.
struct TelemetryLink {
    socket: UdpSocket,
    controller: Codec,
    actuator: Codec,
    to: SocketAddr,
    buf: Vec<u8>,
    sent: u64,
    failed: u64,
}

impl TelemetryLink {
    fn new(exp: &Experiment, key: Option<&Key>, to: SocketAddr) -> std::io::Result<Self> {
        let codec = |role, kind| {
            Codec::new(
                exp.codec_config(role, key)
                    .sending(kind, node_id::SUPERVISOR),
            )
        };
        Ok(TelemetryLink {
            socket: UdpSocket::bind(("127.0.0.1", 0))?,
            controller: codec(Role::Controller, MessageKind::Telemetry),
            actuator: codec(Role::Actuator, MessageKind::ActuatorTelemetry),
            to,
            buf: vec![0; BUFFER_LEN],
            sent: 0,
            failed: 0,
        })
    }

    /// Encodes and sends one window of either node, stamped with this host's
    /// `CLOCK_MONOTONIC`; a window too large for a datagram loses its earliest points (its
    /// last tick stays), as the daemons' ([`Codec::encode_window`]).
    fn send(&mut self, mut message: Message) {
        let now = RefTime::from_nanos(ncs_runtime::clock::now_local().as_nanos());
        let codec = match message.kind() {
            MessageKind::ActuatorTelemetry => &mut self.actuator,
            _ => &mut self.controller,
        };
        let len = match codec.encode_window(&mut message, now, &mut self.buf) {
            Ok(len) => Some(len),
            Err(error) => {
                tracing::warn!(%error, kind = %message.kind(), "Telemetry not encoded");
                None
            }
        };
        let sent = len.is_some_and(|len| self.socket.send_to(&self.buf[..len], self.to).is_ok());
        if sent {
            self.sent += 1;
        } else {
            self.failed += 1;
        }
    }
}

/// A served run: the service, still running, and how the run ended.
#[derive(Debug)]
pub(super) struct Served {
    pub service: WebService,
    shutdown: Arc<AtomicBool>,
    /// Ctrl-C came during the run.
    pub interrupted: bool,
}

impl Served {
    /// Serves until Ctrl-C (or until the service ends by itself), then stops the service.
    pub(super) fn serve_until_interrupted(mut self) -> Result<(), String> {
        if self.interrupted {
            ncs_shell::outln!(
                "  interrupted: the rest of the run was simulated at full speed; the web service at {} \
                 stops",
                self.service.url
            );
        } else {
            ncs_shell::outln!(
                "  the run is over; serving its pages at {} until Ctrl-C",
                self.service.url
            );
            while !self.shutdown.load(Ordering::Relaxed) {
                if let Some(status) = self.service.exited() {
                    if status.success() {
                        return Ok(());
                    }
                    return Err(format!("the web service ended ({status})"));
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        self.service.stop();
        Ok(())
    }
}

/// Runs `exp` into `out` paced at `request.speed` times real time, its telemetry to a web
/// service started for it; returns the run's summary and the service, still serving.
pub(super) fn run(
    exp: &Experiment,
    out: &Path,
    options: &engine::Options,
    request: &ServeRequest,
) -> Result<(RunSummary, Served), ServeError> {
    let binary = web_binary();
    check_users(&binary, &request.db)?;
    let shutdown = ncs_shell::signal::shutdown_flag()
        .map_err(|e| ServeError::new(EXIT_OSERR, format!("cannot handle Ctrl-C: {e}")))?;
    let rate = exp
        .nodes
        .telemetry_rate
        .map_or(ncs_shell::controller::telemetry::DEFAULT_RATE_HZ, f64::from);
    let options = engine::Options {
        telemetry_rate_hz: Some(rate),
        ..options.clone()
    };
    let mut simulation = Simulation::new(exp, out, &options).map_err(|e| {
        ServeError::new(
            super::run_exit_code(&e),
            format!("run into {}: {e}", out.display()),
        )
    })?;
    let resolved = out.join(engine::EXPERIMENT_FILE);
    let mut service = WebService::start(&binary, request, &resolved)?;
    let mut link = TelemetryLink::new(exp, options.key.as_ref(), service.telemetry)
        .map_err(|e| ServeError::new(super::EXIT_RUN, format!("telemetry socket: {e}")))?;
    ncs_shell::outln!(
        "serving run {} at {} ({} s of virtual time at {}x real time)",
        exp.run.name,
        service.url,
        exp.run.duration.as_nanos() as f64 / 1e9,
        request.speed
    );

    let epoch = simulation.epoch();
    let started = Instant::now();
    let mut interrupted = false;
    loop {
        if shutdown.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let virtual_ns = started.elapsed().as_nanos() as f64 * request.speed;
        let until = epoch + TimeDelta::from_nanos(virtual_ns.min(i64::MAX as f64) as i64);
        let more = simulation.run_until(until);
        while let Some(window) = simulation.poll_telemetry() {
            link.send(Message::Telemetry(window));
        }
        while let Some(window) = simulation.poll_actuator_telemetry() {
            link.send(Message::ActuatorTelemetry(window));
        }
        if !more {
            break;
        }
        if let Some(status) = service.exited() {
            tracing::warn!(%status, "The web service ended during the run; the run goes on unpaced");
            break;
        }
        std::thread::sleep(SLICE);
    }
    if link.failed > 0 {
        tracing::warn!(
            sent = link.sent,
            failed = link.failed,
            "Telemetry windows not sent"
        );
    }
    let summary = simulation.finish().map_err(|e| {
        ServeError::new(
            super::run_exit_code(&e),
            format!("run into {}: {e}", out.display()),
        )
    })?;
    Ok((
        summary,
        Served {
            service,
            shutdown,
            interrupted,
        },
    ))
}
