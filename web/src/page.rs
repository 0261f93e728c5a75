//! The browser page: one HTML file, its script and its style sheet, embedded in the binary
//! (`web/static/`; hand-written, no build step, nothing fetched from elsewhere).
//!
//! The page talks to the service only through the REST routes of [`crate::service`] and the
//! telemetry WebSocket `/ws`. Every answer here carries `Cache-Control: no-cache` (a new
//! binary serves a new page at once) and `X-Content-Type-Options: nosniff`; the HTML carries a
//! content security policy that lets the page load and connect to its own origin only.

use axum::Router;
use axum::http::{HeaderName, HeaderValue, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

/// The page.
pub const INDEX_HTML: &str = include_str!("../static/index.html");
/// Its script.
pub const APP_JS: &str = include_str!("../static/app.js");
/// Its style sheet.
pub const APP_CSS: &str = include_str!("../static/app.css");

/// Scripts, styles, fetches and the WebSocket from this origin only; no frames, no plugins.
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; \
     style-src 'self'; img-src 'self' data:; connect-src 'self'; base-uri 'none'; \
     form-action 'self'; frame-ancestors 'none'";

/// `GET /`, `GET /app.js` and `GET /app.css`, for any router state.
pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new()
        .route(
            "/",
            get(|| async { asset(INDEX_HTML, "text/html; charset=utf-8", true) }),
        )
        .route(
            "/app.js",
            get(|| async { asset(APP_JS, "text/javascript; charset=utf-8", false) }),
        )
        .route(
            "/app.css",
            get(|| async { asset(APP_CSS, "text/css; charset=utf-8", false) }),
        )
}

fn asset(body: &'static str, content_type: &'static str, document: bool) -> Response {
    let mut response = body.into_response();
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    if document {
        headers.insert(
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static(CONTENT_SECURITY_POLICY),
        );
        headers.insert(
            header::REFERRER_POLICY,
            HeaderValue::from_static("no-referrer"),
        );
        headers.insert(
            HeaderName::from_static("x-frame-options"),
            HeaderValue::from_static("DENY"),
        );
    }
    response
}
