//! The relay's forwarding: sockets, receive threads, the release thread, filling snapshots and
//! live reconfiguration through [`RelayHandle`]. See the module doc of [`crate::relay`] for the
//! design.

use std::io;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use ncs_protocol::time::{LocalTime, TimeDelta};
use ncs_runtime::clock::now_local;
use ncs_runtime::socket::{Received, UdpConfig, UdpEndpoint, bind_udp};
use ncs_runtime::ticker::{set_minimal_timer_slack, sleep_until};

use super::config::{DaemonError, FlowConfig, Hop, MAX_UDP_PAYLOAD, PathImpairment, RelayConfig};
use super::hop_header::{self, Direction, HopHeader};
use super::rate_limited::RateLimited;
use super::snapshot::{Counters, DirectionSnapshot, FlowSnapshot, JuggleSnapshot, RelaySnapshot};
use netem_relay::{DelayHistogram, Impairment, Profile};

/// How often blocked threads look at the shutdown flag.
const POLL: Duration = Duration::from_millis(100);
/// Beyond this, the release thread waits on the condition variable (an arrival with an
/// earlier release time wakes it); closer, it sleeps to the deadline and spins.
const COARSE: TimeDelta = TimeDelta::from_millis(1);
/// Longest uninterruptible sleep of the final approach: an arrival due earlier than the
/// current target is released at most this late (if the receive thread did not send it).
const FINE_CHUNK: TimeDelta = TimeDelta::from_micros(200);

/// Where a packet goes when the engine releases it.
#[derive(Debug, Clone, Copy)]
enum Next {
    /// Strip nothing, send to this end node.
    Deliver(SocketAddr),
    /// Send to the peer hop with this header.
    Bounce { bounces_left: u16, end: SocketAddr },
}

struct DirectionState {
    engine: Impairment<Next>,
    juggle: u32,
    schedule: Option<netem_relay::ScheduleConfig>,
    counters: Counters,
    send_lateness: DelayHistogram,
    scratch: Vec<u8>,
    send_problem: RateLimited,
}

struct FlowRuntime {
    name: String,
    id: u16,
    listen: UdpEndpoint,
    inner: UdpEndpoint,
    forward: SocketAddr,
    directions: [Mutex<DirectionState>; 2],
    last_sender: Mutex<Option<SocketAddr>>,
    unreachable_log: Mutex<RateLimited>,
}

struct PeerRuntime {
    socket: UdpEndpoint,
    peer: SocketAddr,
    received: AtomicU64,
    not_from_peer: AtomicU64,
    bad_header: AtomicU64,
    unknown_flow: AtomicU64,
    too_many_bounces: AtomicU64,
    unknown_end: AtomicU64,
    oversize: AtomicU64,
    kernel_drops: AtomicU64,
    refusal_log: Mutex<RateLimited>,
}

/// Why a datagram on the juggling socket was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PeerRefusal {
    /// From an address other than the peer's.
    NotFromPeer,
    /// Longer than the buffer.
    Oversize,
    /// No valid hop header.
    BadHeader,
    /// A flow this hop does not have.
    UnknownFlow,
    /// At least as many bounces left as the path's juggle count.
    TooManyBounces,
    /// A reverse packet for an end node that is not the flow's last sender.
    UnknownEnd,
}

impl PeerRefusal {
    fn as_str(self) -> &'static str {
        match self {
            PeerRefusal::NotFromPeer => "not-from-peer",
            PeerRefusal::Oversize => "oversize",
            PeerRefusal::BadHeader => "bad-header",
            PeerRefusal::UnknownFlow => "unknown-flow",
            PeerRefusal::TooManyBounces => "too-many-bounces",
            PeerRefusal::UnknownEnd => "unknown-end",
        }
    }
}

impl PeerRuntime {
    /// Counts a refused datagram and logs it (at most once per log interval).
    fn refuse(&self, refusal: PeerRefusal, from: SocketAddr) {
        let counter = match refusal {
            PeerRefusal::NotFromPeer => &self.not_from_peer,
            PeerRefusal::Oversize => &self.oversize,
            PeerRefusal::BadHeader => &self.bad_header,
            PeerRefusal::UnknownFlow => &self.unknown_flow,
            PeerRefusal::TooManyBounces => &self.too_many_bounces,
            PeerRefusal::UnknownEnd => &self.unknown_end,
        };
        counter.fetch_add(1, Ordering::Relaxed);
        if let Some(suppressed) = lock(&self.refusal_log).occurred(now_local()) {
            tracing::warn!(
                cause = refusal.as_str(),
                %from,
                peer = %self.peer,
                suppressed,
                "Dropped a datagram on the juggling socket"
            );
        }
    }
}

/// Whether two socket addresses name the same endpoint (an IPv4 address and its IPv6-mapped
/// form are the same).
fn same_endpoint(a: SocketAddr, b: SocketAddr) -> bool {
    a.port() == b.port() && a.ip().to_canonical() == b.ip().to_canonical()
}

/// One socket's kernel drop count (`SO_RXQ_OVFL`, 32 bits, wrapping) turned into increments.
#[derive(Debug, Default)]
struct KernelDrops {
    last: u32,
}

impl KernelDrops {
    /// Drops the kernel counted since the previous datagram.
    fn since_last(&mut self, received: &Received) -> u64 {
        let Some(count) = received.kernel_drops else {
            return 0;
        };
        let new = count.wrapping_sub(self.last);
        self.last = count;
        u64::from(new)
    }
}

#[derive(Default)]
struct WakeState {
    /// The deadline the release thread sleeps toward; `None` while it scans (every arrival
    /// then wakes it) or when nothing is held.
    target: Option<LocalTime>,
    kicked: bool,
}

struct Shared {
    flows: Vec<FlowRuntime>,
    peer: Option<PeerRuntime>,
    wake: Mutex<WakeState>,
    wake_cv: Condvar,
    shutdown: AtomicBool,
    reload_requested: AtomicBool,
    spin: TimeDelta,
    max_datagram: usize,
    started: LocalTime,
}

/// The forwarding half of a running relay: its sockets and threads. Dropping it stops the
/// threads.
pub(super) struct Forwarder {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Forwarder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Forwarder")
            .field("flows", &self.shared.flows.len())
            .finish_non_exhaustive()
    }
}

/// A per-flow-direction engine seed: the same relay seed gives independent streams per hop,
/// flow and direction (splitmix64 finaliser over the combined key).
fn engine_seed(seed: u64, hop: Hop, flow: u16, direction: Direction) -> u64 {
    let hop = match hop {
        Hop::A => 0u64,
        Hop::B => 1,
    };
    let mut z = seed
        ^ (hop << 40)
        ^ (u64::from(flow) << 8)
        ^ direction.index() as u64
        ^ 0x9e37_79b9_7f4a_7c15;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn build_engine(
    path: &PathImpairment,
    seed: u64,
    origin: LocalTime,
) -> Result<Impairment<Next>, netem_relay::ConfigError> {
    match &path.schedule {
        Some(schedule) => Impairment::with_schedule(schedule.clone(), seed, origin),
        None => Impairment::new(path.profile.clone(), seed),
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A poisoned lock means a thread panicked while holding it; panics abort in this
    // workspace, so this cannot happen, and the data is still the best we have.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn bind(
    addr: SocketAddr,
    config: &RelayConfig,
    what: impl Fn() -> String,
) -> Result<UdpEndpoint, DaemonError> {
    let mut udp = UdpConfig::new(addr);
    udp.recv_buffer_bytes = config.socket_buffer_bytes;
    udp.send_buffer_bytes = config.socket_buffer_bytes;
    udp.read_timeout = Some(POLL);
    udp.count_kernel_drops = true;
    bind_udp(&udp).map_err(|e| DaemonError::Socket {
        what: what(),
        source: e.into(),
    })
}

impl Forwarder {
    /// Checks the configuration, binds every socket and starts the threads. Returns once the
    /// relay is forwarding.
    pub(super) fn start(config: &RelayConfig) -> Result<Forwarder, DaemonError> {
        config.check()?;
        let started = now_local();
        let mut flows = Vec::with_capacity(config.flows.len());
        for (index, flow) in config.flows.iter().enumerate() {
            let id = index as u16; // checked: at most 65535 flows
            let listen = bind(flow.listen, config, || {
                format!("binding flow {} listen socket {}", flow.name, flow.listen)
            })?;
            let any: SocketAddr = if flow.forward.is_ipv4() {
                "0.0.0.0:0"
            } else {
                "[::]:0"
            }
            .parse()
            .map_err(|e| DaemonError::Config {
                key: "forward".into(),
                reason: format!("{e}"),
            })?;
            let inner = bind(any, config, || {
                format!("binding flow {} forward-side socket", flow.name)
            })?;
            inner
                .as_socket2()
                .connect(&flow.forward.into())
                .map_err(|source| DaemonError::Socket {
                    what: format!("connecting flow {} to {}", flow.name, flow.forward),
                    source,
                })?;
            let direction = |path: &PathImpairment, dir: Direction| -> Result<_, DaemonError> {
                let seed = engine_seed(config.seed, config.hop, id, dir);
                let mut engine = build_engine(path, seed, started)?;
                engine.set_held_limit(config.held_limit);
                Ok(Mutex::new(DirectionState {
                    engine,
                    juggle: path.juggle,
                    schedule: path.schedule.clone(),
                    counters: Counters::default(),
                    send_lateness: DelayHistogram::default(),
                    scratch: Vec::with_capacity(2048),
                    send_problem: RateLimited::new(config.log_interval),
                }))
            };
            flows.push(FlowRuntime {
                name: flow.name.clone(),
                id,
                listen,
                inner,
                forward: flow.forward,
                directions: [
                    direction(&flow.forward_path, Direction::Forward)?,
                    direction(&flow.reverse_path, Direction::Reverse)?,
                ],
                last_sender: Mutex::new(None),
                unreachable_log: Mutex::new(RateLimited::new(config.log_interval)),
            });
        }
        let peer = match config.juggle {
            Some(j) => Some(PeerRuntime {
                socket: bind(j.bind, config, || {
                    format!("binding juggling socket {}", j.bind)
                })?,
                peer: j.peer,
                received: AtomicU64::new(0),
                not_from_peer: AtomicU64::new(0),
                bad_header: AtomicU64::new(0),
                unknown_flow: AtomicU64::new(0),
                too_many_bounces: AtomicU64::new(0),
                unknown_end: AtomicU64::new(0),
                oversize: AtomicU64::new(0),
                kernel_drops: AtomicU64::new(0),
                refusal_log: Mutex::new(RateLimited::new(config.log_interval)),
            }),
            None => None,
        };
        let shared = Arc::new(Shared {
            flows,
            peer,
            wake: Mutex::new(WakeState::default()),
            wake_cv: Condvar::new(),
            shutdown: AtomicBool::new(false),
            reload_requested: AtomicBool::new(false),
            spin: config.spin,
            max_datagram: config.max_datagram,
            started,
        });
        let mut relay = Forwarder {
            shared: Arc::clone(&shared),
            threads: Vec::new(),
        };
        let spawn = |name: &'static str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .map_err(|e| DaemonError::Thread(name, e))
        };
        for index in 0..shared.flows.len() {
            let s = Arc::clone(&shared);
            relay.threads.push(spawn(
                "relay-listen",
                Box::new(move || receive_listen(&s, index)),
            )?);
            let s = Arc::clone(&shared);
            relay.threads.push(spawn(
                "relay-forward",
                Box::new(move || receive_forward_side(&s, index)),
            )?);
        }
        if shared.peer.is_some() {
            let s = Arc::clone(&shared);
            relay
                .threads
                .push(spawn("relay-juggle", Box::new(move || receive_peer(&s)))?);
        }
        let s = Arc::clone(&shared);
        relay
            .threads
            .push(spawn("relay-release", Box::new(move || release_loop(&s)))?);
        Ok(relay)
    }

    /// The bound `(listen, forward-side)` addresses of each flow, in configuration order.
    pub(super) fn flow_addresses(&self) -> Vec<(String, SocketAddr)> {
        self.shared
            .flows
            .iter()
            .map(|f| {
                let addr = f
                    .listen
                    .local_addr()
                    .unwrap_or_else(|_| SocketAddr::from(([0, 0, 0, 0], 0)));
                (f.name.clone(), addr)
            })
            .collect()
    }

    /// The bound juggling socket.
    pub(super) fn juggle_addr(&self) -> Option<SocketAddr> {
        self.shared
            .peer
            .as_ref()
            .and_then(|p| p.socket.local_addr().ok())
    }

    /// A handle for reading stats and reconfiguring from other threads.
    pub(super) fn handle(&self) -> RelayHandle {
        RelayHandle {
            shared: Arc::clone(&self.shared),
        }
    }

    /// Stops every thread (packets still held are dropped); idempotent.
    pub(super) fn stop(&mut self) {
        self.shared.shutdown.store(true, Ordering::SeqCst);
        self.shared.wake_cv.notify_all();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for Forwarder {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Shared access to a running relay: snapshots and live reconfiguration.
#[derive(Clone)]
pub struct RelayHandle {
    shared: Arc<Shared>,
}

impl std::fmt::Debug for RelayHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RelayHandle").finish_non_exhaustive()
    }
}

impl RelayHandle {
    /// Asks the owner to re-read its configuration (the control socket's `POST /reload`).
    pub fn request_reload(&self) {
        self.shared.reload_requested.store(true, Ordering::SeqCst);
    }

    /// True once after [`RelayHandle::request_reload`] (the owner polls this).
    pub fn take_reload_request(&self) -> bool {
        self.shared.reload_requested.swap(false, Ordering::SeqCst)
    }

    /// True once the relay is stopping.
    pub fn is_shutting_down(&self) -> bool {
        self.shared.shutdown.load(Ordering::Relaxed)
    }

    fn flow(&self, name: &str) -> Result<&FlowRuntime, DaemonError> {
        self.shared
            .flows
            .iter()
            .find(|f| f.name == name)
            .ok_or_else(|| DaemonError::UnknownFlow(name.to_owned()))
    }

    /// Replaces one direction's profile (and any schedule) from now on; packets inside keep
    /// their release times.
    pub fn set_profile(
        &self,
        flow: &str,
        direction: Direction,
        profile: Profile,
    ) -> Result<(), DaemonError> {
        profile.check()?;
        let flow = self.flow(flow)?;
        let mut state = lock(&flow.directions[direction.index()]);
        state.engine.set_profile(now_local(), profile)?;
        state.schedule = None;
        drop(state);
        self.shared.kick(None);
        Ok(())
    }

    /// The profile in force in one direction.
    pub fn profile(&self, flow: &str, direction: Direction) -> Result<Profile, DaemonError> {
        let flow = self.flow(flow)?;
        let state = lock(&flow.directions[direction.index()]);
        Ok(state.engine.profile().clone())
    }

    /// Changes the bounce count of one direction (taken by packets entering from now on).
    pub fn set_juggle(
        &self,
        flow: &str,
        direction: Direction,
        juggle: u32,
    ) -> Result<(), DaemonError> {
        if juggle > u32::from(u16::MAX) || (juggle > 0 && self.shared.peer.is_none()) {
            return Err(DaemonError::Config {
                key: format!("{flow}.{}.juggle", direction.as_str()),
                reason: "juggling needs a peer hop and at most 65535 bounces".into(),
            });
        }
        let flow = self.flow(flow)?;
        lock(&flow.directions[direction.index()]).juggle = juggle;
        Ok(())
    }

    /// Applies a reloaded configuration: profiles and juggle counts of flows that exist (by
    /// name) are changed where they differ; anything that needs a restart (addresses, new or
    /// removed flows, changed schedules) is returned as a warning and left as it was.
    pub fn reconfigure(&self, flows: &[FlowConfig]) -> Vec<String> {
        let mut warnings = Vec::new();
        for new in flows {
            let Ok(flow) = self.flow(&new.name) else {
                warnings.push(format!("flow `{}` is new: restart to add it", new.name));
                continue;
            };
            if new.forward != flow.forward
                || flow
                    .listen
                    .local_addr()
                    .is_ok_and(|a| new.listen.port() != 0 && a != new.listen)
            {
                warnings.push(format!(
                    "flow `{}`: address changes need a restart; kept the old ones",
                    new.name
                ));
            }
            for (dir, path) in [
                (Direction::Forward, &new.forward_path),
                (Direction::Reverse, &new.reverse_path),
            ] {
                let mut state = lock(&flow.directions[dir.index()]);
                if let Err(e) = self.set_juggle_locked(&mut state, path.juggle) {
                    warnings.push(format!("flow `{}` {}: {e}", new.name, dir.as_str()));
                }
                match &path.schedule {
                    Some(s) if state.schedule.as_ref() != Some(s) => warnings.push(format!(
                        "flow `{}` {}: schedules are not replaced live; restart to change it",
                        new.name,
                        dir.as_str()
                    )),
                    Some(_) => {}
                    None if state.schedule.is_none() && state.engine.profile() == &path.profile => {
                    }
                    None => match state.engine.set_profile(now_local(), path.profile.clone()) {
                        Ok(()) => state.schedule = None,
                        Err(e) => {
                            warnings.push(format!("flow `{}` {}: {e}", new.name, dir.as_str()))
                        }
                    },
                }
            }
        }
        for flow in &self.shared.flows {
            if !flows.iter().any(|f| f.name == flow.name) {
                warnings.push(format!(
                    "flow `{}` is gone from the file: restart to remove it",
                    flow.name
                ));
            }
        }
        self.shared.kick(None);
        warnings
    }

    fn set_juggle_locked(&self, state: &mut DirectionState, juggle: u32) -> Result<(), String> {
        if juggle > u32::from(u16::MAX) || (juggle > 0 && self.shared.peer.is_none()) {
            return Err("juggling needs a peer hop and at most 65535 bounces".into());
        }
        state.juggle = juggle;
        Ok(())
    }

    /// Every counter, as a serde snapshot.
    pub fn snapshot(&self) -> RelaySnapshot {
        let s = &self.shared;
        let flows = s
            .flows
            .iter()
            .map(|f| {
                let dir = |d: Direction| {
                    let state = lock(&f.directions[d.index()]);
                    DirectionSnapshot {
                        juggle: state.juggle,
                        held: state.engine.held(),
                        held_bytes: state.engine.held_bytes(),
                        held_limit: state.engine.held_limit(),
                        counters: state.counters,
                        engine: state.engine.stats().clone(),
                        send_lateness: state.send_lateness.clone(),
                    }
                };
                FlowSnapshot {
                    name: f.name.clone(),
                    id: f.id,
                    listen: f.listen.local_addr().ok(),
                    forward: f.forward,
                    last_sender: *lock(&f.last_sender),
                    forward_path: dir(Direction::Forward),
                    reverse_path: dir(Direction::Reverse),
                }
            })
            .collect();
        let juggle = s.peer.as_ref().map(|p| JuggleSnapshot {
            bind: p.socket.local_addr().ok(),
            peer: p.peer,
            received: p.received.load(Ordering::Relaxed),
            not_from_peer: p.not_from_peer.load(Ordering::Relaxed),
            bad_header: p.bad_header.load(Ordering::Relaxed),
            unknown_flow: p.unknown_flow.load(Ordering::Relaxed),
            too_many_bounces: p.too_many_bounces.load(Ordering::Relaxed),
            unknown_end: p.unknown_end.load(Ordering::Relaxed),
            oversize: p.oversize.load(Ordering::Relaxed),
            kernel_drops: p.kernel_drops.load(Ordering::Relaxed),
        });
        RelaySnapshot {
            uptime_s: (now_local() - s.started).as_secs_f64(),
            flows,
            juggle,
            control: None,
        }
    }
}

impl Shared {
    /// Tells the release thread about a new release time (or `None`: rescan).
    fn kick(&self, release: Option<LocalTime>) {
        let mut w = lock(&self.wake);
        let earlier = match (release, w.target) {
            (None, _) | (_, None) => true,
            (Some(r), Some(t)) => r < t,
        };
        if earlier {
            w.kicked = true;
            self.wake_cv.notify_one();
        }
    }

    /// Sends everything due at `now` in one direction; returns its next release time.
    fn drain(
        &self,
        flow: &FlowRuntime,
        direction: Direction,
        state: &mut DirectionState,
        now: LocalTime,
    ) -> Option<LocalTime> {
        while let Some(out) = state.engine.poll_release(now) {
            let result = match out.meta {
                Next::Deliver(to) => {
                    let socket = match direction {
                        Direction::Forward => &flow.inner,
                        Direction::Reverse => &flow.listen,
                    };
                    let r = socket.send_to(&out.payload, to);
                    if r.is_ok() {
                        state.counters.delivered += 1;
                        state.counters.delivered_bytes += out.payload.len() as u64;
                    }
                    r.map(|_| ())
                }
                Next::Bounce { bounces_left, end } => match &self.peer {
                    Some(peer) => {
                        let header = HopHeader {
                            direction,
                            bounces_left,
                            flow: flow.id,
                            end,
                        };
                        header.emit(&out.payload, &mut state.scratch);
                        let r = peer.socket.send_to(&state.scratch, peer.peer);
                        if r.is_ok() {
                            state.counters.bounces_sent += 1;
                        }
                        r.map(|_| ())
                    }
                    None => Err(io::Error::other("no peer hop")),
                },
            };
            let sent_at = now_local();
            state
                .send_lateness
                .record((sent_at - out.release).as_nanos().max(0));
            if let Err(error) = result {
                state.counters.send_errors += 1;
                if let Some(suppressed) = state.send_problem.occurred(sent_at) {
                    tracing::warn!(
                        flow = %flow.name,
                        direction = direction.as_str(),
                        %error,
                        suppressed,
                        "Could not send a released datagram"
                    );
                }
            }
        }
        state.engine.next_release_time()
    }

    /// A datagram entered one direction at `at`: into the engine, then send what is due.
    fn arrive(&self, flow: &FlowRuntime, direction: Direction, arrival: Arrival) {
        let Arrival {
            payload,
            at,
            destination,
            end,
            bounces_left,
        } = arrival;
        let mut state = lock(&flow.directions[direction.index()]);
        let next = match bounces_left {
            // Entering from an end node: bounce `juggle` times.
            None => match state.juggle {
                0 => Next::Deliver(destination),
                n => Next::Bounce {
                    bounces_left: (n - 1) as u16,
                    end,
                },
            },
            Some(0) => Next::Deliver(destination),
            Some(n) => Next::Bounce {
                bounces_left: n - 1,
                end,
            },
        };
        let _ = state.engine.handle_arrival(at, payload, next);
        let release = self.drain(flow, direction, &mut state, now_local());
        drop(state);
        if let Some(release) = release {
            self.kick(Some(release));
        }
    }
}

/// A datagram entering one direction of a flow.
struct Arrival {
    payload: Vec<u8>,
    /// Kernel receive stamp.
    at: LocalTime,
    /// Where it is delivered once it has no bounces left.
    destination: SocketAddr,
    /// The end node carried in the hop header (sender forward, destination reverse).
    end: SocketAddr,
    /// `None`: entering from an end node (bounce `juggle` times); `Some(n)`: a bounce from
    /// the peer with `n` bounces left.
    bounces_left: Option<u16>,
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

/// Datagrams from senders to the flow's listen socket: forward direction.
fn receive_listen(shared: &Shared, index: usize) {
    let flow = &shared.flows[index];
    let mut buf = vec![0u8; shared.max_datagram + 1];
    let max_entry = if shared.peer.is_some() {
        shared
            .max_datagram
            .min(MAX_UDP_PAYLOAD - hop_header::MAX_LEN)
    } else {
        shared.max_datagram
    };
    let mut kernel_drops = KernelDrops::default();
    while !shared.shutdown.load(Ordering::Relaxed) {
        let received = match flow.listen.recv(&mut buf) {
            Ok(r) => r,
            Err(e) if is_timeout(&e) => continue,
            Err(error) => {
                // ICMP errors for earlier reverse deliveries surface here; nothing to do
                // but go on (counted by the kernel, not ours).
                tracing::debug!(flow = %flow.name, %error, "Listen socket error");
                continue;
            }
        };
        let forward = Direction::Forward;
        let dropped = kernel_drops.since_last(&received);
        if dropped > 0 {
            lock(&flow.directions[forward.index()])
                .counters
                .kernel_drops += dropped;
        }
        if received.truncated || received.len > max_entry {
            lock(&flow.directions[forward.index()]).counters.oversize += 1;
            continue;
        }
        *lock(&flow.last_sender) = Some(received.from);
        lock(&flow.directions[forward.index()]).counters.received += 1;
        let arrival = Arrival {
            payload: buf[..received.len].to_vec(),
            at: received.at,
            destination: flow.forward,
            end: received.from,
            bounces_left: None,
        };
        shared.arrive(flow, forward, arrival);
    }
}

/// Datagrams from the forward address (replies): reverse direction, to the last sender.
fn receive_forward_side(shared: &Shared, index: usize) {
    let flow = &shared.flows[index];
    let mut buf = vec![0u8; shared.max_datagram + 1];
    let reverse = Direction::Reverse;
    let mut kernel_drops = KernelDrops::default();
    while !shared.shutdown.load(Ordering::Relaxed) {
        let received = match flow.inner.recv(&mut buf) {
            Ok(r) => r,
            Err(e) if is_timeout(&e) => continue,
            Err(error) => {
                lock(&flow.directions[Direction::Forward.index()])
                    .counters
                    .forward_unreachable += 1;
                if let Some(suppressed) = lock(&flow.unreachable_log).occurred(now_local()) {
                    tracing::warn!(
                        flow = %flow.name,
                        forward = %flow.forward,
                        %error,
                        suppressed,
                        "Forward address unreachable"
                    );
                }
                continue;
            }
        };
        let dropped = kernel_drops.since_last(&received);
        if dropped > 0 {
            lock(&flow.directions[reverse.index()])
                .counters
                .kernel_drops += dropped;
        }
        let max_entry = if shared.peer.is_some() {
            shared
                .max_datagram
                .min(MAX_UDP_PAYLOAD - hop_header::MAX_LEN)
        } else {
            shared.max_datagram
        };
        if received.truncated || received.len > max_entry {
            lock(&flow.directions[reverse.index()]).counters.oversize += 1;
            continue;
        }
        let Some(sender) = *lock(&flow.last_sender) else {
            lock(&flow.directions[reverse.index()]).counters.no_sender += 1;
            continue;
        };
        lock(&flow.directions[reverse.index()]).counters.received += 1;
        let arrival = Arrival {
            payload: buf[..received.len].to_vec(),
            at: received.at,
            destination: sender,
            end: sender,
            bounces_left: None,
        };
        shared.arrive(flow, reverse, arrival);
    }
}

/// Bounced datagrams from the peer hop. Only the peer's are taken, and of those only the ones
/// whose header a genuine bounce could carry (see the module doc of [`crate::relay`]).
fn receive_peer(shared: &Shared) {
    let Some(peer) = &shared.peer else { return };
    let mut buf = vec![0u8; shared.max_datagram + hop_header::MAX_LEN + 1];
    let mut kernel_drops = KernelDrops::default();
    while !shared.shutdown.load(Ordering::Relaxed) {
        let received = match peer.socket.recv(&mut buf) {
            Ok(r) => r,
            Err(e) if is_timeout(&e) => continue,
            Err(error) => {
                tracing::debug!(%error, "Juggling socket error");
                continue;
            }
        };
        peer.received.fetch_add(1, Ordering::Relaxed);
        peer.kernel_drops
            .fetch_add(kernel_drops.since_last(&received), Ordering::Relaxed);
        if !same_endpoint(received.from, peer.peer) {
            peer.refuse(PeerRefusal::NotFromPeer, received.from);
            continue;
        }
        if received.truncated {
            peer.refuse(PeerRefusal::Oversize, received.from);
            continue;
        }
        let Ok((header, payload)) = HopHeader::parse(&buf[..received.len]) else {
            peer.refuse(PeerRefusal::BadHeader, received.from);
            continue;
        };
        let Some(flow) = shared.flows.get(usize::from(header.flow)) else {
            peer.refuse(PeerRefusal::UnknownFlow, received.from);
            continue;
        };
        // The entry hop made the first of `juggle` bounces, so a genuine header carries at
        // most `juggle - 1`; more would make the hops bounce a packet longer than configured
        // (65 535 times for a forged header).
        let juggle = lock(&flow.directions[header.direction.index()]).juggle;
        if u32::from(header.bounces_left) >= juggle {
            peer.refuse(PeerRefusal::TooManyBounces, received.from);
            continue;
        }
        let destination = match header.direction {
            Direction::Forward => {
                // Whoever delivers learns where the replies go.
                *lock(&flow.last_sender) = Some(header.end);
                flow.forward
            }
            Direction::Reverse => {
                // Replies go to the flow's last sender and nowhere else.
                let last_sender = *lock(&flow.last_sender);
                match last_sender {
                    Some(sender) if same_endpoint(sender, header.end) => sender,
                    _ => {
                        peer.refuse(PeerRefusal::UnknownEnd, received.from);
                        continue;
                    }
                }
            }
        };
        lock(&flow.directions[header.direction.index()])
            .counters
            .bounces_received += 1;
        let arrival = Arrival {
            payload: payload.to_vec(),
            at: received.at,
            destination,
            end: header.end,
            bounces_left: Some(header.bounces_left),
        };
        shared.arrive(flow, header.direction, arrival);
    }
}

/// The release thread: sends every packet at its release time.
fn release_loop(shared: &Shared) {
    if let Err(error) = set_minimal_timer_slack() {
        tracing::warn!(%error, "Could not lower the timer slack of the release thread");
    }
    while !shared.shutdown.load(Ordering::Relaxed) {
        {
            let mut w = lock(&shared.wake);
            w.target = None;
            w.kicked = false;
        }
        let now = now_local();
        let mut next: Option<LocalTime> = None;
        for flow in &shared.flows {
            for direction in [Direction::Forward, Direction::Reverse] {
                let mut state = lock(&flow.directions[direction.index()]);
                if let Some(t) = shared.drain(flow, direction, &mut state, now) {
                    next = Some(next.map_or(t, |n| n.min(t)));
                }
            }
        }
        let mut w = lock(&shared.wake);
        if w.kicked {
            continue;
        }
        w.target = next;
        let now = now_local();
        match next {
            None => {
                let _ = shared.wake_cv.wait_timeout(w, POLL);
            }
            Some(t) if t - now > COARSE => {
                let wait = (t - now - COARSE).as_nanos().max(0) as u64;
                let wait = Duration::from_nanos(wait).min(POLL);
                let _ = shared.wake_cv.wait_timeout(w, wait);
            }
            Some(t) => {
                drop(w);
                let chunk_end = now + FINE_CHUNK;
                if t <= chunk_end {
                    sleep_until(t, shared.spin);
                } else {
                    sleep_until(chunk_end, TimeDelta::ZERO);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn engine_seeds_differ_by_hop_flow_and_direction() {
        let mut seen = std::collections::HashSet::new();
        for hop in [Hop::A, Hop::B] {
            for flow in 0..4 {
                for d in [Direction::Forward, Direction::Reverse] {
                    assert!(seen.insert(engine_seed(7, hop, flow, d)));
                }
            }
        }
    }
}
