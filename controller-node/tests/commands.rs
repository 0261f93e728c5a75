//! Supervisory commands through the node core: applied from the next tick and acknowledged,
//! a retransmission answered again but not applied twice, refusals by range, by the safety
//! layer of the servo law and by shape, each with its reason in the acknowledgement.

// Test helpers outside test functions: panicking on a broken loop is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use controller_node::{ControllerConfig, ControllerNode, Handled, StrategyKind, TickOutcome};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    BUFFER_LEN, Codec, CodecConfig, Command, CommandAck, CommandAction, CommandOutcome, Message,
    RunControl, SensorSample, node_id,
};

const H: TimeDelta = TimeDelta::from_millis(5);
const RUN: u32 = 7;

fn at(k: u64) -> RefTime {
    RefTime::from_nanos(0) + H.saturating_mul(k as i64)
}

struct Bench {
    node: ControllerNode,
    sensor: Codec,
    supervisor: Codec,
    buf: Vec<u8>,
}

impl Bench {
    fn new(config: &str) -> Bench {
        let config: ControllerConfig = toml::from_str(config).unwrap();
        let node = ControllerNode::new(
            &config,
            CodecConfig::new(3, RUN)
                .sending(MessageKind::ControlSequence, 4)
                .accepting(MessageKind::SensorSample, 2)
                .accepting(MessageKind::RunControl, node_id::SUPERVISOR)
                .accepting(MessageKind::Command, node_id::SUPERVISOR),
            H,
        )
        .unwrap();
        let mut b = Bench {
            node,
            sensor: Codec::new(CodecConfig::new(2, RUN)),
            supervisor: Codec::new(
                CodecConfig::new(node_id::SUPERVISOR, RUN).accepting(MessageKind::CommandAck, 3),
            ),
            buf: vec![0; BUFFER_LEN],
        };
        let start = Message::RunControl(RunControl::Start {
            epoch: at(0),
            period: H,
        });
        let bytes = b
            .supervisor
            .encode_to(&start, 3, at(0), &mut b.buf)
            .unwrap()
            .to_vec();
        b.node.handle_datagram(at(0), &bytes).unwrap();
        b
    }

    /// Tick `k` with the plant at `y` mm.
    fn tick(&mut self, k: u64, y: f64) {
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
    }

    /// Sends command `id` at tick `k`'s time; the acknowledgement the node sends back,
    /// decoded by the supervisor.
    fn command(&mut self, k: u64, id: u32, action: CommandAction) -> (Handled, CommandAck) {
        let bytes = self
            .supervisor
            .encode_to(
                &Message::Command(Command { id, action }),
                3,
                at(k),
                &mut self.buf,
            )
            .unwrap()
            .to_vec();
        let handled = self.node.handle_datagram(at(k), &bytes).unwrap();
        let mut out = [0u8; BUFFER_LEN];
        let len = self
            .node
            .poll_command_ack(at(k), &mut out)
            .unwrap()
            .unwrap();
        assert!(
            self.node.poll_command_ack(at(k), &mut out).is_none(),
            "one ack per copy"
        );
        let received = self.supervisor.decode(&out[..len], at(k)).unwrap();
        assert_eq!(
            (received.header.sender, received.header.destination),
            (3, node_id::SUPERVISOR)
        );
        let Message::CommandAck(ack) = received.message else {
            panic!("not an ack: {:?}", received.message);
        };
        (handled, ack)
    }
}

const PID: &str = "strategy = \"pid\"\n";

fn refused(ack: &CommandAck) -> &str {
    match &ack.outcome {
        CommandOutcome::Refused { reason } => reason,
        CommandOutcome::Applied => panic!("applied: {ack:?}"),
    }
}

#[test]
fn a_parameter_is_applied_from_the_next_tick_and_a_repeat_is_answered_not_reapplied() {
    let mut b = Bench::new(PID);
    for k in 0..10 {
        b.tick(k, 0.0);
    }
    let kp = |b: &Bench| b.node.law().parameter("kp[0]").unwrap();
    let before = kp(&b);
    let set = |value| CommandAction::SetParameter {
        name: "kp[0]".into(),
        value,
    };
    let (handled, ack) = b.command(9, 41, set(before + 1.0));
    assert_eq!(
        ack,
        CommandAck {
            id: 41,
            effective_tick: Some(10),
            outcome: CommandOutcome::Applied
        }
    );
    assert_eq!(
        handled,
        Handled::Supervisory {
            id: 41,
            applied: true,
            repeated: false
        }
    );
    assert_eq!(kp(&b), before + 1.0);
    // The operator sets kp back by hand, then a late copy of command 41 arrives: answered with
    // the same acknowledgement, and kp stays.
    b.node.law_mut().set_parameter("kp[0]", before).unwrap();
    b.tick(10, 0.0);
    let (handled, again) = b.command(10, 41, set(before + 1.0));
    assert_eq!(again, ack);
    assert!(matches!(
        handled,
        Handled::Supervisory { repeated: true, .. }
    ));
    assert_eq!(kp(&b), before);
    let c = b.node.counters();
    assert_eq!(
        (
            c.supervisory_applied,
            c.supervisory_refused,
            c.supervisory_repeated
        ),
        (1, 0, 1)
    );
}

#[test]
fn out_of_range_values_and_unknown_names_are_refused_with_the_reason() {
    let mut b = Bench::new(PID);
    b.tick(0, 0.0);
    let before = b.node.law().parameter("kp[0]").unwrap();
    let (_, ack) = b.command(
        0,
        1,
        CommandAction::SetParameter {
            name: "kp[0]".into(),
            value: -5.0,
        },
    );
    assert_eq!(ack.effective_tick, None);
    let reason = refused(&ack);
    assert!(
        reason.contains("kp[0] = -5") && reason.contains("expected"),
        "{reason}"
    );
    assert_eq!(b.node.law().parameter("kp[0]").unwrap(), before);
    let (_, ack) = b.command(
        0,
        2,
        CommandAction::SetParameter {
            name: "gain".into(),
            value: 1.0,
        },
    );
    assert!(refused(&ack).contains("no parameter \"gain\""), "{ack:?}");
    let (_, ack) = b.command(
        0,
        3,
        CommandAction::SetLaw {
            strategy: "lqr".into(),
        },
    );
    assert!(refused(&ack).contains("no strategy \"lqr\""), "{ack:?}");
    let (_, ack) = b.command(0, 4, CommandAction::SetControlMode { mode: 1 });
    assert!(refused(&ack).contains("control mode 1"), "{ack:?}");
    let (_, ack) = b.command(0, 5, CommandAction::Rearm);
    assert!(refused(&ack).contains("nothing to re-arm"), "{ack:?}");
    assert_eq!(b.node.counters().supervisory_refused, 5);
}

#[test]
fn a_set_point_replaces_the_reference_and_a_wrong_width_is_refused() {
    let mut b = Bench::new(PID);
    b.tick(0, 0.0);
    let p = b.node.outputs();
    let (_, ack) = b.command(
        0,
        1,
        CommandAction::SetReference {
            values: vec![1.0; p + 1],
        },
    );
    assert!(refused(&ack).contains("one per output"), "{ack:?}");
    let (_, ack) = b.command(
        0,
        2,
        CommandAction::SetReference {
            values: vec![7.5; p],
        },
    );
    assert_eq!(ack.effective_tick, Some(1));
    b.tick(1, 0.0);
    assert_eq!(b.node.record().reference, vec![7.5; p]);
}

#[test]
fn control_mode_4_and_set_law_switch_the_law_at_the_next_tick() {
    let mut b = Bench::new(PID);
    b.tick(0, 0.0);
    let (_, ack) = b.command(0, 1, CommandAction::SetControlMode { mode: 4 });
    assert_eq!(ack.outcome, CommandOutcome::Applied);
    assert_eq!(b.node.strategy(), StrategyKind::Pid, "until the next tick");
    b.tick(1, 0.0);
    assert_eq!(b.node.strategy(), StrategyKind::GpcNcs);
    let (_, ack) = b.command(
        1,
        2,
        CommandAction::SetLaw {
            strategy: "gpc-ncs".into(),
        },
    );
    assert!(refused(&ack).contains("already running"), "{ack:?}");
    let (_, ack) = b.command(
        1,
        3,
        CommandAction::SetLaw {
            strategy: "pid".into(),
        },
    );
    assert_eq!(ack.effective_tick, Some(2));
    b.tick(2, 0.0);
    assert_eq!(b.node.strategy(), StrategyKind::Pid);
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

#[test]
fn the_servo_safety_layer_refuses_gains_and_modes_while_latched_and_rearm_releases_it() {
    let mut b = Bench::new(SERVO);
    let mut k = 0;
    // The plant stuck at 0 mm leaves the 0.5 mm envelope: the fallback latches.
    while !b.node.record().supervision.latched {
        b.tick(k, 0.0);
        k += 1;
        assert!(k < 200, "no fallback");
    }
    let (_, ack) = b.command(
        k,
        1,
        CommandAction::SetParameter {
            name: "kp".into(),
            value: 4.0,
        },
    );
    let reason = refused(&ack);
    assert!(
        reason.starts_with("kp = 4:") && reason.contains("latch"),
        "{reason}"
    );
    let (_, ack) = b.command(k, 2, CommandAction::SetControlMode { mode: 1 });
    assert!(refused(&ack).contains("channel 0"), "{ack:?}");
    // Before the 500 ms latch time the re-arm is refused; after it, applied.
    let (_, ack) = b.command(k, 3, CommandAction::Rearm);
    assert!(refused(&ack).contains("channel 0"), "{ack:?}");
    for k in k..k + 101 {
        b.tick(k, 0.0);
    }
    let k = k + 101;
    let (_, ack) = b.command(k, 4, CommandAction::Rearm);
    assert_eq!(ack.outcome, CommandOutcome::Applied);
    assert_eq!(ack.effective_tick, Some(k));
    // Re-armed, the gain change passes the safety layer's checks.
    let (_, ack) = b.command(
        k,
        5,
        CommandAction::SetParameter {
            name: "kp".into(),
            value: 4.0,
        },
    );
    assert_eq!(ack.outcome, CommandOutcome::Applied, "{ack:?}");
    assert_eq!(b.node.law().parameter("kp").unwrap(), 4.0);
    // The plant is still outside the envelope: the next tick falls back again.
    assert!(matches!(
        b.node.handle_tick(k, at(k), &mut [0u8; BUFFER_LEN]),
        TickOutcome::Send { .. }
    ));
    assert!(b.node.record().supervision.latched);
}

#[test]
fn commands_before_the_run_apply_with_no_effective_tick() {
    let config: ControllerConfig = toml::from_str(PID).unwrap();
    let mut node = ControllerNode::new(
        &config,
        CodecConfig::new(3, RUN).accepting(MessageKind::Command, node_id::SUPERVISOR),
        H,
    )
    .unwrap();
    let mut supervisor = Codec::new(CodecConfig::new(node_id::SUPERVISOR, RUN));
    let mut buf = [0u8; BUFFER_LEN];
    let bytes = supervisor
        .encode_to(
            &Message::Command(Command {
                id: 9,
                action: CommandAction::SetParameter {
                    name: "kp[0]".into(),
                    value: 1.0,
                },
            }),
            3,
            at(0),
            &mut buf,
        )
        .unwrap()
        .to_vec();
    node.handle_datagram(at(0), &bytes).unwrap();
    let len = node.poll_command_ack(at(0), &mut buf).unwrap().unwrap();
    let Message::CommandAck(ack) = supervisor.decode(&buf[..len], at(0)).unwrap().message else {
        panic!("not an ack");
    };
    assert_eq!(
        (ack.outcome, ack.effective_tick),
        (CommandOutcome::Applied, None)
    );
}

#[test]
fn a_set_point_survives_law_switches() {
    // The commanded node: the file's reference (a quintic move), then the operator's
    // set-point. The configured node: that set-point as the file's constant reference.
    let mut commanded = Bench::new(PID);
    let mut configured =
        Bench::new("strategy = \"pid\"\n[reference]\nkind = \"constant\"\nvalue = 0.25\n");
    let mut uncommanded = Bench::new(PID);
    let p = commanded.node.outputs();
    let (_, ack) = commanded.command(
        0,
        1,
        CommandAction::SetReference {
            values: vec![0.25; p],
        },
    );
    assert_eq!(ack.outcome, CommandOutcome::Applied);
    let mut id = 10;
    let mut switch = |b: &mut Bench, k: u64, strategy: &str| {
        id += 1;
        let (_, ack) = b.command(
            k,
            id,
            CommandAction::SetLaw {
                strategy: strategy.into(),
            },
        );
        assert_eq!(ack.outcome, CommandOutcome::Applied, "{ack:?}");
    };
    let mut differed = false;
    for k in 0..80u64 {
        if k == 20 || k == 50 {
            let to = if k == 20 { "gpc-ncs" } else { "gpc-local" };
            for b in [&mut commanded, &mut configured, &mut uncommanded] {
                switch(b, k, to);
            }
        }
        let y = 0.002 * k as f64;
        for b in [&mut commanded, &mut configured, &mut uncommanded] {
            b.tick(k, y);
        }
        let (a, c) = (commanded.node.record(), configured.node.record());
        assert_eq!((a.law, &a.u), (c.law, &c.u), "k = {k}");
        assert_eq!(a.reference, vec![0.25; p], "k = {k}");
        differed |= uncommanded.node.record().u != a.u;
    }
    assert_eq!(commanded.node.strategy(), StrategyKind::GpcLocal);
    assert!(differed, "without the set-point the plans differ");
}
