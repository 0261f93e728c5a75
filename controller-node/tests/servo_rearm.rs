//! The servo's safety fallback through the node core: the envelope left, the fallback latched
//! and visible in the tick record, the operator's `Resume` refused before the latch time and
//! accepted after it (the run-control path re-arms the fallback).

// Test helpers outside test functions: panicking on a broken loop is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use controller_node::{ControllerConfig, ControllerNode, TickOutcome};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{BUFFER_LEN, Codec, CodecConfig, Message, RunControl, SensorSample};

const H: TimeDelta = TimeDelta::from_millis(5);
const RUN: u32 = 7;

fn at(k: u64) -> RefTime {
    RefTime::from_nanos(0) + H.saturating_mul(k as i64)
}

const SERVO: &str = r#"
strategy = "servo"
control-mode = 1
[reference]
kind = "constant"
value = 5.0
[servo]
channels = 1
[servo.safety]
error-limit = 0.5
latch = "500ms"
"#;

struct Bench {
    node: ControllerNode,
    sensor: Codec,
    operator: Codec,
    buf: Vec<u8>,
}

impl Bench {
    fn new() -> Bench {
        let config: ControllerConfig = toml::from_str(SERVO).unwrap();
        let mut node = ControllerNode::new(
            &config,
            CodecConfig::new(3, RUN).sending(MessageKind::ControlSequence, 4),
            H,
        )
        .unwrap();
        let mut operator = Codec::new(CodecConfig::new(9, RUN));
        let mut buf = vec![0; BUFFER_LEN];
        let start = Message::RunControl(RunControl::Start {
            epoch: at(0),
            period: H,
        });
        let bytes = operator
            .encode_to(&start, 3, at(0), &mut buf)
            .unwrap()
            .to_vec();
        node.handle_datagram(at(0), &bytes).unwrap();
        Bench {
            node,
            sensor: Codec::new(CodecConfig::new(2, RUN)),
            operator,
            buf,
        }
    }

    /// Tick `k` with the plant stuck at 0 mm.
    fn tick(&mut self, k: u64) {
        let sample = Message::SensorSample(SensorSample {
            k,
            sampled_at: at(k),
            outputs: vec![0.0],
            actuator: None,
        });
        let bytes = self
            .sensor
            .encode_to(&sample, 3, at(k), &mut self.buf)
            .unwrap()
            .to_vec();
        self.node.handle_datagram(at(k), &bytes).unwrap();
        let mut out = [0u8; BUFFER_LEN];
        assert!(matches!(
            self.node.handle_tick(k, at(k), &mut out),
            TickOutcome::Send { .. }
        ));
    }

    fn resume(&mut self, k: u64) -> bool {
        let bytes = self
            .operator
            .encode_to(
                &Message::RunControl(RunControl::Resume),
                3,
                at(k),
                &mut self.buf,
            )
            .unwrap()
            .to_vec();
        self.node.handle_datagram(at(k), &bytes).is_ok()
    }
}

#[test]
fn the_fallback_latches_and_resume_re_arms_it_after_the_latch_time() {
    let mut b = Bench::new();
    let mut k = 0;
    let fell_back = loop {
        b.tick(k);
        let record = b.node.record();
        assert!(record.supervised);
        if record.supervision.fallbacks == 1 {
            break k;
        }
        assert_eq!(record.supervision.mode[0], 1.0, "MRFC until the fallback");
        k += 1;
        assert!(
            k < 200,
            "the plant stuck at 0 mm leaves the 0.5 mm envelope"
        );
    };
    let record = b.node.record();
    assert!(record.supervision.latched);
    // The fallback put ALL-OFF and the baseline (the section's gains) in force.
    assert_eq!(record.supervision.mode[0], 0.0);
    assert_eq!(record.supervision.gains[0], [4.3, 0.077, 2.2]);
    // 500 ms is 100 periods: a Resume before then is refused and counted.
    for k in fell_back + 1..fell_back + 50 {
        b.tick(k);
    }
    let refused = b.node.counters().commands_refused;
    assert!(!b.resume(fell_back + 49));
    assert_eq!(b.node.counters().commands_refused, refused + 1);
    for k in fell_back + 50..=fell_back + 100 {
        b.tick(k);
    }
    assert!(b.node.record().supervision.latched);
    assert!(b.resume(fell_back + 100));
    // Re-armed: the next tick finds the plant still outside the envelope and falls back again.
    b.tick(fell_back + 101);
    let record = b.node.record();
    assert_eq!(
        (record.supervision.fallbacks, record.supervision.latched),
        (2, true)
    );
}
