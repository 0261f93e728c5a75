//! UDP socket set-up and timestamped receive.
//!
//! All of a node's socket options live in [`bind_udp`] (after quinn's
//! `bind_socket`): bind address, buffer sizes, DSCP, blocking mode and kernel receive
//! timestamps. [`UdpEndpoint::recv`] returns each datagram with the time it arrived on this
//! node's monotonic clock.
//!
//! ## Receive timestamps
//!
//! With `SO_TIMESTAMPNS` the kernel stamps each datagram when the network stack takes it in,
//! before it waits in the socket buffer for a (possibly descheduled) reader, and hands the stamp
//! over as an `SCM_TIMESTAMPNS` control message of `recvmsg`. That removes the scheduling delay
//! from clock synchronisation and delay measurements. Two caveats:
//!
//! - The kernel stamps on `CLOCK_REALTIME`, ncs on `CLOCK_MONOTONIC`. The stamp is converted
//!   with `realtime - monotonic` sampled right after `recvmsg` returns. If the realtime clock is
//!   being slewed (NTP, at most 500 ppm) the conversion is off by the slew rate times the time
//!   the datagram waited in the buffer: under 0.5 µs for a 1 ms wait, usually far less. If the
//!   realtime clock is *stepped* between arrival and read, the stamp is off by the whole step:
//!   a forward step makes it look early (an outlier that round-trip gating rejects); a backward
//!   step would make it later than the read itself, which is impossible, so such a stamp is
//!   replaced by the user-space one and reported as [`RxTimestampSource::User`].
//! - Linux switches stamping on lazily: when the first timestamping socket of the host opens
//!   (and again after the last one closed), the first datagrams may be stamped when they are
//!   read rather than when they arrived: no worse than a user-space stamp, and gone after a few
//!   milliseconds. A daemon that cares should open its socket before it starts measuring.
//! - If `setsockopt(SO_TIMESTAMPNS)` fails, or a datagram arrives without the control message,
//!   the fallback is a user-space [`now_local`] read right after `recvmsg` returns. Each
//!   [`Received`] says which it carries.
//!
//! ## Kernel receive-queue drops
//!
//! A datagram that arrives while the socket's receive buffer is full is dropped by the kernel
//! before any reader sees it, so a daemon's own counters cannot show it. With
//! [`UdpConfig::count_kernel_drops`] the socket sets `SO_RXQ_OVFL`, and the kernel attaches
//! its running count of such drops (`sk_drops`, 32 bits, wrapping) to each datagram as an
//! `SCM` control message of `recvmsg` ([`Received::kernel_drops`]). The count is only as fresh
//! as the last datagram read: drops after it show with the next one.
//!
//! ## With tokio
//!
//! Set `nonblocking: true`, then hand the socket over and receive through [`recv_timestamped`]:
//!
//! ```no_run
//! # async fn demo() -> std::io::Result<()> {
//! # let config = ncs_runtime::socket::UdpConfig::new("127.0.0.1:0".parse().unwrap());
//! let endpoint = ncs_runtime::socket::bind_udp(&config)?;
//! let source = endpoint.rx_timestamps();
//! let std_socket = endpoint.into_std();
//! // let socket = tokio::net::UdpSocket::from_std(std_socket)?;
//! // let mut buf = [0u8; 1500];
//! // let received = socket
//! //     .async_io(tokio::io::Interest::READABLE, || {
//! //         ncs_runtime::socket::recv_timestamped(&socket, &mut buf, source)
//! //     })
//! //     .await?;
//! # let _ = (std_socket, source);
//! # Ok(())
//! # }
//! ```

use std::fmt;
use std::io;
use std::mem::size_of;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::{AsFd, AsRawFd, BorrowedFd, RawFd};
use std::time::Duration;

use ncs_protocol::time::LocalTime;
use serde::{Deserialize, Serialize};
use socket2::{Domain, Protocol, SockAddr, SockAddrStorage, Socket, Type};

use crate::clock::{now_local, realtime_minus_monotonic, realtime_to_local, timespec_to_ns};

/// Where a receive timestamp came from.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RxTimestampSource {
    /// The kernel's `SO_TIMESTAMPNS` stamp, converted to `CLOCK_MONOTONIC`.
    Kernel,
    /// `CLOCK_MONOTONIC` read in user space right after `recvmsg` returned.
    User,
}

impl RxTimestampSource {
    /// `"kernel"` or `"user"`, as in JSON outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            RxTimestampSource::Kernel => "kernel",
            RxTimestampSource::User => "user",
        }
    }
}

impl fmt::Display for RxTimestampSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How to set up a UDP socket. `UdpConfig::new(addr)` gives the defaults.
#[derive(Clone, PartialEq, Eq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct UdpConfig {
    /// Address to bind (port 0: any free port).
    pub bind: SocketAddr,
    /// `SO_RCVBUF` in bytes (`None`: system default). Linux doubles it and caps it at
    /// `net.core.rmem_max`; read the result back with [`UdpEndpoint::recv_buffer_size`].
    #[serde(default)]
    pub recv_buffer_bytes: Option<usize>,
    /// `SO_SNDBUF` in bytes (`None`: system default; capped at `net.core.wmem_max`).
    #[serde(default)]
    pub send_buffer_bytes: Option<usize>,
    /// DSCP code point, 0..=63 (e.g. 46 for Expedited Forwarding), written into the upper six
    /// bits of `IP_TOS` (IPv4) or `IPV6_TCLASS` (IPv6).
    #[serde(default)]
    pub dscp: Option<u8>,
    /// Non-blocking mode: `recv` returns `WouldBlock` instead of waiting (required for tokio).
    #[serde(default)]
    pub nonblocking: bool,
    /// Blocking mode only: `recv` waits at most this long, then fails with `WouldBlock` or
    /// `TimedOut` (`None`: wait forever).
    #[serde(default, with = "optional_duration_ms")]
    pub read_timeout: Option<Duration>,
    /// Ask for kernel receive timestamps (`SO_TIMESTAMPNS`); falls back to user-space stamps.
    #[serde(default = "default_kernel_rx_timestamps")]
    pub kernel_rx_timestamps: bool,
    /// `SO_REUSEADDR`.
    #[serde(default)]
    pub reuse_address: bool,
    /// Ask for the kernel's receive-queue drop count with each datagram (`SO_RXQ_OVFL`); see
    /// [`Received::kernel_drops`].
    #[serde(default)]
    pub count_kernel_drops: bool,
}

fn default_kernel_rx_timestamps() -> bool {
    true
}

/// `read-timeout` as milliseconds in config files.
mod optional_duration_ms {
    use serde::{Deserialize, Deserializer, Serializer};
    use std::time::Duration;

    pub fn serialize<S: Serializer>(d: &Option<Duration>, s: S) -> Result<S::Ok, S::Error> {
        match d {
            Some(d) => s.serialize_some(&(d.as_secs_f64() * 1e3)),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Duration>, D::Error> {
        let ms: Option<f64> = Option::deserialize(d)?;
        match ms {
            None => Ok(None),
            Some(ms) if ms.is_finite() && ms > 0.0 => Ok(Some(Duration::from_secs_f64(ms / 1e3))),
            Some(ms) => Err(serde::de::Error::invalid_value(
                serde::de::Unexpected::Float(ms),
                &"a positive number of milliseconds",
            )),
        }
    }
}

impl UdpConfig {
    /// Binds `bind`, blocking, no timeout, system buffer sizes, no DSCP, kernel timestamps
    /// requested, no kernel drop count.
    pub fn new(bind: SocketAddr) -> Self {
        UdpConfig {
            bind,
            recv_buffer_bytes: None,
            send_buffer_bytes: None,
            dscp: None,
            nonblocking: false,
            read_timeout: None,
            kernel_rx_timestamps: default_kernel_rx_timestamps(),
            reuse_address: false,
            count_kernel_drops: false,
        }
    }
}

/// Why a socket could not be set up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SocketError {
    /// `socket(2)` failed.
    #[error("could not create a UDP socket")]
    Create(#[source] io::Error),
    /// `bind(2)` failed.
    #[error("could not bind UDP socket to {addr}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// Why.
        #[source]
        source: io::Error,
    },
    /// A socket option was refused.
    #[error("could not set socket option {option}")]
    SetOption {
        /// The option, e.g. `"SO_RCVBUF"`.
        option: &'static str,
        /// Why.
        #[source]
        source: io::Error,
    },
    /// DSCP has six bits.
    #[error("DSCP must be in 0..=63, got {0}")]
    BadDscp(u8),
}

impl From<SocketError> for io::Error {
    fn from(e: SocketError) -> io::Error {
        let kind = match &e {
            SocketError::Create(s) | SocketError::Bind { source: s, .. } => s.kind(),
            SocketError::SetOption { source, .. } => source.kind(),
            SocketError::BadDscp(_) => io::ErrorKind::InvalidInput,
        };
        io::Error::new(kind, e)
    }
}

/// One received datagram.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub struct Received {
    /// Bytes written into the buffer.
    pub len: usize,
    /// Sender.
    pub from: SocketAddr,
    /// Arrival on this node's monotonic clock.
    pub at: LocalTime,
    /// Whether `at` is the kernel's stamp or a user-space read.
    pub source: RxTimestampSource,
    /// The user-space read of the monotonic clock right after `recvmsg` returned (equal to
    /// `at` for `User` stamps). `read_at - at` is the time the datagram waited for its reader.
    pub read_at: LocalTime,
    /// The datagram was longer than the buffer and was cut to `len` bytes.
    pub truncated: bool,
    /// With [`UdpConfig::count_kernel_drops`]: how many datagrams the kernel had dropped at
    /// this socket (receive buffer full) when this one was queued, since the option was set;
    /// a 32-bit count that wraps (take differences with `wrapping_sub`). `None` when the
    /// socket does not count.
    pub kernel_drops: Option<u32>,
}

/// A bound UDP socket that receives with timestamps. See [`bind_udp`].
#[derive(Debug)]
pub struct UdpEndpoint {
    socket: Socket,
    rx: RxTimestampSource,
    counts_kernel_drops: bool,
}

/// Creates and binds a UDP socket as `config` says.
///
/// Every option asked for is applied or the call fails, except kernel receive timestamps,
/// which fall back to user-space stamps with a warning (ask [`UdpEndpoint::rx_timestamps`]).
pub fn bind_udp(config: &UdpConfig) -> Result<UdpEndpoint, SocketError> {
    let option = |option: &'static str| move |source| SocketError::SetOption { option, source };
    let domain = Domain::for_address(config.bind);
    let socket =
        Socket::new(domain, Type::DGRAM, Some(Protocol::UDP)).map_err(SocketError::Create)?;
    socket.set_cloexec(true).map_err(option("FD_CLOEXEC"))?;
    if config.reuse_address {
        socket
            .set_reuse_address(true)
            .map_err(option("SO_REUSEADDR"))?;
    }
    if let Some(bytes) = config.recv_buffer_bytes {
        socket
            .set_recv_buffer_size(bytes)
            .map_err(option("SO_RCVBUF"))?;
    }
    if let Some(bytes) = config.send_buffer_bytes {
        socket
            .set_send_buffer_size(bytes)
            .map_err(option("SO_SNDBUF"))?;
    }
    if let Some(dscp) = config.dscp {
        if dscp > 63 {
            return Err(SocketError::BadDscp(dscp));
        }
        // The low two bits of the byte are ECN, left to the kernel.
        let tos = u32::from(dscp) << 2;
        if config.bind.is_ipv4() {
            socket.set_tos_v4(tos).map_err(option("IP_TOS"))?;
        } else {
            socket.set_tclass_v6(tos).map_err(option("IPV6_TCLASS"))?;
        }
    }
    socket
        .set_nonblocking(config.nonblocking)
        .map_err(option("O_NONBLOCK"))?;
    if !config.nonblocking {
        socket
            .set_read_timeout(config.read_timeout)
            .map_err(option("SO_RCVTIMEO"))?;
    }
    socket
        .bind(&SockAddr::from(config.bind))
        .map_err(|source| SocketError::Bind {
            addr: config.bind,
            source,
        })?;
    let rx = if config.kernel_rx_timestamps {
        match enable_kernel_rx_timestamps(&socket) {
            Ok(()) => RxTimestampSource::Kernel,
            Err(error) => {
                tracing::warn!(
                    ?error,
                    "SO_TIMESTAMPNS refused; receive timestamps are taken in user space"
                );
                RxTimestampSource::User
            }
        }
    } else {
        RxTimestampSource::User
    };
    if config.count_kernel_drops {
        set_socket_flag(&socket, libc::SO_RXQ_OVFL).map_err(option("SO_RXQ_OVFL"))?;
    }
    Ok(UdpEndpoint {
        socket,
        rx,
        counts_kernel_drops: config.count_kernel_drops,
    })
}

/// `setsockopt(SOL_SOCKET, SO_TIMESTAMPNS, 1)`.
fn enable_kernel_rx_timestamps(socket: &impl AsRawFd) -> io::Result<()> {
    set_socket_flag(socket, libc::SO_TIMESTAMPNS)
}

/// `setsockopt(SOL_SOCKET, option, 1)` for a boolean socket option.
fn set_socket_flag(socket: &impl AsRawFd, option: libc::c_int) -> io::Result<()> {
    let on: libc::c_int = 1;
    // SAFETY: the fd is open for the duration of the borrow; `on` is a c_int that outlives the
    // call, and the length passed is its size.
    let rc = unsafe {
        libc::setsockopt(
            socket.as_raw_fd(),
            libc::SOL_SOCKET,
            option,
            (&on as *const libc::c_int).cast(),
            size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

impl UdpEndpoint {
    /// Receives one datagram into `buf`, with its arrival time. Blocks unless non-blocking
    /// (then `WouldBlock` when nothing is queued) or until the read timeout.
    pub fn recv(&self, buf: &mut [u8]) -> io::Result<Received> {
        let mut received = recv_timestamped(&self.socket, buf, self.rx)?;
        if self.counts_kernel_drops {
            // The kernel attaches the count only once it is non-zero.
            received.kernel_drops = Some(received.kernel_drops.unwrap_or(0));
        }
        Ok(received)
    }

    /// Sends one datagram to `to`; returns the bytes sent.
    pub fn send_to(&self, buf: &[u8], to: SocketAddr) -> io::Result<usize> {
        self.socket.send_to(buf, &SockAddr::from(to))
    }

    /// The bound address (with the port chosen by the kernel for port 0).
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()?.as_socket().ok_or_else(|| {
            io::Error::new(io::ErrorKind::InvalidData, "socket has a non-IP address")
        })
    }

    /// Changes the read timeout (blocking mode).
    pub fn set_read_timeout(&self, timeout: Option<Duration>) -> io::Result<()> {
        self.socket.set_read_timeout(timeout)
    }

    /// Switches non-blocking mode on or off.
    pub fn set_nonblocking(&self, nonblocking: bool) -> io::Result<()> {
        self.socket.set_nonblocking(nonblocking)
    }

    /// Which receive timestamps this socket was set up for: `Kernel` if `SO_TIMESTAMPNS` was
    /// accepted. Individual datagrams may still carry `User` stamps (see [`Received::source`]).
    pub fn rx_timestamps(&self) -> RxTimestampSource {
        self.rx
    }

    /// The effective `SO_RCVBUF` (what the kernel granted, doubled for its bookkeeping).
    pub fn recv_buffer_size(&self) -> io::Result<usize> {
        self.socket.recv_buffer_size()
    }

    /// The effective `SO_SNDBUF`.
    pub fn send_buffer_size(&self) -> io::Result<usize> {
        self.socket.send_buffer_size()
    }

    /// The `IP_TOS` / `IPV6_TCLASS` byte in use (DSCP shifted left by two).
    pub fn tos(&self) -> io::Result<u32> {
        if self.local_addr()?.is_ipv4() {
            self.socket.tos_v4()
        } else {
            self.socket.tclass_v6()
        }
    }

    /// The socket as a `std` one, e.g. for `tokio::net::UdpSocket::from_std` (set
    /// `nonblocking` first). Keeps `SO_TIMESTAMPNS`: receive through [`recv_timestamped`].
    pub fn into_std(self) -> UdpSocket {
        self.socket.into()
    }

    /// A second handle to the same socket (`dup`), as a `std` socket.
    pub fn try_clone_std(&self) -> io::Result<UdpSocket> {
        Ok(self.socket.try_clone()?.into())
    }

    /// The underlying socket2 socket.
    pub fn as_socket2(&self) -> &Socket {
        &self.socket
    }
}

impl AsFd for UdpEndpoint {
    fn as_fd(&self) -> BorrowedFd<'_> {
        self.socket.as_fd()
    }
}

impl AsRawFd for UdpEndpoint {
    fn as_raw_fd(&self) -> RawFd {
        self.socket.as_raw_fd()
    }
}

/// Room for the timestamp and drop-count control messages and more, 8-byte aligned as
/// `cmsghdr` requires.
#[repr(C, align(8))]
struct ControlBuffer([u8; 128]);

/// Receives one datagram from any UDP socket (a [`UdpEndpoint`], a `std` or a tokio socket)
/// with `recvmsg`, stamping it.
///
/// `source` is what the socket was set up for ([`UdpEndpoint::rx_timestamps`]): with `Kernel`
/// the `SCM_TIMESTAMPNS` stamp is used when present; otherwise, or without the control message,
/// the user-space stamp. The user-space clock is read first thing after `recvmsg` returns. A
/// drop count (`SO_RXQ_OVFL`) is returned when the kernel attached one; it attaches none while
/// the count is zero, which [`UdpEndpoint::recv`] reports as `Some(0)`.
/// A wait interrupted by a signal (`EINTR`) is resumed; other errors are returned as they are
/// (`WouldBlock` on a non-blocking socket with nothing queued or after the read timeout).
pub fn recv_timestamped(
    socket: &impl AsFd,
    buf: &mut [u8],
    source: RxTimestampSource,
) -> io::Result<Received> {
    let fd = socket.as_fd().as_raw_fd();
    let mut control = ControlBuffer([0; 128]);
    let mut storage = SockAddrStorage::zeroed();
    let mut iov = libc::iovec {
        iov_base: buf.as_mut_ptr().cast(),
        iov_len: buf.len(),
    };
    // SAFETY: `msghdr` is plain old data; all-zero is a valid (empty) value.
    let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
    msg.msg_name = (&mut storage as *mut SockAddrStorage).cast();
    msg.msg_namelen = storage.size_of();
    msg.msg_iov = &mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control.0.as_mut_ptr().cast();
    msg.msg_controllen = control.0.len() as _;
    let (n, user_at) = loop {
        // SAFETY: every pointer in `msg` refers to a live local buffer of the stated size (the
        // address storage, one iovec over `buf`, the control buffer), all outliving the call.
        let n = unsafe { libc::recvmsg(fd, &mut msg, 0) };
        // Stamp before anything else, so the user-space fallback is as early as it can be.
        let user_at = now_local();
        if n >= 0 {
            break (n, user_at);
        }
        let error = io::Error::last_os_error();
        if error.kind() != io::ErrorKind::Interrupted {
            return Err(error);
        }
        // A signal interrupted the wait: wait again, with the lengths reset.
        msg.msg_namelen = storage.size_of();
        msg.msg_controllen = control.0.len() as _;
    };
    let offset = realtime_minus_monotonic();
    // SAFETY: `msg` was just filled by a successful `recvmsg`; `control` is alive.
    let found = unsafe { find_control_messages(&msg) };
    let kernel_realtime_ns = if source == RxTimestampSource::Kernel {
        found.timestamp_ns
    } else {
        None
    };
    let namelen = msg.msg_namelen;
    // SAFETY: `recvmsg` wrote a sender address of `namelen` bytes into the zeroed storage
    // (never more than its size), which is what `SockAddr::new` requires.
    let from = unsafe { SockAddr::new(storage, namelen) };
    let from = from.as_socket().ok_or_else(|| {
        io::Error::new(io::ErrorKind::InvalidData, "datagram from a non-IP address")
    })?;
    let (at, source) = match kernel_realtime_ns {
        Some(realtime_ns) => {
            let kernel_at = realtime_to_local(realtime_ns, offset);
            // A kernel stamp after our own read means the realtime clock stepped back in
            // between: the stamp is wrong, use ours.
            if kernel_at <= user_at {
                (kernel_at, RxTimestampSource::Kernel)
            } else {
                (user_at, RxTimestampSource::User)
            }
        }
        None => (user_at, RxTimestampSource::User),
    };
    Ok(Received {
        len: (n as usize).min(buf.len()),
        from,
        at,
        source,
        read_at: user_at,
        truncated: msg.msg_flags & libc::MSG_TRUNC != 0,
        kernel_drops: found.kernel_drops,
    })
}

/// What the control messages of one `recvmsg` carried.
#[derive(Debug, Default)]
struct ControlMessages {
    /// `SCM_TIMESTAMPNS`, as realtime nanoseconds.
    timestamp_ns: Option<i64>,
    /// `SO_RXQ_OVFL`'s drop count.
    kernel_drops: Option<u32>,
}

/// The `SCM_TIMESTAMPNS` stamp and the `SO_RXQ_OVFL` drop count among the control messages of
/// `msg`.
///
/// # Safety
/// `msg` must be a `msghdr` just filled by a successful `recvmsg`, whose control buffer is
/// still alive.
unsafe fn find_control_messages(msg: &libc::msghdr) -> ControlMessages {
    let mut found = ControlMessages::default();
    // SAFETY: per this function's contract the control buffer and its length are valid.
    let mut cmsg = unsafe { libc::CMSG_FIRSTHDR(msg) };
    while !cmsg.is_null() {
        // SAFETY: CMSG_FIRSTHDR/CMSG_NXTHDR return null or a header fully inside the buffer.
        let header = unsafe { &*cmsg };
        let holds = |len: usize| {
            // SAFETY: CMSG_LEN only computes a size.
            header.cmsg_len as usize >= unsafe { libc::CMSG_LEN(len as u32) } as usize
        };
        if header.cmsg_level == libc::SOL_SOCKET
            && header.cmsg_type == libc::SCM_TIMESTAMPNS
            && holds(size_of::<libc::timespec>())
        {
            // SAFETY: the length check above guarantees a whole timespec after the header;
            // the data may be unaligned for a timespec, hence `read_unaligned`.
            let ts: libc::timespec =
                unsafe { std::ptr::read_unaligned(libc::CMSG_DATA(cmsg).cast()) };
            found.timestamp_ns = Some(timespec_to_ns(&ts));
        } else if header.cmsg_level == libc::SOL_SOCKET
            && header.cmsg_type == libc::SO_RXQ_OVFL
            && holds(size_of::<u32>())
        {
            // SAFETY: the length check above guarantees a whole u32 after the header; read
            // unaligned, as above.
            let drops: u32 = unsafe { std::ptr::read_unaligned(libc::CMSG_DATA(cmsg).cast()) };
            found.kernel_drops = Some(drops);
        }
        // SAFETY: `cmsg` is a valid header inside `msg`'s control buffer.
        cmsg = unsafe { libc::CMSG_NXTHDR(msg, cmsg) };
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;
    use ncs_protocol::time::TimeDelta;

    fn loopback(kernel: bool) -> UdpEndpoint {
        let mut c = UdpConfig::new("127.0.0.1:0".parse().unwrap());
        c.kernel_rx_timestamps = kernel;
        c.read_timeout = Some(Duration::from_secs(5));
        bind_udp(&c).unwrap()
    }

    #[test]
    fn send_to_self_with_user_stamps() {
        let ep = loopback(false);
        assert_eq!(ep.rx_timestamps(), RxTimestampSource::User);
        let addr = ep.local_addr().unwrap();
        assert_ne!(addr.port(), 0);
        let before = now_local();
        assert_eq!(ep.send_to(b"hello", addr).unwrap(), 5);
        let mut buf = [0u8; 64];
        let r = ep.recv(&mut buf).unwrap();
        let after = now_local();
        assert_eq!(&buf[..r.len], b"hello");
        assert_eq!(r.from, addr);
        assert_eq!(r.source, RxTimestampSource::User);
        assert_eq!(r.read_at, r.at);
        assert!(!r.truncated);
        assert!(before <= r.at && r.at <= after);
    }

    #[test]
    fn send_to_self_with_kernel_stamps() {
        let ep = loopback(true);
        let addr = ep.local_addr().unwrap();
        // Linux accepts SO_TIMESTAMPNS on every UDP socket; if this ever fails the fallback
        // test above still covers the other path.
        assert_eq!(ep.rx_timestamps(), RxTimestampSource::Kernel);
        let mut buf = [0u8; 64];
        for _ in 0..20 {
            let sent = now_local();
            ep.send_to(b"stamp me", addr).unwrap();
            let r = ep.recv(&mut buf).unwrap();
            let after = now_local();
            assert_eq!(r.source, RxTimestampSource::Kernel);
            assert_eq!(r.from, addr);
            // The kernel stamps while the datagram goes through the stack, so between our
            // send and our read; allow for the realtime/monotonic conversion error (sub-µs
            // unless the realtime clock steps during the test).
            let slack = TimeDelta::from_micros(50);
            assert!(r.at >= sent - slack, "{:?} < {:?}", r.at, sent);
            assert!(r.at <= after, "{:?} > {:?}", r.at, after);
        }
    }

    #[test]
    fn kernel_stamp_comes_before_a_user_stamp_of_the_same_datagram() {
        // A datagram that sat in the buffer for 20 ms carries a kernel stamp 20 ms older than
        // the read. Linux turns stamping on lazily (a deferred static key, flipped when the
        // first timestamping socket of the host opens, and off when the last one closes), and
        // until then stamps at read time; so allow a few attempts for it to take effect.
        let ep = loopback(true);
        let addr = ep.local_addr().unwrap();
        let mut ages = Vec::new();
        for _ in 0..10 {
            ep.send_to(b"x", addr).unwrap();
            std::thread::sleep(Duration::from_millis(20));
            let mut buf = [0u8; 8];
            let r = ep.recv(&mut buf).unwrap();
            let read = now_local();
            assert_eq!(r.source, RxTimestampSource::Kernel);
            assert!(r.at <= r.read_at && r.read_at <= read);
            ages.push(read - r.at);
            if read - r.at >= TimeDelta::from_millis(19) {
                return;
            }
        }
        panic!("kernel stamps never older than the read: {ages:?}");
    }

    #[test]
    fn kernel_requested_but_no_control_message_falls_back_to_user() {
        let ep = loopback(false); // SO_TIMESTAMPNS not set: no cmsg will arrive
        let addr = ep.local_addr().unwrap();
        ep.send_to(b"y", addr).unwrap();
        let mut buf = [0u8; 8];
        let r = recv_timestamped(&ep, &mut buf, RxTimestampSource::Kernel).unwrap();
        assert_eq!(r.source, RxTimestampSource::User);
        assert_eq!(r.len, 1);
    }

    #[test]
    fn sender_address_is_the_other_socket() {
        let receiver = loopback(true);
        let sender = loopback(false);
        let to = receiver.local_addr().unwrap();
        sender.send_to(b"from a peer", to).unwrap();
        let mut buf = [0u8; 64];
        let r = receiver.recv(&mut buf).unwrap();
        assert_eq!(r.from, sender.local_addr().unwrap());
        assert_eq!(&buf[..r.len], b"from a peer");
    }

    #[test]
    fn a_std_socket_handed_over_keeps_kernel_stamps() {
        // The path a tokio shell takes: `into_std`, then `recv_timestamped` on that socket.
        let ep = loopback(true);
        let source = ep.rx_timestamps();
        let addr = ep.local_addr().unwrap();
        let std_socket = ep.into_std();
        std_socket.send_to(b"z", addr).unwrap();
        let mut buf = [0u8; 8];
        let r = recv_timestamped(&std_socket, &mut buf, source).unwrap();
        assert_eq!(r.source, RxTimestampSource::Kernel);
        assert_eq!(r.from, addr);
    }

    #[test]
    fn long_datagram_is_reported_truncated() {
        let ep = loopback(true);
        let addr = ep.local_addr().unwrap();
        ep.send_to(&[7u8; 100], addr).unwrap();
        let mut buf = [0u8; 10];
        let r = ep.recv(&mut buf).unwrap();
        assert_eq!(r.len, 10);
        assert!(r.truncated);
    }

    #[test]
    fn options_are_applied() {
        let mut c = UdpConfig::new("127.0.0.1:0".parse().unwrap());
        c.recv_buffer_bytes = Some(64 * 1024);
        c.send_buffer_bytes = Some(32 * 1024);
        c.dscp = Some(46);
        c.nonblocking = true;
        let ep = bind_udp(&c).unwrap();
        // Linux doubles the request (and may cap it at rmem_max): at least what we asked for
        // unless capped, never zero.
        assert!(ep.recv_buffer_size().unwrap() > 0);
        assert!(ep.send_buffer_size().unwrap() > 0);
        assert_eq!(ep.tos().unwrap(), 46 << 2);
        let mut buf = [0u8; 8];
        let e = ep.recv(&mut buf).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::WouldBlock);
        c.dscp = Some(64);
        assert!(matches!(bind_udp(&c), Err(SocketError::BadDscp(64))));
    }

    #[test]
    fn kernel_drops_are_counted_when_asked_for() {
        // A receive buffer of the kernel's minimum holds a datagram or two; the rest of a
        // burst sent to it before it is read is dropped by the kernel, and counted.
        let bind = |count: bool| {
            let mut c = UdpConfig::new("127.0.0.1:0".parse().unwrap());
            c.recv_buffer_bytes = Some(1);
            c.read_timeout = Some(Duration::from_secs(5));
            c.count_kernel_drops = count;
            bind_udp(&c).unwrap()
        };
        let sender = loopback(false);
        let mut buf = [0u8; 2048];
        let counting = bind(true);
        let to = counting.local_addr().unwrap();
        sender.send_to(b"first", to).unwrap();
        assert_eq!(counting.recv(&mut buf).unwrap().kernel_drops, Some(0));
        for _ in 0..200 {
            sender.send_to(&[0u8; 1000], to).unwrap();
        }
        counting.set_nonblocking(true).unwrap();
        let mut queued = 0;
        while counting.recv(&mut buf).is_ok() {
            queued += 1;
        }
        counting.set_nonblocking(false).unwrap();
        // The count a datagram carries is the one when it was queued: the next one has them all.
        sender.send_to(b"after", to).unwrap();
        let drops = counting.recv(&mut buf).unwrap().kernel_drops.unwrap();
        assert!(queued < 200, "the buffer held all {queued}");
        assert_eq!(
            drops as usize + queued,
            200,
            "{queued} queued, {drops} dropped"
        );

        let silent = bind(false);
        sender.send_to(b"x", silent.local_addr().unwrap()).unwrap();
        assert_eq!(silent.recv(&mut buf).unwrap().kernel_drops, None);
    }

    #[test]
    fn read_timeout_expires() {
        let ep = loopback(true);
        ep.set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let mut buf = [0u8; 8];
        let e = ep.recv(&mut buf).unwrap_err();
        assert!(matches!(
            e.kind(),
            io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
        ));
    }

    #[test]
    fn ipv6_loopback_works_when_available() {
        let Ok(ep) = bind_udp(&UdpConfig::new("[::1]:0".parse().unwrap())) else {
            return; // no IPv6 on this host
        };
        let addr = ep.local_addr().unwrap();
        ep.send_to(b"v6", addr).unwrap();
        let mut buf = [0u8; 8];
        let r = ep.recv(&mut buf).unwrap();
        assert_eq!(r.from, addr);
    }

    #[test]
    fn bind_conflict_is_a_typed_error() {
        let a = loopback(false);
        let e = bind_udp(&UdpConfig::new(a.local_addr().unwrap())).unwrap_err();
        assert!(matches!(e, SocketError::Bind { .. }), "{e}");
    }

    #[test]
    fn config_reads_kebab_case_with_defaults() {
        let c: UdpConfig =
            serde_json::from_str(r#"{"bind": "0.0.0.0:9000", "dscp": 46, "read-timeout": 250}"#)
                .unwrap();
        assert_eq!(c.read_timeout, Some(Duration::from_millis(250)));
        assert!(c.kernel_rx_timestamps);
        assert!(
            serde_json::from_str::<UdpConfig>(r#"{"bind":"0.0.0.0:1","read-timeout":-1}"#).is_err()
        );
    }
}
