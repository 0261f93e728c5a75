//! `ncs sim FILE --serve ADDR` end to end, without a browser: the `ncs` binary runs the smoke
//! experiment paced at twice real time and starts `ncs-web` for it; this test logs in over the
//! REST API, opens `/ws` as a Foxglove-protocol client and checks that the tracking messages'
//! own time stamps advance at the pace asked for, that commands are refused as the mode says,
//! that the pages stay after the run until Ctrl-C, and that the run directory is the one
//! `ncs sim` writes without `--serve`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use futures_util::{SinkExt as _, StreamExt as _};
use serde_json::{Value, json};
use support::PASSWORD;
use support::sim::{SimServe, http, ncs, store_with_users};
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
use tokio_tungstenite::tungstenite::http::HeaderValue;

const WAIT: Duration = Duration::from_secs(30);
/// Virtual seconds per wall-clock second.
const SPEED: f64 = 2.0;

fn smoke() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/smoke.toml")
}

/// The smoke run for 12 s with a sine reference (the outputs never rest).
const RUN: [&str; 5] = [
    "--set",
    "run.duration=\"12s\"",
    "--set",
    "controller.reference={ kind = \"sine\", amplitude = 5.0, period = \"3s\" }",
    "--no-plots",
];

/// Every file of a run directory, by name, with its bytes.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| e.file_type().unwrap().is_file())
        .map(|e| {
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    out.sort();
    out
}

/// The median of `values` (reordered).
fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ncs_sim_serve_paces_the_run_and_serves_its_telemetry_until_ctrl_c() {
    let scratch = tempfile::tempdir().unwrap();
    let db = scratch.path().join("web.sqlite");
    store_with_users(&db, PASSWORD);
    let served_dir = scratch.path().join("served");
    let speed = SPEED.to_string();
    let mut args = RUN.to_vec();
    args.extend(["--speed", &speed]);
    let mut sim = SimServe::start(&smoke(), &db, &served_dir, &args, WAIT);
    assert!(sim.url.starts_with("http://127.0.0.1:"), "{}", sim.url);

    let (status, cookie, body) = http(
        sim.web,
        "POST",
        "/api/login",
        None,
        json!({ "user": "ann", "password": PASSWORD }),
        WAIT,
    )
    .await;
    assert_eq!(status, 200, "{body}");
    let cookie = cookie.unwrap();
    let (status, _, body) = http(
        sim.web,
        "GET",
        "/api/status",
        Some(&cookie),
        json!({}),
        WAIT,
    )
    .await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["plant"]["name"], "smoke");
    assert_eq!(body["plant"]["virtual_time"], true);
    assert_eq!(body["law"]["name"], "gpc-ncs");

    // Commands: refused with why, as the mode says; without a session, 401 as ever.
    let (status, _, body) = http(
        sim.web,
        "POST",
        "/api/command",
        Some(&cookie),
        json!({ "command": "hold" }),
        WAIT,
    )
    .await;
    assert_eq!(status, 409, "{body}");
    assert!(
        body["message"]
            .as_str()
            .unwrap()
            .contains("virtual-time run"),
        "{body}"
    );
    let (status, _, _) = http(
        sim.web,
        "POST",
        "/api/command",
        None,
        json!({ "command": "hold" }),
        WAIT,
    )
    .await;
    assert_eq!(status, 401);

    // /ws, subscribed to /loop/tracking (channel 1).
    let mut request = format!("ws://{}/ws", sim.web)
        .into_client_request()
        .unwrap();
    let headers = request.headers_mut();
    headers.insert("cookie", HeaderValue::from_str(&cookie).unwrap());
    headers.insert(
        "sec-websocket-protocol",
        HeaderValue::from_static("foxglove.websocket.v1"),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(request).await.unwrap();
    let subscribe = json!({ "op": "subscribe", "subscriptions": [{ "id": 1, "channelId": 1 }] });
    ws.send(WsMessage::Text(subscribe.to_string().into()))
        .await
        .unwrap();

    // Three seconds of messages: (arrival, time stamp, payload).
    let mut arrivals: Vec<(Instant, u64, Value)> = Vec::new();
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        let message = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("a message within 5 s")
            .unwrap()
            .unwrap();
        if let WsMessage::Binary(bytes) = message {
            assert_eq!(bytes[0], 0x01, "messageData");
            assert_eq!(u32::from_le_bytes(bytes[1..5].try_into().unwrap()), 1);
            let stamp = u64::from_le_bytes(bytes[5..13].try_into().unwrap());
            let payload: Value = serde_json::from_slice(&bytes[13..]).unwrap();
            arrivals.push((Instant::now(), stamp, payload));
        }
    }
    assert!(arrivals.len() > 100, "{} messages in 3 s", arrivals.len());
    assert!(
        arrivals.windows(2).all(|w| w[1].1 > w[0].1),
        "the time stamps increase"
    );
    // The pace: virtual over wall time from each message to the first one 500 ms of wall time
    // later, by the median (the machine stalls for 50-100 ms at times).
    let mut ratios = Vec::new();
    for (i, (wall, stamp, _)) in arrivals.iter().enumerate() {
        if let Some((later_wall, later_stamp, _)) = arrivals[i..]
            .iter()
            .find(|(w, _, _)| *w >= *wall + Duration::from_millis(500))
        {
            let wall_s = (*later_wall - *wall).as_secs_f64();
            ratios.push((later_stamp - stamp) as f64 / 1e9 / wall_s);
        }
    }
    assert!(ratios.len() > 50, "{} pairs", ratios.len());
    let pace = median(&mut ratios);
    eprintln!(
        "virtual over wall time: median {pace:.3} over {} pairs (asked {SPEED})",
        ratios.len()
    );
    assert!(
        (0.8 * SPEED..=1.25 * SPEED).contains(&pace),
        "virtual time went {pace:.3}x as fast as wall time, not about {SPEED}x"
    );
    let values: std::collections::BTreeSet<String> = arrivals
        .iter()
        .map(|(_, _, p)| p["y"].to_string())
        .collect();
    assert!(values.len() > 20, "the outputs hardly moved: {values:?}");

    // After the run the pages stay, until Ctrl-C.
    sim.wait_line("serving its pages at", WAIT);
    let (status, _, _) = http(
        sim.web,
        "GET",
        "/api/status",
        Some(&cookie),
        json!({}),
        WAIT,
    )
    .await;
    assert_eq!(status, 200);
    sim.interrupt();
    let status = sim.wait_exit(WAIT);
    assert!(status.success(), "{status}");
    assert!(
        tokio::net::TcpStream::connect(sim.web).await.is_err(),
        "the web service still listens after Ctrl-C"
    );

    // The run directory is the one written without --serve.
    let plain_dir = scratch.path().join("plain");
    let output = Command::new(ncs())
        .arg("sim")
        .arg(smoke())
        .arg("--out")
        .arg(&plain_dir)
        .args(RUN)
        .output()
        .unwrap();
    assert!(output.status.success(), "{output:?}");
    let (served, plain) = (files(&served_dir), files(&plain_dir));
    assert_eq!(
        served.iter().map(|f| &f.0).collect::<Vec<_>>(),
        plain.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    for ((name, a), (_, b)) in served.iter().zip(&plain) {
        assert!(a == b, "{name} differs with and without --serve");
    }
}

#[test]
fn serve_without_a_user_database_or_with_a_bad_speed_is_refused() {
    let scratch = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        Command::new(ncs())
            .arg("sim")
            .arg(smoke())
            .arg("--out")
            .arg(scratch.path().join("run"))
            .args(args)
            .env_remove("NCS_WEB_DB")
            .env("NCS_RUN_ROOT", scratch.path().join("runs"))
            .env("NCS_WEB", support::sim::ncs_web())
            .output()
            .unwrap()
    };
    let missing = scratch.path().join("missing.sqlite");
    let missing = missing.to_str().unwrap();
    // Without --db: the run root's web.sqlite, which does not exist here.
    let default = scratch.path().join("runs").join("web.sqlite");
    let default = format!("--db {}: no such user database", default.display());
    for (args, code, says) in [
        (vec!["--serve", "127.0.0.1:0"], 78, default.as_str()),
        (
            vec!["--serve", "127.0.0.1:0", "--db", missing, "--speed", "0"],
            64,
            "--speed 0",
        ),
        (
            vec!["--serve", "127.0.0.1:0", "--db", missing],
            78,
            "no such user database",
        ),
        (vec!["--speed", "2"], 64, "--serve"),
    ] {
        let output = run(&args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(code), "{args:?}: {stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
    let empty = scratch.path().join("empty.sqlite");
    ncs_web::store::Store::open(&empty).unwrap();
    let output = run(&["--serve", "127.0.0.1:0", "--db", empty.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(78), "{stderr}");
    assert!(stderr.contains("no user"), "{stderr}");
    assert!(!scratch.path().join("run").join("summary.json").exists());
}

#[test]
fn ctrl_c_during_the_run_ends_the_pacing_and_the_run_directory_is_complete() {
    let scratch = tempfile::tempdir().unwrap();
    let db = scratch.path().join("web.sqlite");
    store_with_users(&db, PASSWORD);
    let out = scratch.path().join("run");
    // A minute of virtual time at real time, interrupted after a second.
    let mut sim = SimServe::start(
        &smoke(),
        &db,
        &out,
        &["--set", "run.duration=\"60s\"", "--no-plots"],
        WAIT,
    );
    std::thread::sleep(Duration::from_secs(1));
    sim.interrupt();
    let status = sim.wait_exit(WAIT);
    assert!(status.success(), "{status}");
    assert!(
        sim.printed
            .iter()
            .any(|l| l.contains("interrupted: the rest of the run")),
        "{}",
        sim.printed.join("\n")
    );
    assert!(
        !sim.printed.iter().any(|l| l.contains("until Ctrl-C")),
        "{}",
        sim.printed.join("\n")
    );
    let stats: Value =
        serde_json::from_slice(&std::fs::read(out.join("testbed-stats.json")).unwrap()).unwrap();
    assert_eq!(stats["steps"], 6000);
    assert!(out.join("summary.json").is_file());
    assert!(std::net::TcpStream::connect(sim.web).is_err());
}
