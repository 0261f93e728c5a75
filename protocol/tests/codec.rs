//! The `Codec` end to end: every way a packet is refused, and the counters that record it.

// Test helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used)]

use ncs_protocol::time::{LocalTime, RefTime, TimeDelta};
use ncs_protocol::wire::{FLAG_TAG, MAX_PACKET_LEN, TAG_LEN, field};
use ncs_protocol::{
    ClockRequest, Codec, CodecConfig, ControlSequence, DecodeError, Key, Message, RunControl,
    SensorSample, SeqNum,
};

const KEY: Key = Key::from_bytes([0x11; 32]);
const RUN: u32 = 0xabcd;

fn t(ms: i64) -> RefTime {
    RefTime::from_nanos(ms * 1_000_000)
}

fn sample(k: u64) -> Message {
    SensorSample {
        k,
        sampled_at: t(k as i64 * 10),
        outputs: vec![0.25, 0.5],
        actuator: None,
    }
    .into()
}

fn pair(key: Option<Key>) -> (Codec, Codec) {
    let mut a = CodecConfig::new(1, RUN);
    let mut b = CodecConfig::new(2, RUN);
    a.key = key.clone();
    b.key = key;
    (Codec::new(a), Codec::new(b))
}

/// Encodes to node 2, the receiver of [`pair`].
fn encode(codec: &mut Codec, message: &Message, now: RefTime) -> Vec<u8> {
    let mut buf = [0u8; MAX_PACKET_LEN];
    codec.encode_to(message, 2, now, &mut buf).unwrap().to_vec()
}

#[test]
fn sequence_numbers_advance_per_packet_and_only_on_success() {
    let (mut a, _) = pair(None);
    assert_eq!(a.next_seq(), SeqNum(0));
    encode(&mut a, &sample(1), t(10));
    encode(&mut a, &sample(2), t(20));
    assert_eq!(a.next_seq(), SeqNum(2));
    let bad: Message = SensorSample {
        k: 3,
        sampled_at: t(30),
        outputs: vec![f64::NAN],
        actuator: None,
    }
    .into();
    let mut buf = [0u8; MAX_PACKET_LEN];
    assert!(a.encode_to(&bad, 2, t(30), &mut buf).is_err());
    assert_eq!(a.next_seq(), SeqNum(2));
}

#[test]
fn authenticated_round_trip_and_replay() {
    let (mut a, mut b) = pair(Some(KEY));
    let p1 = encode(&mut a, &sample(1), t(10));
    let p2 = encode(&mut a, &sample(2), t(20));
    // Reordered: 2 before 1, both accepted once.
    let r2 = b.decode(&p2, t(21)).unwrap();
    assert_eq!(r2.message, sample(2));
    assert_eq!(r2.header.seq, SeqNum(1));
    assert!(r2.header.tagged);
    assert_eq!(b.decode(&p1, t(22)).unwrap().message, sample(1));
    assert_eq!(
        b.decode(&p1, t(23)),
        Err(DecodeError::Replayed { sender: 1, seq: 0 })
    );
    assert_eq!(b.counters().accepted, 2);
    assert_eq!(b.counters().replayed, 1);
}

#[test]
fn packets_behind_the_window_are_too_old() {
    let (mut a, mut b) = pair(Some(KEY));
    let old = encode(&mut a, &sample(0), t(0));
    for k in 1..=128 {
        let p = encode(&mut a, &sample(k), t(0));
        b.decode(&p, t(0)).unwrap();
    }
    assert_eq!(
        b.decode(&old, t(0)),
        Err(DecodeError::TooOld { sender: 1, seq: 0 })
    );
    assert_eq!(b.counters().too_old, 1);
}

#[test]
fn sequence_numbers_wrap_without_loss() {
    let mut a = Codec::new(
        CodecConfig::new(1, RUN)
            .with_key(KEY)
            .with_initial_seq(SeqNum(u32::MAX - 2)),
    );
    let mut b = Codec::new(CodecConfig::new(2, RUN).with_key(KEY));
    let packets: Vec<_> = (0..6).map(|k| encode(&mut a, &sample(k), t(1))).collect();
    assert_eq!(a.next_seq(), SeqNum(3));
    // Delivered out of order across the wrap: all accepted, then all duplicates.
    for i in [1, 0, 3, 2, 5, 4] {
        b.decode(&packets[i], t(1)).unwrap();
    }
    for p in &packets {
        assert!(matches!(
            b.decode(p, t(1)),
            Err(DecodeError::Replayed { .. })
        ));
    }
    assert_eq!(b.counters().accepted, 6);
    assert_eq!(b.counters().replayed, 6);
}

#[test]
fn key_policy_is_enforced() {
    let (mut plain, _) = pair(None);
    let (mut keyed, _) = pair(Some(KEY));
    let mut receiver = Codec::new(CodecConfig::new(2, RUN).with_key(KEY));
    let mut keyless = Codec::new(CodecConfig::new(2, RUN));

    let untagged = encode(&mut plain, &sample(1), t(10));
    assert_eq!(
        receiver.decode(&untagged, t(10)),
        Err(DecodeError::MissingTag)
    );

    let tagged = encode(&mut keyed, &sample(1), t(10));
    assert_eq!(
        keyless.decode(&tagged, t(10)),
        Err(DecodeError::UnexpectedTag)
    );

    // Any changed bit anywhere (header, body, tag) breaks the tag; clearing the tag flag
    // turns the packet into one that lacks a tag.
    for i in 0..tagged.len() {
        let mut forged = tagged.clone();
        forged[i] ^= 0x04;
        let r = receiver.decode(&forged, t(10));
        match i {
            0 | 1 => assert!(matches!(r, Err(DecodeError::BadMagic { .. }))),
            field::VERSION => assert!(matches!(r, Err(DecodeError::UnsupportedVersion { .. }))),
            field::KIND => assert!(matches!(r, Err(DecodeError::UnknownKind { .. }))),
            field::FLAGS => assert!(matches!(r, Err(DecodeError::ReservedFlags { .. }))),
            _ => assert_eq!(r, Err(DecodeError::BadTag), "byte {i}"),
        }
    }
    let mut stripped = tagged.clone();
    stripped[field::FLAGS] &= !FLAG_TAG;
    assert_eq!(
        receiver.decode(&stripped, t(10)),
        Err(DecodeError::MissingTag)
    );
    stripped.truncate(tagged.len() - TAG_LEN);
    assert_eq!(
        receiver.decode(&stripped, t(10)),
        Err(DecodeError::MissingTag)
    );

    // A packet tagged with another key.
    let mut other = Codec::new(CodecConfig::new(1, RUN).with_key(Key::from_bytes([0x22; 32])));
    let wrong_key = encode(&mut other, &sample(1), t(10));
    assert_eq!(receiver.decode(&wrong_key, t(10)), Err(DecodeError::BadTag));

    // Only after all of that does the genuine packet get in.
    assert_eq!(receiver.decode(&tagged, t(10)).unwrap().message, sample(1));
    let c = receiver.counters();
    assert_eq!(c.missing_tag, 3);
    assert_eq!(c.bad_tag, (tagged.len() - 5) as u64 + 1);
    assert_eq!(c.unauthenticated(), c.missing_tag + c.bad_tag);
    assert_eq!(keyless.counters().unexpected_tag, 1);
}

#[test]
fn a_failed_packet_does_not_burn_its_sequence_number() {
    let (mut a, mut b) = pair(Some(KEY));
    let p = encode(&mut a, &sample(1), t(10));
    // Too early for the receiver: stale, not recorded in the window.
    assert!(matches!(
        b.decode(&p, t(5_000)),
        Err(DecodeError::Stale { .. })
    ));
    assert!(b.decode(&p, t(10)).is_ok());
}

#[test]
fn run_id_is_checked_unless_any_run_is_accepted() {
    let mut a = Codec::new(CodecConfig::new(1, 99));
    let mut b = Codec::new(CodecConfig::new(2, RUN));
    let mut any = Codec::new(CodecConfig::new(2, RUN).accepting_any_run());
    let p = encode(&mut a, &sample(1), t(10));
    assert_eq!(
        b.decode(&p, t(10)),
        Err(DecodeError::WrongRun {
            expected: RUN,
            found: 99
        })
    );
    assert_eq!(any.decode(&p, t(10)).unwrap().header.run_id, 99);
    assert_eq!(b.counters().wrong_run, 1);
}

#[test]
fn freshness_bound_applies_both_ways_but_not_to_clock_messages() {
    let (mut a, mut b) = pair(Some(KEY));
    let bound = CodecConfig::DEFAULT_FRESHNESS;
    let p = encode(&mut a, &sample(1), t(10_000));
    assert_eq!(
        b.decode(&p, t(11_001)),
        Err(DecodeError::Stale {
            age: TimeDelta::from_millis(1_001),
            bound
        })
    );
    assert_eq!(
        b.decode(&p, t(8_999)),
        Err(DecodeError::Stale {
            age: TimeDelta::from_millis(-1_001),
            bound
        })
    );
    assert!(b.decode(&p, t(11_000)).is_ok());
    assert_eq!(b.counters().stale, 2);

    // A clock request stamped with an unsynchronised clock, an hour off, still gets through.
    let request: Message = ClockRequest {
        t1: LocalTime::from_nanos(42),
    }
    .into();
    let q = encode(&mut a, &request, t(3_600_000));
    assert_eq!(b.decode(&q, t(10)).unwrap().message, request);

    // Without a bound, anything goes.
    let mut lax = Codec::new(CodecConfig::new(2, RUN).with_key(KEY).with_freshness(None));
    assert!(lax.decode(&p, t(1_000_000)).is_ok());
}

#[test]
fn run_control_and_plans_travel_too() {
    let (mut a, mut b) = pair(Some(KEY));
    let start: Message = RunControl::Start {
        epoch: t(1_000),
        period: TimeDelta::from_millis(10),
    }
    .into();
    let plan: Message = ControlSequence::from_steps(5, 6, &[&[1.0], &[2.0], &[3.0]]).into();
    for m in [start, plan, RunControl::EmergencyStop.into()] {
        let p = encode(&mut a, &m, t(500));
        assert_eq!(b.decode(&p, t(501)).unwrap().message, m);
    }
}

#[test]
fn a_packet_for_one_node_is_refused_by_every_other() {
    // The attack of a captured command replayed to another node: a Hold to the sensor (2),
    // replayed to the actuator (4), which keeps its own replay window and has never seen it.
    let mut supervisor = Codec::new(CodecConfig::new(0xFFFE, RUN).with_key(KEY));
    let mut sensor = Codec::new(CodecConfig::new(2, RUN).with_key(KEY));
    let mut actuator = Codec::new(CodecConfig::new(4, RUN).with_key(KEY));
    let hold = encode(&mut supervisor, &RunControl::Hold.into(), t(10));
    assert_eq!(
        actuator.decode(&hold, t(400)),
        Err(DecodeError::Misdirected {
            expected: 4,
            found: 2
        })
    );
    assert_eq!(actuator.counters().misdirected, 1);
    assert!(sensor.decode(&hold, t(11)).is_ok());
    // Rewriting the destination breaks the tag.
    let mut retargeted = hold.clone();
    retargeted[field::DESTINATION].copy_from_slice(&4u16.to_le_bytes());
    assert_eq!(
        actuator.decode(&retargeted, t(400)),
        Err(DecodeError::BadTag)
    );
}

#[test]
fn routes_give_destinations_and_bind_senders_to_kinds() {
    use ncs_protocol::EncodeError;
    use ncs_protocol::wire::MessageKind;
    let mut controller = Codec::new(
        CodecConfig::new(3, RUN)
            .with_key(KEY)
            .sending(MessageKind::ControlSequence, 4),
    );
    let mut actuator = Codec::new(
        CodecConfig::new(4, RUN)
            .with_key(KEY)
            .accepting(MessageKind::ControlSequence, 3)
            .accepting(MessageKind::RunControl, 0xFFFE),
    );
    let plan: Message = ControlSequence::from_steps(5, 6, &[&[1.0]]).into();
    let mut buf = [0u8; MAX_PACKET_LEN];
    let p = controller.encode(&plan, t(10), &mut buf).unwrap().to_vec();
    let received = actuator.decode(&p, t(11)).unwrap();
    assert_eq!(
        (received.header.sender, received.header.destination),
        (3, 4)
    );
    // No route for reports: the codec will not guess one.
    let report: Message = RunControl::Stop.into();
    assert_eq!(
        controller.encode(&report, t(10), &mut buf),
        Err(EncodeError::NoDestination {
            kind: MessageKind::RunControl
        })
    );
    // Run control from the controller, and a plan from the sensor, are refused.
    let stop = controller
        .encode_to(&report, 4, t(12), &mut buf)
        .unwrap()
        .to_vec();
    assert_eq!(
        actuator.decode(&stop, t(12)),
        Err(DecodeError::UnexpectedSender {
            kind: MessageKind::RunControl,
            sender: 3
        })
    );
    let mut sensor = Codec::new(CodecConfig::new(2, RUN).with_key(KEY));
    let forged = sensor
        .encode_to(&plan, 4, t(13), &mut buf)
        .unwrap()
        .to_vec();
    assert!(matches!(
        actuator.decode(&forged, t(13)),
        Err(DecodeError::UnexpectedSender { sender: 2, .. })
    ));
    assert_eq!(actuator.counters().unexpected_sender, 2);
}

#[test]
fn garbage_is_counted_by_cause() {
    let (_, mut b) = pair(None);
    assert!(matches!(
        b.decode(&[], t(0)),
        Err(DecodeError::Truncated { part: "header" })
    ));
    assert!(matches!(
        b.decode(&[0u8; MAX_PACKET_LEN + 1], t(0)),
        Err(DecodeError::Oversize { .. })
    ));
    assert!(matches!(
        b.decode(&[0u8; 40], t(0)),
        Err(DecodeError::BadMagic { .. })
    ));
    // A valid header with a body that has a trailing byte.
    let (mut a, _) = pair(None);
    let mut p = encode(&mut a, &sample(1), t(10));
    p.push(0);
    assert_eq!(
        b.decode(&p, t(10)),
        Err(DecodeError::TrailingBytes { count: 1 })
    );
    // A body whose last output is NaN (no key, so nothing else stops it); the body ends
    // with the output and the relayed report's tag (none).
    let mut p = encode(&mut a, &sample(1), t(10));
    let len = p.len();
    p[len - 9..len - 1].copy_from_slice(&f64::NAN.to_le_bytes());
    assert_eq!(
        b.decode(&p, t(10)),
        Err(DecodeError::NonFinite {
            field: "outputs",
            index: 1
        })
    );
    // A body announcing 17 outputs.
    let mut p = encode(&mut a, &sample(1), t(10));
    let count_at = p.len() - 18;
    assert_eq!(p[count_at], 2);
    p[count_at] = 17;
    assert_eq!(
        b.decode(&p, t(10)),
        Err(DecodeError::TooLong {
            field: "outputs",
            len: 17,
            max: 16
        })
    );
    // An invalid run-control command.
    let mut p = encode(&mut a, &RunControl::Stop.into(), t(10));
    let last = p.len() - 1;
    p[last] = 9;
    assert_eq!(
        b.decode(&p, t(10)),
        Err(DecodeError::InvalidField { field: "command" })
    );
    let c = b.counters();
    assert_eq!(
        (
            c.truncated,
            c.oversize,
            c.bad_magic,
            c.trailing_bytes,
            c.non_finite,
            c.too_long,
            c.invalid_field
        ),
        (1, 1, 1, 1, 1, 1, 1)
    );
    assert_eq!(c.dropped(), 7);
    assert_eq!(c.accepted, 0);
}
