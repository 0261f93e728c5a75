//! Packet sizes, as published in `docs/protocol.md`.
//!
//! Budgets from the project's issue: a 2-output sensor packet within 64 bytes including the
//! tag, a 15-step x 2-input plan within 300 bytes, nothing over 1472 bytes (the thesis used 34
//! and 270 bytes without any envelope or authentication).

// Test helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used)]

use ncs_protocol::messages::limits::{MAX_OUTPUTS, MAX_STEPS};
use ncs_protocol::time::{LocalTime, RefTime, TimeDelta};
use ncs_protocol::wire::{HEADER_LEN, MAX_PACKET_LEN, TAG_LEN};
use ncs_protocol::{
    ActuatorCounters, ActuatorReport, AppliedSource, ClockReply, ClockRequest, ControlSequence,
    EncodeError, Envelope, Key, Message, RunControl, SensorSample, SeqNum, decode_packet,
    encode_packet,
};

const KEY: Key = Key::from_bytes([0x5a; 32]);

fn size(message: &Message, timestamp: RefTime, tagged: bool) -> usize {
    let envelope = Envelope {
        sender: 3,
        destination: 4,
        run_id: 1,
        seq: SeqNum(u32::MAX),
        timestamp,
    };
    let mut buf = [0u8; MAX_PACKET_LEN];
    let key = tagged.then_some(&KEY);
    let n = encode_packet(&envelope, message, key, &mut buf).unwrap();
    // Whatever encodes, decodes to the same message.
    assert_eq!(&decode_packet(&buf[..n], key).unwrap().1, message);
    n
}

/// (untagged, tagged)
fn sizes(message: impl Into<Message>, timestamp: RefTime) -> (usize, usize) {
    let m = message.into();
    let pair = (size(&m, timestamp, false), size(&m, timestamp, true));
    assert_eq!(pair.0 + TAG_LEN, pair.1);
    pair
}

fn sensor(k: u64, offset_ns: i64, outputs: usize) -> (usize, usize) {
    let t = RefTime::from_nanos(3_600_000_000_000);
    sizes(
        SensorSample {
            k,
            sampled_at: t + TimeDelta::from_nanos(offset_ns),
            outputs: vec![1.0; outputs],
            actuator: None,
        },
        t,
    )
}

#[test]
fn a_relayed_report_of_two_inputs_adds_25_bytes() {
    let t = RefTime::from_nanos(3_600_000_000_000);
    let pair = sizes(
        SensorSample {
            k: 360_000,
            sampled_at: t - TimeDelta::from_nanos(50_000),
            outputs: vec![1.0; 2],
            actuator: Some(ncs_protocol::RelayedReport {
                step: 359_999,
                applied: vec![0.5; 2],
                tau_ca: Some(TimeDelta::from_millis(90)),
            }),
        },
        t,
    );
    assert_eq!(pair, (74, 90));
}

#[test]
fn header_is_25_bytes() {
    assert_eq!(HEADER_LEN, 25);
}

#[test]
fn sensor_packet_with_two_outputs_fits_67_bytes_with_tag() {
    // Typical: k < 2^21 (5.8 h at 10 ms), sampled within 1 ms of sending; one byte says that
    // no actuator report is relayed.
    assert_eq!(sensor(360_000, -50_000, 2), (49, 65));
    assert_eq!(sensor(0, 0, 2), (45, 61));
    // The guaranteed envelope: k < 2^28 (31 days at 10 ms) and |offset| <= 2^27 ns (134 ms).
    for k in [0, (1 << 21) - 1, 1 << 21, (1 << 28) - 1] {
        for offset in [-(1 << 27), -1, 0, 1, (1 << 27) - 1] {
            let (plain, tagged) = sensor(k, offset, 2);
            assert!(tagged <= 67, "k={k} offset={offset}: {tagged} bytes");
            assert!(plain <= 51);
        }
    }
    assert_eq!(sensor((1 << 28) - 1, -(1 << 27), 2), (51, 67));
    // Outside it, the worst case (both varints at 10 bytes) is 79 bytes.
    assert_eq!(sensor(u64::MAX, i64::MIN, 2), (63, 79));
    // The largest sensor packet.
    assert_eq!(sensor(u64::MAX, i64::MIN, MAX_OUTPUTS), (175, 191));
}

fn plan(computed_at: u64, lead: u64, steps: usize, m: u8) -> (usize, usize) {
    let p = ControlSequence {
        computed_at,
        first_step: computed_at + lead,
        inputs_per_step: m,
        inputs: vec![-0.5; steps * usize::from(m)],
    };
    sizes(p, RefTime::from_nanos(1))
}

#[test]
fn fifteen_step_two_input_plan_fits_300_bytes_with_tag() {
    // Typical: computed_at < 2^21, lead < 128.
    assert_eq!(plan(360_000, 1, 15, 2), (271, 287));
    // Any computed_at and lead: still within 300.
    assert_eq!(plan(u64::MAX - 65_535, 65_535, 15, 2), (280, 296));
    // One step, the thesis's minimal packet (46 bytes there).
    assert_eq!(plan(360_000, 0, 1, 2), (47, 63));
    // Each extra step costs 16 bytes, as in the thesis.
    assert_eq!(plan(360_000, 0, 2, 2).0 - plan(360_000, 0, 1, 2).0, 16);
}

#[test]
fn nothing_exceeds_one_datagram() {
    // 64 steps of 2 inputs fit, in the worst case.
    let (_, tagged) = plan(u64::MAX - 65_535, 65_535, MAX_STEPS, 2);
    assert_eq!(tagged, 1081);
    // The largest plan that fits with a tag in the worst case holds 174 values.
    let worst = |values: usize| ControlSequence {
        computed_at: u64::MAX - 65_535,
        first_step: u64::MAX,
        inputs_per_step: 1,
        inputs: vec![0.0; values],
    };
    let envelope = Envelope {
        sender: 0,
        destination: 0,
        run_id: 0,
        seq: SeqNum(0),
        timestamp: RefTime::default(),
    };
    let mut buf = [0u8; 2 * MAX_PACKET_LEN];
    let n = encode_packet(&envelope, &worst(64).into(), Some(&KEY), &mut buf).unwrap();
    assert!(n <= MAX_PACKET_LEN);
    // m = 3, 58 steps = 174 values: fits; 59 steps does not.
    let m3 = |steps: usize| ControlSequence {
        computed_at: u64::MAX - 65_535,
        first_step: u64::MAX,
        inputs_per_step: 3,
        inputs: vec![0.0; steps * 3],
    };
    let n = encode_packet(&envelope, &m3(58).into(), Some(&KEY), &mut buf).unwrap();
    assert_eq!(n, 1449);
    assert_eq!(
        encode_packet(&envelope, &m3(59).into(), Some(&KEY), &mut buf),
        Err(EncodeError::Oversize {
            kind: ncs_protocol::wire::MessageKind::ControlSequence,
            len: 1473,
            max: MAX_PACKET_LEN
        })
    );
    // A buffer of MAX_PACKET_LEN is always enough for what may be sent.
    let mut exact = [0u8; MAX_PACKET_LEN];
    assert!(encode_packet(&envelope, &m3(58).into(), Some(&KEY), &mut exact).is_ok());
    let mut small = [0u8; 100];
    assert_eq!(
        encode_packet(&envelope, &m3(58).into(), Some(&KEY), &mut small),
        Err(EncodeError::BufferTooSmall)
    );
}

#[test]
fn other_messages() {
    let report = ActuatorReport {
        step: 360_000,
        applied: vec![4.5, -0.5],
        source: AppliedSource::FreshSlot,
        newest_plan: Some(359_998),
        tau_ca: Some(TimeDelta::from_millis(20)),
        buffer_depth: 12,
        counters: ActuatorCounters {
            plans_received: 359_000,
            plans_discarded: 120,
            slots_missed: 40,
        },
    };
    assert_eq!(sizes(report, RefTime::default()), (61, 77));
    // Client local clock 3 h after boot.
    let t1 = LocalTime::from_nanos(10_800_000_000_000);
    assert_eq!(sizes(ClockRequest { t1 }, RefTime::default()), (32, 48));
    let t3 = RefTime::from_nanos(10_800_005_000_000);
    let reply = ClockReply {
        t1,
        t2: t3 - TimeDelta::from_micros(20),
        t3,
    };
    assert_eq!(sizes(reply, t3), (36, 52));
    let start = RunControl::Start {
        epoch: RefTime::from_nanos(10_900_000_000_000),
        period: TimeDelta::from_millis(10),
    };
    assert_eq!(sizes(start, RefTime::default()), (37, 53));
    assert_eq!(
        sizes(RunControl::EmergencyStop, RefTime::default()),
        (26, 42)
    );
}
