//! The supervisor node daemon (`supervisor-node`): the remote supervision of thesis Fig. 7.3,
//! [`RemoteSupervisor`], on its own socket.
//!
//! One thread receives: each datagram is stamped on arrival (kernel timestamp mapped to
//! reference time) and decoded by the node's codec (node id `SUPERVISION`, the run's key; it
//! takes the servo's state and the acknowledgements from the controller only, run control from
//! the run supervisor only). A `ServoState` goes to the core, an acknowledgement too, and the
//! commands the core then has are sent to the controller at once. Nothing is timed here: the
//! core keeps its time in servo ticks, so the node needs no ticker. Bad packets are counted
//! by the codec and dropped.
//!
//! It ends on run control `Stop`, on SIGINT/SIGTERM, or a bounded time after the first servo
//! state (the run's duration and a margin), and writes `supervisor-stats.json`
//! ([`SupervisorStats`]) into the run directory: the core's counters, the codec's drops, the
//! socket's counts.

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ncs_protocol::time::TimeDelta;
use ncs_protocol::{BUFFER_LEN, Codec, CodecConfig, DropCounters, Message, RunControl};
use ncs_runtime::socket::UdpEndpoint;
use ncs_supervisor::remote::{RemoteConfig, RemoteCounters, RemoteError, RemoteSupervisor};
use serde::Serialize;

use crate::exit::{EXIT_CONFIG, ExitStatus};
use crate::io_error::{IoError, create_error};
use crate::logging::worth_logging;
use crate::receive::{Flow, NodeSocket, SocketSetupError, receive_until, spawn};
use crate::run::RunEnd;
use crate::signal;
use crate::stats::write_stats;
use crate::time_base::TimeBase;

/// Name of the stats file in the output directory.
pub const STATS_FILE: &str = "supervisor-stats.json";

/// How often the receive loop looks at its stop flag while the socket is quiet.
const POLL: Duration = Duration::from_millis(20);

/// Everything the supervisor node needs, as plain values (the binary builds it from the
/// experiment file).
#[derive(Debug, Clone)]
pub struct SupervisorDaemonConfig {
    /// The core's settings.
    pub remote: RemoteConfig,
    /// The node's codec: id `SUPERVISION`, the run, the key, its routes.
    pub codec: CodecConfig,
    /// Address to listen on.
    pub listen: SocketAddr,
    /// The controller's address, for the commands.
    pub controller: SocketAddr,
    /// Directory for the stats file (created if missing).
    pub out_dir: PathBuf,
    /// End this long after the first servo state (`None`: only on `Stop` or a signal).
    pub limit: Option<TimeDelta>,
}

/// Why the daemon could not run. Problems during the run (a bad packet, a send error) are
/// counted, not errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SupervisorDaemonError {
    /// The core's settings are unusable.
    #[error("invalid supervisor configuration")]
    Config(#[from] RemoteError),
    /// The socket could not be set up.
    #[error("could not open the supervisor socket")]
    Socket(#[from] SocketSetupError),
    /// A file or thread could not be set up or written.
    #[error(transparent)]
    Io(#[from] IoError),
}

impl ExitStatus for SupervisorDaemonError {
    fn exit_code(&self) -> u8 {
        match self {
            SupervisorDaemonError::Config(_) => EXIT_CONFIG,
            SupervisorDaemonError::Socket(e) => e.exit_code(),
            SupervisorDaemonError::Io(e) => e.exit_code(),
        }
    }
}

/// What the socket saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SocketCounters {
    /// Datagrams received.
    pub datagrams: u64,
    /// Datagrams longer than the receive buffer (dropped).
    pub truncated: u64,
    /// Socket errors other than timeouts.
    pub socket_errors: u64,
    /// Valid packets of a kind the node does not act on (run control other than `Stop`).
    pub ignored: u64,
    /// Commands sent to the controller, resends included.
    pub commands_sent: u64,
    /// Commands that could not be encoded or sent.
    pub send_errors: u64,
}

/// The final JSON stats (`supervisor-stats.json`).
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SupervisorStats {
    /// Node id (`SUPERVISION`).
    pub node_id: u16,
    /// Run id.
    pub run_id: u32,
    /// Where the commands went.
    pub controller: String,
    /// How the run ended.
    pub ended_by: RunEnd,
    /// The core's counters.
    pub core: RemoteCounters,
    /// Packets the codec refused, by cause.
    pub decode: DropCounters,
    /// The socket's counts.
    pub socket: SocketCounters,
}

/// A bound supervisor node, ready to run.
#[derive(Debug)]
pub struct SupervisorDaemon {
    config: SupervisorDaemonConfig,
    socket: NodeSocket,
    sender: UdpSocket,
    core: RemoteSupervisor,
    time_base: TimeBase,
}

impl SupervisorDaemon {
    /// Builds the core and binds the socket.
    pub fn bind(
        config: SupervisorDaemonConfig,
        time_base: impl Into<TimeBase>,
    ) -> Result<Self, SupervisorDaemonError> {
        let core = RemoteSupervisor::new(config.remote)?;
        let socket = NodeSocket::bind(config.listen, POLL)?;
        let sender = socket.sender()?;
        Ok(SupervisorDaemon {
            config,
            socket,
            sender,
            core,
            time_base: time_base.into(),
        })
    }

    /// The address the socket is bound to (with the port the kernel chose for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.socket.local_addr
    }

    /// Runs until `Stop`, a signal or the limit, on the calling thread, and writes the stats.
    pub fn run(mut self) -> Result<SupervisorStats, SupervisorDaemonError> {
        let span = tracing::error_span!("supervisor-node", listen = %self.socket.local_addr);
        let _entered = span.enter();
        let out_dir = self.config.out_dir.clone();
        std::fs::create_dir_all(&out_dir)
            .map_err(create_error(format!("creating {}", out_dir.display())))?;
        let mut codec = Codec::new(self.config.codec.clone());
        let stop = Arc::new(AtomicBool::new(false));
        let first_state: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
        let watchdog = {
            let (stop, first_state) = (Arc::clone(&stop), Arc::clone(&first_state));
            let limit = self
                .config
                .limit
                .map(|d| Duration::from_nanos(u64::try_from(d.as_nanos()).unwrap_or(0)));
            spawn("supervisor-watch", move || {
                watch(&stop, &first_state, limit)
            })?
        };
        let mut socket = SocketCounters::default();
        let mut ended_by = None;
        let mut out = [0u8; BUFFER_LEN];
        let endpoint: &UdpEndpoint = &self.socket.endpoint;
        let handle = self.time_base.handle().clone();
        let core = &mut self.core;
        let controller = self.config.controller;
        let sender = &self.sender;
        receive_until(
            endpoint,
            &handle,
            &stop,
            POLL,
            &mut socket.socket_errors,
            |datagram| {
                socket.datagrams += 1;
                if datagram.truncated {
                    socket.truncated += 1;
                    return Flow::Continue;
                }
                let now = datagram.at_ref;
                match codec.decode(datagram.bytes, now) {
                    Ok(received) => match received.message {
                        Message::ServoState(state) => {
                            let mut first = first_state.lock().unwrap_or_else(|e| e.into_inner());
                            first.get_or_insert_with(Instant::now);
                            drop(first);
                            core.handle_state(&state);
                        }
                        Message::CommandAck(ack) => core.handle_ack(&ack),
                        Message::RunControl(RunControl::Stop) => {
                            ended_by = Some(RunEnd::Stop);
                            return Flow::Stop;
                        }
                        _ => socket.ignored += 1,
                    },
                    Err(error) => {
                        tracing::debug!(%error, from = %datagram.from, "Dropped packet");
                    }
                }
                while let Some(command) = core.poll_command() {
                    let id = command.id;
                    let sent = codec
                        .encode(&Message::Command(command), now, &mut out)
                        .map_err(|e| e.to_string())
                        .and_then(|bytes| {
                            sender.send_to(bytes, controller).map_err(|e| e.to_string())
                        });
                    match sent {
                        Ok(_) => socket.commands_sent += 1,
                        Err(error) => {
                            socket.send_errors += 1;
                            if worth_logging(socket.send_errors) {
                                tracing::warn!(id, %error, to = %controller, "Command not sent");
                            }
                        }
                    }
                }
                Flow::Continue
            },
        );
        stop.store(true, Ordering::Relaxed);
        let watched = watchdog.join().unwrap_or(None);
        let ended_by = ended_by.or(watched).unwrap_or(RunEnd::Signal);
        self.core.handle_end();
        let stats = SupervisorStats {
            node_id: self.config.codec.node,
            run_id: self.config.codec.run_id,
            controller: controller.to_string(),
            ended_by,
            core: self.core.counters(),
            decode: *codec.counters(),
            socket,
        };
        let clock_sync = self.time_base.finish();
        write_stats(&out_dir.join(STATS_FILE), &stats, clock_sync.as_ref())?;
        tracing::info!(
            ?ended_by,
            ticks = stats.core.reports,
            decisions = stats.core.decisions,
            acked = stats.core.acked,
            "Supervisor run ended"
        );
        Ok(stats)
    }
}

/// Raises `stop` on SIGINT/SIGTERM or once `limit` has passed since the first servo state;
/// returns why, or `None` when the loop stopped first.
fn watch(
    stop: &AtomicBool,
    first_state: &Mutex<Option<Instant>>,
    limit: Option<Duration>,
) -> Option<RunEnd> {
    while !stop.load(Ordering::Relaxed) {
        if signal::shutdown_requested() {
            stop.store(true, Ordering::Relaxed);
            return Some(RunEnd::Signal);
        }
        let first = *first_state.lock().unwrap_or_else(|e| e.into_inner());
        if let (Some(first), Some(limit)) = (first, limit)
            && first.elapsed() >= limit
        {
            stop.store(true, Ordering::Relaxed);
            return Some(RunEnd::Duration);
        }
        std::thread::sleep(POLL);
    }
    None
}
