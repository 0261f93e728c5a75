//! `[nodes]`: ids, the routes every node's codec is built with, and `ROLE=ADDR` destinations.

// Test helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used)]

use ncs_experiment::{ConfigError, Experiment, NodeAddress, Role};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{Route, node_id};

const RUN: &str = "[run]\nname = \"t\"\nduration = \"1s\"\n";

#[test]
fn a_node_may_not_take_a_fixed_id() {
    for id in [node_id::CLOCK_SERVER, node_id::SUPERVISOR, node_id::PROBE] {
        let text = format!("{RUN}[nodes.sensor]\nid = {id}\naddress = \"127.0.0.1:0\"\n");
        let Err(ConfigError::Invalid { problems, .. }) = Experiment::from_toml_str(&text, "t.toml")
        else {
            panic!("id {id} accepted");
        };
        assert!(
            problems
                .iter()
                .any(|p| p.to_string().contains("nodes.sensor.id")),
            "{problems:?}"
        );
    }
}

#[test]
fn each_node_sends_to_its_neighbour_and_takes_each_kind_from_one_sender() {
    let text = format!("{RUN}[nodes.controller]\nid = 30\naddress = \"127.0.0.1:0\"\n");
    let exp = Experiment::from_toml_str(&text, "t.toml").unwrap();
    let route = |kind, peer| Route { kind, peer };
    let sensor = exp.codec_config(Role::Sensor, None);
    assert_eq!(sensor.node, 2);
    assert_eq!(
        sensor.routes.sends,
        [
            route(MessageKind::RunControlAck, node_id::SUPERVISOR),
            route(MessageKind::SensorSample, 30)
        ]
    );
    assert_eq!(
        sensor.routes.accepts,
        [route(MessageKind::RunControl, node_id::SUPERVISOR)]
    );

    let controller = exp.codec_config(Role::Controller, None);
    assert_eq!(
        controller
            .routes
            .destination_of(MessageKind::ControlSequence),
        Some(4)
    );
    assert!(controller.routes.accepts_from(MessageKind::SensorSample, 2));
    assert!(
        controller
            .routes
            .accepts_from(MessageKind::ActuatorReport, 4)
    );
    assert!(!controller.routes.accepts_from(MessageKind::SensorSample, 4));
    assert!(!controller.routes.accepts_from(MessageKind::RunControl, 2));

    let actuator = exp.codec_config(Role::Actuator, None);
    assert_eq!(
        actuator.routes.destination_of(MessageKind::ActuatorReport),
        Some(30)
    );
    assert!(
        actuator
            .routes
            .accepts_from(MessageKind::ControlSequence, 30)
    );
    assert!(
        !actuator
            .routes
            .accepts_from(MessageKind::ControlSequence, 2)
    );
    assert!(
        actuator
            .routes
            .accepts_from(MessageKind::RunControl, node_id::SUPERVISOR)
    );

    let plant = exp.codec_config(Role::Plant, None);
    assert_eq!(
        plant.routes.sends,
        [route(MessageKind::RunControlAck, node_id::SUPERVISOR)]
    );
    assert!(!plant.routes.accepts_from(MessageKind::RunControl, 30));
}

#[test]
fn destinations_are_written_role_equals_address() {
    let to: NodeAddress = "actuator=127.0.0.1:9004".parse().unwrap();
    assert_eq!(to.role, Role::Actuator);
    assert_eq!(to.address, "127.0.0.1:9004".parse().unwrap());
    let exp = Experiment::from_toml_str(RUN, "t.toml").unwrap();
    assert_eq!(exp.nodes.target(to).node, 4);
    for bad in ["127.0.0.1:9004", "motor=127.0.0.1:9004", "sensor=localhost"] {
        let error = bad.parse::<NodeAddress>().unwrap_err();
        assert!(error.contains("ROLE=ADDR"), "{bad}: {error}");
    }
}

#[test]
fn commands_reach_the_controller_only_from_the_supervisor_and_acks_only_the_supervisor() {
    use ncs_protocol::time::RefTime;
    use ncs_protocol::{
        BUFFER_LEN, Codec, CodecConfig, Command, CommandAck, CommandAction, CommandOutcome,
        DecodeError, Key, Message,
    };
    let exp = Experiment::from_toml_str(RUN, "t.toml").unwrap();
    let key = Key::from_bytes([7; 32]);
    let now = RefTime::from_nanos(1_000_000_000);
    let mut buf = [0u8; BUFFER_LEN];
    let command = Message::Command(Command {
        id: 1,
        action: CommandAction::Rearm,
    });
    let controller_id = exp.nodes.node(Role::Controller).id;
    let run_id = exp.codec_config(Role::Controller, None).run_id;

    let mut controller = Codec::new(exp.codec_config(Role::Controller, Some(&key)));
    let mut supervisor = Codec::new(exp.supervisor_codec_config(Some(&key)));
    let bytes = supervisor.encode(&command, now, &mut buf).unwrap().to_vec();
    assert_eq!(controller.decode(&bytes, now).unwrap().message, command);

    // The sensor's id with the run's key: refused by the route.
    let mut sensor = Codec::new(exp.codec_config(Role::Sensor, Some(&key)));
    let forged = sensor
        .encode_to(&command, controller_id, now, &mut buf)
        .unwrap()
        .to_vec();
    assert!(matches!(
        controller.decode(&forged, now),
        Err(DecodeError::UnexpectedSender { .. })
    ));
    // The supervisor's id without a tag, at a controller that has the key.
    let mut untagged = Codec::new(exp.supervisor_codec_config(None));
    let bytes = untagged.encode(&command, now, &mut buf).unwrap().to_vec();
    assert_eq!(controller.decode(&bytes, now), Err(DecodeError::MissingTag));

    // The acknowledgement goes to the supervisor, which takes it from the controller only.
    let ack = Message::CommandAck(CommandAck {
        id: 1,
        effective_tick: Some(3),
        outcome: CommandOutcome::Applied,
    });
    let bytes = controller.encode(&ack, now, &mut buf).unwrap().to_vec();
    assert_eq!(supervisor.decode(&bytes, now).unwrap().message, ack);
    let mut actuator = Codec::new(exp.codec_config(Role::Actuator, Some(&key)));
    let forged = actuator
        .encode_to(&ack, node_id::SUPERVISOR, now, &mut buf)
        .unwrap()
        .to_vec();
    assert!(matches!(
        supervisor.decode(&forged, now),
        Err(DecodeError::UnexpectedSender { .. })
    ));
    // Nobody else takes commands: the actuator refuses one even from the supervisor.
    let mut to_actuator =
        Codec::new(CodecConfig::new(node_id::SUPERVISOR, run_id).with_key(key.clone()));
    let bytes = to_actuator
        .encode_to(&command, exp.nodes.node(Role::Actuator).id, now, &mut buf)
        .unwrap()
        .to_vec();
    assert!(matches!(
        actuator.decode(&bytes, now),
        Err(DecodeError::UnexpectedSender { .. })
    ));
}
