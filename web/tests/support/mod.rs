//! An in-process harness: the router driven through `tower::ServiceExt::oneshot`, with a
//! manual clock.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

pub mod daemon;

use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::http::{Method, Request, StatusCode, header};
use ncs_web::service::{App, ManualClock, PlantAccess, ServiceConfig};
use ncs_web::store::Store;
use ncs_web_core::{Level, Time};
use serde_json::Value;
use tower::ServiceExt as _;

// The `ncs` binary's path is known to the test targets only (the latency examples share this
// module).
#[cfg(test)]
pub mod sim;

pub const PASSWORD: &str = "long enough password";
pub const START: i64 = 1_800_000_000_000;

pub struct Harness {
    pub app: Arc<App>,
    pub router: Router,
    pub clock: Arc<ManualClock>,
}

pub struct Reply {
    pub status: StatusCode,
    pub body: Value,
    pub set_cookie: Option<String>,
}

impl Harness {
    /// Users `gus` (L0), `ann` and `bob` (L1), `root` (L2).
    pub fn new(config: ServiceConfig, plant: PlantAccess) -> Harness {
        let store = Store::open_in_memory().unwrap();
        let t0 = Time::from_millis(START);
        for (name, level) in [
            ("gus", Level::Guest),
            ("ann", Level::Operator),
            ("bob", Level::Operator),
            ("root", Level::Admin),
        ] {
            store.add_user(name, level, PASSWORD, t0).unwrap();
        }
        let clock = Arc::new(ManualClock::new(t0));
        let app = App::new(store, config, clock.clone(), plant).unwrap();
        let router = app.router();
        Harness { app, router, clock }
    }

    pub fn plain() -> Harness {
        Harness::new(ServiceConfig::default(), PlantAccess::default())
    }

    pub async fn call(
        &self,
        method: Method,
        path: &str,
        cookie: Option<&str>,
        body: Option<Value>,
    ) -> Reply {
        self.call_with(method, path, cookie, body, &[]).await
    }

    /// As [`Harness::call`], with more headers (`Origin`, `Host`).
    pub async fn call_with(
        &self,
        method: Method,
        path: &str,
        cookie: Option<&str>,
        body: Option<Value>,
        headers: &[(header::HeaderName, &str)],
    ) -> Reply {
        let mut request = Request::builder().method(method).uri(path);
        for (name, value) in headers {
            request = request.header(name, *value);
        }
        if let Some(cookie) = cookie {
            request = request.header(header::COOKIE, cookie);
        }
        let body = match body {
            Some(value) => {
                request = request.header(header::CONTENT_TYPE, "application/json");
                Body::from(serde_json::to_vec(&value).unwrap())
            }
            None => Body::empty(),
        };
        let response = self
            .router
            .clone()
            .oneshot(request.body(body).unwrap())
            .await
            .unwrap();
        let status = response.status();
        let set_cookie = response
            .headers()
            .get(header::SET_COOKIE)
            .map(|v| v.to_str().unwrap().to_string());
        let bytes = axum::body::to_bytes(response.into_body(), 1 << 20)
            .await
            .unwrap();
        let body = if bytes.is_empty() {
            Value::Null
        } else {
            serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("not JSON ({e}): {bytes:?}"))
        };
        Reply {
            status,
            body,
            set_cookie,
        }
    }

    pub async fn post(&self, path: &str, cookie: &str, body: Value) -> Reply {
        self.call(Method::POST, path, Some(cookie), Some(body))
            .await
    }

    pub async fn get(&self, path: &str, cookie: &str) -> Reply {
        self.call(Method::GET, path, Some(cookie), None).await
    }

    pub async fn try_login(&self, user: &str, password: &str) -> Reply {
        let body = serde_json::json!({ "user": user, "password": password });
        self.call(Method::POST, "/api/login", None, Some(body))
            .await
    }

    /// Logs `user` in; returns the `Cookie` header value.
    pub async fn login(&self, user: &str) -> String {
        let reply = self.try_login(user, PASSWORD).await;
        assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.body);
        let set = reply.set_cookie.expect("a session cookie");
        set.split(';').next().unwrap().to_string()
    }

    pub async fn status(&self, cookie: &str) -> Value {
        let reply = self.get("/api/status", cookie).await;
        assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.body);
        reply.body
    }

    /// The audit log's entries as `(user, kind, detail)`.
    pub async fn audit_entries(&self, admin: &str) -> Vec<(String, String, String)> {
        let reply = self.get("/api/audit?limit=10000", admin).await;
        assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.body);
        reply.body["entries"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                let text = |field: &str| e[field].as_str().unwrap_or_default().to_string();
                (text("user"), text("kind"), text("detail"))
            })
            .collect()
    }

    pub async fn audit_kinds(&self, admin: &str) -> Vec<(String, String)> {
        let reply = self.get("/api/audit?limit=10000", admin).await;
        assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.body);
        reply.body["entries"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                (
                    e["user"].as_str().unwrap().to_string(),
                    e["kind"].as_str().unwrap().to_string(),
                )
            })
            .collect()
    }
}
