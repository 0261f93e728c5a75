//! Telemetry latency on loopback: a real controller daemon (`ncs_shell::controller`, the
//! default `gpc-ncs` law, 10 ms period, telemetry at 50 Hz) fed by a sensor thread, the
//! service's telemetry receiver and `/ws`, and CLIENTS Foxglove-protocol clients, all in this
//! process. Each client subscribes to `/loop/tracking` and `/node/health`; the latency of a
//! window is a client's receive time (`CLOCK_MONOTONIC`, this host's reference time) minus the
//! time stamp of the `/node/health` message, which is the window's last tick's deadline: from
//! the tick's deadline through the tick, the telemetry thread, UDP, the receiver, the
//! broadcast and the WebSocket to the client. Also prints the controller's tick lateness.
//!
//! ```sh
//! cargo run --release -p ncs-web --example telemetry_latency -- CLIENTS SECONDS [off]
//! ```
//!
//! `off`: the controller sends no telemetry (the lateness baseline).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use controller_node::ControllerConfig;
use futures_util::{SinkExt, StreamExt};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{BUFFER_LEN, Codec, CodecConfig, Key, Message, Routes, SensorSample, node_id};
use ncs_runtime::clock::now_local;
use ncs_shell::controller::{
    ControllerDaemon, ControllerDaemonConfig, RunConfig, StartMode, TelemetryTarget,
};
use ncs_web::service::{App, PlantAccess, ServiceConfig, SystemClock, serve};
use ncs_web::store::Store;
use ncs_web::telemetry::ReceiverConfig;
use ncs_web_core::{Level, Time};
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;

const PASSWORD: &str = "long enough password";
const RUN: u32 = 0x1a7;
const H: TimeDelta = TimeDelta::from_millis(10);

fn now_ref() -> RefTime {
    RefTime::from_nanos(now_local().as_nanos())
}

async fn login(addr: SocketAddr) -> String {
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    let body = json!({ "user": "gus", "password": PASSWORD }).to_string();
    let request = format!(
        "POST /api/login HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).await.unwrap();
    let text = String::from_utf8(response).unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix("set-cookie: "))
        .map(|c| c.split(';').next().unwrap().to_string())
        .expect("a session cookie")
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let mut args = std::env::args().skip(1);
    let clients: usize = args.next().map_or(1, |a| a.parse().unwrap());
    let seconds: i64 = args.next().map_or(10, |a| a.parse().unwrap());
    let telemetry_on = args.next().as_deref() != Some("off");
    let key = Key::from_bytes([5; 32]);

    let store = Store::open_in_memory().unwrap();
    store
        .add_user("gus", Level::Guest, PASSWORD, Time::from_millis(0))
        .unwrap();
    let config = ServiceConfig {
        supervisor: ncs_web_core::Config {
            client_quota: 64,
            ..Default::default()
        },
        ..ServiceConfig::default()
    };
    let app = App::new(store, config, Arc::new(SystemClock), PlantAccess::default()).unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let http = listener.local_addr().unwrap();
    tokio::spawn(serve(listener, Arc::clone(&app), std::future::pending()));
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
        Arc::clone(app.hub()),
        now_ref,
    ));

    // The clients: latencies of /node/health, count of /loop/tracking.
    let latencies: Arc<Mutex<Vec<f64>>> = Arc::default();
    let tracking: Arc<Mutex<u64>> = Arc::default();
    let mut tasks = Vec::new();
    for _ in 0..clients {
        let cookie = login(http).await;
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
            { "id": 1, "channelId": 1 }, { "id": 5, "channelId": 5 },
        ]});
        ws.send(WsMessage::Text(subscribe.to_string().into()))
            .await
            .unwrap();
        let latencies = Arc::clone(&latencies);
        let tracking = Arc::clone(&tracking);
        tasks.push(tokio::spawn(async move {
            while let Some(Ok(message)) = ws.next().await {
                let WsMessage::Binary(bytes) = message else {
                    continue;
                };
                let received = now_local().as_nanos();
                let id = u32::from_le_bytes(bytes[1..5].try_into().unwrap());
                let t = u64::from_le_bytes(bytes[5..13].try_into().unwrap()) as i64;
                if id == 5 {
                    latencies.lock().unwrap().push((received - t) as f64 / 1e6);
                } else {
                    *tracking.lock().unwrap() += 1;
                }
            }
        }));
    }

    let out = tempfile::tempdir().unwrap();
    let plant = UdpSocket::bind("127.0.0.1:0").unwrap();
    let epoch = now_ref() + TimeDelta::from_millis(500);
    let config = ControllerDaemonConfig {
        controller: ControllerConfig::default(),
        actuator: plant.local_addr().unwrap(),
        spin: TimeDelta::ZERO,
        supervisor: None,
        telemetry: telemetry_on.then_some(TelemetryTarget {
            to: udp,
            rate_hz: 50.0,
        }),
        run: RunConfig {
            node_id: 3,
            run_id: RUN,
            key: Some(key.clone()),
            routes: Routes::default().sending(MessageKind::ControlSequence, 4),
            listen: "127.0.0.1:0".parse().unwrap(),
            period: H,
            duration: Some(TimeDelta::from_millis(seconds * 1000)),
            start: StartMode::At(epoch),
            out_dir: out.path().to_path_buf(),
            realtime: Default::default(),
            signals: Default::default(),
        },
    };
    let daemon = ControllerDaemon::bind(config, ncs_shell::TimeBase::identity().unwrap()).unwrap();
    let controller = daemon.local_addr();
    let run = std::thread::spawn(move || daemon.run());
    let steps = (seconds * 1_000_000_000 / H.as_nanos()) as u64;
    let sensor = std::thread::spawn(move || {
        let mut codec = Codec::new(CodecConfig::new(2, RUN).with_key(key));
        let mut buf = [0u8; BUFFER_LEN];
        for k in 0..steps {
            let due = epoch + H.saturating_mul(k as i64);
            let wait = due.as_nanos() - now_ref().as_nanos();
            if wait > 0 {
                std::thread::sleep(Duration::from_nanos(wait as u64));
            }
            let sample = Message::SensorSample(SensorSample {
                k,
                sampled_at: now_ref(),
                outputs: vec![(k as f64 * 0.01).sin(), 2.0],
                actuator: None,
            });
            let bytes = codec.encode_to(&sample, 3, now_ref(), &mut buf).unwrap();
            plant.send_to(bytes, controller).unwrap();
        }
    });
    sensor.join().unwrap();
    let stats = tokio::task::spawn_blocking(move || run.join().unwrap().unwrap())
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    for task in tasks {
        task.abort();
    }
    let mut l = latencies.lock().unwrap().clone();
    l.sort_by(f64::total_cmp);
    let lateness = stats.ticker.lateness;
    let telemetry = stats.telemetry.unwrap_or_default();
    println!(
        "clients {clients}, {seconds} s, telemetry {}: {} windows sent, {} ticks and {} windows dropped by the controller",
        if telemetry_on { "on" } else { "off" },
        telemetry.sent,
        telemetry.ticks_dropped,
        telemetry.windows_dropped
    );
    if !l.is_empty() {
        println!(
            "  tick deadline to client receive (/node/health), {} messages: p50 {:.3} p99 {:.3} max {:.3} ms",
            l.len(),
            percentile(&l, 0.5),
            percentile(&l, 0.99),
            l[l.len() - 1]
        );
    }
    println!(
        "  /loop/tracking messages received: {}",
        *tracking.lock().unwrap()
    );
    println!(
        "  controller tick lateness p50 {:.1} p99 {:.1} max {:.1} us, {} overruns",
        lateness.p50_ns.unwrap_or(0) as f64 / 1e3,
        lateness.p99_ns.unwrap_or(0) as f64 / 1e3,
        lateness.max_ns.unwrap_or(0) as f64 / 1e3,
        stats.ticker.overruns
    );
    println!("  hub: {}", app.hub().report());
}
