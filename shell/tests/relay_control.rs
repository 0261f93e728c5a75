//! The relay's control server over a real loopback socket: every route's status, content type
//! and body, the token that changes need (401 without, 403 wrong or not configured), the
//! loopback policy, bad and split requests, and a stop that does not wait on an idle client.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::mpsc;
use std::time::Duration;

use ncs_shell::relay::{
    ControlAccess, ControlToken, DaemonError, FlowConfig, PathImpairment, Relay, RelayConfig,
};
use netem_relay::Profile;
use proptest::prelude::*;

/// Generous bound on one request; nothing here is a timing measurement.
const BOUND: Duration = Duration::from_secs(10);

/// The relay's control token in these tests.
const TOKEN: &str = "tok-0123456789abcdef0123456789abcdef";

fn token_access() -> ControlAccess {
    ControlAccess::Token(ControlToken::new(TOKEN).unwrap())
}

/// A relay whose changes need [`TOKEN`].
fn config(control: SocketAddr) -> (RelayConfig, UdpSocket) {
    let (mut config, sink) = config_with(control);
    config.control_access = token_access();
    (config, sink)
}

/// A relay with the default access (no token: reads only).
fn config_with(control: SocketAddr) -> (RelayConfig, UdpSocket) {
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut config = RelayConfig::new(vec![FlowConfig {
        name: "up".into(),
        listen: "127.0.0.1:0".parse().unwrap(),
        forward: sink.local_addr().unwrap(),
        forward_path: PathImpairment::profile(Profile::default()),
        reverse_path: PathImpairment::profile(Profile::default()),
    }]);
    config.control = Some(control);
    (config, sink)
}

fn relay() -> (Relay, SocketAddr, UdpSocket) {
    let (config, sink) = config("127.0.0.1:0".parse().unwrap());
    start(config, sink)
}

fn start(config: RelayConfig, sink: UdpSocket) -> (Relay, SocketAddr, UdpSocket) {
    let relay = Relay::start(config).unwrap();
    let control = relay.control_addr().unwrap();
    (relay, control, sink)
}

/// One answer: status, headers (lower-case names), body.
#[derive(Debug)]
struct Reply {
    status: u16,
    headers: Vec<(String, String)>,
    body: String,
}

impl Reply {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }
}

/// Writes `parts` one after the other and reads until the server closes the connection. With
/// `end_of_input`, the write half is closed first: the way to say "that was all" when the
/// bytes are not a complete request (the server drops a connection whose client stopped
/// writing, so a complete request must not be followed by it).
fn exchange(control: SocketAddr, parts: &[&[u8]], end_of_input: bool) -> String {
    let mut s = TcpStream::connect_timeout(&control, BOUND).unwrap();
    s.set_read_timeout(Some(BOUND)).unwrap();
    s.set_nodelay(true).unwrap();
    for part in parts {
        // The server may answer (and close) before everything is written.
        if s.write_all(part).is_err() {
            break;
        }
        let _ = s.flush();
    }
    if end_of_input {
        let _ = s.shutdown(Shutdown::Write);
    }
    let mut bytes = Vec::new();
    let _ = s.read_to_end(&mut bytes);
    String::from_utf8_lossy(&bytes).into_owned()
}

fn parse(text: &str) -> Reply {
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((text, ""));
    let mut lines = head.split("\r\n");
    let status = lines.next().unwrap_or_default();
    let status = status.get(9..12).and_then(|s| s.parse().ok()).unwrap_or(0);
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_ascii_lowercase(), v.trim().to_owned()))
        .collect();
    Reply {
        status,
        headers,
        body: body.to_owned(),
    }
}

/// One request with the right token.
fn http(control: SocketAddr, method: &str, path: &str, body: &str) -> Reply {
    http_as(
        control,
        Some(&format!("Bearer {TOKEN}")),
        method,
        path,
        body,
    )
}

/// One request with this `Authorization` header, or none.
fn http_as(
    control: SocketAddr,
    authorization: Option<&str>,
    method: &str,
    path: &str,
    body: &str,
) -> Reply {
    let authorization = authorization
        .map(|a| format!("Authorization: {a}\r\n"))
        .unwrap_or_default();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: x\r\n{authorization}Content-Length: {}\r\n\r\n",
        body.len()
    );
    parse(&exchange(
        control,
        &[head.as_bytes(), body.as_bytes()],
        false,
    ))
}

#[test]
fn every_route_answers_with_its_status_type_and_body() {
    let (relay, c, _sink) = relay();
    let plain = "text/plain; charset=utf-8";
    // (method, path, body, status, content type, body: exact or, with `~`, contained)
    let cases: &[(&str, &str, &str, u16, &str, &str)] = &[
        ("GET", "/stats", "", 200, "application/json", "~\"flows\""),
        (
            "GET",
            "/metrics",
            "",
            200,
            "text/plain; version=0.0.4; charset=utf-8",
            "~netem_relay_received_total{flow=\"up\",path=\"forward\"} 0\n",
        ),
        ("POST", "/reload", "", 202, plain, "reload requested\n"),
        ("GET", "/flows/up/forward/profile", "", 200, plain, "~"),
        (
            "PUT",
            "/flows/up/reverse/profile",
            "[delay]\nbase = \"3ms\"\n",
            200,
            plain,
            "ok\n",
        ),
        ("GET", "/flows/up/reverse/profile", "", 200, plain, "~3ms"),
        (
            "PUT",
            "/flows/up/forward/profile",
            "[delay]\nbase = 30\n",
            400,
            plain,
            "~delay.base",
        ),
        ("PUT", "/flows/up/forward/juggle", "0", 200, plain, "ok\n"),
        (
            "PUT",
            "/flows/up/forward/juggle",
            "many",
            400,
            plain,
            "juggle: expected a whole number\n",
        ),
        ("PUT", "/flows/up/forward/juggle", "2", 400, plain, "~peer"),
        (
            "GET",
            "/flows/nope/forward/profile",
            "",
            404,
            plain,
            "~nope",
        ),
        (
            "PUT",
            "/flows/nope/forward/juggle",
            "0",
            404,
            plain,
            "~nope",
        ),
        (
            "GET",
            "/flows/up/sideways/profile",
            "",
            404,
            plain,
            "direction must be `forward` or `reverse`\n",
        ),
        (
            "DELETE",
            "/flows/up/sideways/profile",
            "",
            404,
            plain,
            "direction must be `forward` or `reverse`\n",
        ),
        (
            "DELETE",
            "/flows/up/forward/profile",
            "",
            405,
            plain,
            "use GET or PUT\n",
        ),
        (
            "GET",
            "/flows/up/forward/juggle",
            "",
            405,
            plain,
            "use GET or PUT\n",
        ),
        (
            "GET",
            "/nothing",
            "",
            404,
            plain,
            "no such resource; try /stats\n",
        ),
        (
            "POST",
            "/stats",
            "",
            404,
            plain,
            "no such resource; try /stats\n",
        ),
        (
            "GET",
            "/reload",
            "",
            404,
            plain,
            "no such resource; try /stats\n",
        ),
        ("DELETE", "/stats", "", 405, plain, "method not allowed\n"),
        ("PATCH", "/nothing", "", 405, plain, "method not allowed\n"),
    ];
    for &(method, path, body, status, content_type, expected) in cases {
        let reply = http(c, method, path, body);
        let what = format!("{method} {path}: {reply:?}");
        assert_eq!(reply.status, status, "{what}");
        assert_eq!(reply.header("content-type"), Some(content_type), "{what}");
        assert_eq!(reply.header("connection"), Some("close"), "{what}");
        match expected.strip_prefix('~') {
            Some(part) => assert!(reply.body.contains(part), "{what}"),
            None => assert_eq!(reply.body, expected, "{what}"),
        }
    }
    assert!(relay.handle().take_reload_request(), "POST /reload");
    let final_counters = relay.shutdown();
    assert_eq!(final_counters.flows.len(), 1);
}

#[test]
fn an_oversize_body_gets_413_and_the_server_goes_on() {
    let (_relay, c, _sink) = relay();
    // The answer comes from the declared length, before any of the body is read.
    let head = format!(
        "PUT /flows/up/forward/profile HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n\
         Content-Length: {}\r\n\r\n",
        (1 << 20) + 1
    );
    let reply = parse(&exchange(c, &[head.as_bytes()], false));
    assert_eq!(
        (reply.status, reply.body.as_str()),
        (413, "request too large\n")
    );
    let big_but_allowed = format!("{}\n[delay]\nbase = \"1ms\"\n", "#".repeat(1 << 19));
    let reply = http(c, "PUT", "/flows/up/forward/profile", &big_but_allowed);
    assert_eq!((reply.status, reply.body.as_str()), (200, "ok\n"));
}

#[test]
fn malformed_requests_get_a_4xx_answer() {
    let (_relay, c, _sink) = relay();
    for garbage in [
        &b"hello\r\n\r\n"[..],
        b"GET / HTTP/1.1\r\nContent-Length: x\r\n\r\n",
        b"GET /stats HTTP/1.1\r\nContent-Length: 1\r\nContent-Length: 2\r\n\r\n",
    ] {
        let reply = parse(&exchange(c, &[garbage], true));
        assert!(
            (400..500).contains(&reply.status),
            "{:?}: {reply:?}",
            String::from_utf8_lossy(garbage)
        );
    }
    assert_eq!(http(c, "GET", "/stats", "").status, 200);
}

#[test]
fn off_loopback_the_control_socket_needs_a_token() {
    for access in [ControlAccess::ReadOnly, ControlAccess::Insecure] {
        let (mut config, _sink) = config_with("0.0.0.0:0".parse().unwrap());
        config.control_access = access.clone();
        match Relay::start(config) {
            Err(DaemonError::Config { key, reason }) => {
                assert_eq!(key, "control");
                assert!(reason.contains("loopback"), "{reason}");
                assert!(reason.contains("--control-token-file"), "{reason}");
            }
            other => panic!("{access:?}: expected a config error, got {other:?}"),
        }
    }
}

#[test]
fn an_unauthenticated_change_gets_401_a_wrong_token_403_and_neither_changes_anything() {
    let (relay, c, _sink) = relay();
    let path = "/flows/up/forward/profile";
    let slow = "[delay]\nbase = \"2s\"\n";
    let before = http_as(c, None, "GET", path, "").body;
    assert!(!before.contains("2s"), "{before}");

    let reply = http_as(c, None, "PUT", path, slow);
    assert_eq!(reply.status, 401, "{reply:?}");
    assert_eq!(
        reply.header("www-authenticate"),
        Some("Bearer realm=\"netem-relay\"")
    );
    assert!(reply.body.contains("Authorization: Bearer"), "{reply:?}");
    for (authorization, status) in [
        ("Basic dXNlcjpwYXNz", 401),
        ("Bearer", 401),
        ("Bearer tok-0123456789abcdef0123456789abcdee", 403),
        ("Bearer tok-0123456789abcdef0123456789abcdef0", 403),
    ] {
        let reply = http_as(c, Some(authorization), "PUT", path, slow);
        assert_eq!(reply.status, status, "{authorization}: {reply:?}");
    }
    assert_eq!(http_as(c, None, "POST", "/reload", "").status, 401);
    assert_eq!(http_as(c, None, "DELETE", "/stats", "").status, 401);
    // Nothing changed, nothing was requested; reads need no token on loopback.
    assert_eq!(http_as(c, None, "GET", path, "").body, before);
    assert!(!relay.handle().take_reload_request());
    let stats = http_as(c, None, "GET", "/stats", "");
    assert_eq!(stats.status, 200);
    let stats: serde_json::Value = serde_json::from_str(&stats.body).unwrap();
    assert_eq!(stats["control"]["access"], "token");
    assert_eq!(stats["control"]["missing-token"], 5);
    assert_eq!(stats["control"]["wrong-token"], 2);
    let metrics = http_as(c, None, "GET", "/metrics", "").body;
    assert!(
        metrics.contains("netem_relay_control_refused_total{cause=\"missing-token\"} 5"),
        "{metrics}"
    );

    // The right token changes it.
    let reply = http(c, "PUT", path, slow);
    assert_eq!((reply.status, reply.body.as_str()), (200, "ok\n"));
    assert!(http_as(c, None, "GET", path, "").body.contains("2s"));
    let last = relay.shutdown();
    let control = last.control.unwrap();
    assert_eq!((control.missing_token, control.wrong_token), (5, 2));
}

#[test]
fn without_a_token_file_changes_are_refused_with_how_to_configure_one() {
    let (config, sink) = config_with("127.0.0.1:0".parse().unwrap());
    let (relay, c, _sink) = start(config, sink);
    let path = "/flows/up/forward/profile";
    for authorization in [None, Some(format!("Bearer {TOKEN}"))] {
        let reply = http_as(
            c,
            authorization.as_deref(),
            "PUT",
            path,
            "[delay]\nbase = \"2s\"\n",
        );
        assert_eq!(reply.status, 403, "{reply:?}");
        assert!(reply.body.contains("--control-token-file"), "{reply:?}");
        assert!(reply.body.contains("--control-insecure"), "{reply:?}");
    }
    assert_eq!(
        http_as(c, None, "PUT", "/flows/up/forward/juggle", "0").status,
        403
    );
    assert_eq!(http_as(c, None, "POST", "/reload", "").status, 403);
    assert!(!http_as(c, None, "GET", path, "").body.contains("2s"));
    assert_eq!(http_as(c, None, "GET", "/stats", "").status, 200);
    let control = relay.shutdown().control.unwrap();
    assert_eq!(control.access, "read-only");
    assert_eq!(control.no_token_configured, 4);
}

#[test]
fn insecure_access_allows_changes_without_a_token() {
    let (mut config, sink) = config_with("127.0.0.1:0".parse().unwrap());
    config.control_access = ControlAccess::Insecure;
    let (_relay, c, _sink) = start(config, sink);
    let reply = http_as(c, None, "PUT", "/flows/up/forward/juggle", "0");
    assert_eq!((reply.status, reply.body.as_str()), (200, "ok\n"));
}

#[test]
fn a_taken_control_port_is_a_socket_error() {
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let (config, _sink) = config(taken.local_addr().unwrap());
    match Relay::start(config) {
        Err(DaemonError::Socket { what, .. }) => {
            assert!(what.contains("control socket"), "{what}")
        }
        other => panic!("expected a socket error, got {other:?}"),
    }
}

#[test]
fn shutdown_does_not_hang_on_an_idle_or_half_sent_client() {
    let (relay, c, _sink) = relay();
    let _idle = TcpStream::connect_timeout(&c, BOUND).unwrap();
    let mut half = TcpStream::connect_timeout(&c, BOUND).unwrap();
    half.write_all(
        format!(
            "PUT /flows/up/forward/juggle HTTP/1.1\r\nAuthorization: Bearer {TOKEN}\r\n\
             Content-Length: 9\r\n\r\n1"
        )
        .as_bytes(),
    )
    .unwrap();
    let (done, finished) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = done.send(relay.shutdown());
    });
    let snapshot = finished.recv_timeout(BOUND).expect("shutdown returned");
    assert_eq!(snapshot.flows[0].name, "up");
    assert!(
        TcpStream::connect_timeout(&c, BOUND).is_err(),
        "still listening"
    );
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x6874_7470),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// Arbitrary bytes get an answer or a closed connection, never a dead server.
    #[test]
    fn arbitrary_bytes_never_stop_the_server(bytes in proptest::collection::vec(any::<u8>(), 0..96)) {
        let (_relay, c, _sink) = relay();
        let _ = exchange(c, &[&bytes], true);
        prop_assert_eq!(http(c, "GET", "/stats", "").status, 200);
    }

    /// A profile body survives any split of the request into two writes.
    #[test]
    fn requests_are_read_whatever_the_split(ms in 1u32..500, cut in 0usize..120) {
        let (_relay, c, _sink) = relay();
        let body = format!("[delay]\nbase = \"{ms}ms\"\n");
        let request = format!(
            "PUT /flows/up/forward/profile HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n\
             Content-Length: {}\r\n\r\n{body}",
            body.len()
        );
        let cut = cut.min(request.len());
        let (first, second) = request.as_bytes().split_at(cut);
        let reply = parse(&exchange(c, &[first, second], false));
        prop_assert_eq!((reply.status, reply.body.as_str()), (200, "ok\n"));
        let profile = http(c, "GET", "/flows/up/forward/profile", "");
        let expected = format!("{ms}ms");
        prop_assert!(profile.body.contains(&expected), "{:?}", profile);
    }
}
