//! The page's files as the service serves them, and the page's script against the routes:
//! every REST path the script calls exists. `tests/browser.rs` runs the page in Chromium.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use axum::body::Body;
use axum::http::{Method, Request, StatusCode, header};
use ncs_web::page::{APP_CSS, APP_JS, CONTENT_SECURITY_POLICY, INDEX_HTML};
use support::Harness;
use tower::ServiceExt as _;

async fn fetch(
    h: &Harness,
    method: Method,
    path: &str,
    cookie: Option<&str>,
) -> (StatusCode, axum::http::HeaderMap, String) {
    let mut request = Request::builder().method(method).uri(path);
    if let Some(cookie) = cookie {
        request = request.header(header::COOKIE, cookie);
    }
    let response = h
        .router
        .clone()
        .oneshot(request.body(Body::empty()).unwrap())
        .await
        .unwrap();
    let status = response.status();
    let headers = response.headers().clone();
    let bytes = axum::body::to_bytes(response.into_body(), 1 << 22)
        .await
        .unwrap();
    (status, headers, String::from_utf8(bytes.to_vec()).unwrap())
}

#[tokio::test]
async fn the_page_its_script_and_its_style_are_served_without_a_session() {
    let h = Harness::plain();
    for (path, content_type, body) in [
        ("/", "text/html; charset=utf-8", INDEX_HTML),
        ("/app.js", "text/javascript; charset=utf-8", APP_JS),
        ("/app.css", "text/css; charset=utf-8", APP_CSS),
    ] {
        let (status, headers, text) = fetch(&h, Method::GET, path, None).await;
        assert_eq!(status, StatusCode::OK, "{path}");
        assert_eq!(headers[header::CONTENT_TYPE], content_type, "{path}");
        assert_eq!(headers[header::CACHE_CONTROL], "no-cache", "{path}");
        assert_eq!(headers[header::X_CONTENT_TYPE_OPTIONS], "nosniff", "{path}");
        assert_eq!(text, body, "{path}");
    }
    let (_, headers, _) = fetch(&h, Method::GET, "/", None).await;
    assert_eq!(
        headers[header::CONTENT_SECURITY_POLICY],
        CONTENT_SECURITY_POLICY
    );
    // Nothing from elsewhere: the page names only its own two files.
    assert!(INDEX_HTML.contains("src=\"/app.js\""));
    assert!(INDEX_HTML.contains("href=\"/app.css\""));
    for text in [INDEX_HTML, APP_JS, APP_CSS] {
        assert!(!text.contains("http://") && !text.contains("https://"));
    }
    // A POST to the page is no page.
    let (status, _, _) = fetch(&h, Method::POST, "/", None).await;
    assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED);
}

/// The string literals of `APP_JS` that start with `prefix`.
fn literals(prefix: &str) -> Vec<String> {
    let mut found = Vec::new();
    for quote in ['\'', '"'] {
        let start = format!("{quote}{prefix}");
        let mut rest = APP_JS;
        while let Some(at) = rest.find(&start) {
            let tail = &rest[at + 1..];
            let end = tail.find(quote).unwrap();
            found.push(tail[..end].to_string());
            rest = &tail[end..];
        }
    }
    found.sort();
    found.dedup();
    found
}

#[tokio::test]
async fn every_route_the_script_calls_exists() {
    let h = Harness::plain();
    let root = h.login("root").await;
    let paths = literals("/api/");
    for expected in [
        "/api/login",
        "/api/logout",
        "/api/status",
        "/api/token",
        "/api/token/extend",
        "/api/token/preempt",
        "/api/command",
        "/api/bookings",
        "/api/bookings/",
        "/api/audit?limit=200&after=",
    ] {
        assert!(
            paths.iter().any(|p| p == expected),
            "{expected} in {paths:?}"
        );
    }
    for path in &paths {
        let path = match path.as_str() {
            "/api/bookings/" => "/api/bookings/1".to_string(),
            p if p.ends_with('=') => format!("{p}0"),
            p => p.to_string(),
        };
        for method in [Method::GET, Method::POST, Method::DELETE] {
            let (status, _, body) = fetch(&h, method.clone(), &path, Some(&root)).await;
            assert!(
                !(status == StatusCode::NOT_FOUND && body.contains("no such route")),
                "{method} {path}: {status} {body}"
            );
        }
    }
    // The Foxglove topics and subprotocol the charts ask for.
    for name in [
        "/loop/tracking",
        "/loop/input",
        "foxglove.websocket.v1",
        "/ws",
    ] {
        assert!(APP_JS.contains(&format!("'{name}'")), "{name}");
    }
}
