//! The HTTP service: the REST routes over the [`Supervisor`], the [`Store`] and the
//! [`CommandLink`].
//!
//! Every route takes and gives JSON; an error is a status with `{"message": ...}`. A session
//! is a random 256-bit id in the `ncs_session` cookie (HttpOnly, SameSite=Strict, Path=/);
//! the service keeps only its BLAKE3 digest. Every request with a session counts as a
//! keep-alive. The service's state is one mutex around the supervisor core, the store and
//! the session table; password hashing and command sending happen outside it.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use axum::body::Bytes;
use axum::extract::{ConnectInfo, FromRequestParts, Path, Query, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use ncs_protocol::messages::limits::MAX_OUTPUTS;
use ncs_protocol::messages::{MAX_CONTROL_MODE, MAX_PARAMETER_NAME_LEN, MAX_STRATEGY_LEN};
use ncs_protocol::{CommandAction, CommandOutcome};
use ncs_web_core::{
    ClientId, CommandClass, DisconnectReason, Event, EventKind, Grant, Level, LoginLimiter,
    LoginLimits, Refusal, Supervisor, Time,
};
use serde::Deserialize;
use serde_json::{Value, json};

use crate::plant::{CommandClient, CommandLink, LawInfo, MainState};
use crate::store::{Store, StoreError};
use crate::telemetry::Hub;
use ncs_shell::run_control::{AcknowledgedDelivery, Answers};

/// The cookie that carries the session id.
pub const SESSION_COOKIE: &str = "ncs_session";

/// Where the service reads the time.
pub trait Clock: Send + Sync + std::fmt::Debug + 'static {
    /// Now.
    fn now(&self) -> Time;
}

/// The system's wall clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> Time {
        let ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX));
        Time::from_millis(ms)
    }
}

/// A clock that moves only when told (tests, and virtual-time runs).
#[derive(Debug, Default)]
pub struct ManualClock(AtomicI64);

impl ManualClock {
    /// A clock at `now`.
    pub fn new(now: Time) -> ManualClock {
        ManualClock(AtomicI64::new(now.millis()))
    }

    /// Moves the clock `ms` milliseconds on.
    pub fn advance(&self, ms: i64) {
        self.0.fetch_add(ms, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Time {
        Time::from_millis(self.0.load(Ordering::SeqCst))
    }
}

/// The service's settings.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// The token and booking rules.
    pub supervisor: ncs_web_core::Config,
    /// The failed-login limits (per user name and per peer address).
    pub login: LoginLimits,
    /// Mark the cookie `Secure` (set when the service is behind TLS).
    pub secure_cookie: bool,
    /// The plant's name, shown in the status.
    pub plant: String,
    /// Origins besides the service's own that may open `/ws` (e.g. `http://lab.example:8080`).
    pub allowed_origins: Vec<String>,
    /// The plant is a virtual-time run (`ncs sim --serve`): commands are refused
    /// ([`crate::virtual_time`]).
    pub virtual_time: bool,
}

impl Default for ServiceConfig {
    fn default() -> ServiceConfig {
        ServiceConfig {
            supervisor: ncs_web_core::Config::default(),
            login: LoginLimits::default(),
            secure_cookie: false,
            plant: "plant".into(),
            allowed_origins: Vec::new(),
            virtual_time: false,
        }
    }
}

/// What the service knows of the plant and how it reaches it.
#[derive(Debug, Default)]
pub struct PlantAccess {
    /// The controller's law, when an experiment file was given.
    pub law: Option<LawInfo>,
    /// The run-control link, when node addresses were given.
    pub link: Option<CommandLink>,
    /// The supervisory-command link to the controller, when its address was given.
    pub commands: Option<CommandClient>,
}

#[derive(Debug, Clone)]
struct Session {
    client: ClientId,
    user: String,
    level: Level,
}

#[derive(Debug)]
struct Inner {
    supervisor: Supervisor,
    store: Store,
    limiter: LoginLimiter,
    /// By the session id's digest.
    sessions: HashMap<String, Session>,
    digests: HashMap<ClientId, String>,
    /// Warnings and token changes each client has not seen yet.
    notices: HashMap<ClientId, Vec<Value>>,
}

/// The service: shared by every request.
#[derive(Debug)]
pub struct App {
    inner: Mutex<Inner>,
    clock: Arc<dyn Clock>,
    config: ServiceConfig,
    plant: PlantAccess,
    hub: Arc<Hub>,
    started: Time,
    /// State-changing requests refused for their `Origin` ([`crate::origin`]).
    refused_origin: AtomicU64,
}

/// A failed service start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// A setting out of range.
    #[error(transparent)]
    Config(#[from] ncs_web_core::ConfigError),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// An error response: a status and `{"message": ...}` plus optional fields.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
    extra: Option<Value>,
}

impl ApiError {
    pub(crate) fn new(status: StatusCode, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            message: message.into(),
            extra: None,
        }
    }

    fn with(mut self, extra: Value) -> ApiError {
        self.extra = Some(extra);
        self
    }

    fn internal(what: impl std::fmt::Display) -> ApiError {
        tracing::error!(%what, "Request failed");
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("internal error: {what}"),
        )
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> ApiError {
        ApiError::internal(e)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut body = json!({ "message": self.message });
        if let (Some(Value::Object(extra)), Value::Object(map)) = (self.extra, &mut body) {
            map.extend(extra);
        }
        (self.status, Json(body)).into_response()
    }
}

/// The status a refusal of the core is given.
fn refusal_status(refusal: &Refusal) -> StatusCode {
    match refusal {
        Refusal::UnknownClient => StatusCode::UNAUTHORIZED,
        Refusal::QuotaFull { .. } => StatusCode::SERVICE_UNAVAILABLE,
        Refusal::Level { .. } | Refusal::NoToken => StatusCode::FORBIDDEN,
        Refusal::NotHoldingOrQueued
        | Refusal::SomeoneWaits
        | Refusal::NothingToExtend
        | Refusal::Overlap { .. } => StatusCode::CONFLICT,
        Refusal::NoSuchBooking { .. } => StatusCode::NOT_FOUND,
        Refusal::NotYourBooking { .. } => StatusCode::FORBIDDEN,
        Refusal::SlotOver { .. } => StatusCode::CONFLICT,
        Refusal::EmptySlot | Refusal::InPast | Refusal::TooLong { .. } => {
            StatusCode::UNPROCESSABLE_ENTITY
        }
    }
}

impl From<Refusal> for ApiError {
    fn from(refusal: Refusal) -> ApiError {
        ApiError::new(refusal_status(&refusal), refusal.to_string())
    }
}

type ApiResult = Result<Response, ApiError>;

impl App {
    /// The service over `store`: sessions a previous run left open are closed, bookings are
    /// read back.
    pub fn new(
        store: Store,
        config: ServiceConfig,
        clock: Arc<dyn Clock>,
        plant: PlantAccess,
    ) -> Result<Arc<App>, StartError> {
        let now = clock.now();
        let mut supervisor = Supervisor::new(config.supervisor.clone(), now)?;
        let closed = store.end_open_sessions(now, "service restart")?;
        if closed > 0 {
            tracing::info!(closed, "Closed the sessions of the previous run");
        }
        for booking in store.bookings()? {
            supervisor.restore_booking(booking);
        }
        Ok(Arc::new(App {
            inner: Mutex::new(Inner {
                supervisor,
                store,
                limiter: LoginLimiter::new(config.login, 10_000),
                sessions: HashMap::new(),
                digests: HashMap::new(),
                notices: HashMap::new(),
            }),
            clock,
            config,
            plant,
            hub: Arc::new(Hub::new()),
            started: now,
            refused_origin: AtomicU64::new(0),
        }))
    }

    /// The live telemetry's hub: the receiver publishes into it, `/ws` clients read it.
    pub fn hub(&self) -> &Arc<Hub> {
        &self.hub
    }

    /// The settings.
    pub fn config(&self) -> &ServiceConfig {
        &self.config
    }

    /// The digest of the live session `headers` carry (401 otherwise).
    pub(crate) fn session_digest(&self, headers: &HeaderMap) -> Result<String, ApiError> {
        let inner = self.lock()?;
        inner.session(headers).map(|(digest, _)| digest)
    }

    /// Whether the session with this digest is still open.
    pub(crate) fn session_alive(&self, digest: &str) -> bool {
        self.inner
            .lock()
            .is_ok_and(|inner| inner.sessions.contains_key(digest))
    }

    /// Audits a request the shell refused before its route ran: `kind` and `detail` under the
    /// user of the session `headers` carry, or `-` without a live one.
    pub(crate) fn audit_refusal(&self, headers: &HeaderMap, kind: &str, detail: &str) {
        let now = self.clock.now();
        let Ok(mut inner) = self.inner.lock() else {
            tracing::error!(
                kind,
                detail,
                "Could not audit a refusal: the state is unusable"
            );
            return;
        };
        let user = inner
            .session(headers)
            .map_or_else(|_| "-".to_string(), |(_, session)| session.user);
        inner.audit(now, &user, kind, detail);
    }

    /// Counts and audits a request refused for its `Origin` ([`crate::origin`]).
    pub(crate) fn refuse_origin(&self, headers: &HeaderMap, detail: &str) {
        self.refused_origin.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(detail, "Refused a request from another origin");
        self.audit_refusal(headers, "request-refused", detail);
    }

    /// State-changing requests refused so far for their `Origin`.
    pub fn refused_origin_count(&self) -> u64 {
        self.refused_origin.load(Ordering::Relaxed)
    }

    /// This run of the service, for the Foxglove `sessionId`: its start, Unix ms.
    pub(crate) fn session_id_of_service(&self) -> String {
        self.started.millis().to_string()
    }

    /// Processes every deadline due now (keep-alive lapses, warnings, hold limits, slot
    /// starts); returns when the next one is due.
    pub fn tick(&self) -> Option<Time> {
        let now = self.clock.now();
        let mut inner = self.inner.lock().ok()?;
        inner.supervisor.handle_timeout(now);
        inner.drain();
        inner.supervisor.poll_timeout()
    }

    fn lock(&self) -> Result<MutexGuard<'_, Inner>, ApiError> {
        self.inner
            .lock()
            .map_err(|_| ApiError::internal("the service state is unusable after a panic"))
    }
}

impl Inner {
    /// Writes the core's events to the audit log and the users' notices; ends the sessions of
    /// clients that timed out.
    fn drain(&mut self) {
        while let Some(event) = self.supervisor.poll_event() {
            self.record(&event);
        }
    }

    fn record(&mut self, event: &Event) {
        let Event {
            at,
            user,
            client,
            kind,
        } = event;
        if let Err(error) = self.store.audit(*at, user, kind.name(), &kind.to_string()) {
            tracing::error!(%error, kind = kind.name(), %user, "Could not write the audit log");
        }
        let Some(client) = *client else { return };
        match kind {
            EventKind::Disconnected { reason } => {
                self.notices.remove(&client);
                if let Some(digest) = self.digests.remove(&client) {
                    self.sessions.remove(&digest);
                    let reason = match reason {
                        DisconnectReason::Logout => "logout",
                        DisconnectReason::TimedOut => "keep-alive lapsed",
                    };
                    if let Err(error) = self.store.session_ended(&digest, *at, reason) {
                        tracing::error!(%error, "Could not record the end of a session");
                    }
                }
            }
            EventKind::Granted { .. }
            | EventKind::Released { .. }
            | EventKind::Warning { .. }
            | EventKind::Extended { .. }
            | EventKind::Curtailed { .. } => {
                let notices = self.notices.entry(client).or_default();
                // Bounded: a client that never reads its status keeps the newest 32.
                if notices.len() >= 32 {
                    notices.remove(0);
                }
                notices.push(json!({
                    "at": at.millis(),
                    "kind": kind.name(),
                    "message": kind.to_string(),
                }));
            }
            _ => {}
        }
    }

    /// Audits something only the shell sees (a failed login, a command's outcome).
    fn audit(&mut self, at: Time, user: &str, kind: &str, detail: &str) {
        if let Err(error) = self.store.audit(at, user, kind, detail) {
            tracing::error!(%error, kind, user, "Could not write the audit log");
        }
    }

    fn session(&self, headers: &HeaderMap) -> Result<(String, Session), ApiError> {
        let digest = session_cookie(headers)
            .map(digest_of)
            .ok_or_else(|| ApiError::new(StatusCode::UNAUTHORIZED, "not logged in"))?;
        let session = self.sessions.get(&digest).cloned().ok_or_else(|| {
            ApiError::new(
                StatusCode::UNAUTHORIZED,
                "no such session (logged out, timed out, or the service restarted)",
            )
        })?;
        Ok((digest, session))
    }

    /// The session of `headers`, counted as a keep-alive.
    fn live_session(&mut self, headers: &HeaderMap, now: Time) -> Result<Session, ApiError> {
        let (_, session) = self.session(headers)?;
        let alive = self.supervisor.handle_keep_alive(now, session.client);
        self.drain();
        alive?;
        Ok(session)
    }
}

/// The session id in the `Cookie` header, if any.
fn session_cookie(headers: &HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(name, _)| *name == SESSION_COOKIE)
        .map(|(_, value)| value)
}

fn digest_of(id: &str) -> String {
    blake3::hash(id.as_bytes()).to_hex().to_string()
}

fn new_session_id() -> Result<String, ApiError> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes).map_err(|e| ApiError::internal(format!("no entropy: {e}")))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

fn parse<T: serde::de::DeserializeOwned>(body: &Bytes) -> Result<T, ApiError> {
    serde_json::from_slice(body).map_err(|e| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("the request body is not the JSON expected: {e}"),
        )
    })
}

fn ok(status: StatusCode, body: Value) -> ApiResult {
    Ok((status, Json(body)).into_response())
}

/// The peer's address, when the server was started with connection info.
#[derive(Debug, Clone, Copy)]
struct Peer(Option<SocketAddr>);

impl<S: Send + Sync> FromRequestParts<S> for Peer {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Peer, Self::Rejection> {
        Ok(Peer(
            parts
                .extensions
                .get::<ConnectInfo<SocketAddr>>()
                .map(|info| info.0),
        ))
    }
}

/// The REST routes, without their state and fallback ([`crate::routes`] adds `/ws`, the
/// fallback and the state).
pub(crate) fn api_routes() -> Router<Arc<App>> {
    Router::new()
        .route("/api/login", post(login))
        .route("/api/logout", post(logout))
        .route("/api/status", get(status))
        .route("/api/token", post(request_token).delete(release_token))
        .route("/api/token/extend", post(extend_token))
        .route("/api/token/preempt", post(preempt_token))
        .route("/api/command", post(command))
        .route("/api/bookings", get(bookings).post(book))
        .route("/api/bookings/{id}", axum::routing::delete(cancel_booking))
        .route("/api/audit", get(audit))
        .route("/api/telemetry", get(telemetry_report))
}

pub(crate) async fn not_found() -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, "no such route")
}

#[derive(Deserialize)]
struct LoginRequest {
    user: String,
    password: String,
}

async fn login(State(app): State<Arc<App>>, peer: Peer, body: Bytes) -> ApiResult {
    let mut request: LoginRequest = parse(&body)?;
    // No stored name is longer (store::check_name); a longer one goes no further than 64
    // characters into the rate limiter's table and the audit log.
    if let Some((cut, _)) = request.user.char_indices().nth(64) {
        request.user.truncate(cut);
        request.user.push('…');
    }
    let now = app.clock.now();
    let keys = [
        Some(format!("user:{}", request.user)),
        peer.0.map(|addr| format!("peer:{}", addr.ip())),
    ];
    let hash = {
        let mut inner = app.lock()?;
        for key in keys.iter().flatten() {
            if let Err(wait_ms) = inner.limiter.check(now, key) {
                let retry = (wait_ms + 999) / 1000;
                inner.audit(
                    now,
                    &request.user,
                    "login-refused",
                    &format!("{key}: too many failures"),
                );
                return Err(ApiError::new(
                    StatusCode::TOO_MANY_REQUESTS,
                    format!("too many failed logins; try again in {retry} s"),
                )
                .with(json!({ "retry_after_s": retry })));
            }
        }
        inner.store.user_hash(&request.user)?
    };
    // The hash check takes tens of milliseconds: off the runtime and outside the lock.
    let password = request.password;
    let (found, matched) = tokio::task::spawn_blocking(move || {
        let phc = hash
            .as_ref()
            .map_or(crate::store::DUMMY_HASH, |(_, h)| h.as_str());
        let matched = crate::store::verify_password(&password, phc);
        (hash, matched)
    })
    .await
    .map_err(ApiError::internal)?;
    let mut inner = app.lock()?;
    let now = app.clock.now();
    let Some(user) = found.filter(|_| matched).map(|(user, _)| user) else {
        for key in keys.iter().flatten() {
            inner.limiter.record_failure(now, key);
        }
        inner.audit(
            now,
            &request.user,
            "login-failed",
            "wrong user name or password",
        );
        return Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "wrong user name or password",
        ));
    };
    for key in keys.iter().flatten() {
        inner.limiter.record_success(key);
    }
    let connected = inner.supervisor.handle_connect(now, &user.name, user.level);
    inner.drain();
    let client = connected?;
    let id = new_session_id()?;
    let digest = digest_of(&id);
    inner.store.session_started(&digest, &user.name, now)?;
    inner.sessions.insert(
        digest.clone(),
        Session {
            client,
            user: user.name.clone(),
            level: user.level,
        },
    );
    inner.digests.insert(client, digest);
    drop(inner);
    let secure = if app.config.secure_cookie {
        "; Secure"
    } else {
        ""
    };
    let cookie = format!("{SESSION_COOKIE}={id}; HttpOnly; SameSite=Strict; Path=/{secure}");
    let mut response = (
        StatusCode::OK,
        Json(json!({ "user": user.name, "level": user.level.number() })),
    )
        .into_response();
    let value = HeaderValue::from_str(&cookie).map_err(ApiError::internal)?;
    response.headers_mut().insert(header::SET_COOKIE, value);
    Ok(response)
}

async fn logout(State(app): State<Arc<App>>, headers: HeaderMap) -> ApiResult {
    let now = app.clock.now();
    let mut inner = app.lock()?;
    let (_, session) = inner.session(&headers)?;
    let result = inner.supervisor.handle_disconnect(now, session.client);
    inner.drain();
    result?;
    drop(inner);
    let mut response = (StatusCode::OK, Json(json!({ "message": "logged out" }))).into_response();
    let clear = format!("{SESSION_COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0");
    let value = HeaderValue::from_str(&clear).map_err(ApiError::internal)?;
    response.headers_mut().insert(header::SET_COOKIE, value);
    Ok(response)
}

async fn status(State(app): State<Arc<App>>, headers: HeaderMap) -> ApiResult {
    let now = app.clock.now();
    let mut inner = app.lock()?;
    let session = inner.live_session(&headers, now)?;
    let sup = &inner.supervisor;
    let holder = sup.holder().map(|h| {
        json!({
            "user": h.user,
            "since": h.since.millis(),
            "deadline": h.deadline.millis(),
            "then": format!("{:?}", h.then),
        })
    });
    let queue: Vec<Value> = sup
        .queue()
        .iter()
        .enumerate()
        .map(|(i, q)| {
            json!({
                "user": q.user,
                "level": q.level.number(),
                "since": q.since.millis(),
                "position": i + 1,
            })
        })
        .collect();
    let you = json!({
        "user": session.user,
        "level": session.level.number(),
        "holds_token": sup.holds(session.client),
        "queue_position": sup.position(session.client),
    });
    let notices = inner.notices.remove(&session.client).unwrap_or_default();
    let law = app.plant.law.as_ref().map(|law| {
        let laws: serde_json::Map<String, Value> = law
            .laws
            .iter()
            .map(|(name, parameters)| ((*name).to_string(), json!(parameters)))
            .collect();
        json!({
            "name": law.name,
            "parameters": law.parameters,
            "strategies": law.strategies,
            "outputs": law.outputs,
            "laws": laws,
        })
    });
    let targets: Vec<String> = app
        .plant
        .link
        .iter()
        .flat_map(|l| l.targets())
        .map(|t| t.address.to_string())
        .collect();
    ok(
        StatusCode::OK,
        json!({
            "now": now.millis(),
            "holder": holder,
            "queue": queue,
            "plant": {
                "name": app.config.plant,
                "commands": if app.plant.link.is_some() { "run-control" } else { "none" },
                "nodes": targets,
                "virtual_time": app.config.virtual_time,
            },
            "law": law,
            "you": you,
            "notices": notices,
            "refused": { "origin": app.refused_origin_count() },
        }),
    )
}

async fn request_token(State(app): State<Arc<App>>, headers: HeaderMap) -> ApiResult {
    token_action(&app, &headers, |sup, now, client| {
        sup.handle_request(now, client)
    })
}

async fn preempt_token(State(app): State<Arc<App>>, headers: HeaderMap) -> ApiResult {
    token_action(&app, &headers, |sup, now, client| {
        sup.handle_preempt(now, client)
    })
}

fn token_action(
    app: &App,
    headers: &HeaderMap,
    act: impl FnOnce(&mut Supervisor, Time, ClientId) -> Result<Grant, Refusal>,
) -> ApiResult {
    let now = app.clock.now();
    let mut inner = app.lock()?;
    let (_, session) = inner.session(headers)?;
    let result = act(&mut inner.supervisor, now, session.client);
    inner.drain();
    match result? {
        Grant::Granted | Grant::Held => {
            let deadline = inner.supervisor.holder().map(|h| h.deadline.millis());
            ok(
                StatusCode::OK,
                json!({ "holds_token": true, "deadline": deadline }),
            )
        }
        Grant::Queued { position } => ok(
            StatusCode::ACCEPTED,
            json!({ "holds_token": false, "queue_position": position }),
        ),
    }
}

async fn release_token(State(app): State<Arc<App>>, headers: HeaderMap) -> ApiResult {
    let now = app.clock.now();
    let mut inner = app.lock()?;
    let (_, session) = inner.session(&headers)?;
    let result = inner.supervisor.handle_release(now, session.client);
    inner.drain();
    result?;
    ok(
        StatusCode::OK,
        json!({ "holds_token": false, "queue_position": null }),
    )
}

async fn extend_token(State(app): State<Arc<App>>, headers: HeaderMap) -> ApiResult {
    let now = app.clock.now();
    let mut inner = app.lock()?;
    let (_, session) = inner.session(&headers)?;
    let result = inner.supervisor.handle_extend(now, session.client);
    inner.drain();
    let deadline = result?;
    ok(
        StatusCode::OK,
        json!({ "holds_token": true, "deadline": deadline.millis() }),
    )
}

/// The commands `/api/command` knows.
const COMMANDS: &str = "start, stop, hold, resume, emergency-stop, set-parameter, set-control-mode, set-law, \
     set-reference, rearm";

async fn command(State(app): State<Arc<App>>, headers: HeaderMap, body: Bytes) -> ApiResult {
    let now = app.clock.now();
    let (session, request) = {
        let mut inner = app.lock()?;
        let session = inner.live_session(&headers, now)?;
        let request: Value = parse(&body)?;
        (session, request)
    };
    let name = request
        .get("command")
        .and_then(Value::as_str)
        .unwrap_or_default()
        .to_string();
    let class = match name.as_str() {
        "emergency-stop" => Some(CommandClass::EmergencyStop),
        "start" | "stop" | "hold" | "resume" | "set-parameter" | "set-control-mode" | "set-law"
        | "set-reference" | "rearm" => Some(CommandClass::Control),
        _ => None,
    };
    let Some(class) = class else {
        let message = format!("command {name:?}: expected one of {COMMANDS}");
        app.lock()?
            .audit(now, &session.user, "command-invalid", &message);
        return Err(ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, message));
    };
    {
        let mut inner = app.lock()?;
        let authorized = inner
            .supervisor
            .handle_command(now, session.client, &name, class);
        inner.drain();
        authorized?;
    }
    let outcome = execute(&app, &name, &request).await;
    let acknowledged = |extra: Option<&Value>| {
        extra.is_some_and(|body| body.get("acknowledged") == Some(&Value::Bool(true)))
    };
    let (kind, detail) = match &outcome {
        Ok((_, body)) if acknowledged(Some(body)) => ("command-applied", format!("{name}: {body}")),
        Ok((_, body)) => ("command-sent", format!("{name}: {body}")),
        Err(e) if acknowledged(e.extra.as_ref()) => (
            "command-refused-by-controller",
            format!("{name}: {}", e.extra.as_ref().unwrap_or(&Value::Null)),
        ),
        Err(e) if e.status == StatusCode::UNPROCESSABLE_ENTITY => {
            ("command-invalid", format!("{name}: {}", e.message))
        }
        Err(e) if e.status == StatusCode::GATEWAY_TIMEOUT => {
            ("command-unacknowledged", format!("{name}: {}", e.message))
        }
        Err(e) => ("command-not-sent", format!("{name}: {}", e.message)),
    };
    app.lock()?
        .audit(app.clock.now(), &session.user, kind, &detail);
    let (status, body) = outcome?;
    ok(status, body)
}

/// Validates and carries out an authorized command.
async fn execute(
    app: &Arc<App>,
    name: &str,
    request: &Value,
) -> Result<(StatusCode, Value), ApiError> {
    if let Some(state) = MainState::parse(name) {
        if app.plant.link.is_none() {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "no nodes attached: start the service with --experiment and --to ROLE=ADDR",
            ));
        }
        let sender = Arc::clone(app);
        let delivery = tokio::task::spawn_blocking(move || {
            sender.plant.link.as_ref().map(|link| link.send(state))
        })
        .await
        .map_err(ApiError::internal)?
        .ok_or_else(|| ApiError::internal("the link vanished"))?
        .map_err(|e| ApiError::new(StatusCode::BAD_GATEWAY, e));
        let delivery = delivery?;
        return run_control_answer(app, name, delivery);
    }
    let action = supervisory_action(name, request)?;
    let Some(client) = &app.plant.commands else {
        // No controller to ask: a parameter is still checked against the configured law.
        if let (CommandAction::SetParameter { name, value }, Some(law)) = (&action, &app.plant.law)
        {
            law.check(name, *value)
                .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))?;
        }
        return Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "no controller attached: start the service with --experiment and \
             --to controller=ADDR",
        ));
    };
    let controller = client.controller();
    let app = Arc::clone(app);
    let reply = tokio::task::spawn_blocking(move || {
        app.plant
            .commands
            .as_ref()
            .map(|client| client.send(action))
    })
    .await
    .map_err(ApiError::internal)?
    .ok_or_else(|| ApiError::internal("the command link vanished"))?
    .map_err(|e| ApiError::new(StatusCode::BAD_GATEWAY, e))?;
    let Some(ack) = reply.ack else {
        return Err(ApiError::new(
            StatusCode::GATEWAY_TIMEOUT,
            format!(
                "the controller at {controller} did not acknowledge command {} ({} copies sent)",
                reply.id, reply.copies
            ),
        )
        .with(json!({ "command": name, "id": reply.id, "copies": reply.copies, "acknowledged": false })));
    };
    let (outcome, reason) = match &ack.outcome {
        CommandOutcome::Applied => ("applied", None),
        CommandOutcome::Refused { reason } => ("refused", Some(reason.clone())),
    };
    let body = json!({
        "command": name,
        "id": ack.id,
        "copies": reply.copies,
        "acknowledged": true,
        "outcome": outcome,
        "effective_tick": ack.effective_tick,
        "reason": reason,
    });
    match reason {
        None => Ok((StatusCode::OK, body)),
        Some(reason) => Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("{name} refused by the controller: {reason}"),
        )
        .with(body)),
    }
}

/// The answer to main-state command `name`: 200 with every node's acknowledgement (its state
/// after the command), 409 when a node refused it (with its reason), 504 naming the nodes
/// that did not answer, 502 when nothing could be sent.
fn run_control_answer(
    app: &App,
    name: &str,
    delivery: AcknowledgedDelivery,
) -> Result<(StatusCode, Value), ApiError> {
    if delivery.delivery.sent == 0 {
        return Err(ApiError::new(
            StatusCode::BAD_GATEWAY,
            format!(
                "nothing could be sent: {}",
                delivery.delivery.failed.join("; ")
            ),
        ));
    }
    let link = app.plant.link.as_ref();
    let Answers {
        nodes,
        silent,
        refused: refusals,
    } = delivery.answers(|i| link.map_or("?", |l| l.name(i)).to_string());
    let AcknowledgedDelivery { delivery, .. } = delivery;
    let body = json!({
        "command": name,
        "sent": delivery.sent,
        "failed": delivery.failed,
        "acknowledged": silent.is_empty(),
        "nodes": nodes,
    });
    if !silent.is_empty() {
        return Err(ApiError::new(
            StatusCode::GATEWAY_TIMEOUT,
            format!(
                "{name}: no acknowledgement from {} ({} datagrams sent)",
                silent.join(", "),
                delivery.sent
            ),
        )
        .with(body));
    }
    if !refusals.is_empty() {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            format!("{name} refused by {}", refusals.join("; ")),
        )
        .with(body));
    }
    Ok((StatusCode::OK, body))
}

/// The supervisory command `name` of `request`, its fields checked (422 with what is
/// expected otherwise).
fn supervisory_action(name: &str, request: &Value) -> Result<CommandAction, ApiError> {
    let invalid = |message: String| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, message);
    let text = |field: &str, max: usize| -> Result<String, ApiError> {
        match request.get(field).and_then(Value::as_str) {
            Some(text) if !text.is_empty() && text.len() <= max => Ok(text.to_string()),
            _ => Err(invalid(format!(
                "{name} needs \"{field}\": a string of 1 to {max} bytes"
            ))),
        }
    };
    Ok(match name {
        "set-parameter" => {
            let parameter = text("name", MAX_PARAMETER_NAME_LEN);
            let value = request.get("value").and_then(Value::as_f64);
            let (Ok(parameter), Some(value)) = (parameter, value) else {
                return Err(invalid(format!(
                    "set-parameter needs \"name\" (a string of 1 to {MAX_PARAMETER_NAME_LEN} \
                     bytes) and \"value\" (a number)"
                )));
            };
            CommandAction::SetParameter {
                name: parameter,
                value,
            }
        }
        "set-control-mode" => {
            let mode = request.get("mode").and_then(Value::as_u64);
            match mode.and_then(|m| u8::try_from(m).ok()) {
                Some(mode) if mode <= MAX_CONTROL_MODE => CommandAction::SetControlMode { mode },
                _ => {
                    return Err(invalid(format!(
                        "set-control-mode needs \"mode\": 0 to {MAX_CONTROL_MODE} (0 PID servo, \
                         1 MRFC, 2 MRAFC, 3 automatic switching, 4 GPC), got {}",
                        request.get("mode").unwrap_or(&Value::Null)
                    )));
                }
            }
        }
        "set-law" => {
            let strategy = text("strategy", MAX_STRATEGY_LEN)?;
            controller_node::command::strategy_named(&strategy)
                .map_err(|e| invalid(format!("set-law: {e}")))?;
            CommandAction::SetLaw { strategy }
        }
        "set-reference" => {
            let expected = || {
                invalid(format!(
                    "set-reference needs \"values\": 1 to {MAX_OUTPUTS} numbers, one per output"
                ))
            };
            let values: Vec<f64> = request
                .get("values")
                .and_then(Value::as_array)
                .ok_or_else(expected)?
                .iter()
                .map(Value::as_f64)
                .collect::<Option<_>>()
                .ok_or_else(expected)?;
            if values.is_empty() || values.len() > MAX_OUTPUTS {
                return Err(expected());
            }
            CommandAction::SetReference { values }
        }
        "rearm" => CommandAction::Rearm,
        _ => {
            return Err(ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("command {name:?}: expected one of {COMMANDS}"),
            ));
        }
    })
}

async fn bookings(State(app): State<Arc<App>>, headers: HeaderMap) -> ApiResult {
    let now = app.clock.now();
    let mut inner = app.lock()?;
    inner.live_session(&headers, now)?;
    let list: Vec<Value> = inner
        .supervisor
        .bookings()
        .iter()
        .filter(|b| b.end > now)
        .map(|b| json!({ "id": b.id.0, "user": b.user, "start": b.start.millis(), "end": b.end.millis() }))
        .collect();
    ok(StatusCode::OK, json!({ "bookings": list }))
}

async fn book(State(app): State<Arc<App>>, headers: HeaderMap, body: Bytes) -> ApiResult {
    let now = app.clock.now();
    let mut inner = app.lock()?;
    let session = inner.live_session(&headers, now)?;
    let request: Value = parse(&body)?;
    let instant = |field: &str| {
        crate::instant::parse_instant(field, request.get(field).unwrap_or(&Value::Null))
            .map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, e))
    };
    let (start, end) = (instant("start")?, instant("end")?);
    let result = inner
        .supervisor
        .handle_book(now, &session.user, session.level, start, end);
    let booking = match result {
        Ok(id) => inner.supervisor.booking(id).cloned(),
        Err(refusal) => {
            inner.drain();
            return Err(refusal.into());
        }
    };
    let booking = booking.ok_or_else(|| ApiError::internal("an accepted booking vanished"))?;
    // Stored before its events are audited, so a crash in between loses no booking.
    inner.store.add_booking(&booking, now)?;
    inner.drain();
    ok(
        StatusCode::CREATED,
        json!({
            "id": booking.id.0,
            "user": booking.user,
            "start": booking.start.millis(),
            "end": booking.end.millis(),
        }),
    )
}

async fn cancel_booking(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> ApiResult {
    let now = app.clock.now();
    let mut inner = app.lock()?;
    let session = inner.live_session(&headers, now)?;
    let id = id.parse().map(ncs_web_core::BookingId).map_err(|_| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("booking {id:?}: expected a booking number"),
        )
    })?;
    let result = inner
        .supervisor
        .handle_cancel_booking(now, &session.user, session.level, id);
    if result.is_ok() {
        inner.store.remove_booking(id)?;
    }
    inner.drain();
    result?;
    ok(
        StatusCode::OK,
        json!({ "message": format!("booking {} cancelled", id.0) }),
    )
}

async fn telemetry_report(State(app): State<Arc<App>>, headers: HeaderMap) -> ApiResult {
    let now = app.clock.now();
    app.lock()?.live_session(&headers, now)?;
    ok(StatusCode::OK, app.hub.report())
}

#[derive(Deserialize)]
struct AuditQuery {
    after: Option<i64>,
    limit: Option<u32>,
}

async fn audit(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    Query(query): Query<AuditQuery>,
) -> ApiResult {
    let now = app.clock.now();
    let mut inner = app.lock()?;
    let session = inner.live_session(&headers, now)?;
    if session.level < Level::Admin {
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "the audit log is for administrators (level 2)",
        ));
    }
    let rows = inner.store.audit_rows(
        query.after.unwrap_or(0),
        query.limit.unwrap_or(200).min(10_000),
    )?;
    ok(StatusCode::OK, json!({ "entries": rows }))
}

/// Serves `app` on `listener` (a `tokio::net::TcpListener`, or [`crate::tls::TlsListener`]
/// for HTTPS) until `shutdown` resolves, with a timer task that processes the core's deadlines.
pub async fn serve<L>(
    listener: L,
    app: Arc<App>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()>
where
    L: axum::serve::Listener<Addr = SocketAddr>,
{
    use axum::serve::ListenerExt as _;
    let timer_app = Arc::clone(&app);
    let timer = tokio::spawn(async move {
        loop {
            let next = timer_app.tick();
            let now = timer_app.clock.now();
            // At least every second: the clock is the wall clock and may step.
            let wait = next.map_or(1000, |at| at.since(now).clamp(1, 1000));
            tokio::time::sleep(std::time::Duration::from_millis(wait as u64)).await;
        }
    });
    let router = app.router();
    let result = axum::serve(
        // Tapped, so that the peer's address reaches the routes whatever the listener.
        listener.tap_io(|_| ()),
        router.into_make_service_with_connect_info::<SocketAddr>(),
    )
    .with_graceful_shutdown(shutdown)
    .await;
    timer.abort();
    result
}
