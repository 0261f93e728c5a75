//! A node's live telemetry thread, for the controller and the actuator alike: it turns the
//! tick thread's samples into windows and sends them, never holding up a tick.
//!
//! The tick thread offers each tick's sample with a `try_send` into a bounded queue (a copy of
//! fixed-size arrays, no allocation, no lock shared with anything else); when the queue is full
//! the sample is dropped and counted. The telemetry thread feeds the samples to the node's
//! sans-IO window ([`Windowing`]: the controller's `TelemetryWindow`, the actuator's
//! `ActuatorTelemetryWindow`), encodes each complete window with a codec of its own (this
//! node's id and the run's key, destination the supervisor's node id: the web service; a
//! window too large for a datagram loses its earliest points, [`Codec::encode_window`]), and
//! sends it on a non-blocking socket of its own: a send that would block drops the window,
//! counted. Both counts travel in every message (`dropped`) and end in the stats.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use ncs_protocol::time::RefTime;
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{BUFFER_LEN, Codec, CodecConfig, Message, node_id};
use ncs_runtime::clock::now_local;
use ncs_runtime::ticker::MappingHandle;
use serde::Serialize;

use crate::logging::worth_logging;

/// Telemetry windows per second unless configured.
pub const DEFAULT_RATE_HZ: f64 = 50.0;

/// Ticks the queue between the tick thread and the telemetry thread holds.
const QUEUE: usize = 256;

/// Where and how often a node sends telemetry.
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
    #[error("{0}")]
    Rate(String),
    /// The socket or the thread could not be set up.
    #[error("telemetry to {to}: {source}")]
    Io {
        /// The destination.
        to: SocketAddr,
        /// The failure.
        source: std::io::Error,
    },
}

/// A node's sans-IO telemetry window, fed one sample per tick.
pub trait Windowing: Send + 'static {
    /// One tick's sample.
    type Sample: Send + 'static;
    /// The kind the windows travel as.
    const KIND: MessageKind;
    /// Takes one tick; the window's message when it is complete. `dropped` is the telemetry
    /// dropped so far.
    fn push(&mut self, sample: Self::Sample, dropped: u64) -> Option<Message>;
}

/// The tick thread's end of the telemetry.
#[derive(Debug)]
pub struct TelemetrySender<S> {
    queue: SyncSender<S>,
    ticks_dropped: Arc<AtomicU64>,
    thread: JoinHandle<TelemetryCounters>,
}

impl<S: Send + 'static> TelemetrySender<S> {
    /// Starts the telemetry thread `name` feeding `window`. `codec` is the node's (id, run,
    /// key); the telemetry gets a codec of its own from it.
    pub fn start<W: Windowing<Sample = S>>(
        name: &str,
        target: TelemetryTarget,
        codec: CodecConfig,
        window: W,
        mapping: MappingHandle,
    ) -> Result<TelemetrySender<S>, TelemetryError> {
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
        let codec = Codec::new(codec.sending(W::KIND, node_id::SUPERVISOR));
        let (queue, rx) = sync_channel(QUEUE);
        let ticks_dropped = Arc::new(AtomicU64::new(0));
        let dropped = Arc::clone(&ticks_dropped);
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                let link = Link {
                    codec,
                    socket,
                    to: target.to,
                    mapping,
                };
                send_loop(rx, window, link, dropped.as_ref())
            })
            .map_err(io)?;
        Ok(TelemetrySender {
            queue,
            ticks_dropped,
            thread,
        })
    }

    /// Offers one tick; never blocks (a full queue drops it, counted).
    pub fn offer(&self, sample: S) {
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

struct Link {
    codec: Codec,
    socket: UdpSocket,
    to: SocketAddr,
    mapping: MappingHandle,
}

fn send_loop<W: Windowing>(
    rx: Receiver<W::Sample>,
    mut window: W,
    mut link: Link,
    ticks_dropped: &AtomicU64,
) -> TelemetryCounters {
    let mut counters = TelemetryCounters::default();
    let mut buf = [0u8; BUFFER_LEN];
    while let Ok(sample) = rx.recv() {
        let dropped = ticks_dropped.load(Ordering::Relaxed) + counters.windows_dropped;
        let Some(mut message) = window.push(sample, dropped) else {
            continue;
        };
        let now: RefTime = link.mapping.get().to_ref(now_local());
        let len = match link.codec.encode_window(&mut message, now, &mut buf) {
            Ok(len) => len,
            Err(error) => {
                counters.encode_errors += 1;
                if worth_logging(counters.encode_errors) {
                    tracing::warn!(%error, kind = %W::KIND, "Telemetry not encoded");
                }
                continue;
            }
        };
        match link.socket.send_to(&buf[..len], link.to) {
            Ok(_) => counters.sent += 1,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => counters.windows_dropped += 1,
            Err(error) => {
                counters.send_errors += 1;
                if worth_logging(counters.send_errors) {
                    let to = link.to;
                    tracing::warn!(%error, %to, count = counters.send_errors, "Telemetry send failed");
                }
            }
        }
    }
    counters
}
