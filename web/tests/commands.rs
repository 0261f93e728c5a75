//! `/api/command` to the loop: the service on a real loopback listener, its run-control
//! packets received on a loopback UDP socket and handed to the real controller and actuator
//! cores, which change state; packets that did not come from the service are refused.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::time::Duration;

use actuator_node::{ActuatorNode, ActuatorState};
use controller_node::{ControllerNode, RunState};
use ncs_experiment::{Experiment, Role, Target};
use ncs_protocol::time::RefTime;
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

struct Loop {
    socket: UdpSocket,
    controller: ControllerNode,
    actuator: ActuatorNode,
    received: Vec<Vec<u8>>,
}

impl Loop {
    /// Every datagram that arrives within `wait`, handed to both cores; returns how many.
    fn deliver(&mut self, wait: Duration) -> usize {
        self.socket.set_read_timeout(Some(wait)).unwrap();
        let mut count = 0;
        let mut buf = [0u8; BUFFER_LEN];
        while let Ok(len) = self.socket.recv(&mut buf) {
            let bytes = &buf[..len];
            let now = RefTime::from_nanos(now_local().as_nanos());
            // The same packet reaches both cores: each is addressed to one of them, the other
            // refuses it as not its own.
            let c = self.controller.handle_datagram(now, bytes).is_ok();
            let a = self.actuator.handle_datagram(now, bytes).is_ok();
            assert!(c ^ a || !(c || a), "one packet taken by both cores");
            self.received.push(bytes.to_vec());
            count += 1;
            self.socket
                .set_read_timeout(Some(Duration::from_millis(300)))
                .unwrap();
        }
        count
    }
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
    let mut nodes = Loop {
        socket,
        controller,
        actuator,
        received: Vec::new(),
    };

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
    .unwrap();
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
    assert_eq!(nodes.deliver(Duration::from_millis(300)), 0);

    let (status, _, _) = http(web, "POST", "/api/token", Some(&ann), Some(json!({}))).await;
    assert_eq!(status, 200);
    let (status, _, body) = command(ann.clone(), "start").await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["sent"], 6, "3 copies to each of 2 nodes");
    assert_eq!(nodes.deliver(Duration::from_secs(5)), 6);
    assert_eq!(nodes.controller.state(), RunState::Running);
    assert_eq!(nodes.actuator.state(), ActuatorState::Running);

    let (status, _, _) = command(ann.clone(), "hold").await;
    assert_eq!(status, 200);
    nodes.deliver(Duration::from_secs(5));
    assert_eq!(nodes.controller.state(), RunState::Holding);
    assert_eq!(nodes.actuator.state(), ActuatorState::Holding);

    // Bob holds no token: his hold and stop are refused, his emergency stop goes through.
    let (status, _, _) = command(bob.clone(), "stop").await;
    assert_eq!(status, 403);
    let (status, _, _) = command(gus.clone(), "emergency-stop").await;
    assert_eq!(status, 403);
    assert_eq!(nodes.deliver(Duration::from_millis(300)), 0);
    let (status, _, body) = command(bob.clone(), "emergency-stop").await;
    assert_eq!(status, 200, "{body}");
    nodes.deliver(Duration::from_secs(5));
    assert_eq!(nodes.controller.state(), RunState::EmergencyStopped);
    assert!(
        matches!(nodes.actuator.state(), ActuatorState::Safe(_)),
        "{:?}",
        nodes.actuator.state()
    );

    // A replay of an earlier packet (the Start), a packet under another key, and one from a
    // node other than the supervisor: all refused, the state stays.
    let now = || RefTime::from_nanos(now_local().as_nanos());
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

    // The holder resumes, then stops the run.
    let (status, _, _) = command(ann.clone(), "resume").await;
    assert_eq!(status, 200);
    nodes.deliver(Duration::from_secs(5));
    assert_eq!(nodes.controller.state(), RunState::Running);
    let (status, _, _) = command(ann.clone(), "stop").await;
    assert_eq!(status, 200);
    nodes.deliver(Duration::from_secs(5));
    assert_eq!(nodes.controller.state(), RunState::Stopped);
    assert_eq!(nodes.actuator.state(), ActuatorState::Stopped);

    let _ = stop.send(());
    server.await.unwrap().unwrap();
}
