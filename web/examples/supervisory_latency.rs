//! Supervisory-command latency on loopback, from the token holder's `POST /api/command` to
//! the controller's acknowledgement and to the tick the controller applies the command at:
//! a real controller daemon (`ncs_shell::controller`, PID, 10 ms period) and the service's
//! router driven in process (the test harness of `web/tests/support`, no TCP), `n`
//! set-parameter commands 20 ms apart.
//!
//! - *to the answer*: the POST handed to the router until its answer, which the service gives
//!   once the matching `CommandAck` is back;
//! - *to the tick*: the POST until the deadline `epoch + k h` of the effective tick `k` the
//!   acknowledgement names (a command is in force from the controller's next tick, so this
//!   is the time to the ack plus the wait for that tick).
//!
//! ```sh
//! cargo run --release -p ncs-web --example supervisory_latency -- 200
//! ```
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

#[path = "../tests/support/mod.rs"]
mod support;

use std::time::{Duration, Instant};

use axum::http::StatusCode;
use ncs_experiment::{Experiment, Role};
use ncs_protocol::Key;
use ncs_protocol::time::TimeDelta;
use ncs_web::plant::CommandClient;
use ncs_web::service::{PlantAccess, ServiceConfig};
use serde_json::json;
use support::Harness;
use support::daemon::{DaemonSetup, now_ref, spawn_controller};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let n: usize = std::env::args().nth(1).map_or(200, |a| a.parse().unwrap());
    let key = Key::from_bytes([7; 32]);
    let exp = Experiment::from_toml_str(
        "[run]\nname = \"latency\"\nduration = \"1s\"\n[controller]\nstrategy = \"pid\"\n",
        "t.toml",
    )
    .unwrap();
    let h = exp.run.period;
    let out = tempfile::tempdir().unwrap();
    let epoch = now_ref() + TimeDelta::from_millis(300);
    let duration = TimeDelta::from_millis(1000 + 25 * n as i64);
    let daemon = spawn_controller(&DaemonSetup {
        controller: exp.controller.clone(),
        node_id: exp.nodes.node(Role::Controller).id,
        run_id: exp.run.effective_run_id(),
        key: key.clone(),
        routes: exp.codec_config(Role::Controller, None).routes,
        period: h,
        duration,
        epoch,
        telemetry: None,
        out_dir: out.path(),
    });
    let plant = PlantAccess {
        law: None,
        link: None,
        commands: Some(CommandClient::new(&exp, Some(&key), daemon.address).unwrap()),
    };
    let harness = Harness::new(ServiceConfig::default(), plant);
    let ann = harness.login("ann").await;
    harness.post("/api/token", &ann, json!({})).await;
    while now_ref() < epoch + TimeDelta::from_millis(100) {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }

    let mut to_answer = Vec::with_capacity(n);
    let mut to_tick = Vec::with_capacity(n);
    let mut copies = 0;
    for i in 0..n {
        let value = if i % 2 == 0 { 1.5 } else { 1.0 };
        let sent_ref = now_ref();
        let sent = Instant::now();
        let reply = harness
            .post(
                "/api/command",
                &ann,
                json!({ "command": "set-parameter", "name": "kp[0]", "value": value }),
            )
            .await;
        let answered = Instant::now();
        assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.body);
        copies += reply.body["copies"].as_u64().unwrap();
        let k = reply.body["effective_tick"].as_u64().unwrap();
        let deadline = epoch + h.saturating_mul(k as i64);
        to_answer.push(answered.duration_since(sent).as_secs_f64() * 1e3);
        to_tick.push((deadline - sent_ref).as_nanos() as f64 / 1e6);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let stats = tokio::task::spawn_blocking(move || daemon.run.join().unwrap().unwrap())
        .await
        .unwrap();
    println!(
        "{n} commands, {copies} copies sent, controller: {} applied, {} repeats answered",
        stats.node.node.supervisory_applied, stats.node.node.supervisory_repeated
    );
    for (name, mut v) in [
        ("POST to acknowledged answer", to_answer),
        ("POST to the effective tick's deadline", to_tick),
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
