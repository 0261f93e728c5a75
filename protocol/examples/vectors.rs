//! Print the test vectors of `docs/protocol.md`: the exact bytes of a few packets, with and
//! without a tag, for checking another implementation against this one.
//!
//! `cargo run -p ncs-protocol --example vectors`, or with `-- --write-seeds DIR` to also write
//! each packet into a file of `DIR` (the fuzz targets' seeds, `fuzz/seeds/decode/`), together
//! with packets every receiver must refuse: a plan of 65 steps, longer than the encoder sends.

use ncs_protocol::time::{LocalTime, RefTime, TimeDelta};
use ncs_protocol::wire::{Header, MAX_PACKET_LEN, MessageKind, Packet};
use ncs_protocol::{
    ClockReply, ControlSequence, Envelope, Key, Message, NodeHealth, RunControl, SensorSample,
    SeqNum, Telemetry, TelemetryPoint, encode_packet,
};

/// The key of the vectors: bytes 0x00, 0x01, ..., 0x1f.
/// The Telemetry vector of docs/protocol.md §9.
fn telemetry_vector() -> Telemetry {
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
}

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
        destination: 2,
        run_id: 0x2026_1212,
        seq: SeqNum(7),
        timestamp: RefTime::from_nanos(10_000_000_000),
    };
    let vectors: [(&str, Message); 5] = [
        (
            "SensorSample",
            SensorSample {
                k: 1000,
                sampled_at: RefTime::from_nanos(10_000_000_000 - 2_500),
                outputs: vec![12.5, -3.25],
                actuator: None,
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
        ("Telemetry", telemetry_vector().into()),
    ];
    let seeds = match std::env::args().skip(1).collect::<Vec<_>>().as_slice() {
        [] => None,
        [flag, dir] if flag == "--write-seeds" => Some(std::path::PathBuf::from(dir)),
        other => {
            eprintln!("usage: vectors [--write-seeds DIR], not {other:?}");
            std::process::exit(64);
        }
    };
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
            if let Some(dir) = &seeds {
                let file = seed_name(name, tagged);
                write_seed(&dir.join(file), &buf[..n]);
            }
        }
    }
    if let Some(dir) = &seeds {
        write_seed(
            &dir.join("control_sequence_65_steps"),
            &over_long_plan(&envelope),
        );
    }
}

/// `ControlSequence` -> `control_sequence`, `RunControl::Start` -> `run_control_start`, with
/// `_tagged` for the tagged packet.
fn seed_name(name: &str, tagged: bool) -> String {
    let mut out = String::new();
    for (i, c) in name.replace("::", "").chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(c.to_ascii_lowercase());
    }
    if tagged {
        out.push_str("_tagged");
    }
    out
}

fn write_seed(path: &std::path::Path, bytes: &[u8]) {
    if let Err(e) = std::fs::write(path, bytes) {
        eprintln!("{}: {e}", path.display());
        std::process::exit(73);
    }
}

/// An untagged plan of 65 one-input steps (computed at 998, first step 1000): one step more
/// than [`ncs_protocol::messages::limits`] allows, written by hand since the encoder refuses it.
fn over_long_plan(envelope: &Envelope) -> Vec<u8> {
    let mut bytes = vec![0u8; ncs_protocol::wire::HEADER_LEN];
    let header = Header {
        kind: MessageKind::ControlSequence,
        tagged: false,
        sender: envelope.sender,
        destination: envelope.destination,
        run_id: envelope.run_id,
        seq: envelope.seq,
        timestamp: envelope.timestamp,
    };
    header.emit(&mut Packet::new_unchecked(&mut bytes[..]));
    // computed_at 998 (varint e6 07), lead 2, m = 1, 65 values.
    bytes.extend_from_slice(&[0xe6, 0x07, 0x02, 0x01, 65]);
    for _ in 0..65 {
        bytes.extend_from_slice(&0.5f64.to_le_bytes());
    }
    bytes
}
