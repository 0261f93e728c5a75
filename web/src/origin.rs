//! The `Origin` check of the state-changing JSON routes: a `POST` or `DELETE` under `/api/`
//! whose `Origin` header is present and neither the service's own (`http://` or `https://`
//! and the request's `Host`) nor one of `--allow-origin` is answered `403 Forbidden`, counted
//! (`refused.origin` in `GET /api/status`) and audited as `request-refused`.
//!
//! Why, with a SameSite=Strict cookie already: the cookie keeps another site's page from
//! riding a session, but not a page of a sibling host of the same site, nor a browser that
//! ignores SameSite; the browser's `Origin` on every cross-origin `POST` names the page that
//! sent it. A request without `Origin` (curl, scripts, the tests) is let through: what a
//! non-browser client may do is settled by its login, not by this check. `/ws` checks the same
//! rule itself ([`crate::foxglove`]).

use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::service::{ApiError, App};

/// The route layer of the JSON routes.
pub(crate) async fn check_origin(
    State(app): State<Arc<App>>,
    request: Request,
    next: Next,
) -> Response {
    let changes_state = matches!(
        *request.method(),
        Method::POST | Method::DELETE | Method::PUT | Method::PATCH
    );
    let headers = request.headers();
    if changes_state && let Some(origin) = headers.get(header::ORIGIN) {
        let origin = String::from_utf8_lossy(origin.as_bytes()).into_owned();
        let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
        if !crate::foxglove::origin_allowed(&origin, host, &app.config().allowed_origins) {
            let message = format!("origin {origin:?} is neither this service's nor an allowed one");
            let detail = format!("{} {}: {message}", request.method(), request.uri().path());
            app.refuse_origin(headers, &detail);
            return ApiError::new(StatusCode::FORBIDDEN, message).into_response();
        }
    }
    next.run(request).await
}
