//! Supervisory commands through HTTP reach a real controller daemon on loopback and are
//! acknowledged: `POST /api/command` answers with the node's acknowledgement and effective
//! tick, the controller's trace shows the new set-point from exactly that tick on, and its
//! counters and the audit log show what was applied and what was refused.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::time::Duration;

use axum::http::StatusCode;
use ncs_experiment::{Experiment, Role};
use ncs_protocol::Key;
use ncs_protocol::time::TimeDelta;
use ncs_web::plant::{CommandClient, LawInfo};
use ncs_web::service::{PlantAccess, ServiceConfig};
use serde_json::json;
use support::Harness;
use support::daemon::{DaemonSetup, now_ref, spawn_controller, spawn_sensor};

const EXPERIMENT: &str = r#"
[run]
name = "commands"
duration = "2s"
[controller]
strategy = "pid"
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_set_point_and_a_gain_set_over_http_are_acknowledged_and_in_force_from_the_acked_tick() {
    let key = Key::from_bytes([5; 32]);
    let exp = Experiment::from_toml_str(EXPERIMENT, "t.toml").unwrap();
    let h = exp.run.period;
    let out = tempfile::tempdir().unwrap();
    let epoch = now_ref() + TimeDelta::from_millis(300);
    let steps = (TimeDelta::from_millis(1500).as_nanos() / h.as_nanos()) as u64;
    let setup = DaemonSetup {
        controller: exp.controller.clone(),
        node_id: exp.nodes.node(Role::Controller).id,
        run_id: exp.run.effective_run_id(),
        key: key.clone(),
        routes: exp.codec_config(Role::Controller, None).routes,
        period: h,
        duration: TimeDelta::from_millis(1500),
        epoch,
        telemetry: None,
        out_dir: out.path(),
    };
    let daemon = spawn_controller(&setup);
    let client = CommandClient::new(&exp, Some(&key), daemon.address).unwrap();
    let sensor = spawn_sensor(daemon.plant, daemon.address, &setup, steps, |_| {
        vec![0.5, 0.0]
    });
    let plant = PlantAccess {
        law: Some(LawInfo::from_experiment(&exp).unwrap()),
        link: None,
        commands: Some(client),
    };
    let harness = Harness::new(ServiceConfig::default(), plant);
    let ann = harness.login("ann").await;
    let bob = harness.login("bob").await;
    harness.post("/api/token", &ann, json!({})).await;

    // Into the run: 400 ms after the epoch.
    while now_ref() < epoch + TimeDelta::from_millis(400) {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let reply = harness
        .post(
            "/api/command",
            &bob,
            json!({ "command": "set-reference", "values": [7.5, -2.5] }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::FORBIDDEN, "bob holds no token");
    let reply = harness
        .post(
            "/api/command",
            &ann,
            json!({ "command": "set-reference", "values": [7.5, -2.5] }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.body);
    assert_eq!(reply.body["acknowledged"], true);
    assert_eq!(reply.body["outcome"], "applied");
    let from = reply.body["effective_tick"].as_u64().unwrap();
    assert!(from >= 30 && from < steps, "tick {from}");

    let reply = harness
        .post(
            "/api/command",
            &ann,
            json!({ "command": "set-parameter", "name": "kp[0]", "value": 1.25 }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.body);
    assert!(reply.body["effective_tick"].as_u64().unwrap() >= from);
    // Refused by the controller's law: 422 with its reason, acknowledged.
    let reply = harness
        .post(
            "/api/command",
            &ann,
            json!({ "command": "set-parameter", "name": "kp[0]", "value": 1e9 }),
        )
        .await;
    assert_eq!(
        reply.status,
        StatusCode::UNPROCESSABLE_ENTITY,
        "{:?}",
        reply.body
    );
    assert_eq!(reply.body["acknowledged"], true);
    assert_eq!(reply.body["outcome"], "refused");
    assert!(reply.body["effective_tick"].is_null());
    let reason = reply.body["reason"].as_str().unwrap();
    assert!(reason.contains("kp[0] = 1000000000"), "{reason}");

    sensor.join().unwrap();
    let stats = tokio::task::spawn_blocking(move || daemon.run.join().unwrap().unwrap())
        .await
        .unwrap();
    let node = stats.node.node;
    assert_eq!((node.supervisory_applied, node.supervisory_refused), (2, 1));
    assert!(stats.receive.acks_sent >= 3, "{:?}", stats.receive);

    // The trace: r0 is the configured reference before the acknowledged tick, 7.5 from it on.
    let trace = std::fs::read_to_string(out.path().join("controller-trace.csv")).unwrap();
    let mut lines = trace.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|c| *c == name).unwrap();
    let (k_col, r0, r1) = (column("k"), column("r0"), column("r1"));
    let mut seen = (0, 0);
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        let k: u64 = cells[k_col].parse().unwrap();
        let r: f64 = cells[r0].parse().unwrap_or(f64::NAN);
        if k >= from {
            assert_eq!(
                (r, cells[r1].parse::<f64>().unwrap()),
                (7.5, -2.5),
                "tick {k}"
            );
            seen.1 += 1;
        } else {
            assert_ne!(r, 7.5, "tick {k}, before the acknowledged tick {from}");
            seen.0 += 1;
        }
    }
    assert!(seen.0 > 10 && seen.1 > 10, "{seen:?}");

    let root = harness.login("root").await;
    let kinds = harness.audit_kinds(&root).await;
    let count = |kind: &str| {
        kinds
            .iter()
            .filter(|(u, k)| u == "ann" && k == kind)
            .count()
    };
    assert_eq!(count("command-applied"), 2, "{kinds:?}");
    assert_eq!(count("command-refused-by-controller"), 1, "{kinds:?}");
}
