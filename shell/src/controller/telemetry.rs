//! The controller's live telemetry: a thread of its own that turns the tick thread's
//! [`TickSample`]s into [`Telemetry`] windows and sends them, never holding up a tick.
//!
//! The tick thread offers each tick's sample with a `try_send` into a bounded queue (a copy of
//! a few hundred bytes, no allocation, no lock shared with anything else); when the queue is
//! full the sample is dropped and counted. The telemetry thread feeds the samples to a
//! [`TelemetryWindow`], encodes each complete window with a codec of its own (this node's id
//! and the run's key, destination the supervisor's node id: the web service), and sends it on
//! a non-blocking socket of its own: a send that would block drops the window, counted. Both
//! counts travel in every message (`dropped`) and end in the stats.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use controller_node::telemetry::{RateError, TelemetryWindow, TickSample};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{BUFFER_LEN, Codec, CodecConfig, EncodeError, Message, node_id};
use ncs_runtime::clock::now_local;
use ncs_runtime::ticker::MappingHandle;
use serde::Serialize;

use crate::logging::worth_logging;

/// Telemetry windows per second unless configured.
pub const DEFAULT_RATE_HZ: f64 = 50.0;

/// Ticks the queue between the tick thread and the telemetry thread holds.
const QUEUE: usize = 256;

/// Where and how often the controller sends telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TelemetryTarget {
    /// The web service's telemetry receiver.
    pub to: SocketAddr,
    /// Windows per second (at most the tick rate).
    pub rate_hz: f64,
}

/// What the telemetry did, in the stats.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct TelemetryCounters {
    /// Windows sent.
    pub sent: u64,
    /// Ticks dropped because the queue to the telemetry thread was full.
    pub ticks_dropped: u64,
    /// Windows dropped because the socket would have blocked.
    pub windows_dropped: u64,
    /// Other send failures.
    pub send_errors: u64,
    /// Windows that could not be encoded.
    pub encode_errors: u64,
}

/// Why the telemetry could not start.
#[derive(Debug, thiserror::Error)]
pub enum TelemetryError {
    /// The rate does not fit the period.
    #[error(transparent)]
    Rate(#[from] RateError),
    /// The socket or the thread could not be set up.
    #[error("telemetry to {to}: {source}")]
    Io {
        /// The destination.
        to: SocketAddr,
        /// The failure.
        source: std::io::Error,
    },
}

/// The tick thread's end of the telemetry.
#[derive(Debug)]
pub struct TelemetrySender {
    queue: SyncSender<TickSample>,
    ticks_dropped: Arc<AtomicU64>,
    thread: JoinHandle<TelemetryCounters>,
}

impl TelemetrySender {
    /// Starts the telemetry thread for a run with step 0 at `epoch` and period `period`.
    /// `codec` is the node's (id, run, key); the telemetry gets a codec of its own from it.
    pub fn start(
        target: TelemetryTarget,
        codec: CodecConfig,
        epoch: RefTime,
        period: TimeDelta,
        mapping: MappingHandle,
    ) -> Result<TelemetrySender, TelemetryError> {
        let window = TelemetryWindow::new(epoch, period, target.rate_hz)?;
        let io = |source| TelemetryError::Io {
            to: target.to,
            source,
        };
        let bind: SocketAddr = if target.to.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        };
        let socket = UdpSocket::bind(bind).map_err(io)?;
        socket.set_nonblocking(true).map_err(io)?;
        let codec = Codec::new(codec.sending(MessageKind::Telemetry, node_id::SUPERVISOR));
        let (queue, rx) = sync_channel(QUEUE);
        let ticks_dropped = Arc::new(AtomicU64::new(0));
        let dropped = Arc::clone(&ticks_dropped);
        let thread = std::thread::Builder::new()
            .name("controller-telemetry".into())
            .spawn(move || {
                send_loop(
                    rx,
                    window,
                    codec,
                    socket,
                    target.to,
                    mapping,
                    dropped.as_ref(),
                )
            })
            .map_err(io)?;
        Ok(TelemetrySender {
            queue,
            ticks_dropped,
            thread,
        })
    }

    /// Offers one tick; never blocks (a full queue drops it, counted).
    pub fn offer(&self, sample: TickSample) {
        match self.queue.try_send(sample) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.ticks_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Ends the telemetry thread (after it sent what was queued) and returns its counts.
    pub fn finish(self) -> TelemetryCounters {
        let TelemetrySender {
            queue,
            ticks_dropped,
            thread,
        } = self;
        drop(queue);
        let mut counters = thread.join().unwrap_or_default();
        counters.ticks_dropped = ticks_dropped.load(Ordering::Relaxed);
        counters
    }
}

fn send_loop(
    rx: Receiver<TickSample>,
    mut window: TelemetryWindow,
    mut codec: Codec,
    socket: UdpSocket,
    to: SocketAddr,
    mapping: MappingHandle,
    ticks_dropped: &AtomicU64,
) -> TelemetryCounters {
    let mut counters = TelemetryCounters::default();
    let mut buf = [0u8; BUFFER_LEN];
    while let Ok(sample) = rx.recv() {
        let dropped = ticks_dropped.load(Ordering::Relaxed) + counters.windows_dropped;
        let Some(mut telemetry) = window.push(sample, dropped) else {
            continue;
        };
        let now = mapping.get().to_ref(now_local());
        // A window of many outputs may not fit one datagram: its earliest points go first,
        // the last tick stays.
        let len = loop {
            let message = Message::Telemetry(telemetry);
            match codec.encode(&message, now, &mut buf) {
                Ok(packet) => break Some(packet.len()),
                Err(EncodeError::Oversize { .. }) => {
                    let Message::Telemetry(t) = message else {
                        break None;
                    };
                    telemetry = t;
                    if telemetry.points.len() <= 1 {
                        break None;
                    }
                    telemetry.points.remove(0);
                }
                Err(error) => {
                    if worth_logging(counters.encode_errors + 1) {
                        tracing::warn!(%error, "Telemetry not encoded");
                    }
                    break None;
                }
            }
        };
        let Some(len) = len else {
            counters.encode_errors += 1;
            continue;
        };
        match socket.send_to(&buf[..len], to) {
            Ok(_) => counters.sent += 1,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => counters.windows_dropped += 1,
            Err(error) => {
                counters.send_errors += 1;
                if worth_logging(counters.send_errors) {
                    tracing::warn!(%error, %to, count = counters.send_errors, "Telemetry send failed");
                }
            }
        }
    }
    counters
}
