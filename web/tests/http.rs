//! The REST routes in process: sessions, the rate limit, the token, commands, bookings, the
//! audit log, and the error bodies.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use axum::http::{Method, StatusCode, header};
use ncs_experiment::Experiment;
use ncs_web::plant::LawInfo;
use ncs_web::service::{PlantAccess, ServiceConfig};
use serde_json::json;
use support::{Harness, PASSWORD};

#[tokio::test]
async fn login_sets_an_http_only_strict_cookie_and_the_status_needs_it() {
    let h = Harness::plain();
    let anonymous = h.call(Method::GET, "/api/status", None, None).await;
    assert_eq!(anonymous.status, StatusCode::UNAUTHORIZED);
    assert!(anonymous.body["message"].is_string());
    let reply = h.try_login("ann", PASSWORD).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.body, json!({ "user": "ann", "level": 1 }));
    let cookie = reply.set_cookie.unwrap();
    let (pair, attributes) = cookie.split_once(';').unwrap();
    let id = pair.strip_prefix("ncs_session=").unwrap();
    assert_eq!(id.len(), 64, "256 random bits in hex");
    assert!(id.chars().all(|c| c.is_ascii_hexdigit()));
    for attribute in ["HttpOnly", "SameSite=Strict", "Path=/"] {
        assert!(attributes.contains(attribute), "{cookie}");
    }
    assert!(!attributes.contains("Secure"), "no TLS here");
    let status = h.status(pair).await;
    assert_eq!(
        status["you"],
        json!({ "user": "ann", "level": 1, "holds_token": false, "queue_position": null })
    );
    assert_eq!(status["holder"], json!(null));
    // Two logins give two different sessions.
    let second = h.login("ann").await;
    assert_ne!(second, pair);
}

#[tokio::test]
async fn a_forged_or_stale_cookie_is_refused() {
    let h = Harness::plain();
    let forged = format!("ncs_session={}", "ab".repeat(32));
    let reply = h.get("/api/status", &forged).await;
    assert_eq!(reply.status, StatusCode::UNAUTHORIZED);
    let reply = h.post("/api/token", &forged, json!({})).await;
    assert_eq!(reply.status, StatusCode::UNAUTHORIZED);
    let reply = h
        .post(
            "/api/command",
            &forged,
            json!({ "command": "emergency-stop" }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::UNAUTHORIZED);
    let cookie = h.login("ann").await;
    let logout = h
        .call(Method::POST, "/api/logout", Some(&cookie), None)
        .await;
    assert_eq!(logout.status, StatusCode::OK);
    assert!(logout.set_cookie.unwrap().contains("Max-Age=0"));
    assert_eq!(
        h.get("/api/status", &cookie).await.status,
        StatusCode::UNAUTHORIZED
    );
    // Another cookie beside ours does not confuse the parser.
    let other = format!("theme=dark; {cookie}");
    assert_eq!(
        h.get("/api/status", &other).await.status,
        StatusCode::UNAUTHORIZED
    );
}

#[tokio::test]
async fn a_wrong_password_is_401_and_five_failures_lock_the_user_with_429() {
    let h = Harness::plain();
    assert_eq!(
        h.try_login("nobody", PASSWORD).await.status,
        StatusCode::UNAUTHORIZED
    );
    for _ in 0..5 {
        let reply = h.try_login("ann", "wrong password").await;
        assert_eq!(reply.status, StatusCode::UNAUTHORIZED);
        assert_eq!(reply.body["message"], "wrong user name or password");
    }
    let locked = h.try_login("ann", PASSWORD).await;
    assert_eq!(
        locked.status,
        StatusCode::TOO_MANY_REQUESTS,
        "even the right password"
    );
    assert_eq!(locked.body["retry_after_s"], 60);
    assert!(locked.set_cookie.is_none());
    // Other users are not locked out.
    h.login("bob").await;
    h.clock.advance(60_000);
    let cookie = h.login("ann").await;
    let root = h.login("root").await;
    let kinds = h.audit_kinds(&root).await;
    let failed = kinds
        .iter()
        .filter(|(u, k)| u == "ann" && k == "login-failed")
        .count();
    assert_eq!(failed, 5);
    assert!(kinds.contains(&("ann".into(), "login-refused".into())));
    assert!(kinds.contains(&("nobody".into(), "login-failed".into())));
    // A huge user name is cut before it reaches the limiter's table and the audit log.
    let huge = "x".repeat(10_000);
    assert_eq!(
        h.try_login(&huge, PASSWORD).await.status,
        StatusCode::UNAUTHORIZED
    );
    let kinds = h.audit_kinds(&root).await;
    let (user, _) = kinds
        .iter()
        .rev()
        .find(|(_, k)| k == "login-failed")
        .unwrap();
    assert_eq!(user.chars().count(), 65, "64 characters and an ellipsis");
    assert!(!cookie.is_empty());
}

#[tokio::test]
async fn the_token_goes_to_the_first_then_to_the_queue_and_a_guest_may_only_watch() {
    let h = Harness::plain();
    let ann = h.login("ann").await;
    let bob = h.login("bob").await;
    let gus = h.login("gus").await;
    let reply = h.post("/api/token", &ann, json!({})).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.body["holds_token"], true);
    let reply = h.post("/api/token", &bob, json!({})).await;
    assert_eq!(reply.status, StatusCode::ACCEPTED);
    assert_eq!(reply.body["queue_position"], 1);
    let reply = h.post("/api/token", &gus, json!({})).await;
    assert_eq!(reply.status, StatusCode::FORBIDDEN);
    assert!(reply.body["message"].as_str().unwrap().contains("level"));
    let status = h.status(&gus).await;
    assert_eq!(status["holder"]["user"], "ann");
    assert_eq!(status["queue"][0]["user"], "bob");
    assert_eq!(h.status(&bob).await["you"]["queue_position"], 1);
    // Ann releases: Bob holds, and is told so.
    let reply = h.call(Method::DELETE, "/api/token", Some(&ann), None).await;
    assert_eq!(reply.status, StatusCode::OK);
    let status = h.status(&bob).await;
    assert_eq!(status["you"]["holds_token"], true);
    assert_eq!(status["notices"][0]["kind"], "token-granted");
    let reply = h.call(Method::DELETE, "/api/token", Some(&ann), None).await;
    assert_eq!(reply.status, StatusCode::CONFLICT);
    // Extension while nobody waits (a new full limit from now), pre-emption by the
    // administrator only.
    h.clock.advance(10_000);
    let reply = h.post("/api/token/extend", &bob, json!({})).await;
    assert_eq!(
        reply.body["deadline"],
        support::START + 10_000 + 30 * 60_000
    );
    assert_eq!(
        h.post("/api/token/preempt", &ann, json!({})).await.status,
        StatusCode::FORBIDDEN
    );
    let root = h.login("root").await;
    assert_eq!(
        h.post("/api/token/preempt", &root, json!({})).await.status,
        StatusCode::OK
    );
    assert_eq!(h.status(&bob).await["holder"]["user"], "root");
}

#[tokio::test]
async fn logging_out_or_going_silent_passes_the_token_on() {
    let h = Harness::plain();
    let ann = h.login("ann").await;
    let bob = h.login("bob").await;
    h.post("/api/token", &ann, json!({})).await;
    h.post("/api/token", &bob, json!({})).await;
    // Ann goes silent; Bob keeps polling his status every 30 s.
    for _ in 0..3 {
        h.clock.advance(30_000);
        h.app.tick();
        h.status(&bob).await;
    }
    assert_eq!(
        h.get("/api/status", &ann).await.status,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(h.status(&bob).await["you"]["holds_token"], true);
    let root = h.login("root").await;
    let kinds = h.audit_kinds(&root).await;
    for kind in ["token-released", "disconnected", "token-granted"] {
        assert!(
            kinds.contains(&("ann".into(), kind.into()))
                || kinds.contains(&("bob".into(), kind.into())),
            "{kind}"
        );
    }
    // Logout while holding.
    let cat = h.login("ann").await;
    h.post("/api/token", &cat, json!({})).await;
    h.call(Method::POST, "/api/logout", Some(&bob), None).await;
    assert_eq!(h.status(&cat).await["you"]["holds_token"], true);
}

#[tokio::test]
async fn the_client_quota_refuses_a_login_with_503() {
    let config = ServiceConfig {
        supervisor: ncs_web_core::Config {
            client_quota: 2,
            ..ncs_web_core::Config::default()
        },
        ..ServiceConfig::default()
    };
    let h = Harness::new(config, PlantAccess::default());
    h.login("ann").await;
    h.login("bob").await;
    let reply = h.try_login("root", PASSWORD).await;
    assert_eq!(reply.status, StatusCode::SERVICE_UNAVAILABLE);
    assert!(reply.body["message"].as_str().unwrap().contains("quota"));
    assert!(reply.set_cookie.is_none());
}

fn with_law() -> (Harness, LawInfo) {
    let exp =
        Experiment::from_toml_str("[run]\nname = \"t\"\nduration = \"1s\"\n", "t.toml").unwrap();
    let law = LawInfo::from_experiment(&exp).unwrap();
    let plant = PlantAccess {
        law: Some(law.clone()),
        link: None,
        commands: None,
    };
    (Harness::new(ServiceConfig::default(), plant), law)
}

#[tokio::test]
async fn commands_need_a_session_then_the_token_or_level_then_valid_values() {
    let (h, law) = with_law();
    let anonymous = h
        .call(
            Method::POST,
            "/api/command",
            None,
            Some(json!({ "command": "stop" })),
        )
        .await;
    assert_eq!(anonymous.status, StatusCode::UNAUTHORIZED);
    let ann = h.login("ann").await;
    let bob = h.login("bob").await;
    let gus = h.login("gus").await;
    let reply = h
        .post("/api/command", &bob, json!({ "command": "stop" }))
        .await;
    assert_eq!(reply.status, StatusCode::FORBIDDEN, "no token");
    let reply = h
        .post("/api/command", &gus, json!({ "command": "emergency-stop" }))
        .await;
    assert_eq!(
        reply.status,
        StatusCode::FORBIDDEN,
        "a guest may not even stop"
    );
    // An operator without the token passes the check for an emergency stop; with no nodes
    // attached nothing can be sent.
    let reply = h
        .post("/api/command", &bob, json!({ "command": "emergency-stop" }))
        .await;
    assert_eq!(
        reply.status,
        StatusCode::SERVICE_UNAVAILABLE,
        "{:?}",
        reply.body
    );
    let reply = h
        .post("/api/command", &bob, json!({ "command": "launch" }))
        .await;
    assert_eq!(reply.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(
        reply.body["message"]
            .as_str()
            .unwrap()
            .contains("emergency-stop")
    );

    h.post("/api/token", &ann, json!({})).await;
    let parameter = &law.parameters[0];
    let too_big = parameter.max + 1.0;
    let reply = h
        .post(
            "/api/command",
            &ann,
            json!({ "command": "set-parameter", "name": parameter.name, "value": too_big }),
        )
        .await;
    assert_eq!(
        reply.status,
        StatusCode::UNPROCESSABLE_ENTITY,
        "{:?}",
        reply.body
    );
    let message = reply.body["message"].as_str().unwrap();
    assert!(
        message.contains(&parameter.name) && message.contains("expected"),
        "{message}"
    );
    let reply = h
        .post(
            "/api/command",
            &ann,
            json!({ "command": "set-parameter", "name": "no-such", "value": 1.0 }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::UNPROCESSABLE_ENTITY);
    let reply = h
        .post(
            "/api/command",
            &ann,
            json!({ "command": "set-parameter", "name": parameter.name }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::UNPROCESSABLE_ENTITY, "no value");
    let reply = h
        .post(
            "/api/command",
            &ann,
            json!({ "command": "set-parameter", "name": parameter.name, "value": parameter.min }),
        )
        .await;
    assert_eq!(
        reply.status,
        StatusCode::SERVICE_UNAVAILABLE,
        "valid, but no controller attached: {:?}",
        reply.body
    );
    for (request, expected) in [
        (
            json!({ "command": "set-control-mode", "mode": 5 }),
            "0 to 4",
        ),
        (json!({ "command": "set-control-mode" }), "0 to 4"),
        (
            json!({ "command": "set-law", "strategy": "lqr" }),
            "no strategy \"lqr\"",
        ),
        (
            json!({ "command": "set-reference", "values": [] }),
            "1 to 16 numbers",
        ),
        (
            json!({ "command": "set-reference", "values": [1.0, "x"] }),
            "1 to 16 numbers",
        ),
    ] {
        let reply = h.post("/api/command", &ann, request.clone()).await;
        assert_eq!(reply.status, StatusCode::UNPROCESSABLE_ENTITY, "{request}");
        let message = reply.body["message"].as_str().unwrap();
        assert!(message.contains(expected), "{request}: {message}");
    }
    let reply = h
        .post("/api/command", &ann, json!({ "command": "rearm" }))
        .await;
    assert_eq!(reply.status, StatusCode::SERVICE_UNAVAILABLE);
    // The same value from someone without the token is refused before it is checked.
    let reply = h
        .post(
            "/api/command",
            &bob,
            json!({ "command": "set-parameter", "name": parameter.name, "value": too_big }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::FORBIDDEN);

    let root = h.login("root").await;
    let kinds = h.audit_kinds(&root).await;
    let count =
        |user: &str, kind: &str| kinds.iter().filter(|(u, k)| u == user && k == kind).count();
    assert_eq!(count("bob", "command-refused"), 2);
    assert_eq!(count("gus", "command-refused"), 1);
    assert_eq!(count("bob", "command-invalid"), 1);
    assert_eq!(count("ann", "command-invalid"), 8);
    assert_eq!(count("ann", "command-not-sent"), 2);
    assert_eq!(count("bob", "command-not-sent"), 1);
    // The status shows the law and its parameters.
    assert_eq!(h.status(&ann).await["law"]["name"], law.name);
}

#[tokio::test]
async fn bookings_are_listed_and_overlaps_refused_with_409() {
    let h = Harness::plain();
    let ann = h.login("ann").await;
    let bob = h.login("bob").await;
    let gus = h.login("gus").await;
    let t0 = support::START;
    let min = 60_000;
    let reply = h
        .post(
            "/api/bookings",
            &ann,
            json!({ "start": t0 + 10 * min, "end": t0 + 20 * min }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::CREATED, "{:?}", reply.body);
    assert_eq!(reply.body["user"], "ann");
    let reply = h
        .post(
            "/api/bookings",
            &bob,
            json!({ "start": t0 + 15 * min, "end": t0 + 25 * min }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::CONFLICT);
    assert!(reply.body["message"].as_str().unwrap().contains("overlaps"));
    let reply = h
        .post(
            "/api/bookings",
            &bob,
            json!({ "start": t0 + 20 * min, "end": t0 + 25 * min }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::CREATED);
    let reply = h
        .post(
            "/api/bookings",
            &bob,
            json!({ "start": t0 - min, "end": t0 + min }),
        )
        .await;
    assert_eq!(
        reply.status,
        StatusCode::UNPROCESSABLE_ENTITY,
        "in the past"
    );
    let reply = h
        .post(
            "/api/bookings",
            &gus,
            json!({ "start": t0 + 30 * min, "end": t0 + 40 * min }),
        )
        .await;
    assert_eq!(reply.status, StatusCode::FORBIDDEN);
    let reply = h
        .post("/api/bookings", &bob, json!({ "start": "soon" }))
        .await;
    assert_eq!(reply.status, StatusCode::BAD_REQUEST);
    assert!(reply.body["message"].as_str().unwrap().contains("RFC 3339"));
    // RFC 3339 instants work too (START is 2027-01-15T08:00:00Z): 08:30 to 09:30+01:00 is
    // empty, 08:30 to 09:40+01:00 is ten minutes.
    let rfc = |start: &str, end: &str| json!({ "start": start, "end": end });
    let reply = h
        .post(
            "/api/bookings",
            &bob,
            rfc("2027-01-15T08:30:00Z", "2027-01-15T09:30:00+01:00"),
        )
        .await;
    assert_eq!(reply.status, StatusCode::UNPROCESSABLE_ENTITY);
    let reply = h
        .post(
            "/api/bookings",
            &bob,
            rfc("2027-01-15T08:30:00Z", "2027-01-15T09:40:00+01:00"),
        )
        .await;
    assert_eq!(reply.status, StatusCode::CREATED);
    assert_eq!(reply.body["end"], t0 + 40 * min);
    let list = h.get("/api/bookings", &gus).await;
    assert_eq!(list.status, StatusCode::OK);
    let users: Vec<&str> = list.body["bookings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["user"].as_str().unwrap())
        .collect();
    assert_eq!(users, vec!["ann", "bob", "bob"]);
    // Cancelling: only the owner (or an administrator), only an existing booking.
    let id = reply.body["id"].as_u64().unwrap();
    let path = format!("/api/bookings/{id}");
    assert_eq!(
        h.call(Method::DELETE, &path, Some(&ann), None).await.status,
        StatusCode::FORBIDDEN
    );
    assert_eq!(
        h.call(Method::DELETE, &path, Some(&bob), None).await.status,
        StatusCode::OK
    );
    assert_eq!(
        h.call(Method::DELETE, &path, Some(&bob), None).await.status,
        StatusCode::NOT_FOUND
    );
    assert_eq!(
        h.call(Method::DELETE, "/api/bookings/x", Some(&bob), None)
            .await
            .status,
        StatusCode::BAD_REQUEST
    );
    // At Ann's start she gets the token from Bob, the walk-in.
    h.post("/api/token", &bob, json!({})).await;
    for _ in 0..20 {
        h.clock.advance(30_000);
        h.app.tick();
        h.status(&ann).await;
        h.status(&bob).await;
    }
    let status = h.status(&ann).await;
    assert_eq!(status["holder"]["user"], "ann");
}

#[tokio::test]
async fn the_audit_log_is_for_administrators() {
    let h = Harness::plain();
    let ann = h.login("ann").await;
    let reply = h.get("/api/audit", &ann).await;
    assert_eq!(reply.status, StatusCode::FORBIDDEN);
    let root = h.login("root").await;
    let reply = h.get("/api/audit", &root).await;
    assert_eq!(reply.status, StatusCode::OK);
    let entries = reply.body["entries"].as_array().unwrap();
    assert_eq!(entries[0]["kind"], "connected");
    assert_eq!(entries[0]["user"], "ann");
    assert_eq!(entries[0]["at"], support::START);
    let last = entries.last().unwrap()["id"].as_i64().unwrap();
    let reply = h.get(&format!("/api/audit?after={last}"), &root).await;
    assert_eq!(reply.body["entries"], json!([]));
}

#[tokio::test]
async fn errors_are_json_with_a_message() {
    let h = Harness::plain();
    let reply = h.call(Method::GET, "/api/nothing", None, None).await;
    assert_eq!(reply.status, StatusCode::NOT_FOUND);
    assert_eq!(reply.body["message"], "no such route");
    let reply = h
        .call(
            Method::POST,
            "/api/login",
            None,
            Some(json!({ "user": "ann" })),
        )
        .await;
    assert_eq!(reply.status, StatusCode::BAD_REQUEST);
    assert!(reply.body["message"].as_str().unwrap().contains("password"));
}

#[tokio::test]
async fn a_state_changing_request_from_another_origin_is_refused_counted_and_audited() {
    let config = ServiceConfig {
        allowed_origins: vec!["https://lab.example".into()],
        ..ServiceConfig::default()
    };
    let h = Harness::new(config, PlantAccess::default());
    let host = (header::HOST, "127.0.0.1:8080");
    let login = json!({ "user": "ann", "password": PASSWORD });
    // A login from another site's page: refused before the password is looked at.
    let evil = (header::ORIGIN, "http://evil.example");
    let reply = h
        .call_with(
            Method::POST,
            "/api/login",
            None,
            Some(login.clone()),
            &[host.clone(), evil.clone()],
        )
        .await;
    assert_eq!(reply.status, StatusCode::FORBIDDEN, "{:?}", reply.body);
    assert!(reply.set_cookie.is_none());
    assert!(
        reply.body["message"]
            .as_str()
            .unwrap()
            .contains("\"http://evil.example\""),
        "{:?}",
        reply.body
    );
    // The service's own origin, an allowed one, and no Origin at all pass.
    for headers in [
        vec![host.clone(), (header::ORIGIN, "http://127.0.0.1:8080")],
        vec![host.clone(), (header::ORIGIN, "https://lab.example")],
        vec![host.clone()],
    ] {
        let reply = h
            .call_with(
                Method::POST,
                "/api/login",
                None,
                Some(login.clone()),
                &headers,
            )
            .await;
        assert_eq!(
            reply.status,
            StatusCode::OK,
            "{headers:?}: {:?}",
            reply.body
        );
    }
    // A live session does not help another origin: the token and a command are refused, and
    // nothing reaches the core (ann does not hold the token).
    let ann = h.login("ann").await;
    for (method, path, body) in [
        (Method::POST, "/api/token", json!({})),
        (
            Method::POST,
            "/api/command",
            json!({ "command": "emergency-stop" }),
        ),
        (Method::DELETE, "/api/bookings/1", json!({})),
    ] {
        let reply = h
            .call_with(
                method.clone(),
                path,
                Some(&ann),
                Some(body),
                &[host.clone(), evil.clone()],
            )
            .await;
        assert_eq!(reply.status, StatusCode::FORBIDDEN, "{method} {path}");
    }
    // A read is not a state change: the status answers whatever the origin.
    let status = h
        .call_with(
            Method::GET,
            "/api/status",
            Some(&ann),
            None,
            &[host.clone(), evil.clone()],
        )
        .await;
    assert_eq!(status.status, StatusCode::OK);
    assert_eq!(status.body["you"]["holds_token"], false);
    assert_eq!(status.body["refused"]["origin"], 4);
    assert_eq!(h.app.refused_origin_count(), 4);
    let root = h.login("root").await;
    let refused: Vec<_> = h
        .audit_entries(&root)
        .await
        .into_iter()
        .filter(|(_, kind, _)| kind == "request-refused")
        .collect();
    assert_eq!(refused.len(), 4, "{refused:?}");
    assert_eq!(refused[0].0, "-", "no session at the login");
    assert!(
        refused[0].2.starts_with("POST /api/login: origin"),
        "{refused:?}"
    );
    assert!(refused[1..].iter().all(|(user, _, _)| user == "ann"));
    assert!(refused[2].2.starts_with("POST /api/command"), "{refused:?}");
    assert!(
        refused[3].2.starts_with("DELETE /api/bookings/1"),
        "{refused:?}"
    );
    assert!(
        !h.audit_kinds(&root)
            .await
            .iter()
            .any(|(_, k)| k == "command-authorized")
    );
}

#[tokio::test]
async fn a_command_refused_in_a_virtual_time_run_is_audited() {
    let config = ServiceConfig {
        virtual_time: true,
        ..ServiceConfig::default()
    };
    let h = Harness::new(config, PlantAccess::default());
    let ann = h.login("ann").await;
    for command in ["hold", "set-parameter"] {
        let reply = h
            .post(
                "/api/command",
                &ann,
                json!({ "command": command, "name": "kp", "value": 1.0 }),
            )
            .await;
        assert_eq!(reply.status, StatusCode::CONFLICT, "{:?}", reply.body);
        assert_eq!(
            reply.body["message"],
            ncs_web::virtual_time::COMMAND_REFUSAL
        );
    }
    // Without a session the route's own 401, and nothing audited.
    let forged = format!("ncs_session={}", "ab".repeat(32));
    let reply = h
        .post("/api/command", &forged, json!({ "command": "stop" }))
        .await;
    assert_eq!(reply.status, StatusCode::UNAUTHORIZED);
    let root = h.login("root").await;
    let refused: Vec<_> = h
        .audit_entries(&root)
        .await
        .into_iter()
        .filter(|(_, kind, _)| kind == "command-refused")
        .collect();
    let expected: Vec<_> = ["hold", "set-parameter"]
        .iter()
        .map(|command| {
            (
                "ann".to_string(),
                "command-refused".to_string(),
                format!("{command}: {}", ncs_web::virtual_time::COMMAND_REFUSAL),
            )
        })
        .collect();
    assert_eq!(refused, expected);
}
