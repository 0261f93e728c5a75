//! The test vectors published in `docs/protocol.md`, byte for byte.
//!
//! If one of these fails, the wire format changed: bump `wire::VERSION` and update the document
//! (and `examples/vectors.rs`, which prints them).

// Test helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used)]

use ncs_protocol::time::{LocalTime, RefTime, TimeDelta};
use ncs_protocol::wire::MAX_PACKET_LEN;
use ncs_protocol::{
    ClockReply, ControlSequence, Envelope, Key, Message, NodeHealth, RunControl, SensorSample,
    SeqNum, Telemetry, TelemetryPoint, decode_packet, encode_packet,
};

fn vector_key() -> Key {
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = i as u8;
    }
    Key::from_bytes(k)
}

fn envelope() -> Envelope {
    Envelope {
        sender: 1,
        destination: 2,
        run_id: 0x2026_1212,
        seq: SeqNum(7),
        timestamp: RefTime::from_nanos(10_000_000_000),
    }
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn check(message: Message, untagged: &str, tagged: &str) {
    let key = vector_key();
    let mut buf = [0u8; MAX_PACKET_LEN];
    for (key, expected) in [(None, untagged), (Some(&key), tagged)] {
        let n = encode_packet(&envelope(), &message, key, &mut buf).unwrap();
        assert_eq!(
            &buf[..n],
            &unhex(expected)[..],
            "{message:?} key={}",
            key.is_some()
        );
        let (header, back) = decode_packet(&unhex(expected), key).unwrap();
        assert_eq!(back, message);
        assert_eq!(header.seq, SeqNum(7));
        assert_eq!(header.tagged, key.is_some());
    }
}

#[test]
fn sensor_sample_vector() {
    check(
        SensorSample {
            k: 1000,
            sampled_at: RefTime::from_nanos(10_000_000_000 - 2_500),
            outputs: vec![12.5, -3.25],
            actuator: None,
        }
        .into(),
        "4e4303010001000200121226200700000000e40b5402000000e80787270200000000000029400000000000000ac000",
        "4e4303010101000200121226200700000000e40b5402000000e80787270200000000000029400000000000000ac0002193686f076211214f0286ea8ace91b9",
    );
}

#[test]
fn control_sequence_vector() {
    check(
        ControlSequence::from_steps(998, 1000, &[&[1.0, -1.0], &[0.5, -0.5]]).into(),
        "4e4303020001000200121226200700000000e40b5402000000e607020204000000000000f03f000000000000f0bf000000000000e03f000000000000e0bf",
        "4e4303020101000200121226200700000000e40b5402000000e607020204000000000000f03f000000000000f0bf000000000000e03f000000000000e0bf38093fa15b8b44c370471329e6c1f8fe",
    );
}

#[test]
fn clock_reply_vector() {
    check(
        ClockReply {
            t1: LocalTime::from_nanos(4_999_000_000),
            t2: RefTime::from_nanos(9_999_999_900),
            t3: RefTime::from_nanos(10_000_000_000),
        }
        .into(),
        "4e4303110001000200121226200700000000e40b540200000080bfb59f25c70100",
        "4e4303110101000200121226200700000000e40b540200000080bfb59f25c7010037f773b2cc7ac9fa8d06986405f76348",
    );
}

#[test]
fn run_control_start_vector() {
    check(
        RunControl::Start {
            epoch: RefTime::from_nanos(20_000_000_000),
            period: TimeDelta::from_millis(10),
        }
        .into(),
        "4e4303200001000200121226200700000000e40b54020000000080a0be81950180dac409",
        "4e4303200101000200121226200700000000e40b54020000000080a0be81950180dac409f643046a4114bd7f57a5d120c13f592d",
    );
}

#[test]
fn telemetry_vector() {
    check(
        Telemetry {
            epoch: RefTime::from_nanos(0),
            law: "pid".into(),
            points: vec![TelemetryPoint {
                k: 1000,
                at: RefTime::from_nanos(10_000_000_000),
                y: vec![9.5],
                r: vec![10.0],
                u: vec![0.25],
                tau_sc: Some(TimeDelta::from_micros(20)),
                tau_ca: None,
            }],
            samples_lost: 3,
            plans_lost: 4,
            health: NodeHealth {
                lateness_p99_ns: 48_000,
                deadline_misses: 1,
                sync_bound_ns: Some(7_000),
            },
            dropped: 0,
            parameters: None,
            supervision: None,
            attributes: Vec::new(),
        }
        .into(),
        "4e4303300001000200121226200700000000e40b5402000000ff8fdfc04a0370696401e8070001000000000000234001000000000000244001000000000000d03f01c0b80200030480f7020101d83600000000",
        "4e4303300101000200121226200700000000e40b5402000000ff8fdfc04a0370696401e8070001000000000000234001000000000000244001000000000000d03f01c0b80200030480f7020101d8360000000097e0a66a444891091ad9714abc55627e",
    );
}
