//! The supervisor node's side of the controller core (`supervision = "remote"`): the servo's
//! state goes to it, its gain sets are applied whole or not at all and acknowledged to it,
//! what it may not send is refused, and a command from any other node id never reaches the law.

// Test helpers outside test functions: panicking on a broken loop is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use controller_node::{ControllerConfig, ControllerNode, Handled};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    BUFFER_LEN, Codec, CodecConfig, Command, CommandAck, CommandAction, CommandOutcome, Key,
    Message, RunControl, SensorSample, node_id,
};

const H: TimeDelta = TimeDelta::from_millis(5);
const RUN: u32 = 7;
const KEY: Key = Key::from_bytes([3; 32]);

const SERVO: &str = r#"
strategy = "servo"
control-mode = 2
[reference]
kind = "constant"
value = 5.0
[servo]
channels = 1
supervision = "remote"
[servo.safety]
"#;

fn at(k: u64) -> RefTime {
    RefTime::from_nanos(0) + H.saturating_mul(k as i64)
}

struct Bench {
    node: ControllerNode,
    sensor: Codec,
    web: Codec,
    supervision: Codec,
    buf: Vec<u8>,
}

impl Bench {
    fn new() -> Bench {
        let config: ControllerConfig = toml::from_str(SERVO).unwrap();
        let routes = CodecConfig::new(3, RUN)
            .with_key(KEY)
            .sending(MessageKind::ControlSequence, 4)
            .accepting(MessageKind::SensorSample, 2)
            .accepting(MessageKind::RunControl, node_id::SUPERVISOR)
            .accepting(MessageKind::Command, node_id::SUPERVISOR)
            // As `ncs_experiment::NodesSection::controller_supervision_routes` adds them.
            .sending(MessageKind::ServoState, node_id::SUPERVISION)
            .accepting(MessageKind::Command, node_id::SUPERVISION);
        let node = ControllerNode::new(&config, routes, H).unwrap();
        let peer = |id| Codec::new(CodecConfig::new(id, RUN).with_key(KEY));
        let mut b = Bench {
            node,
            sensor: peer(2),
            web: peer(node_id::SUPERVISOR),
            supervision: peer(node_id::SUPERVISION),
            buf: vec![0; BUFFER_LEN],
        };
        let start = Message::RunControl(RunControl::Start {
            epoch: at(0),
            period: H,
        });
        let bytes = b
            .web
            .encode_to(&start, 3, at(0), &mut b.buf)
            .unwrap()
            .to_vec();
        b.node.handle_datagram(at(0), &bytes).unwrap();
        b
    }

    /// Tick `k` with the plant at `y` mm; the servo-state datagram due after it, decoded by
    /// the supervisor node.
    fn tick(&mut self, k: u64, y: f64) -> Option<ncs_protocol::ServoState> {
        let sample = Message::SensorSample(SensorSample {
            k,
            sampled_at: at(k),
            outputs: vec![y, 0.0, 0.0, 0.0],
            actuator: None,
        });
        let bytes = self
            .sensor
            .encode_to(&sample, 3, at(k), &mut self.buf)
            .unwrap()
            .to_vec();
        self.node.handle_datagram(at(k), &bytes).unwrap();
        let mut out = [0u8; BUFFER_LEN];
        let _ = self.node.handle_tick(k, at(k), &mut out);
        let len = self.node.poll_servo_state(at(k), &mut out)?.unwrap();
        let received = self.supervision.decode(&out[..len], at(k)).unwrap();
        assert_eq!(received.header.destination, node_id::SUPERVISION);
        match received.message {
            Message::ServoState(state) => Some(state),
            other => panic!("not a servo state: {other:?}"),
        }
    }

    /// `from`'s command `id`; the node's answer and the acknowledgement `from` gets.
    fn command(&mut self, from: u16, id: u32, action: CommandAction) -> (Handled, CommandAck) {
        let codec = if from == node_id::SUPERVISION {
            &mut self.supervision
        } else {
            &mut self.web
        };
        let message = Message::Command(Command { id, action });
        let bytes = codec
            .encode_to(&message, 3, at(10), &mut self.buf)
            .unwrap()
            .to_vec();
        let handled = self.node.handle_datagram(at(10), &bytes).unwrap();
        let mut out = [0u8; BUFFER_LEN];
        let len = self
            .node
            .poll_command_ack(at(10), &mut out)
            .unwrap()
            .unwrap();
        let received = codec.decode(&out[..len], at(10)).unwrap();
        assert_eq!(
            received.header.destination, from,
            "the ack goes to the sender"
        );
        let Message::CommandAck(ack) = received.message else {
            panic!("not an ack");
        };
        (handled, ack)
    }

    fn gains(&self) -> [f64; 3] {
        ["kp", "ki", "kd"].map(|name| self.node.law().parameter(name).unwrap())
    }
}

fn set_gains(kp: f64, ki: f64, kd: f64) -> CommandAction {
    CommandAction::SetGains {
        channel: 0,
        kp,
        ki,
        kd,
    }
}

#[test]
fn the_servo_state_goes_to_the_supervisor_node_in_overlapping_windows() {
    let mut b = Bench::new();
    let mut windows = Vec::new();
    for k in 0..12 {
        if let Some(state) = b.tick(k, 1.0) {
            windows.push(state);
        }
    }
    // Eight ticks from tick 7 on, then every second tick.
    let ks: Vec<Vec<u64>> = windows
        .iter()
        .map(|w| w.ticks.iter().map(|t| t.k).collect())
        .collect();
    assert_eq!(
        ks,
        [
            (0..8).collect::<Vec<_>>(),
            (2..10).collect(),
            (4..12).collect()
        ]
    );
    let tick = &windows[2].ticks[7];
    assert_eq!((tick.channels[0].r, tick.channels[0].y), (5.0, 1.0));
    assert_eq!(tick.channels[0].gains, b.gains());
    assert!(tick.channels[0].y_m.is_some() && !tick.channels[0].mrfc);
    assert_eq!(b.node.counters().servo_states, 3);
}

#[test]
fn a_gain_set_from_the_supervisor_node_is_applied_whole_or_not_at_all() {
    let mut b = Bench::new();
    for k in 0..3 {
        b.tick(k, 1.0);
    }
    let (handled, ack) = b.command(node_id::SUPERVISION, 1, set_gains(4.0, 0.02, 10.0));
    assert!(matches!(
        handled,
        Handled::Supervisory { applied: true, .. }
    ));
    assert_eq!(
        (ack.outcome, ack.effective_tick),
        (CommandOutcome::Applied, Some(3))
    );
    assert_eq!(b.gains(), [4.0, 0.02, 10.0]);
    // Within range gain by gain, unstable as a set: refused, and no gain of it in force.
    let (_, ack) = b.command(node_id::SUPERVISION, 2, set_gains(0.1, 0.08, 30.0));
    let CommandOutcome::Refused { reason } = &ack.outcome else {
        panic!("applied: {ack:?}");
    };
    assert!(reason.contains("eigenvalue"), "{reason}");
    assert_eq!(b.gains(), [4.0, 0.02, 10.0]);
    // The MRFC switch is the supervisor node's too.
    let mrfc = CommandAction::SetParameter {
        name: "mrfc".into(),
        value: 1.0,
    };
    let (_, ack) = b.command(node_id::SUPERVISION, 3, mrfc);
    assert_eq!(ack.outcome, CommandOutcome::Applied);
    // The web service's command 1 is another command than the supervisor node's 1.
    let (handled, ack) = b.command(node_id::SUPERVISOR, 1, set_gains(4.3, 0.077, 2.2));
    assert!(matches!(
        handled,
        Handled::Supervisory {
            repeated: false,
            ..
        }
    ));
    assert_eq!(ack.outcome, CommandOutcome::Applied);
    assert_eq!(b.gains(), [4.3, 0.077, 2.2]);
}

#[test]
fn what_the_supervisor_node_may_not_send_is_refused_and_other_senders_never_reach_the_law() {
    let mut b = Bench::new();
    b.tick(0, 1.0);
    let before = b.gains();
    for (id, action) in [
        (
            1,
            CommandAction::SetParameter {
                name: "kp".into(),
                value: 4.0,
            },
        ),
        (2, CommandAction::SetControlMode { mode: 0 }),
        (3, CommandAction::Rearm),
    ] {
        let (_, ack) = b.command(node_id::SUPERVISION, id, action);
        let CommandOutcome::Refused { reason } = &ack.outcome else {
            panic!("applied: {ack:?}");
        };
        assert!(reason.contains("supervisor node"), "{reason}");
    }
    assert_eq!(b.node.counters().supervisory_not_permitted, 3);
    assert_eq!(b.gains(), before);
    // A gain set from a node id the controller takes no commands from (the sensor's):
    // refused by the codec, counted, no acknowledgement, no gain changed.
    let message = Message::Command(Command {
        id: 9,
        action: set_gains(4.0, 0.02, 10.0),
    });
    let bytes = b
        .sensor
        .encode_to(&message, 3, at(1), &mut b.buf)
        .unwrap()
        .to_vec();
    assert!(b.node.handle_datagram(at(1), &bytes).is_err());
    assert_eq!(b.node.counters().decode_dropped, 1);
    assert!(
        b.node
            .poll_command_ack(at(1), &mut [0u8; BUFFER_LEN])
            .is_none()
    );
    assert_eq!(b.gains(), before);
}
