//! Command latency on loopback: from an HTTP `POST /api/command` leaving the client to the
//! real controller core applying the first copy of the run-control packet, and to the HTTP
//! answer (which comes once the core's acknowledgement is in).
//!
//! ```sh
//! cargo run --release -p ncs-web --example command_latency -- 200
//! ```
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::time::{Duration, Instant};

use controller_node::{ControllerNode, RunState};
use ncs_experiment::{Experiment, Role, Target};
use ncs_protocol::time::RefTime;
use ncs_protocol::{BUFFER_LEN, Key};
use ncs_runtime::clock::now_local;
use ncs_web::plant::CommandLink;
use ncs_web::service::{App, PlantAccess, ServiceConfig, SystemClock, serve};
use ncs_web::store::Store;
use ncs_web_core::{Level, Time};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

const PASSWORD: &str = "long enough password";

async fn http(
    addr: SocketAddr,
    path: &str,
    cookie: Option<&str>,
    body: Value,
) -> (u16, Option<String>) {
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    let body = body.to_string();
    let cookie = cookie
        .map(|c| format!("Cookie: {c}\r\n"))
        .unwrap_or_default();
    let request = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{cookie}Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).await.unwrap();
    let text = String::from_utf8(response).unwrap();
    let status = text.split(' ').nth(1).unwrap().parse().unwrap();
    let set = text
        .lines()
        .find_map(|l| l.strip_prefix("set-cookie: "))
        .map(|c| c.split(';').next().unwrap().to_string());
    (status, set)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let n: usize = std::env::args().nth(1).map_or(200, |a| a.parse().unwrap());
    let key = Key::from_bytes([7; 32]);
    let exp = Experiment::from_toml_str("[run]\nname = \"latency\"\nduration = \"1s\"\n", "t.toml")
        .unwrap();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let target = Target {
        node: exp.nodes.node(Role::Controller).id,
        address: socket.local_addr().unwrap(),
    };
    let mut controller = ControllerNode::new(
        &exp.controller,
        exp.codec_config(Role::Controller, Some(&key)),
        exp.run.period,
    )
    .unwrap();
    let store = Store::open_in_memory().unwrap();
    store
        .add_user("ann", Level::Operator, PASSWORD, Time::from_millis(0))
        .unwrap();
    let link = CommandLink::new(
        exp.run.effective_run_id(),
        Some(key),
        exp.run.period,
        vec![target],
    )
    .unwrap();
    let plant = PlantAccess {
        law: None,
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
    tokio::spawn(serve(listener, app, std::future::pending()));

    let (_, cookie) = http(
        web,
        "/api/login",
        None,
        json!({ "user": "ann", "password": PASSWORD }),
    )
    .await;
    let cookie = cookie.unwrap();
    http(web, "/api/token", Some(&cookie), json!({})).await;
    // The node: a thread that hands every datagram to the controller core as it arrives and
    // reports each change of state with its instant.
    let (changes, changed) = std::sync::mpsc::channel::<(Instant, RunState)>();
    std::thread::spawn(move || {
        let mut buf = [0u8; BUFFER_LEN];
        let mut ack = [0u8; BUFFER_LEN];
        let mut state = controller.state();
        while let Ok((len, from)) = socket.recv_from(&mut buf) {
            let now = RefTime::from_nanos(now_local().as_nanos());
            let _ = controller.handle_datagram(now, &buf[..len]);
            if let Some(Ok(len)) = controller.poll_run_control_ack(now, &mut ack) {
                let _ = socket.send_to(&ack[..len], from);
            }
            if controller.state() != state {
                state = controller.state();
                if changes.send((Instant::now(), state)).is_err() {
                    return;
                }
            }
        }
    });
    let (status, _) = http(
        web,
        "/api/command",
        Some(&cookie),
        json!({ "command": "start" }),
    )
    .await;
    assert_eq!(status, 200);
    let (_, state) = changed.recv_timeout(Duration::from_secs(5)).unwrap();
    assert_eq!(state, RunState::Running);

    let mut to_node = Vec::with_capacity(n);
    let mut to_answer = Vec::with_capacity(n);
    for i in 0..n {
        let (command, expected) = if i % 2 == 0 {
            ("hold", RunState::Holding)
        } else {
            ("resume", RunState::Running)
        };
        let sent = Instant::now();
        let (status, _) = http(
            web,
            "/api/command",
            Some(&cookie),
            json!({ "command": command }),
        )
        .await;
        let answered = Instant::now();
        assert_eq!(status, 200);
        let (applied, state) = changed.recv_timeout(Duration::from_secs(5)).unwrap();
        assert_eq!(state, expected);
        to_node.push(applied.duration_since(sent).as_secs_f64() * 1e3);
        to_answer.push(answered.duration_since(sent).as_secs_f64() * 1e3);
    }
    for (name, mut v) in [
        ("POST to first copy applied by the controller core", to_node),
        ("POST to HTTP answer", to_answer),
    ] {
        v.sort_by(f64::total_cmp);
        println!(
            "{name}: n={n} p50={:.3} ms p99={:.3} ms max={:.3} ms",
            percentile(&v, 0.5),
            percentile(&v, 0.99),
            v[v.len() - 1]
        );
    }
}
