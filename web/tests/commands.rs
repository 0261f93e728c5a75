//! `/api/command` to the loop: the service on a real loopback listener, its run-control
//! packets received on a loopback UDP socket and handed to the real controller and actuator
//! cores, which change state and acknowledge; the service answers with each node's state, or
//! names the node that did not answer; packets that did not come from the service are
//! refused.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use actuator_node::{ActuatorNode, ActuatorState};
use controller_node::{ControllerNode, RunState};
use ncs_experiment::{Experiment, Role, Target};
use ncs_protocol::time::RefTime;
use ncs_protocol::wire::{Header, Packet};
use ncs_protocol::{BUFFER_LEN, Codec, CodecConfig, Key, Message, RunControl};
use ncs_runtime::clock::now_local;
use ncs_web::plant::{CommandLink, LawInfo};
use ncs_web::service::{App, PlantAccess, ServiceConfig, SystemClock, serve};
use ncs_web::store::Store;
use ncs_web_core::{Level, Time};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

const PASSWORD: &str = "long enough password";

/// One HTTP/1.1 request on a fresh connection; returns the status, the `Set-Cookie` value and
/// the JSON body.
async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    cookie: Option<&str>,
    body: Option<Value>,
) -> (u16, Option<String>, Value) {
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let mut request = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    if let Some(cookie) = cookie {
        request.push_str(&format!("Cookie: {cookie}\r\n"));
    }
    if !body.is_empty() {
        request.push_str("Content-Type: application/json\r\n");
    }
    request.push_str(&format!("Content-Length: {}\r\n\r\n{body}", body.len()));
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).await.unwrap();
    let text = String::from_utf8(response).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    let status: u16 = head.split(' ').nth(1).unwrap().parse().unwrap();
    let cookie = head
        .lines()
        .find_map(|l| {
            l.strip_prefix("set-cookie: ")
                .or_else(|| l.strip_prefix("Set-Cookie: "))
        })
        .map(|c| c.split(';').next().unwrap().to_string());
    assert!(
        !head
            .to_ascii_lowercase()
            .contains("transfer-encoding: chunked"),
        "{head}"
    );
    let body = if body.is_empty() {
        Value::Null
    } else {
        serde_json::from_str(body).unwrap()
    };
    (status, cookie, body)
}

/// The controller and actuator cores behind one loopback socket, answered from a thread of
/// the test as their daemons' receive threads answer: every datagram handed to both cores,
/// each core's run-control acknowledgement sent back to the sender.
struct Loop {
    controller: ControllerNode,
    actuator: ActuatorNode,
    received: Vec<Vec<u8>>,
    /// The actuator's acknowledgements are not sent (a node that does not answer).
    mute_actuator: bool,
}

fn answer(socket: UdpSocket, nodes: Arc<Mutex<Loop>>, stop: Arc<AtomicBool>) {
    socket
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let mut buf = [0u8; BUFFER_LEN];
    let mut ack = [0u8; BUFFER_LEN];
    while !stop.load(Ordering::Relaxed) {
        let Ok((len, from)) = socket.recv_from(&mut buf) else {
            continue;
        };
        let bytes = &buf[..len];
        let now = RefTime::from_nanos(now_local().as_nanos());
        let mut nodes = nodes.lock().unwrap();
        // The same packet reaches both cores: each is addressed to one of them, the other
        // refuses it as not its own.
        let c = nodes.controller.handle_datagram(now, bytes).is_ok();
        let a = nodes.actuator.handle_datagram(now, bytes).is_ok();
        assert!(c ^ a || !(c || a), "one packet taken by both cores");
        nodes.received.push(bytes.to_vec());
        if let Some(encoded) = nodes.controller.poll_run_control_ack(now, &mut ack) {
            socket.send_to(&ack[..encoded.unwrap()], from).unwrap();
        }
        if let Some(encoded) = nodes.actuator.poll_run_control_ack(now, &mut ack)
            && !nodes.mute_actuator
        {
            socket.send_to(&ack[..encoded.unwrap()], from).unwrap();
        }
    }
}

/// The number of datagrams the cores have been handed, once it reaches `sent` (the copies the
/// service reported handed to the kernel) or 2 s have passed: the answer may come before the
/// last copies are read.
async fn settled(nodes: &Arc<Mutex<Loop>>, sent: u64) -> usize {
    let sent = usize::try_from(sent).unwrap();
    for _ in 0..200 {
        if nodes.lock().unwrap().received.len() >= sent {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    nodes.lock().unwrap().received.len()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn main_state_commands_reach_the_node_cores_and_nothing_else_moves_them() {
    let key = Key::from_bytes([7; 32]);
    let exp =
        Experiment::from_toml_str("[run]\nname = \"web-test\"\nduration = \"1s\"\n", "t.toml")
            .unwrap();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let address = socket.local_addr().unwrap();
    // Both nodes "listen" on the one socket: the test hands every datagram to both cores.
    let targets = vec![
        Target {
            node: exp.nodes.node(Role::Controller).id,
            address,
        },
        Target {
            node: exp.nodes.node(Role::Actuator).id,
            address,
        },
    ];
    let controller = ControllerNode::new(
        &exp.controller,
        exp.codec_config(Role::Controller, Some(&key)),
        exp.run.period,
    )
    .unwrap();
    let actuator = ActuatorNode::new(
        exp.actuator.clone(),
        exp.codec_config(Role::Actuator, Some(&key)),
        exp.run.period,
    )
    .unwrap();
    let nodes = Arc::new(Mutex::new(Loop {
        controller,
        actuator,
        received: Vec::new(),
        mute_actuator: false,
    }));
    let stop_nodes = Arc::new(AtomicBool::new(false));
    let answering = {
        let (nodes, stop) = (Arc::clone(&nodes), Arc::clone(&stop_nodes));
        std::thread::spawn(move || answer(socket, nodes, stop))
    };
    let received = || nodes.lock().unwrap().received.len();
    let controller_state = || nodes.lock().unwrap().controller.state();
    let actuator_state = || nodes.lock().unwrap().actuator.state();

    let store = Store::open_in_memory().unwrap();
    let t0 = Time::from_millis(0);
    store
        .add_user("ann", Level::Operator, PASSWORD, t0)
        .unwrap();
    store
        .add_user("bob", Level::Operator, PASSWORD, t0)
        .unwrap();
    store.add_user("gus", Level::Guest, PASSWORD, t0).unwrap();
    let link = CommandLink::new(
        exp.run.effective_run_id(),
        Some(key.clone()),
        exp.run.period,
        targets,
    )
    .unwrap()
    .with_names(["controller".to_string(), "actuator".to_string()]);
    let plant = PlantAccess {
        law: Some(LawInfo::from_experiment(&exp).unwrap()),
        link: Some(link),
        commands: None,
    };
    let app = App::new(
        store,
        ServiceConfig::default(),
        Arc::new(SystemClock),
        plant,
    )
    .unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let web = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve(listener, app, async {
        let _ = stopped.await;
    }));

    let login = |user: &'static str| async move {
        let (status, cookie, _) = http(
            web,
            "POST",
            "/api/login",
            None,
            Some(json!({ "user": user, "password": PASSWORD })),
        )
        .await;
        assert_eq!(status, 200);
        cookie.unwrap()
    };
    let ann = login("ann").await;
    let bob = login("bob").await;
    let gus = login("gus").await;
    let command = |cookie: String, name: &'static str| async move {
        http(
            web,
            "POST",
            "/api/command",
            Some(&cookie),
            Some(json!({ "command": name })),
        )
        .await
    };

    // Without the token nothing is sent.
    let (status, _, body) = command(ann.clone(), "start").await;
    assert_eq!(status, 403, "{body}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(received(), 0);

    let (status, _, _) = http(web, "POST", "/api/token", Some(&ann), Some(json!({}))).await;
    assert_eq!(status, 200);
    // The answer comes once both nodes have acknowledged, with each one's state.
    let (status, _, body) = command(ann.clone(), "start").await;
    assert_eq!(status, 200, "{body}");
    // A copy to each, another every 20 ms to a node that has not answered, 3 at most: both
    // answer the first within a stall or two.
    let mut sent = body["sent"].as_u64().unwrap();
    assert!((2..=6).contains(&sent), "{body}");
    assert_eq!(body["acknowledged"], true, "{body}");
    let nodes_answer = |body: &Value, i: usize| {
        (
            body["nodes"][i]["acknowledged"].clone(),
            body["nodes"][i]["state"].clone(),
            body["nodes"][i]["outcome"].clone(),
        )
    };
    assert_eq!(
        nodes_answer(&body, 0),
        (json!(true), json!("running"), json!("applied"))
    );
    assert_eq!(
        nodes_answer(&body, 1),
        (json!(true), json!("running"), json!("applied"))
    );
    assert_eq!(body["nodes"][0]["node"], "controller", "{body}");
    assert_eq!(controller_state(), RunState::Running);
    assert_eq!(actuator_state(), ActuatorState::Running);

    let (status, _, body) = command(ann.clone(), "hold").await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["nodes"][0]["state"], "holding", "{body}");
    assert_eq!(body["nodes"][1]["state"], "holding", "{body}");
    sent += body["sent"].as_u64().unwrap();
    assert_eq!(controller_state(), RunState::Holding);
    assert_eq!(actuator_state(), ActuatorState::Holding);

    // Bob holds no token: his hold and stop are refused, his emergency stop goes through.
    let before = settled(&nodes, sent).await;
    assert_eq!(before, usize::try_from(sent).unwrap());
    let (status, _, _) = command(bob.clone(), "stop").await;
    assert_eq!(status, 403);
    let (status, _, _) = command(gus.clone(), "emergency-stop").await;
    assert_eq!(status, 403);
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(received(), before);
    let (status, _, body) = command(bob.clone(), "emergency-stop").await;
    assert_eq!(status, 200, "{body}");
    sent += body["sent"].as_u64().unwrap();
    assert_eq!(body["nodes"][0]["state"], "emergency-stopped", "{body}");
    assert_eq!(body["nodes"][1]["state"], "emergency-stopped", "{body}");
    assert_eq!(controller_state(), RunState::EmergencyStopped);
    assert!(
        matches!(actuator_state(), ActuatorState::Safe(_)),
        "{:?}",
        actuator_state()
    );

    // A replay of an earlier packet (the Start), a packet under another key, and one from a
    // node other than the supervisor: all refused, the state stays.
    let now = || RefTime::from_nanos(now_local().as_nanos());
    {
        let mut nodes = nodes.lock().unwrap();
        let commands_before = nodes.controller.counters().commands;
        for old in nodes.received.clone() {
            assert!(nodes.controller.handle_datagram(now(), &old).is_err());
        }
        let mut buf = [0u8; BUFFER_LEN];
        let controller_id = exp.nodes.node(Role::Controller).id;
        let run_id = exp.run.effective_run_id();
        let mut wrong_key = Codec::new(
            CodecConfig::new(ncs_protocol::node_id::SUPERVISOR, run_id)
                .with_key(Key::from_bytes([8; 32])),
        );
        let forged = wrong_key
            .encode_to(
                &Message::RunControl(RunControl::Resume),
                controller_id,
                now(),
                &mut buf,
            )
            .unwrap()
            .to_vec();
        assert!(nodes.controller.handle_datagram(now(), &forged).is_err());
        let sensor_id = exp.nodes.node(Role::Sensor).id;
        let mut impostor = Codec::new(CodecConfig::new(sensor_id, run_id).with_key(key.clone()));
        let forged = impostor
            .encode_to(
                &Message::RunControl(RunControl::Resume),
                controller_id,
                now(),
                &mut buf,
            )
            .unwrap()
            .to_vec();
        assert!(nodes.controller.handle_datagram(now(), &forged).is_err());
        assert_eq!(nodes.controller.state(), RunState::EmergencyStopped);
        assert_eq!(nodes.controller.counters().commands, commands_before);
        // Nothing refused by the codec is answered.
        let mut ack = [0u8; BUFFER_LEN];
        assert!(
            nodes
                .controller
                .poll_run_control_ack(now(), &mut ack)
                .is_none()
        );
    }

    // The holder resumes. A node that does not answer is named in a 504, after the
    // retransmissions; the one that answered is listed with its state.
    nodes.lock().unwrap().mute_actuator = true;
    let before = settled(&nodes, sent).await;
    let (status, _, body) = command(ann.clone(), "resume").await;
    assert_eq!(status, 504, "{body}");
    assert!(
        body["message"]
            .as_str()
            .unwrap()
            .contains("no acknowledgement from actuator"),
        "{body}"
    );
    assert_eq!(body["nodes"][0]["state"], "running", "{body}");
    assert_eq!(body["nodes"][1]["acknowledged"], false, "{body}");
    // The silent actuator gets 3 copies 20 ms apart and then 5 more; the controller answers
    // its first (or one of the first three).
    let resume_sent = body["sent"].as_u64().unwrap();
    assert!((9..=11).contains(&resume_sent), "{body}");
    let total = settled(&nodes, before as u64 + resume_sent).await;
    assert_eq!(total - before, usize::try_from(resume_sent).unwrap());
    let actuator_id = exp.nodes.node(Role::Actuator).id;
    let to_actuator = nodes.lock().unwrap().received[before..]
        .iter()
        .filter(|bytes| {
            Packet::new_checked(&bytes[..])
                .and_then(|packet| Header::parse(&packet))
                .is_ok_and(|header| header.destination == actuator_id)
        })
        .count();
    assert_eq!(to_actuator, 8, "{body}");
    assert_eq!(controller_state(), RunState::Running);
    nodes.lock().unwrap().mute_actuator = false;

    // A command a node refuses is answered 409 with its reason: the controller cannot hold
    // after a stop.
    let (status, _, body) = command(ann.clone(), "stop").await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["nodes"][0]["state"], "stopped", "{body}");
    assert_eq!(controller_state(), RunState::Stopped);
    assert_eq!(actuator_state(), ActuatorState::Stopped);
    let (status, _, body) = command(ann.clone(), "hold").await;
    assert_eq!(status, 409, "{body}");
    assert_eq!(body["nodes"][0]["outcome"], "refused", "{body}");
    assert!(
        body["message"]
            .as_str()
            .unwrap()
            .contains("only a running controller can hold"),
        "{body}"
    );

    stop_nodes.store(true, Ordering::Relaxed);
    answering.join().unwrap();
    let _ = stop.send(());
    server.await.unwrap().unwrap();
}
