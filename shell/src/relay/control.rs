//! Live control over HTTP: stats as JSON and Prometheus text, and profile changes while the
//! relay runs.
//!
//! HTTP rather than a custom UDP or TCP protocol because its two consumers already speak it:
//! `curl` (people, scripts, the launcher) and Prometheus, whose text format is scraped over
//! HTTP. The server is `axum` (HTTP/1.1 only) on a current-thread tokio runtime in its own
//! thread, so the forwarding threads never share a scheduler with it.
//!
//! **Who may send commands:** only local processes. The listener binds a loopback address or
//! refuses to start ([`ControlServer::start`] answers a [`DaemonError::Config`] for the
//! `control` key), since anyone who can reach it can change the network under a running
//! experiment; there is no authentication beyond that.
//!
//! | request | effect |
//! |---|---|
//! | `GET /stats` | every counter as JSON ([`super::RelaySnapshot`]) |
//! | `GET /metrics` | the same as Prometheus text |
//! | `GET /flows/NAME/DIR/profile` | the profile in force, as TOML (`DIR`: `forward` or `reverse`) |
//! | `PUT /flows/NAME/DIR/profile` | replace it with the TOML body (a profile, as in `[network.uplink.profile]`) |
//! | `PUT /flows/NAME/DIR/juggle` | set the bounce count (body: a number) |
//! | `POST /reload` | re-read the experiment file, as `SIGHUP` does |
//!
//! Errors answer 400 (bad body, with the parser's message naming the key), 404 (unknown flow,
//! direction or path; also `GET`, `PUT` or `POST` on a path that does not take that method),
//! 405 (any other method; `use GET or PUT` under `/flows/`) or 413 (a body over 1 MiB), as
//! `text/plain` with a one-line message, never a dropped connection. Every answer carries
//! `Connection: close`: one request per connection, so a stopping relay has no idle
//! keep-alive connections to wait for.

use std::net::SocketAddr;
use std::thread::JoinHandle;
use std::time::Duration;

use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Path, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::{get, post, put};
use tokio::sync::watch;

use super::config::DaemonError;
use super::forwarder::RelayHandle;
use super::hop_header::Direction;
use netem_relay::Profile;

/// The largest request body accepted (a profile is a few hundred bytes).
const MAX_BODY: usize = 1 << 20;
/// After the stop signal, requests in flight get this long to finish before the runtime and
/// their connections are dropped.
const STOP_GRACE: Duration = Duration::from_secs(2);

/// The Prometheus text format's content type (exposition format 0.0.4).
const METRICS_CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// One answer: status, content type and body, as the control clients read them.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Answer {
    status: StatusCode,
    content_type: &'static str,
    body: String,
}

impl Answer {
    /// A plain-text answer; the body ends with a newline.
    fn text(status: StatusCode, body: impl Into<String>) -> Self {
        let mut body = body.into();
        if !body.ends_with('\n') {
            body.push('\n');
        }
        Answer {
            status,
            content_type: "text/plain; charset=utf-8",
            body,
        }
    }
}

impl IntoResponse for Answer {
    fn into_response(self) -> axum::response::Response {
        let mut response = (self.status, self.body).into_response();
        let headers = response.headers_mut();
        headers.insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static(self.content_type),
        );
        headers.insert(header::CONNECTION, HeaderValue::from_static("close"));
        response
    }
}

/// The running control server: its thread, and the signal that stops it.
#[derive(Debug)]
pub(super) struct ControlServer {
    addr: SocketAddr,
    stop: watch::Sender<bool>,
    thread: Option<JoinHandle<()>>,
}

impl ControlServer {
    /// Binds `addr` (loopback only) and starts serving `handle` on a thread of its own.
    pub(super) fn start(addr: SocketAddr, handle: RelayHandle) -> Result<Self, DaemonError> {
        if !addr.ip().is_loopback() {
            return Err(DaemonError::Config {
                key: "control".into(),
                reason: format!(
                    "{addr} is not a loopback address (the control socket changes the network: keep it local)"
                ),
            });
        }
        let listener = std::net::TcpListener::bind(addr).map_err(|source| DaemonError::Socket {
            what: format!("binding the control socket {addr}"),
            source,
        })?;
        listener
            .set_nonblocking(true)
            .map_err(|source| DaemonError::Socket {
                what: "control socket non-blocking".into(),
                source,
            })?;
        let bound = listener
            .local_addr()
            .map_err(|source| DaemonError::Socket {
                what: "control socket address".into(),
                source,
            })?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|source| DaemonError::Socket {
                what: "starting the control server's runtime".into(),
                source,
            })?;
        let listener = {
            let _context = runtime.enter();
            tokio::net::TcpListener::from_std(listener).map_err(|source| DaemonError::Socket {
                what: "registering the control socket with its runtime".into(),
                source,
            })?
        };
        let (stop, stopped) = watch::channel(false);
        let thread = std::thread::Builder::new()
            .name("relay-control".into())
            .spawn(move || {
                if let Err(error) = runtime.block_on(serve(listener, handle, stopped)) {
                    tracing::warn!(%error, "Control server stopped");
                }
            })
            .map_err(|e| DaemonError::Thread("relay-control", e))?;
        Ok(ControlServer {
            addr: bound,
            stop,
            thread: Some(thread),
        })
    }

    /// The bound address.
    pub(super) fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops serving and joins the thread; idempotent.
    pub(super) fn stop(&mut self) {
        self.stop.send_replace(true);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Drop for ControlServer {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Serves until `stopped` turns true, then gives requests in flight [`STOP_GRACE`].
async fn serve(
    listener: tokio::net::TcpListener,
    handle: RelayHandle,
    stopped: watch::Receiver<bool>,
) -> std::io::Result<()> {
    let mut graceful = stopped.clone();
    let server = axum::serve(listener, router(handle)).with_graceful_shutdown(async move {
        let _ = graceful.wait_for(|stop| *stop).await;
    });
    let mut deadline = stopped;
    tokio::select! {
        result = server => result,
        () = async move {
            let _ = deadline.wait_for(|stop| *stop).await;
            tokio::time::sleep(STOP_GRACE).await;
        } => {
            tracing::debug!("Control requests still open after the grace period; dropped");
            Ok(())
        }
    }
}

/// Every route of the table in the module doc.
fn router(handle: RelayHandle) -> Router {
    Router::new()
        .route("/stats", get(stats).fallback(unknown_resource))
        .route("/metrics", get(metrics).fallback(unknown_resource))
        .route("/reload", post(reload).fallback(unknown_resource))
        .route(
            "/flows/{flow}/{direction}/profile",
            get(get_profile).put(put_profile).fallback(flow_method),
        )
        .route(
            "/flows/{flow}/{direction}/juggle",
            put(put_juggle).fallback(flow_method),
        )
        .fallback(unknown_resource)
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .layer(axum::middleware::from_fn(refuse_declared_oversize))
        .with_state(handle)
}

/// Answers 413 to a request whose `Content-Length` is over [`MAX_BODY`] without reading the
/// body; a body without a declared length is cut off at the limit by [`DefaultBodyLimit`].
async fn refuse_declared_oversize(
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    let declared = request
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    match declared {
        Some(length) if length > MAX_BODY as u64 => {
            Answer::text(StatusCode::PAYLOAD_TOO_LARGE, "request too large").into_response()
        }
        _ => next.run(request).await,
    }
}

async fn stats(State(handle): State<RelayHandle>) -> Answer {
    match serde_json::to_string_pretty(&handle.snapshot()) {
        Ok(json) => Answer {
            status: StatusCode::OK,
            content_type: "application/json",
            body: json + "\n",
        },
        Err(e) => Answer::text(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}

async fn metrics(State(handle): State<RelayHandle>) -> Answer {
    match super::metrics::render(&handle.snapshot()) {
        Ok(text) => Answer {
            status: StatusCode::OK,
            content_type: METRICS_CONTENT_TYPE,
            body: text,
        },
        Err(e) => Answer::text(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}

async fn reload(State(handle): State<RelayHandle>) -> Answer {
    handle.request_reload();
    Answer::text(StatusCode::ACCEPTED, "reload requested")
}

/// A path nobody serves, or a method a known path does not take.
async fn unknown_resource(method: Method) -> Answer {
    if method == Method::GET || method == Method::PUT || method == Method::POST {
        Answer::text(StatusCode::NOT_FOUND, "no such resource; try /stats")
    } else {
        Answer::text(StatusCode::METHOD_NOT_ALLOWED, "method not allowed")
    }
}

/// A method a flow's profile or juggle path does not take (the direction is checked first).
async fn flow_method(Path((_, direction)): Path<(String, String)>) -> Answer {
    match parse_direction(&direction) {
        Ok(_) => Answer::text(StatusCode::METHOD_NOT_ALLOWED, "use GET or PUT"),
        Err(answer) => answer,
    }
}

fn parse_direction(text: &str) -> Result<Direction, Answer> {
    match text {
        "forward" => Ok(Direction::Forward),
        "reverse" => Ok(Direction::Reverse),
        _ => Err(Answer::text(
            StatusCode::NOT_FOUND,
            "direction must be `forward` or `reverse`",
        )),
    }
}

/// The request body as text, or the answer to a body that could not be read (413 over
/// [`MAX_BODY`]).
fn body_text(body: Result<Bytes, BytesRejection>) -> Result<String, Answer> {
    match body {
        Ok(bytes) => Ok(String::from_utf8_lossy(&bytes).into_owned()),
        Err(rejection) if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE => Err(Answer::text(
            StatusCode::PAYLOAD_TOO_LARGE,
            "request too large",
        )),
        Err(rejection) => Err(Answer::text(rejection.status(), rejection.body_text())),
    }
}

/// The answer to a change that was applied (200) or refused (404 unknown flow, else 400).
fn changed(result: Result<(), DaemonError>) -> Answer {
    match result {
        Ok(()) => Answer::text(StatusCode::OK, "ok"),
        Err(e @ DaemonError::UnknownFlow(_)) => Answer::text(StatusCode::NOT_FOUND, e.to_string()),
        Err(e) => Answer::text(StatusCode::BAD_REQUEST, e.to_string()),
    }
}

async fn get_profile(
    State(handle): State<RelayHandle>,
    Path((flow, direction)): Path<(String, String)>,
) -> Answer {
    let direction = match parse_direction(&direction) {
        Ok(d) => d,
        Err(answer) => return answer,
    };
    match handle.profile(&flow, direction) {
        Ok(profile) => match toml::to_string(&profile) {
            Ok(text) => Answer::text(StatusCode::OK, text),
            Err(e) => Answer::text(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
        },
        Err(e) => Answer::text(StatusCode::NOT_FOUND, e.to_string()),
    }
}

async fn put_profile(
    State(handle): State<RelayHandle>,
    Path((flow, direction)): Path<(String, String)>,
    body: Result<Bytes, BytesRejection>,
) -> Answer {
    let direction = match parse_direction(&direction) {
        Ok(d) => d,
        Err(answer) => return answer,
    };
    let body = match body_text(body) {
        Ok(text) => text,
        Err(answer) => return answer,
    };
    match Profile::from_toml_str(&body) {
        Ok(profile) => changed(handle.set_profile(&flow, direction, profile)),
        Err(e) => Answer::text(StatusCode::BAD_REQUEST, e.to_string()),
    }
}

async fn put_juggle(
    State(handle): State<RelayHandle>,
    Path((flow, direction)): Path<(String, String)>,
    body: Result<Bytes, BytesRejection>,
) -> Answer {
    let direction = match parse_direction(&direction) {
        Ok(d) => d,
        Err(answer) => return answer,
    };
    let body = match body_text(body) {
        Ok(text) => text,
        Err(answer) => return answer,
    };
    match body.trim().parse::<u32>() {
        Ok(n) => changed(handle.set_juggle(&flow, direction, n)),
        Err(_) => Answer::text(StatusCode::BAD_REQUEST, "juggle: expected a whole number"),
    }
}
