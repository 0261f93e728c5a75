//! The juggling socket against datagrams a genuine peer hop would never send: a stranger's
//! (the reflector and injection attack), headers with more bounces than the path's juggle
//! count (the ping-pong), and reverse packets naming an end node that is not the flow's last
//! sender. Each is dropped, counted by cause, and reaches nobody; the same datagram from the
//! peer, well-formed, is delivered, so every test would also catch a relay that drops all.
//!
//! The test plays the peer hop with a socket of its own, so nothing here bounces forever;
//! every wait is bounded and every socket is on loopback with a kernel-chosen port.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use ncs_shell::relay::hop_header::HopHeader;
use ncs_shell::relay::{
    Direction, FlowConfig, JuggleConfig, PathImpairment, Relay, RelayConfig, RelaySnapshot,
};
use netem_relay::Profile;

/// Generous bound for a datagram that should arrive (nothing here measures time).
const ARRIVES: Duration = Duration::from_secs(5);
/// How long a datagram that must not arrive is waited for, after the relay counted it.
const QUIET: Duration = Duration::from_millis(300);
/// The paths' juggle count.
const JUGGLE: u32 = 3;

fn socket() -> UdpSocket {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(ARRIVES)).unwrap();
    s
}

/// A relay (hop A) whose peer is `peer`, its one flow forwarding to `forward`, both paths
/// juggling [`JUGGLE`] times.
fn relay(peer: &UdpSocket, forward: &UdpSocket) -> Relay {
    let path = PathImpairment {
        profile: Profile::default(),
        schedule: None,
        juggle: JUGGLE,
    };
    let mut config = RelayConfig::new(vec![FlowConfig {
        name: "up".into(),
        listen: "127.0.0.1:0".parse().unwrap(),
        forward: forward.local_addr().unwrap(),
        forward_path: path.clone(),
        reverse_path: path,
    }]);
    config.juggle = Some(JuggleConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        peer: peer.local_addr().unwrap(),
    });
    Relay::start(config).unwrap()
}

fn hop_packet(direction: Direction, bounces_left: u16, end: SocketAddr, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    HopHeader {
        direction,
        bounces_left,
        flow: 0,
        end,
    }
    .emit(payload, &mut out);
    out
}

/// Waits until `done` holds for the relay's counters.
fn counted(relay: &Relay, what: &str, done: impl Fn(&RelaySnapshot) -> bool) -> RelaySnapshot {
    let deadline = Instant::now() + ARRIVES;
    loop {
        let snapshot = relay.snapshot();
        if done(&snapshot) {
            return snapshot;
        }
        assert!(Instant::now() < deadline, "{what}: {snapshot:#?}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The next datagram on `socket`, if one comes within `wait`.
fn next_datagram(socket: &UdpSocket, wait: Duration) -> Option<(Vec<u8>, SocketAddr)> {
    socket.set_read_timeout(Some(wait)).unwrap();
    let mut buf = [0u8; 2048];
    let (len, from) = socket.recv_from(&mut buf).ok()?;
    Some((buf[..len].to_vec(), from))
}

#[test]
fn a_hop_packet_from_a_stranger_is_dropped_counted_and_reaches_nobody() {
    let (peer, forward, stranger, victim) = (socket(), socket(), socket(), socket());
    let relay = relay(&peer, &forward);
    let juggle = relay.juggle_addr().unwrap();
    let victim_addr = victim.local_addr().unwrap();
    // An injection into the flow (forward, due now) and a reflection (reverse, to a victim).
    let inject = hop_packet(Direction::Forward, 0, victim_addr, b"injected");
    let reflect = hop_packet(Direction::Reverse, 0, victim_addr, b"reflected");
    stranger.send_to(&inject, juggle).unwrap();
    stranger.send_to(&reflect, juggle).unwrap();
    let s = counted(&relay, "two refusals", |s| {
        s.juggle.as_ref().unwrap().not_from_peer == 2
    });
    assert_eq!(
        next_datagram(&forward, QUIET),
        None,
        "reached the forward address"
    );
    assert_eq!(
        next_datagram(&victim, QUIET),
        None,
        "reflected to the victim"
    );
    assert_eq!(
        next_datagram(&stranger, QUIET),
        None,
        "answered the stranger"
    );
    let flow = &s.flows[0];
    assert_eq!(flow.last_sender, None, "replies redirected");
    assert_eq!(flow.forward_path.engine.arrivals, 0);
    assert_eq!(flow.forward_path.bounces_received(), 0);

    // The same injection from the peer is a genuine last bounce: delivered, header stripped.
    peer.send_to(&inject, juggle).unwrap();
    let (payload, _) = next_datagram(&forward, ARRIVES).expect("the peer's packet");
    assert_eq!(payload, b"injected");
    let s = relay.shutdown();
    let j = s.juggle.unwrap();
    assert_eq!((j.received, j.not_from_peer), (3, 2));
    assert_eq!(s.flows[0].forward_path.delivered(), 1);
}

#[test]
fn a_hop_header_with_more_bounces_than_the_juggle_count_is_refused() {
    let (peer, forward) = (socket(), socket());
    let relay = relay(&peer, &forward);
    let juggle = relay.juggle_addr().unwrap();
    let client: SocketAddr = "127.0.0.1:9".parse().unwrap();
    // The entry hop made the first of JUGGLE bounces: a genuine header carries at most
    // JUGGLE - 1. 65 535 is the ping-pong of the attack.
    for bounces in [65_535, JUGGLE as u16] {
        peer.send_to(
            &hop_packet(Direction::Forward, bounces, client, b"pong"),
            juggle,
        )
        .unwrap();
    }
    let s = counted(&relay, "two refusals", |s| {
        s.juggle.as_ref().unwrap().too_many_bounces == 2
    });
    assert_eq!(next_datagram(&peer, QUIET), None, "bounced back");
    assert_eq!(next_datagram(&forward, QUIET), None, "delivered");
    assert_eq!(s.flows[0].forward_path.engine.arrivals, 0);

    // JUGGLE - 1 left: taken, and bounced back with one fewer.
    let most = JUGGLE as u16 - 1;
    peer.send_to(&hop_packet(Direction::Forward, most, client, b"ok"), juggle)
        .unwrap();
    let (bounce, _) = next_datagram(&peer, ARRIVES).expect("the bounce back");
    let (header, payload) = HopHeader::parse(&bounce).unwrap();
    assert_eq!((header.bounces_left, payload), (most - 1, &b"ok"[..]));
    assert_eq!(relay.shutdown().juggle.unwrap().too_many_bounces, 2);
}

#[test]
fn a_reverse_hop_packet_naming_another_address_is_never_delivered_there() {
    let (peer, forward, client, victim) = (socket(), socket(), socket(), socket());
    let relay = relay(&peer, &forward);
    let juggle = relay.juggle_addr().unwrap();
    let client_addr = client.local_addr().unwrap();
    let victim_addr = victim.local_addr().unwrap();
    // Before anyone sent, no reverse packet has anywhere to go.
    peer.send_to(
        &hop_packet(Direction::Reverse, 0, client_addr, b"early"),
        juggle,
    )
    .unwrap();
    counted(&relay, "refused: no sender yet", |s| {
        s.juggle.as_ref().unwrap().unknown_end == 1
    });
    // The client sends: the relay bounces its datagram to the peer, and knows the sender.
    let listen = relay.flow_addresses()[0].1;
    client.send_to(b"request", listen).unwrap();
    let (bounce, _) = next_datagram(&peer, ARRIVES).expect("the first bounce");
    assert_eq!(HopHeader::parse(&bounce).unwrap().0.end, client_addr);
    // A reverse packet from the peer naming the victim: dropped, counted.
    peer.send_to(
        &hop_packet(Direction::Reverse, 0, victim_addr, b"reflected"),
        juggle,
    )
    .unwrap();
    counted(&relay, "refused: not the last sender", |s| {
        s.juggle.as_ref().unwrap().unknown_end == 2
    });
    assert_eq!(
        next_datagram(&victim, QUIET),
        None,
        "delivered to the victim"
    );
    // Naming the last sender: delivered to it.
    peer.send_to(
        &hop_packet(Direction::Reverse, 0, client_addr, b"reply"),
        juggle,
    )
    .unwrap();
    let (payload, from) = next_datagram(&client, ARRIVES).expect("the reply");
    assert_eq!((payload.as_slice(), from), (&b"reply"[..], listen));
    let s = relay.shutdown();
    assert_eq!(s.juggle.unwrap().unknown_end, 2);
    assert_eq!(s.flows[0].reverse_path.delivered(), 1);
}
