//! Print the test vectors of `docs/protocol.md`: the exact bytes of a few packets, with and
//! without a tag, for checking another implementation against this one.
//!
//! `cargo run -p ncs-protocol --example vectors`

use ncs_protocol::time::{LocalTime, RefTime, TimeDelta};
use ncs_protocol::wire::MAX_PACKET_LEN;
use ncs_protocol::{
    ClockReply, ControlSequence, Envelope, Key, Message, RunControl, SensorSample, SeqNum,
    encode_packet,
};

/// The key of the vectors: bytes 0x00, 0x01, ..., 0x1f.
fn vector_key() -> Key {
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = i as u8;
    }
    Key::from_bytes(k)
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn main() {
    let envelope = Envelope {
        sender: 1,
        run_id: 0x2026_1212,
        seq: SeqNum(7),
        timestamp: RefTime::from_nanos(10_000_000_000),
    };
    let vectors: [(&str, Message); 4] = [
        (
            "SensorSample",
            SensorSample {
                k: 1000,
                sampled_at: RefTime::from_nanos(10_000_000_000 - 2_500),
                outputs: vec![12.5, -3.25],
            }
            .into(),
        ),
        (
            "ControlSequence",
            ControlSequence::from_steps(998, 1000, &[&[1.0, -1.0], &[0.5, -0.5]]).into(),
        ),
        (
            "ClockReply",
            ClockReply {
                t1: LocalTime::from_nanos(4_999_000_000),
                t2: RefTime::from_nanos(9_999_999_900),
                t3: RefTime::from_nanos(10_000_000_000),
            }
            .into(),
        ),
        (
            "RunControl::Start",
            RunControl::Start {
                epoch: RefTime::from_nanos(20_000_000_000),
                period: TimeDelta::from_millis(10),
            }
            .into(),
        ),
    ];
    let key = vector_key();
    println!("key: {}", key.to_hex());
    println!("envelope: {envelope:?}");
    for (name, message) in vectors {
        let mut buf = [0u8; MAX_PACKET_LEN];
        for tagged in [false, true] {
            let n = match encode_packet(&envelope, &message, tagged.then_some(&key), &mut buf) {
                Ok(n) => n,
                Err(e) => {
                    eprintln!("{name}: {e}");
                    std::process::exit(1);
                }
            };
            println!(
                "{name} {} ({n} bytes): {}",
                if tagged { "tagged" } else { "untagged" },
                hex(&buf[..n])
            );
        }
    }
}
