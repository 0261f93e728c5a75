//! Measure the cost of encoding and decoding (tag included) typical packets, as JSON.
//!
//! `cargo run --release -p ncs-protocol --example codec_speed [iterations]`
//!
//! Reports nanoseconds per encode and per decode (the decode includes the tag check, the
//! freshness and replay checks and the body parse) for a 2-output sensor sample and a
//! 15-step x 2-input plan, with and without a key. Numbers depend on the machine and its load;
//! take the median of a few runs.

use std::hint::black_box;
use std::time::Instant;

use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MAX_PACKET_LEN;
use ncs_protocol::{Codec, CodecConfig, ControlSequence, Key, Message, SensorSample};

fn measure(message: &Message, key: Option<Key>, iterations: u32) -> (usize, f64, f64) {
    let mut tx = CodecConfig::new(1, 1).with_freshness(None);
    let mut rx = CodecConfig::new(2, 1).with_freshness(None);
    tx.key = key.clone();
    rx.key = key;
    let mut tx = Codec::new(tx);
    let mut rx = Codec::new(rx);
    let mut packets = Vec::with_capacity(iterations as usize);
    let mut buf = [0u8; MAX_PACKET_LEN];
    let now = RefTime::from_nanos(1_000_000_000);

    let start = Instant::now();
    for _ in 0..iterations {
        let bytes = tx.encode_to(black_box(message), 2, now, &mut buf);
        if let Ok(bytes) = bytes {
            black_box(bytes);
        }
    }
    let encode_ns = start.elapsed().as_nanos() as f64 / f64::from(iterations);

    // Fresh packets to decode (each sequence number once, so the replay check passes).
    let mut tx2 = Codec::new(tx.config().clone());
    for _ in 0..iterations {
        if let Ok(bytes) = tx2.encode_to(message, 2, now, &mut buf) {
            packets.push(bytes.to_vec());
        }
    }
    let len = packets.first().map_or(0, Vec::len);
    let start = Instant::now();
    for p in &packets {
        let _ = black_box(rx.decode(black_box(p), now + TimeDelta::from_micros(100)));
    }
    let decode_ns = start.elapsed().as_nanos() as f64 / packets.len().max(1) as f64;
    if rx.counters().dropped() != 0 {
        eprintln!("unexpected drops: {:?}", rx.counters());
        std::process::exit(1);
    }
    (len, encode_ns, decode_ns)
}

fn main() {
    let iterations: u32 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(200_000);
    let sample: Message = SensorSample {
        k: 360_000,
        sampled_at: RefTime::from_nanos(999_950_000),
        outputs: vec![12.5, -3.25],
        actuator: None,
    }
    .into();
    let steps: Vec<[f64; 2]> = (0..15).map(|i| [f64::from(i), -f64::from(i)]).collect();
    let step_refs: Vec<&[f64]> = steps.iter().map(|s| &s[..]).collect();
    let plan: Message = ControlSequence::from_steps(360_000, 360_001, &step_refs).into();
    let key = Key::from_bytes([7; 32]);
    let mut rows = Vec::new();
    for (name, message) in [("sensor_2_outputs", &sample), ("plan_15x2", &plan)] {
        for tagged in [false, true] {
            let (len, enc, dec) = measure(message, tagged.then(|| key.clone()), iterations);
            rows.push(format!(
                "{{\"packet\":\"{name}\",\"tagged\":{tagged},\"bytes\":{len},\"encode_ns\":{enc:.0},\"decode_ns\":{dec:.0}}}"
            ));
        }
    }
    println!("[{}]", rows.join(",\n "));
}
