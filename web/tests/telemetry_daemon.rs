//! A real controller daemon's telemetry reaches a `/ws` client: `ncs_shell::controller` runs
//! on loopback with `telemetry` pointed at the service's receiver, a thread plays the sensor,
//! and a Foxglove-protocol client sees the measurements it sent, stamped with the ticks' own
//! deadlines, in order.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use support::daemon::{DaemonSetup, now_ref, spawn_controller, spawn_sensor};

use std::sync::Arc;
use std::time::Duration;

use controller_node::ControllerConfig;
use futures_util::{SinkExt, StreamExt};
use ncs_protocol::time::TimeDelta;
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{CodecConfig, Key, Routes, node_id};
use ncs_shell::controller::TelemetryTarget;
use ncs_web::telemetry::ReceiverConfig;
use serde_json::{Value, json};
use support::Harness;
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;

const RUN: u32 = 0xda;
const H: TimeDelta = TimeDelta::from_millis(10);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_running_controllers_telemetry_reaches_a_foxglove_client() {
    let key = Key::from_bytes([3; 32]);
    let harness = Harness::plain();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let http = listener.local_addr().unwrap();
    let router = harness.app.router();
    tokio::spawn(async move { axum::serve(listener, router).await.unwrap() });
    let socket = ncs_web::telemetry::bind("127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let udp = socket.local_addr().unwrap();
    let codec = CodecConfig::new(node_id::SUPERVISOR, RUN)
        .with_key(key.clone())
        .accepting(MessageKind::Telemetry, 3);
    tokio::spawn(ncs_web::telemetry::receive(
        socket,
        ReceiverConfig {
            codec,
            names: [(3, "controller".to_string())].into(),
        },
        Arc::clone(harness.app.hub()),
        now_ref,
    ));

    let cookie = harness.login("gus").await;
    let mut request = format!("ws://{http}/ws").into_client_request().unwrap();
    request
        .headers_mut()
        .insert("cookie", HeaderValue::from_str(&cookie).unwrap());
    request.headers_mut().insert(
        "sec-websocket-protocol",
        HeaderValue::from_static("foxglove.websocket.v1"),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(request).await.unwrap();
    let subscribe = json!({ "op": "subscribe", "subscriptions": [
        { "id": 1, "channelId": 1 }, { "id": 5, "channelId": 5 }, { "id": 6, "channelId": 6 },
    ]});
    ws.send(WsMessage::Text(subscribe.to_string().into()))
        .await
        .unwrap();

    // The daemon: 1.5 s from an epoch 300 ms ahead, telemetry at 50 Hz.
    let out = tempfile::tempdir().unwrap();
    let epoch = now_ref() + TimeDelta::from_millis(300);
    let setup = DaemonSetup {
        controller: ControllerConfig::default(),
        node_id: 3,
        run_id: RUN,
        key: key.clone(),
        routes: Routes::default().sending(MessageKind::ControlSequence, 4),
        period: H,
        duration: TimeDelta::from_millis(1500),
        epoch,
        telemetry: Some(TelemetryTarget {
            to: udp,
            rate_hz: 50.0,
        }),
        out_dir: out.path(),
    };
    let daemon = spawn_controller(&setup);
    let run = daemon.run;
    // The sensor: y = (k / 100, 2) for each step k, sampled at its tick.
    let sensor = spawn_sensor(daemon.plant, daemon.address, &setup, 150, |k| {
        vec![k as f64 / 100.0, 2.0]
    });

    let mut tracking: Vec<(u64, Value)> = Vec::new();
    let mut laws = Vec::new();
    let mut health = Vec::new();
    while tracking.len() < 60 {
        let message = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("telemetry within 5 s")
            .unwrap()
            .unwrap();
        let WsMessage::Binary(bytes) = message else {
            continue;
        };
        let id = u32::from_le_bytes(bytes[1..5].try_into().unwrap());
        let t = u64::from_le_bytes(bytes[5..13].try_into().unwrap());
        let payload: Value = serde_json::from_slice(&bytes[13..]).unwrap();
        match id {
            1 => tracking.push((t, payload)),
            5 => health.push(payload),
            6 => laws.push(payload["law"].as_str().unwrap().to_string()),
            other => panic!("subscription {other}"),
        }
    }
    sensor.join().unwrap();
    let stats = run.join().unwrap().unwrap();

    let epoch_ns = epoch.as_nanos() as u64;
    for pair in tracking.windows(2) {
        assert!(pair[1].0 > pair[0].0, "time stamps increase");
    }
    for (t, payload) in &tracking {
        // Each stamp is a tick's deadline, epoch + k h, not an arrival time.
        let since = t - epoch_ns;
        assert_eq!(since % H.as_nanos() as u64, 0, "{since} ns after the epoch");
        let y = payload["y"].as_array().unwrap();
        assert_eq!(y[1], 2.0);
        let k = y[0].as_f64().unwrap() * 100.0;
        let tick = since / H.as_nanos() as u64;
        // The newest measurement at tick `tick` is of that step or one or two before it.
        assert!(
            k <= tick as f64 + 1e-6 && k >= tick as f64 - 2.0 - 1e-6,
            "y of step {k} at tick {tick}"
        );
        assert_eq!(payload["r"].as_array().unwrap().len(), 2);
    }
    assert_eq!(laws.first().map(String::as_str), Some("gpc-ncs"));
    assert!(!health.is_empty());
    // `TimeBase::identity()` records no clock sync, so the bound is unknown: null.
    assert!(
        health
            .iter()
            .all(|h| h["node"] == "controller" && h["sync_bound_us"].is_null())
    );
    let telemetry = stats.telemetry.unwrap();
    assert!(telemetry.sent >= 60, "{telemetry:?}");
    assert_eq!(telemetry.encode_errors, 0);
    let report = harness.get("/api/telemetry", &cookie).await.body;
    assert_eq!(report["receiver"]["windows"], telemetry.sent);
}
