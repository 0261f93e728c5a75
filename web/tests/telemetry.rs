//! Live telemetry end to end, in process: telemetry datagrams (encoded by the protocol's own
//! codec, or sent by a real controller daemon) into the service's UDP receiver, out of `/ws`
//! to a Foxglove-protocol client that logged in over the REST API; and the refusals.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    ActuatorPoint, ActuatorTelemetry, AppliedSource, BUFFER_LEN, Codec, CodecConfig, Key,
    LawParameter, Message, NodeHealth, OutputAttributes, SupervisionState, Telemetry,
    TelemetryPoint, node_id,
};
use ncs_runtime::clock::now_local;
use ncs_web::service::{PlantAccess, ServiceConfig};
use ncs_web::telemetry::ReceiverConfig;
use serde_json::{Value, json};
use support::Harness;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::{Error as WsError, Message as WsMessage};

const RUN: u32 = 0x5eb;
const CONTROLLER: u16 = 3;
const ACTUATOR: u16 = 4;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

fn key() -> Key {
    Key::from_bytes([7; 32])
}

fn now_ref() -> RefTime {
    RefTime::from_nanos(now_local().as_nanos())
}

/// The service on a loopback listener with a telemetry receiver; its HTTP and UDP addresses.
async fn start(harness: &Harness) -> (SocketAddr, SocketAddr) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let http = listener.local_addr().unwrap();
    let router = harness.app.router();
    tokio::spawn(async move {
        axum::serve(listener, router).await.unwrap();
    });
    let socket = ncs_web::telemetry::bind("127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let udp = socket.local_addr().unwrap();
    let codec = CodecConfig::new(node_id::SUPERVISOR, RUN)
        .with_key(key())
        .accepting(MessageKind::Telemetry, CONTROLLER)
        .accepting(MessageKind::ActuatorTelemetry, ACTUATOR);
    let names = [
        (CONTROLLER, "controller".to_string()),
        (ACTUATOR, "actuator".to_string()),
    ]
    .into();
    tokio::spawn(ncs_web::telemetry::receive(
        socket,
        ReceiverConfig { codec, names },
        Arc::clone(harness.app.hub()),
        now_ref,
    ));
    (http, udp)
}

async fn connect(
    http: SocketAddr,
    query: &str,
    cookie: Option<&str>,
    origin: Option<&str>,
    subprotocol: bool,
) -> Result<Ws, WsError> {
    let mut request = format!("ws://{http}/ws{query}")
        .into_client_request()
        .unwrap();
    let headers = request.headers_mut();
    if let Some(cookie) = cookie {
        headers.insert("cookie", HeaderValue::from_str(cookie).unwrap());
    }
    if let Some(origin) = origin {
        headers.insert("origin", HeaderValue::from_str(origin).unwrap());
    }
    if subprotocol {
        headers.insert(
            "sec-websocket-protocol",
            HeaderValue::from_static("foxglove.websocket.v1"),
        );
    }
    tokio_tungstenite::connect_async(request)
        .await
        .map(|(ws, response)| {
            assert_eq!(
                response.headers()["sec-websocket-protocol"],
                "foxglove.websocket.v1"
            );
            ws
        })
}

fn refused_with(result: Result<Ws, WsError>) -> u16 {
    match result {
        Err(WsError::Http(response)) => response.status().as_u16(),
        Err(other) => panic!("refused without an HTTP status: {other}"),
        Ok(_) => panic!("the upgrade was accepted"),
    }
}

async fn next_json(ws: &mut Ws) -> Value {
    loop {
        let message = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("a message within 5 s")
            .unwrap()
            .unwrap();
        if let WsMessage::Text(text) = message {
            return serde_json::from_str(&text).unwrap();
        }
    }
}

/// The next `messageData`: subscription id, log time, payload.
async fn next_data(ws: &mut Ws) -> (u32, u64, Value) {
    loop {
        let message = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("a message within 5 s")
            .unwrap()
            .unwrap();
        if let WsMessage::Binary(bytes) = message {
            assert_eq!(bytes[0], 0x01, "messageData opcode");
            let id = u32::from_le_bytes(bytes[1..5].try_into().unwrap());
            let t = u64::from_le_bytes(bytes[5..13].try_into().unwrap());
            return (id, t, serde_json::from_slice(&bytes[13..]).unwrap());
        }
    }
}

/// serverInfo, advertise, then a subscription of `topics` (ids 10, 11, ...).
async fn handshake_and_subscribe(ws: &mut Ws, topics: &[&str]) -> Vec<(u32, String)> {
    let info = next_json(ws).await;
    assert_eq!(info["op"], "serverInfo");
    let advertise = next_json(ws).await;
    assert_eq!(advertise["op"], "advertise");
    let channels = advertise["channels"].as_array().unwrap();
    let mut subscriptions = Vec::new();
    for (i, topic) in topics.iter().enumerate() {
        let channel = channels
            .iter()
            .find(|c| c["topic"] == *topic)
            .unwrap_or_else(|| panic!("{topic} advertised"));
        assert_eq!(channel["encoding"], "json");
        subscriptions.push(json!({ "id": 10 + i, "channelId": channel["id"] }));
    }
    let request = json!({ "op": "subscribe", "subscriptions": subscriptions });
    ws.send(WsMessage::Text(request.to_string().into()))
        .await
        .unwrap();
    topics
        .iter()
        .enumerate()
        .map(|(i, t)| (10 + i as u32, t.to_string()))
        .collect()
}

fn window(epoch: RefTime, first_k: u64, at: impl Fn(u64) -> RefTime) -> Telemetry {
    let point = |k: u64| TelemetryPoint {
        k,
        at: at(k),
        y: vec![k as f64 * 0.5, -(k as f64)],
        r: vec![10.0, -10.0],
        u: vec![0.1],
        tau_sc: Some(TimeDelta::from_micros(20_000)),
        tau_ca: Some(TimeDelta::from_micros(15_000)),
    };
    Telemetry {
        epoch,
        law: "gpc-ncs".into(),
        points: vec![point(first_k), point(first_k + 1)],
        samples_lost: first_k / 10,
        plans_lost: 1,
        health: NodeHealth {
            lateness_p99_ns: 51_000,
            deadline_misses: 0,
            sync_bound_ns: Some(7_000),
        },
        dropped: 0,
        parameters: None,
        supervision: None,
        attributes: Vec::new(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foxglove_client_gets_the_windows_in_order_with_their_own_time_stamps() {
    let harness = Harness::plain();
    let (http, udp) = start(&harness).await;
    let cookie = harness.login("gus").await;
    let origin = format!("http://{http}");
    let mut ws = connect(http, "", Some(&cookie), Some(&origin), true)
        .await
        .unwrap();
    let subs = handshake_and_subscribe(&mut ws, &["/loop/tracking", "/node/health"]).await;
    // Let the subscription reach the server before the first window.
    tokio::time::sleep(Duration::from_millis(200)).await;

    let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut codec = Codec::new(
        CodecConfig::new(CONTROLLER, RUN)
            .with_key(key())
            .sending(MessageKind::Telemetry, node_id::SUPERVISOR),
    );
    // Reference times well in the past of the arrival: the stamps must be the samples'.
    let epoch = RefTime::from_nanos(now_ref().as_nanos() - 60_000_000_000);
    let at = |k: u64| epoch + TimeDelta::from_millis(10 * k as i64);
    let mut buf = [0u8; BUFFER_LEN];
    let windows = 20u64;
    for w in 0..windows {
        let t = window(epoch, 100 + 2 * w, at);
        let bytes = codec
            .encode(&Message::Telemetry(t), now_ref(), &mut buf)
            .unwrap();
        sender.send_to(bytes, udp).unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let mut tracking = Vec::new();
    let mut health = 0;
    while tracking.len() < 2 * windows as usize || health < windows as usize {
        let (id, t, payload) = next_data(&mut ws).await;
        let topic = &subs.iter().find(|(s, _)| *s == id).unwrap().1;
        let seconds = (t as i64 - epoch.as_nanos()) as f64 / 1e9;
        assert!((payload["t_s"].as_f64().unwrap() - seconds).abs() < 1e-9);
        match topic.as_str() {
            "/loop/tracking" => tracking.push((t, payload)),
            "/node/health" => {
                health += 1;
                assert_eq!(payload["node"], "controller");
                assert_eq!(payload["lateness_p99_us"], 51.0);
                assert_eq!(payload["sync_bound_us"], 7.0);
            }
            other => panic!("not subscribed to {other}"),
        }
    }
    assert_eq!(health, windows as usize);
    for (i, (t, payload)) in tracking.iter().enumerate() {
        let k = 100 + i as u64;
        assert_eq!(
            *t,
            at(k).as_nanos() as u64,
            "the tick's own time stamp, in order"
        );
        assert_eq!(payload["y"], json!([k as f64 * 0.5, -(k as f64)]));
        assert_eq!(payload["r"], json!([10.0, -10.0]));
    }
    let report = harness.get("/api/telemetry", &cookie).await.body;
    assert_eq!(report["receiver"]["windows"], windows);
    assert_eq!(report["clients"], 1);

    // Unsubscribing stops the messages; the socket stays open.
    let ids: Vec<u32> = subs.iter().map(|(id, _)| *id).collect();
    let request = json!({ "op": "unsubscribe", "subscriptionIds": ids });
    ws.send(WsMessage::Text(request.to_string().into()))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let t = window(epoch, 500, at);
    let bytes = codec
        .encode(&Message::Telemetry(t), now_ref(), &mut buf)
        .unwrap();
    sender.send_to(bytes, udp).unwrap();
    let quiet = tokio::time::timeout(Duration::from_millis(500), ws.next()).await;
    assert!(quiet.is_err(), "a message after unsubscribing: {quiet:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_laws_state_the_attributes_and_the_actuator_reach_their_channels() {
    let harness = Harness::plain();
    let (http, udp) = start(&harness).await;
    let cookie = harness.login("gus").await;
    let origin = format!("http://{http}");
    let mut ws = connect(http, "", Some(&cookie), Some(&origin), true)
        .await
        .unwrap();
    let topics = [
        "/loop/law",
        "/loop/supervision",
        "/loop/attributes",
        "/actuator/state",
        "/node/health",
    ];
    let subs = handshake_and_subscribe(&mut ws, &topics).await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
    let codec = |node, kind| {
        Codec::new(
            CodecConfig::new(node, RUN)
                .with_key(key())
                .sending(kind, node_id::SUPERVISOR),
        )
    };
    let mut controller = codec(CONTROLLER, MessageKind::Telemetry);
    let mut actuator = codec(ACTUATOR, MessageKind::ActuatorTelemetry);
    let epoch = RefTime::from_nanos(now_ref().as_nanos() - 60_000_000_000);
    let at = |k: u64| epoch + TimeDelta::from_millis(10 * k as i64);
    let mut buf = [0u8; BUFFER_LEN];
    // Two rounds 100 ms apart: a channel's first message goes out once the next one shows
    // the spacing (the client's decimation window).
    for first in [100u64, 110] {
        // The servo's window: parameters, supervision, one output's step.
        let mut servo = window(epoch, first, at);
        servo.law = "servo".into();
        servo.parameters = Some(vec![LawParameter {
            name: "kp".into(),
            value: 2.5,
        }]);
        servo.supervision = Some(SupervisionState {
            mode: vec![2, 0],
            model: vec![9.5, -1.0],
            gains: vec![[2.5, 0.5, 0.0], [1.0, 0.0, 0.0]],
            refused: 3,
            fallbacks: 1,
            latched: true,
        });
        servo.attributes = vec![OutputAttributes {
            output: 1,
            step_k: 40,
            target: -10.0,
            rise_time_s: 0.35,
            settling_time_s: 1.25,
            overshoot: 0.0625,
            offset: -0.001,
            peak_time_s: None,
        }];
        let bytes = controller
            .encode(&Message::Telemetry(servo), now_ref(), &mut buf)
            .unwrap();
        sender.send_to(bytes, udp).unwrap();
        let point = |k: u64, source| ActuatorPoint {
            k,
            at: at(k),
            applied: vec![0.25],
            source,
            buffer_depth: 9,
            steps_left: 8,
        };
        let act = ActuatorTelemetry {
            epoch,
            state: "running".into(),
            points: vec![
                point(first, AppliedSource::Fallback),
                point(first + 1, AppliedSource::FreshSlot),
            ],
            fallback_ticks: 5,
            hold_ticks: 2,
            underruns: 7,
            watchdog_trips: 0,
            watchdog_left: Some(TimeDelta::from_millis(150)),
            health: NodeHealth {
                lateness_p99_ns: 33_000,
                deadline_misses: 4,
                sync_bound_ns: None,
            },
            dropped: 0,
        };
        let bytes = actuator
            .encode(&Message::ActuatorTelemetry(act), now_ref(), &mut buf)
            .unwrap();
        sender.send_to(bytes, udp).unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let mut got: Vec<(String, u64, Value)> = Vec::new();
    // The first round's law, supervision, attributes, both actuator points, both nodes' health.
    let first_round = |got: &[(String, u64, Value)]| {
        let n = |topic: &str| got.iter().filter(|(t, _, _)| t == topic).count();
        n("/loop/law") >= 1
            && n("/loop/supervision") >= 1
            && n("/loop/attributes") >= 1
            && n("/actuator/state") >= 2
            && n("/node/health") >= 2
    };
    while !first_round(&got) {
        let (id, t, payload) = next_data(&mut ws).await;
        let topic = subs.iter().find(|(s, _)| *s == id).unwrap().1.clone();
        let seconds = (t as i64 - epoch.as_nanos()) as f64 / 1e9;
        assert!((payload["t_s"].as_f64().unwrap() - seconds).abs() < 1e-9);
        got.push((topic, t, payload));
    }
    let one = |topic: &str| -> Vec<(u64, Value)> {
        got.iter()
            .filter(|(t, _, _)| t == topic)
            .map(|(_, t, p)| (*t, p.clone()))
            .collect()
    };
    let last = at(101).as_nanos() as u64;
    let law = one("/loop/law");
    assert_eq!(law[0].0, last, "the window's last tick");
    assert_eq!(
        law[0].1,
        json!({ "t_s": 1.01, "law": "servo", "parameters": [{ "name": "kp", "value": 2.5 }] })
    );
    let sup = &one("/loop/supervision")[0].1;
    assert_eq!(sup["mode"], json!([2, 0]));
    assert_eq!(sup["y_m"], json!([9.5, -1.0]));
    assert_eq!(sup["gains"][0], json!([2.5, 0.5, 0.0]));
    assert_eq!(
        (
            &sup["safety_refused"],
            &sup["safety_fallbacks"],
            &sup["safety_latched"]
        ),
        (&json!(3), &json!(1), &json!(true))
    );
    let attributes = &one("/loop/attributes")[0].1["outputs"][0];
    assert_eq!(
        *attributes,
        json!({
            "output": 1, "step_k": 40, "target": -10.0, "rise_time_s": 0.35,
            "settling_time_s": 1.25, "overshoot": 0.0625, "offset": -0.001, "peak_time_s": null,
        })
    );
    let states = one("/actuator/state");
    let stamps: Vec<u64> = states.iter().take(2).map(|(t, _)| *t).collect();
    assert_eq!(
        stamps,
        [at(100).as_nanos() as u64, last],
        "each point's own tick"
    );
    assert_eq!(states[0].1["source"], "fallback");
    assert_eq!(states[1].1["source"], "fresh-slot");
    assert_eq!(states[1].1["buffer_depth"], 9);
    assert_eq!(states[1].1["steps_left"], 8);
    assert_eq!(states[1].1["fallback_ticks"], 5);
    assert_eq!(states[1].1["underruns"], 7);
    assert_eq!(states[1].1["watchdog_left_ms"], 150.0);
    assert_eq!(states[1].1["state"], "running");
    let nodes: Vec<Value> = one("/node/health")
        .into_iter()
        .take(2)
        .map(|(_, p)| p["node"].clone())
        .collect();
    assert!(nodes.contains(&json!("controller")) && nodes.contains(&json!("actuator")));
    let actuator_health = one("/node/health")
        .into_iter()
        .find(|(_, p)| p["node"] == "actuator")
        .unwrap()
        .1;
    assert_eq!(actuator_health["lateness_p99_us"], 33.0);
    assert_eq!(actuator_health["deadline_misses"], 4);
    let report = harness.get("/api/telemetry", &cookie).await.body;
    assert_eq!(report["receiver"]["windows"], 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn upgrades_without_a_session_with_a_forged_cookie_or_from_another_origin_are_refused() {
    let harness = Harness::plain();
    let (http, _) = start(&harness).await;
    let cookie = harness.login("ann").await;
    let origin = format!("http://{http}");
    assert_eq!(
        refused_with(connect(http, "", None, Some(&origin), true).await),
        401
    );
    let forged = format!("ncs_session={}", "ab".repeat(32));
    assert_eq!(
        refused_with(connect(http, "", Some(&forged), Some(&origin), true).await),
        401
    );
    assert_eq!(
        refused_with(connect(http, "", Some(&cookie), Some("http://evil.example"), true).await),
        403
    );
    assert_eq!(
        refused_with(connect(http, "", Some(&cookie), Some(&origin), false).await),
        400
    );
    assert_eq!(
        refused_with(connect(http, "?rate=0", Some(&cookie), Some(&origin), true).await),
        400
    );
    let report = harness.get("/api/telemetry", &cookie).await.body;
    assert_eq!(report["refused_session"], 2);
    assert_eq!(report["refused_origin"], 1);
    // An allowed other origin, and a client with no Origin at all (not a browser).
    let harness = Harness::new(
        ServiceConfig {
            allowed_origins: vec!["http://lab.example:8080".into()],
            ..ServiceConfig::default()
        },
        PlantAccess::default(),
    );
    let (http, _) = start(&harness).await;
    let cookie = harness.login("ann").await;
    connect(
        http,
        "",
        Some(&cookie),
        Some("http://lab.example:8080"),
        true,
    )
    .await
    .unwrap();
    connect(http, "?rate=5", Some(&cookie), None, true)
        .await
        .unwrap();
    // Logging out closes the session the socket was opened with: a new upgrade is refused.
    harness.post("/api/logout", &cookie, json!({})).await;
    assert_eq!(
        refused_with(connect(http, "", Some(&cookie), None, true).await),
        401
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_unauthenticated_and_misdirected_datagrams_are_counted_and_dropped() {
    let harness = Harness::plain();
    let (http, udp) = start(&harness).await;
    let cookie = harness.login("gus").await;
    let mut ws = connect(http, "", Some(&cookie), None, true).await.unwrap();
    handshake_and_subscribe(&mut ws, &["/loop/tracking"]).await;
    tokio::time::sleep(Duration::from_millis(200)).await;

    let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
    let epoch = RefTime::from_nanos(now_ref().as_nanos() - 1_000_000_000);
    let at = |k: u64| epoch + TimeDelta::from_millis(10 * k as i64);
    let mut buf = [0u8; BUFFER_LEN];
    let mut send = |config: CodecConfig, k: u64| {
        let mut codec = Codec::new(config.sending(MessageKind::Telemetry, node_id::SUPERVISOR));
        let t = window(epoch, k, at);
        let bytes = codec
            .encode(&Message::Telemetry(t), now_ref(), &mut buf)
            .unwrap();
        sender.send_to(bytes, udp).unwrap();
    };
    // Garbage, no tag, another key, another run, a sender not taken from, and one good one.
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .send_to(b"not a packet of ncs: no magic, no header, nothing", udp)
        .unwrap();
    send(CodecConfig::new(CONTROLLER, RUN), 10);
    send(
        CodecConfig::new(CONTROLLER, RUN).with_key(Key::from_bytes([8; 32])),
        20,
    );
    send(CodecConfig::new(CONTROLLER, RUN + 1).with_key(key()), 30);
    send(CodecConfig::new(2, RUN).with_key(key()), 40);
    send(CodecConfig::new(CONTROLLER, RUN).with_key(key()), 50);
    let (_, t, payload) = next_data(&mut ws).await;
    assert_eq!(t, at(50).as_nanos() as u64, "only the good window gets out");
    assert_eq!(payload["y"][0], 25.0);

    let report = harness.get("/api/telemetry", &cookie).await.body;
    let receiver = &report["receiver"];
    assert_eq!(receiver["datagrams"], 6);
    assert_eq!(receiver["windows"], 1);
    let decode = &receiver["decode"];
    assert_eq!(decode["accepted"], 1);
    assert_eq!(decode["bad_magic"], 1, "{decode}");
    assert_eq!(decode["missing_tag"], 1);
    assert_eq!(decode["bad_tag"], 1);
    assert_eq!(decode["wrong_run"], 1);
    assert_eq!(decode["unexpected_sender"], 1);
}
