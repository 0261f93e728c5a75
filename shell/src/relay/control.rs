//! Live control over HTTP: stats as JSON and Prometheus text, and profile changes while the
//! relay runs.
//!
//! HTTP rather than a custom UDP or TCP protocol because its two consumers already speak it:
//! `curl` (people, scripts, the launcher) and Prometheus, whose text format is scraped over
//! HTTP. The server is `axum` (HTTP/1.1 only) on a current-thread tokio runtime in its own
//! thread, so the forwarding threads never share a scheduler with it.
//!
//! **Who may send commands:** whoever holds the relay's bearer token ([`super::control_access`]
//! says why and how it is checked). Every request but `GET` and `HEAD` needs
//! `Authorization: Bearer TOKEN`: 401 without one, 403 with a wrong one, 403 for every change
//! when the relay has no token (unless it runs with `--control-insecure`). Reads stay open on a
//! loopback address; off loopback (allowed only with a token, [`ControlServer::start`] answers a
//! [`DaemonError::Config`] for the `control` key otherwise) they need the token too. Each
//! refusal is counted (`control` in the stats, `netem_relay_control_refused_total{cause}`) and
//! logged at most once per log interval, with the client's address and never the token. The
//! check runs before routing and before any body is read.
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
//! Besides the refusals above, errors answer 400 (bad body, with the parser's message naming
//! the key), 404 (unknown flow, direction or path; also `GET`, `PUT` or `POST` on a path that
//! does not take that method), 405 (any other method; `use GET or PUT` under `/flows/`) or 413
//! (a body over 1 MiB), as `text/plain` with a one-line message, never a dropped connection.
//! Every answer carries `Connection: close`: one request per connection, so a stopping relay
//! has no idle keep-alive connections to wait for.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{ConnectInfo, DefaultBodyLimit, FromRef, Path, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::{get, post, put};
use ncs_protocol::time::TimeDelta;
use ncs_runtime::clock::now_local;
use tokio::sync::watch;

use super::config::{DaemonError, check_control};
use super::control_access::{self, ControlAccess, Refusal};
use super::forwarder::RelayHandle;
use super::hop_header::Direction;
use super::rate_limited::RateLimited;
use super::snapshot::{ControlSnapshot, RelaySnapshot};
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

/// The access check in front of every route, and its refusal counters.
#[derive(Debug)]
struct Gate {
    access: ControlAccess,
    loopback: bool,
    missing_token: AtomicU64,
    wrong_token: AtomicU64,
    no_token_configured: AtomicU64,
    log: Mutex<RateLimited>,
}

impl Gate {
    fn snapshot(&self) -> ControlSnapshot {
        ControlSnapshot {
            access: self.access.as_str(),
            missing_token: self.missing_token.load(Ordering::Relaxed),
            wrong_token: self.wrong_token.load(Ordering::Relaxed),
            no_token_configured: self.no_token_configured.load(Ordering::Relaxed),
        }
    }

    /// Counts a refusal and logs it (at most once per log interval; never the token).
    fn refused(&self, refusal: Refusal, client: Option<SocketAddr>, method: &Method, path: &str) {
        let counter = match refusal {
            Refusal::MissingToken => &self.missing_token,
            Refusal::WrongToken => &self.wrong_token,
            Refusal::NoTokenConfigured => &self.no_token_configured,
        };
        counter.fetch_add(1, Ordering::Relaxed);
        let report = self
            .log
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .occurred(now_local());
        if let Some(suppressed) = report {
            tracing::warn!(
                cause = refusal.as_str(),
                client = ?client,
                %method,
                path = ?path,
                suppressed,
                "Refused a control request"
            );
        }
    }
}

/// What the routes share: the relay, and the gate (for its counters in `/stats`).
#[derive(Debug, Clone)]
struct ControlState {
    handle: RelayHandle,
    gate: Arc<Gate>,
}

impl FromRef<ControlState> for RelayHandle {
    fn from_ref(state: &ControlState) -> Self {
        state.handle.clone()
    }
}

impl FromRef<ControlState> for Arc<Gate> {
    fn from_ref(state: &ControlState) -> Self {
        Arc::clone(&state.gate)
    }
}

/// The running control server: its thread, and the signal that stops it.
#[derive(Debug)]
pub(super) struct ControlServer {
    addr: SocketAddr,
    gate: Arc<Gate>,
    stop: watch::Sender<bool>,
    thread: Option<JoinHandle<()>>,
}

impl ControlServer {
    /// Binds `addr` (loopback, or any address with a token) and starts serving `handle` on a
    /// thread of its own, letting through what `access` allows; refusals are logged at most
    /// once per `log_interval`.
    pub(super) fn start(
        addr: SocketAddr,
        access: ControlAccess,
        log_interval: TimeDelta,
        handle: RelayHandle,
    ) -> Result<Self, DaemonError> {
        check_control(addr, &access)?;
        if access == ControlAccess::Insecure {
            tracing::warn!(
                control = %addr,
                "--control-insecure: anyone who reaches the control socket can change the network (use --control-token-file)"
            );
        }
        let gate = Arc::new(Gate {
            access,
            loopback: addr.ip().to_canonical().is_loopback(),
            missing_token: AtomicU64::new(0),
            wrong_token: AtomicU64::new(0),
            no_token_configured: AtomicU64::new(0),
            log: Mutex::new(RateLimited::new(log_interval)),
        });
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
        let state = ControlState {
            handle,
            gate: Arc::clone(&gate),
        };
        let thread = std::thread::Builder::new()
            .name("relay-control".into())
            .spawn(move || {
                if let Err(error) = runtime.block_on(serve(listener, state, stopped)) {
                    tracing::warn!(%error, "Control server stopped");
                }
            })
            .map_err(|e| DaemonError::Thread("relay-control", e))?;
        Ok(ControlServer {
            addr: bound,
            gate,
            stop,
            thread: Some(thread),
        })
    }

    /// The bound address.
    pub(super) fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The refusal counters.
    pub(super) fn snapshot(&self) -> ControlSnapshot {
        self.gate.snapshot()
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
    state: ControlState,
    stopped: watch::Receiver<bool>,
) -> std::io::Result<()> {
    let mut graceful = stopped.clone();
    let app = router(state).into_make_service_with_connect_info::<SocketAddr>();
    let server = axum::serve(listener, app).with_graceful_shutdown(async move {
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

/// Every route of the table in the module doc, behind the access check.
fn router(state: ControlState) -> Router {
    let gate = Arc::clone(&state.gate);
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
        .layer(axum::middleware::from_fn_with_state(gate, authorize))
        .with_state(state)
}

/// The access check of [`control_access::decide`]; a refused request gets its answer here,
/// before routing and before its body is read.
async fn authorize(
    State(gate): State<Arc<Gate>>,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    let method = request.method().clone();
    let changes_state = method != Method::GET && method != Method::HEAD;
    let authorization: Vec<&[u8]> = request
        .headers()
        .get_all(header::AUTHORIZATION)
        .iter()
        .map(HeaderValue::as_bytes)
        .collect();
    let verdict = control_access::decide(
        &gate.access,
        gate.loopback,
        control_access::Request {
            changes_state,
            authorization: &authorization,
        },
    );
    let Err(refusal) = verdict else {
        return next.run(request).await;
    };
    let client = request
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0);
    gate.refused(refusal, client, &method, request.uri().path());
    refusal_answer(refusal)
}

/// 401 (with `WWW-Authenticate: Bearer`) or 403, with what to do about it.
fn refusal_answer(refusal: Refusal) -> axum::response::Response {
    match refusal {
        Refusal::MissingToken => {
            let mut response = Answer::text(
                StatusCode::UNAUTHORIZED,
                "this request needs `Authorization: Bearer TOKEN`, TOKEN the contents of the \
                 relay's --control-token-file",
            )
            .into_response();
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"netem-relay\""),
            );
            response
        }
        Refusal::WrongToken => {
            Answer::text(StatusCode::FORBIDDEN, "wrong control token").into_response()
        }
        Refusal::NoTokenConfigured => Answer::text(
            StatusCode::FORBIDDEN,
            "changes are refused: this relay has no control token. Start it with \
             --control-token-file FILE (a secret of at least 16 characters, mode 0600) and send \
             `Authorization: Bearer TOKEN`, or with --control-insecure to let anyone who \
             reaches the control socket change the network",
        )
        .into_response(),
    }
}

/// The relay's counters with the control socket's own.
fn full_snapshot(handle: &RelayHandle, gate: &Gate) -> RelaySnapshot {
    let mut snapshot = handle.snapshot();
    snapshot.control = Some(gate.snapshot());
    snapshot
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

async fn stats(State(handle): State<RelayHandle>, State(gate): State<Arc<Gate>>) -> Answer {
    match serde_json::to_string_pretty(&full_snapshot(&handle, &gate)) {
        Ok(json) => Answer {
            status: StatusCode::OK,
            content_type: "application/json",
            body: json + "\n",
        },
        Err(e) => Answer::text(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}

async fn metrics(State(handle): State<RelayHandle>, State(gate): State<Arc<Gate>>) -> Answer {
    match super::metrics::render(&full_snapshot(&handle, &gate)) {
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
