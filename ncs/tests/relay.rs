//! The built `netem-relay` and `netprobe` binaries on loopback.
//!
//! What is checked: forwarding with a constant delay (median at or above the configured delay,
//! within generous bounds), a Bernoulli loss rate over a few thousand packets (and that the
//! relay itself dropped nothing else), juggling N times between two relays (payload intact,
//! header stripped, N bounces counted, replies routed back to the original sender), the
//! control socket (stats as JSON and Prometheus text, live profile change with the token,
//! errors; the token file refused at start when others may read it), the engines' held limit
//! from the flags, SIGHUP reload, bad configuration exiting 78, the `tc` subcommand, netprobe
//! through the relay and the replay of its CSV, and `scripts/netem.sh` refusing without
//! `sch_netem` (never touching an interface).
//!
//! Every wait is bounded; children are killed by drop guards; ports come from the kernel
//! (announced on stdout) or, for the two juggling sockets that must know each other, from a
//! probe bind. Timing bounds are deliberately loose (this VM stalls 50-100 ms at times).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ncs_runtime::clock::now_local;

const BOUND: Duration = Duration::from_secs(15);

/// A running child, killed on drop.
struct Daemon {
    child: Child,
    announce: serde_json::Value,
}

impl Daemon {
    fn spawn(bin: &str, args: &[&str]) -> Daemon {
        let mut child = Command::new(bin)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let mut daemon = Daemon {
            child,
            announce: serde_json::Value::Null,
        };
        let line = rx.recv_timeout(BOUND).expect("no announce line");
        daemon.announce = serde_json::from_str(&line).unwrap_or_else(|_| panic!("{line:?}"));
        daemon
    }

    fn relay(args: &[&str]) -> Daemon {
        Daemon::spawn(env!("CARGO_BIN_EXE_netem-relay"), args)
    }

    fn listen(&self) -> SocketAddr {
        let v = self.announce["flows"][0]["listen"]
            .as_str()
            .or_else(|| self.announce["listen"].as_str())
            .unwrap();
        v.parse().unwrap()
    }

    fn flow_listen(&self, name: &str) -> SocketAddr {
        let flows = self.announce["flows"].as_array().unwrap();
        let f = flows.iter().find(|f| f["name"] == name).unwrap();
        f["listen"].as_str().unwrap().parse().unwrap()
    }

    fn control(&self) -> SocketAddr {
        self.announce["control"].as_str().unwrap().parse().unwrap()
    }

    fn signal(&self, name: &str) {
        let ok = Command::new("kill")
            .arg(format!("-{name}"))
            .arg(self.child.id().to_string())
            .status()
            .unwrap()
            .success();
        assert!(ok);
    }
}

/// A relay whose stderr is collected (for checking its log lines).
fn relay_with_stderr(args: &[&str]) -> (Child, mpsc::Receiver<String>, serde_json::Value) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_netem-relay"))
        .args(args)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            let _ = tx.send(line);
        }
    });
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    (child, rx, serde_json::from_str(&line).unwrap())
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn udp() -> UdpSocket {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    s
}

fn free_udp_port() -> SocketAddr {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
}

/// One HTTP request to the control socket, without a token: (status, body).
fn http(control: SocketAddr, method: &str, path: &str, body: &str) -> (u16, String) {
    http_with(control, None, method, path, body)
}

/// One HTTP request to the control socket with `token` as its bearer token, if any.
fn http_with(
    control: SocketAddr,
    token: Option<&str>,
    method: &str,
    path: &str,
    body: &str,
) -> (u16, String) {
    let mut s = TcpStream::connect_timeout(&control, BOUND).unwrap();
    s.set_read_timeout(Some(BOUND)).unwrap();
    let authorization = token
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: x\r\n{authorization}Content-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let status = text[9..12].parse().unwrap();
    let body = text.split_once("\r\n\r\n").unwrap().1.to_owned();
    (status, body)
}

fn stats(control: SocketAddr) -> serde_json::Value {
    let (status, body) = http(control, "GET", "/stats", "");
    assert_eq!(status, 200, "{body}");
    serde_json::from_str(&body).unwrap()
}

/// Sends `n` datagrams stamped with the send time, `gap` apart; returns the one-way delays
/// (ms) of those received within the deadline, in arrival order.
fn delays(to: SocketAddr, sink: &UdpSocket, n: usize, gap: Duration, size: usize) -> Vec<f64> {
    let tx = udp();
    for i in 0..n {
        let mut d = vec![0u8; size.max(16)];
        d[..8].copy_from_slice(&now_local().as_nanos().to_be_bytes());
        d[8..16].copy_from_slice(&(i as u64).to_be_bytes());
        tx.send_to(&d, to).unwrap();
        std::thread::sleep(gap);
    }
    let mut out = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(3);
    let mut buf = [0u8; 2048];
    while out.len() < n && Instant::now() < deadline {
        if let Ok(len) = sink.recv(&mut buf) {
            assert_eq!(len, size.max(16), "payload length changed");
            let sent = i64::from_be_bytes(buf[..8].try_into().unwrap());
            out.push((now_local().as_nanos() - sent) as f64 / 1e6);
        }
    }
    out
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The delays of the first of at most three bursts from `measure` whose median meets `ok`
/// (an upper bound on a delay): a 50-100 ms stall of this VM inside a burst of a few tens of
/// milliseconds delays most of it (once: median 102 ms for a 20 ms relay), and a stall is the
/// host, not the relay. Lower bounds need no retry: a stall only adds delay.
fn burst_meeting(
    what: &str,
    mut measure: impl FnMut() -> Vec<f64>,
    ok: impl Fn(f64) -> bool,
) -> Vec<f64> {
    let mut medians = Vec::new();
    for _ in 0..3 {
        let d = measure();
        let m = median(&d);
        if ok(m) {
            return d;
        }
        medians.push(m);
    }
    panic!("{what}: medians {medians:?} ms in three bursts, none as expected");
}

/// A fresh directory for one test, removed when the returned `TempDir` drops (also when the
/// test fails). Declare it before any `Daemon`, so that the children are killed first.
fn test_dir(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("relay-test-{name}-"))
        .tempdir()
        .unwrap()
}

/// A control token file of `mode` in `dir`, and the token.
fn token_file(dir: &Path, mode: u32) -> (PathBuf, String) {
    use std::os::unix::fs::PermissionsExt;
    let token = format!("{:032x}", now_local().as_nanos() as u128 * 0x9e37_79b9);
    let path = dir.join("control.token");
    std::fs::write(&path, format!("{token}\n")).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).unwrap();
    (path, token)
}

fn write_experiment(dir: &Path, network: &str) -> PathBuf {
    let path = dir.join("experiment.toml");
    std::fs::write(
        &path,
        format!("[run]\nname = \"relay-test\"\nseed = 3\n\n{network}\n"),
    )
    .unwrap();
    path
}

#[test]
fn forwards_with_a_constant_delay_and_intact_payloads() {
    let sink = udp();
    let forward = sink.local_addr().unwrap().to_string();
    let relay = Daemon::relay(&[
        "--listen",
        "127.0.0.1:0",
        "--forward",
        &forward,
        "--delay",
        "20ms",
    ]);
    // Never early, in every burst.
    let measure = || {
        let d = delays(relay.listen(), &sink, 40, Duration::from_millis(2), 100);
        assert_eq!(d.len(), 40);
        assert!(d.iter().all(|&x| x >= 19.9), "{d:?}");
        d
    };
    let d = burst_meeting("constant 20 ms", measure, |m| (20.0..60.0).contains(&m));
    println!("constant 20 ms: median {:.3} ms", median(&d));
}

#[test]
fn bernoulli_loss_is_roughly_the_configured_rate_and_the_relay_drops_nothing_else() {
    let sink = udp();
    let forward = sink.local_addr().unwrap().to_string();
    let relay = Daemon::relay(&[
        "--listen",
        "127.0.0.1:0",
        "--forward",
        &forward,
        "--loss",
        "10%",
        "--seed",
        "5",
        "--control",
        "127.0.0.1:0",
    ]);
    let n = 3000;
    // Drain the sink while sending: its default buffer holds only a few hundred datagrams.
    let drain = std::thread::spawn(move || {
        let mut received = 0u64;
        let mut buf = [0u8; 64];
        let mut quiet_since = Instant::now();
        while quiet_since.elapsed() < Duration::from_secs(1) {
            if sink.recv(&mut buf).is_ok() {
                received += 1;
                quiet_since = Instant::now();
            }
        }
        received
    });
    let tx = udp();
    for i in 0..n {
        tx.send_to(&(i as u32).to_be_bytes(), relay.listen())
            .unwrap();
        if i % 50 == 49 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let received = drain.join().unwrap();
    // The relay's own counters say what it dropped; the sink can lose more on its own when a
    // stall of this VM keeps the drain thread from its socket, which is not the relay's doing.
    let s = stats(relay.control());
    let fwd = &s["flows"][0]["forward-path"];
    assert_eq!(fwd["received"], n);
    let dropped = fwd["engine"]["dropped"]["loss-model"].as_u64().unwrap();
    let loss = dropped as f64 / n as f64;
    println!(
        "loss 10 %: the relay dropped {:.2} %; the sink received {received} of {} delivered",
        loss * 100.0,
        n - dropped
    );
    assert!((0.075..0.125).contains(&loss), "{loss}");
    // Nothing else dropped inside the relay.
    assert_eq!(fwd["delivered"], n - dropped);
    assert!(received <= n - dropped, "{received} received");
}

#[test]
fn juggling_bounces_n_times_strips_the_header_and_routes_replies_back() {
    let sink = udp();
    let forward = sink.local_addr().unwrap().to_string();
    let (ja, jb) = (free_udp_port().to_string(), free_udp_port().to_string());
    let common = |hop: &'static str, bind: &str, peer: &str| -> Vec<String> {
        [
            "--listen",
            "127.0.0.1:0",
            "--forward",
            &forward,
            "--juggle",
            "3",
            "--hop",
            hop,
            "--juggle-bind",
            bind,
            "--peer",
            peer,
            "--control",
            "127.0.0.1:0",
            "--delay",
            "1ms",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let a_args = common("a", &ja, &jb);
    let b_args = common("b", &jb, &ja);
    let a = Daemon::relay(&a_args.iter().map(String::as_str).collect::<Vec<_>>());
    let b = Daemon::relay(&b_args.iter().map(String::as_str).collect::<Vec<_>>());
    let client = udp();
    let n = 20u64;
    for i in 0..n {
        client
            .send_to(format!("hello {i}").as_bytes(), a.listen())
            .unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut reply_to = None;
    while got.len() < n as usize && Instant::now() < deadline {
        if let Ok((len, from)) = sink.recv_from(&mut buf) {
            got.push(String::from_utf8(buf[..len].to_vec()).unwrap());
            reply_to = Some(from);
        }
    }
    got.sort();
    let mut want: Vec<String> = (0..n).map(|i| format!("hello {i}")).collect();
    want.sort();
    assert_eq!(
        got, want,
        "payloads must arrive exactly, without the hop header"
    );
    // A reply from the forward side goes to the original client, through the delivering hop.
    sink.send_to(b"reply", reply_to.unwrap()).unwrap();
    let (len, _) = client.recv_from(&mut buf).expect("reply did not come back");
    assert_eq!(&buf[..len], b"reply");
    let (sa, sb) = (stats(a.control()), stats(b.control()));
    let path =
        |s: &serde_json::Value, key: &str| s["flows"][0]["forward-path"][key].as_u64().unwrap();
    // 3 bounces: A->B, B->A, A->B; B delivers.
    assert_eq!(path(&sa, "bounces-sent") + path(&sb, "bounces-sent"), 3 * n);
    assert_eq!(path(&sa, "bounces-sent"), 2 * n);
    assert_eq!(path(&sb, "bounces-received"), 2 * n);
    assert_eq!(path(&sb, "delivered"), n);
    assert_eq!(path(&sa, "delivered"), 0);
    // Crossings: A saw entry + 1 bounce, B saw 2 bounces: 1 + 3 per packet in all.
    let arrivals = |s: &serde_json::Value| {
        s["flows"][0]["forward-path"]["engine"]["arrivals"]
            .as_u64()
            .unwrap()
    };
    assert_eq!(arrivals(&sa) + arrivals(&sb), 4 * n);
    assert_eq!(sb["flows"][0]["reverse-path"]["delivered"], 1);
    assert_eq!(sa["juggle"]["bad-header"], 0);
}

#[test]
fn control_socket_serves_stats_and_changes_the_profile_live() {
    let scratch = test_dir("control");
    let (token_path, token) = token_file(scratch.path(), 0o600);
    let sink = udp();
    let forward = sink.local_addr().unwrap().to_string();
    let relay = Daemon::relay(&[
        "--listen",
        "127.0.0.1:0",
        "--forward",
        &forward,
        "--control",
        "127.0.0.1:0",
        "--control-token-file",
        token_path.to_str().unwrap(),
    ]);
    let c = relay.control();
    let token = Some(token.as_str());
    let before = burst_meeting(
        "no delay",
        || delays(relay.listen(), &sink, 10, Duration::from_millis(1), 32),
        |m| m < 25.0,
    );
    assert_eq!(before.len(), 10);
    let slow = "[delay]\nbase = \"30ms\"\n";
    let path = "/flows/adhoc/forward/profile";
    assert_eq!(http(c, "PUT", path, slow).0, 401, "no token");
    assert_eq!(
        http_with(c, Some("0000000000000000"), "PUT", path, slow).0,
        403,
        "wrong token"
    );
    let (status, body) = http_with(c, token, "PUT", path, slow);
    assert_eq!((status, body.as_str()), (200, "ok\n"));
    let after = delays(relay.listen(), &sink, 10, Duration::from_millis(1), 32);
    assert_eq!(after.len(), 10);
    println!(
        "live change: median before {:.3} ms, after {:.3} ms",
        median(&before),
        median(&after)
    );
    assert!(median(&before) < 25.0 && median(&after) >= 29.9);
    let (status, body) = http(c, "GET", "/flows/adhoc/forward/profile", "");
    assert_eq!(status, 200);
    assert!(body.contains("30ms"), "{body}");
    let s = stats(c);
    let fwd = &s["flows"][0]["forward-path"];
    assert_eq!(fwd["engine"]["profile-switches"], 1);
    assert_eq!(fwd["engine"]["forwarded"], 20);
    assert_eq!(s["control"]["missing-token"], 1);
    assert_eq!(s["control"]["wrong-token"], 1);
    let (status, metrics) = http(c, "GET", "/metrics", "");
    assert_eq!(status, 200);
    assert!(
        metrics.contains("netem_relay_delivered_total{flow=\"adhoc\",path=\"forward\"} 20"),
        "{metrics}"
    );
    assert!(metrics.contains("# TYPE netem_relay_applied_delay_seconds summary"));
    let (status, body) = http_with(c, token, "PUT", path, "[delay]\nbase = 30\n");
    assert_eq!(status, 400);
    assert!(body.contains("delay.base"), "{body}");
    assert_eq!(http(c, "GET", "/flows/nope/forward/profile", "").0, 404);
    assert_eq!(http(c, "GET", "/flows/adhoc/sideways/profile", "").0, 404);
    assert_eq!(http_with(c, token, "DELETE", "/stats", "").0, 405);
    assert_eq!(
        http_with(c, token, "PUT", "/flows/adhoc/forward/juggle", "2").0,
        400,
        "no peer hop"
    );
}

#[test]
fn the_control_token_file_is_checked_at_start() {
    let scratch = test_dir("token");
    let start = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_netem-relay"))
            .args(["--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9"])
            .args(extra)
            .output()
            .unwrap()
    };
    let (loose, _) = token_file(scratch.path(), 0o644);
    let loose = loose.to_str().unwrap();
    let out = start(&["--control", "127.0.0.1:0", "--control-token-file", loose]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(
        err.contains("--control-token-file") && err.contains(loose),
        "{err}"
    );
    assert!(err.contains("0644") && err.contains("chmod 600"), "{err}");
    assert!(out.stdout.is_empty(), "announced although refused");

    let short = scratch.path().join("short.token");
    std::fs::write(&short, "abc\n").unwrap();
    std::fs::set_permissions(&short, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    let out = start(&[
        "--control",
        "127.0.0.1:0",
        "--control-token-file",
        short.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(err.contains("at least 16"), "{err}");

    // Off loopback only with a token; a token without a control socket is a usage error.
    let out = start(&["--control", "0.0.0.0:0"]);
    assert_eq!(out.status.code(), Some(78));
    let (private, _) = token_file(scratch.path(), 0o600);
    let out = start(&["--control-token-file", private.to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(64),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn insecure_control_is_warned_about_and_lets_changes_through() {
    let sink = udp();
    let forward = sink.local_addr().unwrap().to_string();
    let (mut child, log, announce) = relay_with_stderr(&[
        "--listen",
        "127.0.0.1:0",
        "--forward",
        &forward,
        "--control",
        "127.0.0.1:0",
        "--control-insecure",
    ]);
    let control: SocketAddr = announce["control"].as_str().unwrap().parse().unwrap();
    let (status, _) = http(control, "PUT", "/flows/adhoc/forward/juggle", "0");
    let _ = child.kill();
    let _ = child.wait();
    assert_eq!(status, 200);
    let lines: Vec<String> = log.try_iter().collect();
    assert!(
        lines
            .iter()
            .any(|l| l.contains("WARN") && l.contains("--control-insecure")),
        "{lines:?}"
    );
}

#[test]
fn the_held_limit_flags_bound_every_engine() {
    let sink = udp();
    let forward = sink.local_addr().unwrap().to_string();
    let relay = Daemon::relay(&[
        "--listen",
        "127.0.0.1:0",
        "--forward",
        &forward,
        "--delay",
        "30s",
        "--max-held-packets",
        "5",
        "--control",
        "127.0.0.1:0",
    ]);
    let tx = udp();
    for i in 0..20u32 {
        tx.send_to(&i.to_be_bytes(), relay.listen()).unwrap();
    }
    let deadline = Instant::now() + BOUND;
    let fwd = loop {
        let s = stats(relay.control());
        let fwd = s["flows"][0]["forward-path"].clone();
        if fwd["received"] == 20 || Instant::now() > deadline {
            break fwd;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(fwd["received"], 20, "{fwd}");
    assert_eq!(fwd["held"], 5, "{fwd}");
    assert_eq!(fwd["held-bytes"], 20, "{fwd}");
    assert_eq!(fwd["engine"]["dropped"]["held-limit"], 15, "{fwd}");
    assert_eq!(fwd["held-limit"]["packets"], 5);
    assert_eq!(fwd["held-limit"]["bytes"], 268_435_456, "the default");
    let (_, metrics) = http(relay.control(), "GET", "/metrics", "");
    assert!(
        metrics.contains(
            "netem_relay_engine_dropped_total{flow=\"adhoc\",path=\"forward\",cause=\"held-limit\"} 15"
        ),
        "{metrics}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_netem-relay"))
        .args(["--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9"])
        .args(["--max-held-bytes", "0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(err.contains("max-held-bytes"), "{err}");
}

#[test]
fn sighup_reloads_the_experiment_file() {
    let scratch = test_dir("sighup");
    let dir = scratch.path().to_path_buf();
    let sink = udp();
    let forward = sink.local_addr().unwrap().to_string();
    let file = write_experiment(&dir, "[network.uplink.profile.delay]\nbase = \"1ms\"\n");
    let relay = Daemon::relay(&[
        "--config",
        file.to_str().unwrap(),
        "--flow",
        "uplink",
        "--forward",
        &forward,
        "--control",
        "127.0.0.1:0",
    ]);
    assert_eq!(relay.announce["flows"][0]["name"], "uplink");
    write_experiment(&dir, "[network.uplink.profile.delay]\nbase = \"25ms\"\n");
    relay.signal("HUP");
    let deadline = Instant::now() + BOUND;
    loop {
        let (_, body) = http(relay.control(), "GET", "/flows/uplink/forward/profile", "");
        if body.contains("25ms") {
            break;
        }
        assert!(Instant::now() < deadline, "not reloaded: {body}");
        std::thread::sleep(Duration::from_millis(50));
    }
    let d = delays(
        relay.flow_listen("uplink"),
        &sink,
        5,
        Duration::from_millis(1),
        32,
    );
    assert!(median(&d) >= 24.9, "{d:?}");
}

#[test]
fn bad_configuration_exits_78_naming_the_key() {
    let scratch = test_dir("bad");
    let dir = scratch.path().to_path_buf();
    let file = write_experiment(&dir, "[network.uplink.profile.delay]\nbase = 10\n");
    let out = Command::new(env!("CARGO_BIN_EXE_netem-relay"))
        .args([
            "--config",
            file.to_str().unwrap(),
            "--flow",
            "uplink",
            "--forward",
            "127.0.0.1:9",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(
        err.contains("network.uplink.profile.delay.base") || err.contains("delay.base"),
        "{err}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_netem-relay"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--forward",
            "127.0.0.1:9",
            "--jitter",
            "1 fortnight",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(err.contains("--jitter"), "{err}");
    let out = Command::new(env!("CARGO_BIN_EXE_netem-relay"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--forward",
            "127.0.0.1:9",
            "--juggle",
            "2",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8_lossy(&out.stderr).contains("peer"));
}

const TC_NETWORK: &str = r#"
[network.uplink]
juggle = 3
[network.uplink.profile.delay]
base = "10ms"
jitter = "1ms"
distribution = "normal"
preserve-order = true
[network.uplink.profile.loss]
model = "bernoulli"
probability = "5%"
"#;

#[test]
fn tc_prints_the_netem_command_and_what_it_cannot_express() {
    let scratch = test_dir("tc");
    let dir = scratch.path().to_path_buf();
    let file = write_experiment(&dir, TC_NETWORK);
    let out = Command::new(env!("CARGO_BIN_EXE_netem-relay"))
        .args([
            "tc",
            "--config",
            file.to_str().unwrap(),
            "--dev",
            "veth0",
            "--flow",
            "uplink",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{text}");
    // Three bounces: four crossings summed into one netem (4 x 10 ms; the jitter's spread
    // doubles; 1 - 0.95^4 lost), the single crossing as a comment.
    assert!(
        text.lines().any(|l| l
            == "tc qdisc replace dev veth0 root netem delay 40ms 2ms distribution normal loss random 18.5494%"),
        "{text}"
    );
    assert!(
        text.lines().any(|l| l
            == "# tc qdisc replace dev veth0 root netem delay 10ms 1ms distribution normal loss random 5%"),
        "{text}"
    );
    assert!(
        text.contains("# not expressible: delay.preserve-order"),
        "{text}"
    );
    // No port in [nodes]: the command shapes everything, and says how to narrow it.
    assert!(
        text.contains("shape EVERY packet of veth0; pass --uplink-port PORT"),
        "{text}"
    );
    assert!(!text.contains("downlink"));
}

#[test]
fn tc_shapes_only_the_loops_ports_when_they_are_known() {
    let scratch = test_dir("tc-ports");
    let dir = scratch.path().to_path_buf();
    let network = format!(
        "[nodes.controller]\nid = 3\naddress = \"10.0.0.3:7002\"\n\
         [nodes.actuator]\nid = 4\naddress = \"10.0.0.4:7004\"\n{TC_NETWORK}"
    );
    let file = write_experiment(&dir, &network);
    let tc = |extra: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_netem-relay"))
            .args(["tc", "--config", file.to_str().unwrap(), "--dev", "eth0"])
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let text = tc(&[]);
    println!("{text}");
    let commands: Vec<&str> = text.lines().filter(|l| l.starts_with("tc ")).collect();
    assert_eq!(commands.len(), 5, "{text}");
    assert!(commands[0].starts_with("tc qdisc replace dev eth0 root handle 1: prio bands 5"));
    assert!(
        commands[1].starts_with("tc qdisc replace dev eth0 parent 1:4 handle 40: netem delay 40ms")
    );
    assert_eq!(
        commands[2],
        "tc filter replace dev eth0 parent 1: protocol ip prio 4 u32 match ip protocol 17 0xff \
         match ip dport 7002 0xffff flowid 1:4"
    );
    // The downlink has no impairment: a band with an empty netem, filtered to the actuator.
    assert!(commands[3].starts_with("tc qdisc replace dev eth0 parent 1:5 handle 50: netem"));
    assert!(
        commands[4].contains("match ip dport 7004 0xffff flowid 1:5"),
        "{text}"
    );
    // A flag overrides the file's port; --unfiltered goes back to one root netem.
    assert!(tc(&["--flow", "uplink", "--uplink-port", "9000"]).contains("dport 9000 0xffff"));
    let unfiltered = tc(&["--flow", "uplink", "--unfiltered"]);
    assert!(
        unfiltered.contains("tc qdisc replace dev eth0 root netem delay 40ms")
            && !unfiltered.contains("filter"),
        "{unfiltered}"
    );
}

fn netem_sh() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/netem.sh")
}

#[test]
fn netem_sh_refuses_without_sch_netem_and_dry_runs() {
    let scratch = test_dir("netem-sh");
    let dir = scratch.path().to_path_buf();
    let file = write_experiment(&dir, TC_NETWORK);
    // A kernel without sch_netem (forced, so the test never reaches `tc` on any machine).
    let out = Command::new("sh")
        .arg(netem_sh())
        .args(["apply", "lo", file.to_str().unwrap()])
        .env("NETEM_RELAY", env!("CARGO_BIN_EXE_netem-relay"))
        .env("NETEM_SH_MODPROBE", "false")
        .env("NETEM_SH_TC", "false")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(69), "{err}");
    assert!(err.contains("sch_netem"), "{err}");
    // Dry run: prints the commands, runs nothing.
    let out = Command::new("sh")
        .arg(netem_sh())
        .args(["--dry-run", "apply", "lo", file.to_str().unwrap(), "uplink"])
        .env("NETEM_RELAY", env!("CARGO_BIN_EXE_netem-relay"))
        .env("NETEM_SH_TC", "false")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("tc qdisc replace dev lo root netem delay 40ms 2ms"),
        "{text}"
    );
    let out = Command::new("sh")
        .arg(netem_sh())
        .args(["--dry-run", "clear", "lo"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains("tc qdisc del dev lo root"));
    // Usage errors.
    let out = Command::new("sh")
        .arg(netem_sh())
        .arg("bogus")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(64));
}

#[test]
fn netprobe_measures_the_relay_path_and_its_csv_replays() {
    let scratch = test_dir("netprobe");
    let dir = scratch.path().to_path_buf();
    let reflector = Daemon::spawn(
        env!("CARGO_BIN_EXE_netprobe"),
        &["reflect", "--listen", "127.0.0.1:0"],
    );
    let reflect_addr = reflector.listen().to_string();
    let relay = Daemon::relay(&[
        "--listen",
        "127.0.0.1:0",
        "--forward",
        &reflect_addr,
        "--delay",
        "8ms",
        "--loss",
        "20%",
    ]);
    let probe = |target: String, csv: &Path| -> serde_json::Value {
        let out = Command::new(env!("CARGO_BIN_EXE_netprobe"))
            .args([
                "probe", "--target", &target, "--rate", "200", "--count", "200", "--linger",
                "500ms",
            ])
            .arg("--csv-dir")
            .arg(csv)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let measured = probe(format!("path={}", relay.listen()), &dir.join("first"));
    let t = &measured["targets"][0];
    assert_eq!(t["sent"], 200);
    let loss = t["loss-fraction"].as_f64().unwrap();
    assert!((0.08..0.35).contains(&loss), "{loss}");
    let p50 = t["owd-forward"]["p50-ns"].as_f64().unwrap() / 1e6;
    assert!((8.0..40.0).contains(&p50), "{p50}");
    assert!(
        measured["one-way"]
            .as_str()
            .unwrap()
            .starts_with("shared-clock")
    );
    // Replay the measured forward delays (and losses) through a second relay.
    let csv = dir.join("first/path.csv");
    let profile = dir.join("replay.toml");
    std::fs::write(
        &profile,
        format!("[delay]\ntrace = {{ file = {:?}, column = \"owd_fwd_ms\", unit = \"ms\", at-end = \"hold\" }}\n", csv.to_str().unwrap()),
    )
    .unwrap();
    let replay = Daemon::relay(&[
        "--listen",
        "127.0.0.1:0",
        "--forward",
        &reflect_addr,
        "--profile",
        profile.to_str().unwrap(),
    ]);
    let replayed = probe(format!("path={}", replay.listen()), &dir.join("second"));
    let r = &replayed["targets"][0];
    assert_eq!(r["lost"], t["lost"], "the trace replays each loss");
    let p50_replay = r["owd-forward"]["p50-ns"].as_f64().unwrap() / 1e6;
    println!("measured p50 {p50:.3} ms, replayed p50 {p50_replay:.3} ms");
    assert!(
        p50_replay >= p50 - 0.5 && p50_replay < p50 + 20.0,
        "{p50} vs {p50_replay}"
    );
}

#[test]
fn unreachable_forward_is_logged_once_per_interval_and_oversize_is_counted() {
    // A port nobody listens on: each send draws an ICMP port-unreachable.
    let dead = free_udp_port().to_string();
    let (mut child, log, announce) = relay_with_stderr(&[
        "--listen",
        "127.0.0.1:0",
        "--forward",
        &dead,
        "--control",
        "127.0.0.1:0",
        "--max-datagram",
        "100",
    ]);
    let listen: SocketAddr = announce["flows"][0]["listen"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    let control: SocketAddr = announce["control"].as_str().unwrap().parse().unwrap();
    let tx = udp();
    for _ in 0..200 {
        tx.send_to(&[0u8; 50], listen).unwrap();
        std::thread::sleep(Duration::from_micros(500));
    }
    tx.send_to(&[0u8; 101], listen).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let s = stats(control);
    let _ = child.kill();
    let _ = child.wait();
    let lines: Vec<String> = log.try_iter().collect();
    let fwd = &s["flows"][0]["forward-path"];
    let problems =
        fwd["forward-unreachable"].as_u64().unwrap() + fwd["send-errors"].as_u64().unwrap();
    assert!(problems >= 50, "{fwd}");
    let warnings = lines.iter().filter(|l| l.contains("WARN")).count();
    assert!((1..=3).contains(&warnings), "{lines:?}");
    assert_eq!(fwd["oversize"], 1);
    assert_eq!(fwd["received"], 200);
}

#[test]
fn both_flows_from_the_file_take_the_other_direction_for_replies() {
    let scratch = test_dir("both");
    let dir = scratch.path().to_path_buf();
    let file = write_experiment(
        &dir,
        "[network.uplink.profile.delay]\nbase = \"20ms\"\n[network.downlink.profile.delay]\nbase = \"6ms\"\n",
    );
    let (controller, actuator) = (udp(), udp());
    let (c, a) = (
        controller.local_addr().unwrap().to_string(),
        actuator.local_addr().unwrap().to_string(),
    );
    let relay = Daemon::relay(&[
        "--config",
        file.to_str().unwrap(),
        "--flow",
        "both",
        "--uplink-forward",
        &c,
        "--downlink-forward",
        &a,
    ]);
    let up = delays(
        relay.flow_listen("uplink"),
        &controller,
        5,
        Duration::from_millis(1),
        32,
    );
    let down = burst_meeting(
        "downlink 6 ms",
        || {
            delays(
                relay.flow_listen("downlink"),
                &actuator,
                5,
                Duration::from_millis(1),
                32,
            )
        },
        |m| m < 19.0,
    );
    assert_eq!((up.len(), down.len()), (5, 5));
    assert!(
        median(&up) >= 19.9 && median(&down) >= 5.9 && median(&down) < 19.0,
        "{up:?} {down:?}"
    );
    // A reply on the uplink flow travels the downlink profile back to the sender.
    let client = udp();
    client
        .send_to(b"ping", relay.flow_listen("uplink"))
        .unwrap();
    let mut buf = [0u8; 16];
    let (_, from) = controller.recv_from(&mut buf).unwrap();
    let sent = Instant::now();
    controller.send_to(b"pong", from).unwrap();
    let (len, _) = client.recv_from(&mut buf).unwrap();
    let back = sent.elapsed();
    assert_eq!(&buf[..len], b"pong");
    assert!(back >= Duration::from_millis(6), "{back:?}");
}
