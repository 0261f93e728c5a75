//! The service over a virtual-time run (`ncs sim --serve`, `ncs-web serve --virtual-time`).
//!
//! The testbed's run follows its experiment file from its first tick to its last and nothing
//! from outside reaches it, so `POST /api/command` is answered `409 Conflict` with why, for
//! every command, before the token or the command is looked at. A session is still needed:
//! without one the route's own `401` answers. Each refusal is audited like the token's
//! (`command-refused`, the session's user, `COMMAND: why`). The page learns the mode from the status
//! (`plant.virtual_time`) and says it next to the buttons.

use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::service::{ApiError, App};

/// The answer to every command in a virtual-time run.
pub const COMMAND_REFUSAL: &str = "this is a virtual-time run (ncs sim --serve): it follows \
     its experiment file, so main-state commands and parameter changes cannot reach it";

/// The most of a refused command's body read for its name in the audit log.
const MAX_BODY: usize = 64 * 1024;

/// The route layer of a virtual-time service: refuses `POST /api/command` of a live session.
pub(crate) async fn refuse_commands(
    State(app): State<Arc<App>>,
    request: Request,
    next: Next,
) -> Response {
    let is_command = request.method() == Method::POST && request.uri().path() == "/api/command";
    if is_command && app.session_digest(request.headers()).is_ok() {
        let (parts, body) = request.into_parts();
        let command = axum::body::to_bytes(body, MAX_BODY)
            .await
            .ok()
            .and_then(|body| serde_json::from_slice::<serde_json::Value>(&body).ok())
            .and_then(|request| Some(request.get("command")?.as_str()?.to_string()))
            .unwrap_or_else(|| "(no command)".to_string());
        let detail = format!("{command}: {COMMAND_REFUSAL}");
        app.audit_refusal(&parts.headers, "command-refused", &detail);
        return ApiError::new(StatusCode::CONFLICT, COMMAND_REFUSAL).into_response();
    }
    next.run(request).await
}
