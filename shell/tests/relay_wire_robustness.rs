//! The daemon's and netprobe's parsers on arbitrary bytes: never a panic, and what is emitted
//! parses back to itself.

use std::net::{IpAddr, SocketAddr};

use ncs_protocol::time::{LocalTime, TimeDelta};
use ncs_shell::relay::Direction;
use ncs_shell::relay::hop_header::HopHeader;
use netem_relay::probe::{OneWayBasis, ProbeConfig, ProbePacket, ProbeSession, reflect};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 512,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x6a75_6767),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn parsers_never_panic_on_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..96)) {
        let _ = HopHeader::parse(&bytes);
        let _ = ProbePacket::parse(&bytes);
        let mut copy = bytes.clone();
        let _ = reflect(&mut copy, 1, 2);
        let config = ProbeConfig {
            targets: vec!["a".into()],
            interval: TimeDelta::from_millis(1),
            count: 3,
            size: 40,
            one_way: OneWayBasis::SharedClock,
        };
        let mut session = ProbeSession::new(config, LocalTime::from_nanos(0)).unwrap();
        let _ = session.poll_send(LocalTime::from_nanos(5_000_000));
        let _ = session.handle_reply(LocalTime::from_nanos(6_000_000), &bytes);
    }

    #[test]
    fn hop_headers_round_trip(
        reverse in any::<bool>(),
        bounces_left in any::<u16>(),
        flow in any::<u16>(),
        v6 in any::<bool>(),
        ip in any::<[u8; 16]>(),
        port in any::<u16>(),
        payload in proptest::collection::vec(any::<u8>(), 0..64),
    ) {
        let ip = if v6 {
            IpAddr::from(ip)
        } else {
            IpAddr::from([ip[0], ip[1], ip[2], ip[3]])
        };
        let header = HopHeader {
            direction: if reverse { Direction::Reverse } else { Direction::Forward },
            bounces_left,
            flow,
            end: SocketAddr::new(ip, port),
        };
        let mut out = Vec::new();
        header.emit(&payload, &mut out);
        prop_assert_eq!(out.len(), header.len() + payload.len());
        let (parsed, rest) = HopHeader::parse(&out).unwrap();
        prop_assert_eq!(parsed, header);
        prop_assert_eq!(rest, &payload[..]);
    }
}
