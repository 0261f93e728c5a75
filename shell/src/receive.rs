//! A node's socket and its receive thread, the same for every daemon that listens.
//!
//! Each node binds one UDP socket (kernel receive stamps on, a read timeout so the thread can
//! see its shutdown flag), sends from a clone of it, and runs one receive thread that stamps
//! every datagram on arrival, maps the stamp to reference time through the node's time base
//! and hands the datagram to the node's own handler: the sensor and the actuator decode and
//! queue for their tick thread, the controller feeds its core directly. Socket errors other
//! than timeouts are counted and logged sparingly ([`worth_logging`]); a persistent error does
//! not spin the thread.
//!
//! A datagram longer than any packet is never decoded as if it were one. The receive buffer is
//! one byte longer than the longest packet ([`RECEIVE_BUFFER_LEN`]), so such a datagram
//! arrives either cut by the kernel (`MSG_TRUNC`, [`Datagram::truncated`]) or one byte too
//! long: either way the handler gets more bytes than a packet may have, which the codec
//! refuses and counts as `oversize`. With a buffer of exactly the longest packet, a cut
//! datagram would look like a whole packet and be counted as whatever its cut bytes failed
//! (a bad tag, trailing bytes).

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use ncs_protocol::DropCounters;
use ncs_protocol::time::{LocalTime, RefTime};
use ncs_runtime::socket::{SocketError, UdpConfig, UdpEndpoint, bind_udp};
use ncs_runtime::ticker::MappingHandle;
use serde::Serialize;

use crate::io_error::{IoError, os_error};
use crate::logging::worth_logging;

/// Why a node's socket could not be set up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SocketSetupError {
    /// The socket could not be bound or configured.
    #[error(transparent)]
    Socket(#[from] SocketError),
    /// The bound socket could not be inspected or cloned.
    #[error(transparent)]
    Io(#[from] IoError),
}

impl crate::exit::ExitStatus for SocketSetupError {
    fn exit_code(&self) -> u8 {
        match self {
            SocketSetupError::Socket(e) => e.exit_code(),
            SocketSetupError::Io(e) => e.exit_code(),
        }
    }
}

/// A node's bound socket: the endpoint the receive thread reads, its address, and a clone to
/// send from.
#[derive(Debug)]
pub struct NodeSocket {
    /// For the receive thread (or the serving loop).
    pub endpoint: UdpEndpoint,
    /// The bound address (with the port the kernel chose for port 0).
    pub local_addr: SocketAddr,
}

impl NodeSocket {
    /// Binds `listen` with kernel receive stamps and `read_timeout` (how often a blocked
    /// reader looks at its shutdown flag).
    pub fn bind(listen: SocketAddr, read_timeout: Duration) -> Result<Self, SocketSetupError> {
        let mut udp = UdpConfig::new(listen);
        udp.read_timeout = Some(read_timeout);
        let endpoint = bind_udp(&udp)?;
        let local_addr = endpoint
            .local_addr()
            .map_err(os_error("reading the bound address"))?;
        Ok(NodeSocket {
            endpoint,
            local_addr,
        })
    }

    /// A clone of the socket for the sending thread.
    pub fn sender(&self) -> Result<UdpSocket, IoError> {
        self.endpoint
            .try_clone_std()
            .map_err(os_error("cloning the socket for sending"))
    }
}

/// A listening daemon's network side, set up the one way every daemon does it: the socket bound
/// with kernel receive stamps, a clone of it to send from, and the receive thread reading it.
#[derive(Debug)]
pub struct NodeLink<E, C> {
    /// The bound address (with the port the kernel chose for port 0).
    pub local_addr: SocketAddr,
    /// The clone to send from.
    pub sender: UdpSocket,
    /// The receive thread and its queue.
    pub receiver: ReceiveThread<E, C>,
}

impl<E: Send + 'static, C: Send + 'static> NodeLink<E, C> {
    /// Binds `listen` (see [`NodeSocket::bind`]) and starts thread `thread` running `receive`
    /// on the socket, with a queue of `capacity` for the tick thread and the shutdown flag.
    pub fn open(
        listen: SocketAddr,
        read_timeout: Duration,
        thread: &str,
        capacity: usize,
        receive: impl FnOnce(UdpEndpoint, SyncSender<E>, Arc<AtomicBool>) -> C + Send + 'static,
    ) -> Result<Self, SocketSetupError> {
        let socket = NodeSocket::bind(listen, read_timeout)?;
        let (local_addr, sender) = (socket.local_addr, socket.sender()?);
        let endpoint = socket.endpoint;
        let receiver = ReceiveThread::start(thread, capacity, move |queue, shutdown| {
            receive(endpoint, queue, shutdown)
        })?;
        Ok(NodeLink {
            local_addr,
            sender,
            receiver,
        })
    }
}

/// Starts a named thread (the receive thread, `sensor-rx`, ...).
pub fn spawn<T: Send + 'static>(
    name: &str,
    run: impl FnOnce() -> T + Send + 'static,
) -> Result<JoinHandle<T>, IoError> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(run)
        .map_err(os_error(format!("starting the {name} thread")))
}

/// A node's receive thread and the bounded queue it fills for the tick thread. The thread
/// runs until [`ReceiveThread::stop`] (or the drop) raises its shutdown flag, and returns what
/// it counted.
pub struct ReceiveThread<E, C> {
    queue: Receiver<E>,
    shutdown: Arc<AtomicBool>,
    thread: Option<JoinHandle<C>>,
}

impl<E: Send + 'static, C: Send + 'static> ReceiveThread<E, C> {
    /// Starts thread `name` running `body` with the sending end of a queue of `capacity` and
    /// the shutdown flag it must watch (see [`receive_until`]).
    pub fn start(
        name: &str,
        capacity: usize,
        body: impl FnOnce(SyncSender<E>, Arc<AtomicBool>) -> C + Send + 'static,
    ) -> Result<Self, IoError> {
        let (sender, queue) = sync_channel(capacity);
        let shutdown = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&shutdown);
        let thread = spawn(name, move || body(sender, flag))?;
        Ok(ReceiveThread {
            queue,
            shutdown,
            thread: Some(thread),
        })
    }
}

impl<E, C> ReceiveThread<E, C> {
    /// What the thread handed over, for the tick thread to take.
    pub fn queue(&self) -> &Receiver<E> {
        &self.queue
    }

    /// Waits for the run to start: wakes on every item the receive thread queues (and every
    /// `poll`) and asks `started` whether the node has started (`Some(Some(epoch))`), ended
    /// before starting (`Some(None)`) or still waits (`None`). `None` also when the receive
    /// thread has ended or SIGINT/SIGTERM arrived ([`crate::signal::shutdown_requested`]).
    pub fn wait_for_start(
        &self,
        poll: Duration,
        mut started: impl FnMut() -> Option<Option<RefTime>>,
    ) -> Option<RefTime> {
        loop {
            match self.queue.recv_timeout(poll) {
                Ok(_) | Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return None,
            }
            if crate::signal::shutdown_requested() {
                return None;
            }
            if let Some(outcome) = started() {
                return outcome;
            }
        }
    }

    /// Raises the shutdown flag and waits for the thread (at most one poll interval): its
    /// counters, or `None` when it was already stopped.
    pub fn stop(&mut self) -> Option<C> {
        self.shutdown.store(true, Ordering::Relaxed);
        self.thread.take().and_then(|thread| thread.join().ok())
    }
}

impl<E, C> Drop for ReceiveThread<E, C> {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

impl<E, C> std::fmt::Debug for ReceiveThread<E, C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReceiveThread")
            .field("running", &self.thread.is_some())
            .finish_non_exhaustive()
    }
}

/// What a receive thread that decodes and queues saw (the sensor's and the actuator's),
/// returned when it ends.
#[derive(Debug, Clone, Copy, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct QueueCounters {
    /// Decoding outcomes by cause (accepted, unauthenticated, replayed, malformed, ...).
    pub decode: DropCounters,
    /// Valid packets of a kind the node does not take (dropped).
    pub unexpected_kind: u64,
    /// Packets dropped because the tick thread's queue was full.
    pub queue_full: u64,
    /// Socket errors other than timeouts.
    pub socket_errors: u64,
}

/// One datagram as the receive thread hands it over.
#[derive(Debug, Clone, Copy)]
pub struct Datagram<'a> {
    /// Its bytes (cut to the buffer when `truncated`).
    pub bytes: &'a [u8],
    /// Sender.
    pub from: SocketAddr,
    /// Arrival on this node's clock (kernel stamp, or a user-space read).
    pub at_local: LocalTime,
    /// The same instant in reference time, through the node's time base.
    pub at_ref: RefTime,
    /// The kernel cut the datagram to the receive buffer (`MSG_TRUNC`): it was longer than
    /// [`RECEIVE_BUFFER_LEN`].
    pub truncated: bool,
}

/// Whether the receive thread goes on after a datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep receiving.
    Continue,
    /// Stop: whoever the datagrams were for has gone.
    Stop,
}

/// The receive thread's buffer: one byte longer than the longest packet, so that a longer
/// datagram never fits whole (see the module docs).
pub const RECEIVE_BUFFER_LEN: usize = ncs_protocol::BUFFER_LEN + 1;

/// Receives until `shutdown` is set (or the handler says [`Flow::Stop`]), handing every
/// datagram to `on_datagram`. `poll` is the socket's read timeout, also the pause after a
/// socket error; `socket_errors` counts errors other than timeouts. A datagram longer than a
/// packet is handed over with more bytes than a packet may have (and `truncated` when the
/// kernel cut it), so decoding it fails as oversize.
pub fn receive_until(
    endpoint: &UdpEndpoint,
    time_base: &MappingHandle,
    shutdown: &AtomicBool,
    poll: Duration,
    socket_errors: &mut u64,
    mut on_datagram: impl FnMut(Datagram<'_>) -> Flow,
) {
    let mut buf = [0u8; RECEIVE_BUFFER_LEN];
    while !shutdown.load(Ordering::Relaxed) {
        let received = match endpoint.recv(&mut buf) {
            Ok(received) => received,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                continue;
            }
            Err(error) => {
                *socket_errors += 1;
                if worth_logging(*socket_errors) {
                    tracing::warn!(?error, count = *socket_errors, "Receive failed");
                }
                // Do not spin on a persistent error.
                std::thread::sleep(poll);
                continue;
            }
        };
        let datagram = Datagram {
            bytes: &buf[..received.len],
            from: received.from,
            at_local: received.at,
            at_ref: time_base.get().to_ref(received.at),
            truncated: received.truncated,
        };
        if on_datagram(datagram) == Flow::Stop {
            break;
        }
    }
}

/// Queues `item` for the tick thread without blocking the socket: a full queue drops it (and
/// counts it in `queue_full`); a closed queue stops the receive thread.
pub fn hand_over<T>(queue: &SyncSender<T>, item: T, queue_full: &mut u64) -> Flow {
    match queue.try_send(item) {
        Ok(()) => Flow::Continue,
        Err(TrySendError::Full(_)) => {
            *queue_full += 1;
            Flow::Continue
        }
        Err(TrySendError::Disconnected(_)) => Flow::Stop,
    }
}

/// Sends a run-control acknowledgement a core encoded into `buf` (its
/// `poll_run_control_ack`) to `to`, the address the command came from; logs what could not
/// be encoded or sent. `None` when there was none, else whether it went out.
pub fn send_run_control_ack(
    endpoint: &UdpEndpoint,
    to: SocketAddr,
    buf: &[u8],
    encoded: Option<Result<usize, ncs_protocol::EncodeError>>,
) -> Option<bool> {
    match encoded? {
        Ok(len) => match endpoint.send_to(&buf[..len], to) {
            Ok(_) => Some(true),
            Err(error) => {
                tracing::warn!(%error, %to, "Run-control acknowledgement not sent");
                Some(false)
            }
        },
        Err(error) => {
            tracing::warn!(%error, "Run-control acknowledgement not encoded");
            Some(false)
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use ncs_protocol::time::ClockMapping;

    use super::*;

    #[test]
    fn hands_every_datagram_over_until_the_handler_stops() {
        let socket =
            NodeSocket::bind("127.0.0.1:0".parse().unwrap(), Duration::from_millis(20)).unwrap();
        let peer = UdpSocket::bind("127.0.0.1:0").unwrap();
        for payload in [&b"one"[..], b"two", b"stop"] {
            peer.send_to(payload, socket.local_addr).unwrap();
        }
        let time_base = MappingHandle::new(ClockMapping::IDENTITY).unwrap();
        let shutdown = AtomicBool::new(false);
        let mut socket_errors = 0;
        let mut seen = Vec::new();
        receive_until(
            &socket.endpoint,
            &time_base,
            &shutdown,
            Duration::from_millis(20),
            &mut socket_errors,
            |datagram| {
                assert_eq!(datagram.from, peer.local_addr().unwrap());
                assert_eq!(datagram.at_ref.as_nanos(), datagram.at_local.as_nanos());
                seen.push(datagram.bytes.to_vec());
                if datagram.bytes == b"stop" {
                    Flow::Stop
                } else {
                    Flow::Continue
                }
            },
        );
        assert_eq!(seen, [b"one".to_vec(), b"two".to_vec(), b"stop".to_vec()]);
        assert_eq!(socket_errors, 0);
    }

    #[test]
    fn a_datagram_longer_than_any_packet_never_reaches_the_handler_looking_like_one() {
        let socket =
            NodeSocket::bind("127.0.0.1:0".parse().unwrap(), Duration::from_millis(20)).unwrap();
        let peer = UdpSocket::bind("127.0.0.1:0").unwrap();
        let longest = ncs_protocol::BUFFER_LEN;
        for len in [longest, longest + 1, 4000, 0] {
            peer.send_to(&vec![0xa5; len], socket.local_addr).unwrap();
        }
        let time_base = MappingHandle::new(ClockMapping::IDENTITY).unwrap();
        let shutdown = AtomicBool::new(false);
        let mut socket_errors = 0;
        let mut seen = Vec::new();
        receive_until(
            &socket.endpoint,
            &time_base,
            &shutdown,
            Duration::from_millis(20),
            &mut socket_errors,
            |datagram| {
                seen.push((datagram.bytes.len(), datagram.truncated));
                if datagram.bytes.is_empty() {
                    Flow::Stop
                } else {
                    Flow::Continue
                }
            },
        );
        // The longest packet arrives whole; one byte more arrives whole and too long; a longer
        // one is cut by the kernel, flagged, and still too long for a packet.
        assert_eq!(
            seen,
            [
                (longest, false),
                (longest + 1, false),
                (longest + 1, true),
                (0, false)
            ]
        );
    }

    #[test]
    fn a_raised_shutdown_flag_ends_a_quiet_socket() {
        let socket =
            NodeSocket::bind("127.0.0.1:0".parse().unwrap(), Duration::from_millis(10)).unwrap();
        let time_base = MappingHandle::new(ClockMapping::IDENTITY).unwrap();
        let shutdown = Arc::new(AtomicBool::new(false));
        let raiser = {
            let shutdown = Arc::clone(&shutdown);
            spawn("test-raiser", move || {
                std::thread::sleep(Duration::from_millis(50));
                shutdown.store(true, Ordering::Relaxed);
            })
            .unwrap()
        };
        let mut socket_errors = 0;
        receive_until(
            &socket.endpoint,
            &time_base,
            &shutdown,
            Duration::from_millis(10),
            &mut socket_errors,
            |_| Flow::Continue,
        );
        raiser.join().unwrap();
    }

    #[test]
    fn a_receive_thread_hands_over_and_returns_its_count_when_stopped() {
        let mut thread = ReceiveThread::start("test-rx", 4, |queue, shutdown| {
            let mut sent = 0u64;
            while !shutdown.load(Ordering::Relaxed) {
                if sent < 3 && queue.send(sent).is_ok() {
                    sent += 1;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            sent
        })
        .unwrap();
        let got: Vec<u64> = (0..3)
            .map(|_| thread.queue().recv_timeout(Duration::from_secs(5)).unwrap())
            .collect();
        assert_eq!(got, [0, 1, 2]);
        assert_eq!(thread.stop(), Some(3));
        assert_eq!(
            thread.stop(),
            None,
            "a stopped thread has nothing more to say"
        );
    }

    #[test]
    fn a_full_queue_counts_and_a_closed_one_stops() {
        let (queue, items) = sync_channel(1);
        let mut queue_full = 0;
        assert_eq!(hand_over(&queue, 1, &mut queue_full), Flow::Continue);
        assert_eq!(hand_over(&queue, 2, &mut queue_full), Flow::Continue);
        assert_eq!(queue_full, 1);
        drop(items);
        assert_eq!(hand_over(&queue, 3, &mut queue_full), Flow::Stop);
    }
}
