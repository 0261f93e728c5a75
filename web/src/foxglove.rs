//! `GET /ws`: live telemetry over the Foxglove WebSocket protocol (`foxglove.websocket.v1`),
//! so the built-in page, the Foxglove app and PlotJuggler can all connect.
//!
//! The upgrade is refused unless the request carries a live session cookie (401), an
//! `Origin` that is the service's own (`http://` or `https://` and the request's `Host`) or
//! one of `--allow-origin` (403; a request without `Origin`, from a non-browser client, is
//! taken on the cookie alone), and offers the subprotocol (400). Then the server sends
//! `serverInfo` and one `advertise` of the [`TOPICS`], JSON-encoded with JSON schemas; the
//! client subscribes and unsubscribes by channel id; each message goes out as a binary
//! `messageData` frame: opcode `0x01`, the subscription id (u32 LE), the sample's own time
//! stamp (u64 LE, reference time in ns: the tick's, never the arrival's), the JSON payload.
//!
//! **Rate.** `?rate=HZ` (default 50) sets the connection's rate, and a subscription may ask
//! for its own: `{"id": 1, "channelId": 3, "rate": 5}` in `subscribe` (an extension of the
//! protocol, at least 1 Hz; clients that do not send it get the connection's). Each
//! subscription's messages are decimated over windows of `1/rate` by min/max (the last message
//! of a window and those where each value reaches its minimum and maximum:
//! `controller_node::telemetry::extreme_indices`), so peaks survive any rate. The law is sent when it changes and once a
//! second; so are the law's parameters and the step attributes, by their senders.
//!
//! **Slow clients.** Every client reads the hub's broadcast channel at its own pace: the
//! receiver never waits. A client that falls a channel's length behind loses those frames and
//! is dropped to half its rate, every subscription's with it (a `status` warning says so);
//! the connection's below 1 Hz, or when one send
//! takes more than 2 s, it is disconnected. The session is looked at every 5 s: a logout or a
//! lapsed session closes the socket.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use controller_node::telemetry::extreme_indices;
use serde::Deserialize;
use serde_json::{Value, json};
use tokio::sync::broadcast::error::RecvError;

use crate::service::{ApiError, App};
use crate::telemetry::{Item, TOPICS};

/// The subprotocol.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// The rate a connection gets unless it asks (`?rate=`).
pub const DEFAULT_RATE_HZ: f64 = 50.0;
/// Below this a slow client is disconnected rather than slowed further.
const MIN_RATE_HZ: f64 = 1.0;
/// Longest a single send may take.
const SEND_TIMEOUT: Duration = Duration::from_secs(2);
/// How often the session is checked.
const SESSION_CHECK: Duration = Duration::from_secs(5);

/// The JSON schema of each topic, [`TOPICS`] order.
fn schema(index: usize) -> Value {
    let num = json!({ "type": "number" });
    let int = json!({ "type": "integer", "minimum": 0 });
    let nums = json!({ "type": "array", "items": { "type": "number" } });
    let (name, properties, required): (&str, Value, Vec<&str>) = match index {
        0 => (
            "ncs.Tracking",
            json!({ "t_s": num, "y": nums, "r": nums }),
            vec!["t_s", "y", "r"],
        ),
        1 => (
            "ncs.Input",
            json!({ "t_s": num, "u": nums }),
            vec!["t_s", "u"],
        ),
        2 => (
            "ncs.Delays",
            json!({ "t_s": num, "tau_sc_ms": num, "tau_ca_ms": num, "rtt_ms": num }),
            vec!["t_s", "tau_sc_ms", "tau_ca_ms", "rtt_ms"],
        ),
        3 => (
            "ncs.Losses",
            json!({ "t_s": num, "samples_lost": int, "plans_lost": int }),
            vec!["t_s", "samples_lost", "plans_lost"],
        ),
        4 => (
            "ncs.NodeHealth",
            json!({
                "t_s": num,
                "node": { "type": "string" },
                "lateness_p99_us": num,
                "deadline_misses": int,
                "sync_bound_us": { "type": ["number", "null"] },
            }),
            vec![
                "t_s",
                "node",
                "lateness_p99_us",
                "deadline_misses",
                "sync_bound_us",
            ],
        ),
        5 => (
            "ncs.Law",
            json!({ "t_s": num, "law": { "type": "string" } }),
            vec!["t_s", "law"],
        ),
        6 => (
            "ncs.LawParameters",
            json!({
                "t_s": num,
                "law": { "type": "string" },
                "parameters": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "properties": { "name": { "type": "string" }, "value": num },
                        "required": ["name", "value"],
                    },
                },
            }),
            vec!["t_s", "law", "parameters"],
        ),
        7 => (
            "ncs.Supervision",
            json!({
                "t_s": num,
                "mode": { "type": "array", "items": int },
                "y_m": nums,
                "gains": { "type": "array", "items": nums },
                "safety_refused": int,
                "safety_fallbacks": int,
                "safety_latched": { "type": "boolean" },
            }),
            vec![
                "t_s",
                "mode",
                "y_m",
                "gains",
                "safety_refused",
                "safety_fallbacks",
                "safety_latched",
            ],
        ),
        8 => (
            "ncs.StepAttributes",
            json!({
                "t_s": num,
                "outputs": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "properties": {
                            "output": int,
                            "step_k": int,
                            "target": num,
                            "rise_time_s": num,
                            "settling_time_s": num,
                            "overshoot": num,
                            "offset": num,
                            "peak_time_s": { "type": ["number", "null"] },
                        },
                        "required": [
                            "output", "step_k", "target", "rise_time_s",
                            "settling_time_s", "overshoot", "offset", "peak_time_s",
                        ],
                    },
                },
            }),
            vec!["t_s", "outputs"],
        ),
        _ => (
            "ncs.ActuatorState",
            json!({
                "t_s": num,
                "state": { "type": "string" },
                "u": nums,
                "source": { "enum": ["fresh-slot", "hold", "fallback", "safe"] },
                "buffer_depth": int,
                "steps_left": int,
                "fallback_ticks": int,
                "hold_ticks": int,
                "underruns": int,
                "watchdog_trips": int,
                "watchdog_left_ms": { "type": ["number", "null"] },
            }),
            vec![
                "t_s",
                "state",
                "u",
                "source",
                "buffer_depth",
                "steps_left",
                "fallback_ticks",
                "hold_ticks",
                "underruns",
                "watchdog_trips",
                "watchdog_left_ms",
            ],
        ),
    };
    json!({
        "title": name,
        "type": "object",
        "properties": properties,
        "required": required,
    })
}

/// The `advertise` message.
pub fn advertise() -> Value {
    let channels: Vec<Value> = TOPICS
        .iter()
        .enumerate()
        .map(|(i, topic)| {
            let schema = schema(i);
            json!({
                "id": i + 1,
                "topic": topic,
                "encoding": "json",
                "schemaName": schema["title"],
                "schema": schema.to_string(),
                "schemaEncoding": "jsonschema",
            })
        })
        .collect();
    json!({ "op": "advertise", "channels": channels })
}

#[derive(Debug, Deserialize)]
pub(crate) struct WsQuery {
    rate: Option<f64>,
}

/// Whether `origin` may open a socket on a service reached as `host` (also the check of the
/// JSON routes, [`crate::origin`]).
pub(crate) fn origin_allowed(origin: &str, host: Option<&str>, allowed: &[String]) -> bool {
    if allowed.iter().any(|a| a == origin) {
        return true;
    }
    let Some(host) = host else { return false };
    origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"))
        .is_some_and(|rest| rest.eq_ignore_ascii_case(host))
}

/// The `/ws` route.
pub(crate) async fn ws(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    Query(query): Query<WsQuery>,
    upgrade: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    if let Some(origin) = headers.get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or_default();
        let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
        if !origin_allowed(origin, host, &app.config().allowed_origins) {
            app.hub().refused_origin.fetch_add(1, Ordering::Relaxed);
            return Err(ApiError::new(
                StatusCode::FORBIDDEN,
                format!("origin {origin:?} is neither this service's nor an allowed one"),
            ));
        }
    }
    let digest = match app.session_digest(&headers) {
        Ok(digest) => digest,
        Err(error) => {
            app.hub().refused_session.fetch_add(1, Ordering::Relaxed);
            return Err(error);
        }
    };
    let offered = headers
        .get_all(header::SEC_WEBSOCKET_PROTOCOL)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == SUBPROTOCOL);
    if !offered {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("the WebSocket must offer the subprotocol {SUBPROTOCOL}"),
        ));
    }
    let rate = query.rate.unwrap_or(DEFAULT_RATE_HZ);
    if !(rate.is_finite() && rate >= MIN_RATE_HZ) {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("rate {rate}: expected messages per second, at least {MIN_RATE_HZ}"),
        ));
    }
    Ok(upgrade
        .protocols([SUBPROTOCOL])
        .on_upgrade(move |socket| async move {
            let hub = Arc::clone(app.hub());
            hub.clients.fetch_add(1, Ordering::Relaxed);
            Client::new(rate).run(socket, &app, &digest).await;
            hub.clients.fetch_sub(1, Ordering::Relaxed);
        })
        .into_response())
}

#[derive(Debug)]
struct Subscription {
    topic: usize,
    /// Messages per second after decimation.
    rate: f64,
    window: Vec<Item>,
    last_label: Option<(Arc<str>, u64)>,
    /// The newest item's time stamp and the spacing before it (across windows).
    last_t: Option<u64>,
    gap: u64,
}

#[derive(Debug)]
struct Client {
    rate: f64,
    subscriptions: HashMap<u32, Subscription>,
}

/// Why a client's loop ended.
enum End {
    Closed,
    Slow(&'static str),
    Session,
}

impl Client {
    fn new(rate: f64) -> Client {
        Client {
            rate,
            subscriptions: HashMap::new(),
        }
    }

    async fn run(mut self, mut socket: WebSocket, app: &Arc<App>, digest: &str) {
        let hub = Arc::clone(app.hub());
        let mut frames = hub.subscribe();
        let info = json!({
            "op": "serverInfo",
            "name": "ncs-web",
            "capabilities": [],
            "supportedEncodings": [],
            "metadata": { "rate_hz": self.rate.to_string() },
            "sessionId": app.session_id_of_service(),
        });
        if send(&mut socket, text(&info)).await.is_err()
            || send(&mut socket, text(&advertise())).await.is_err()
        {
            return;
        }
        let mut check = tokio::time::interval(SESSION_CHECK);
        check.tick().await;
        let end = loop {
            tokio::select! {
                incoming = socket.recv() => match incoming {
                    Some(Ok(Message::Text(body))) => {
                        if let Some(reply) = self.on_text(&body)
                            && send(&mut socket, text(&reply)).await.is_err()
                        {
                            break End::Slow("a send took too long");
                        }
                    }
                    Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break End::Closed,
                    Some(Ok(_)) => {}
                },
                frame = frames.recv() => match frame {
                    Ok(frame) => {
                        let mut out = Vec::new();
                        self.on_frame(&frame.topics, &mut out);
                        let mut failed = false;
                        for message in out {
                            if send(&mut socket, message).await.is_err() {
                                failed = true;
                                break;
                            }
                        }
                        if failed {
                            break End::Slow("a send took too long");
                        }
                    }
                    Err(RecvError::Lagged(missed)) => {
                        self.rate /= 2.0;
                        for sub in self.subscriptions.values_mut() {
                            sub.rate /= 2.0;
                        }
                        if self.rate < MIN_RATE_HZ {
                            break End::Slow("too slow even at the lowest rate");
                        }
                        hub.slowed.fetch_add(1, Ordering::Relaxed);
                        let status = json!({
                            "op": "status",
                            "level": 1,
                            "message": format!(
                                "this client fell {missed} windows behind: rate lowered to {} Hz",
                                self.rate
                            ),
                        });
                        if send(&mut socket, text(&status)).await.is_err() {
                            break End::Slow("a send took too long");
                        }
                    }
                    Err(RecvError::Closed) => break End::Closed,
                },
                _ = check.tick() => {
                    if !app.session_alive(digest) {
                        break End::Session;
                    }
                }
            }
        };
        let reason = match end {
            End::Closed => return,
            End::Slow(reason) => {
                hub.disconnected.fetch_add(1, Ordering::Relaxed);
                reason
            }
            End::Session => "the session ended",
        };
        tracing::info!(reason, "Closing a telemetry client");
        let close = Message::Close(Some(CloseFrame {
            code: 1008,
            reason: Utf8Bytes::from(reason),
        }));
        let _ = tokio::time::timeout(SEND_TIMEOUT, socket.send(close)).await;
    }

    /// A client's JSON message: the reply to send, if any.
    fn on_text(&mut self, body: &str) -> Option<Value> {
        let error =
            |message: String| Some(json!({ "op": "status", "level": 2, "message": message }));
        let Ok(request) = serde_json::from_str::<Value>(body) else {
            return error("not JSON".into());
        };
        match request.get("op").and_then(Value::as_str) {
            Some("subscribe") => {
                let list = request.get("subscriptions").and_then(Value::as_array)?;
                for s in list {
                    let id = s
                        .get("id")
                        .and_then(Value::as_u64)
                        .and_then(|i| u32::try_from(i).ok());
                    let channel = s.get("channelId").and_then(Value::as_u64);
                    let (Some(id), Some(channel)) = (id, channel) else {
                        return error(format!("subscription {s}: expected an id and a channelId"));
                    };
                    let topic = usize::try_from(channel).ok().and_then(|c| c.checked_sub(1));
                    let Some(topic) = topic.filter(|&t| t < TOPICS.len()) else {
                        return error(format!("no channel {channel}"));
                    };
                    if self.subscriptions.contains_key(&id) {
                        return error(format!("subscription id {id} is in use"));
                    }
                    let rate = match s.get("rate") {
                        None => self.rate,
                        Some(rate) => match rate.as_f64() {
                            Some(rate) if rate.is_finite() && rate >= MIN_RATE_HZ => rate,
                            _ => {
                                return error(format!(
                                    "subscription {id}: rate {rate}: expected messages per \
                                     second, at least {MIN_RATE_HZ}"
                                ));
                            }
                        },
                    };
                    self.subscriptions.insert(
                        id,
                        Subscription {
                            topic,
                            rate,
                            window: Vec::new(),
                            last_label: None,
                            last_t: None,
                            gap: 0,
                        },
                    );
                }
                None
            }
            Some("unsubscribe") => {
                let ids = request.get("subscriptionIds").and_then(Value::as_array)?;
                for id in ids.iter().filter_map(Value::as_u64) {
                    if let Ok(id) = u32::try_from(id) {
                        self.subscriptions.remove(&id);
                    }
                }
                None
            }
            Some(op) => error(format!("operation {op:?} is not supported")),
            None => error("no \"op\"".into()),
        }
    }

    /// One frame: the messages to send, in time order per subscription.
    fn on_frame(&mut self, topics: &[Vec<Item>; TOPICS.len()], out: &mut Vec<Message>) {
        for (&id, sub) in &mut self.subscriptions {
            let window_ns = 1e9 / sub.rate;
            let items = &topics[sub.topic];
            if items.is_empty() {
                continue;
            }
            for item in items {
                if let Some(previous) = sub.last_t {
                    sub.gap = item.t_ns.saturating_sub(previous);
                }
                sub.last_t = Some(item.t_ns);
                sub.window.push(item.clone());
            }
            let (Some(first), Some(last)) = (sub.window.first(), sub.window.last()) else {
                continue;
            };
            // The window closes once it spans 1/rate less the spacing of its points: the next
            // point would start the next window, so it is not waited for.
            let span = last.t_ns.saturating_sub(first.t_ns) + sub.gap;
            if (span as f64) < window_ns && sub.window.len() < 4096 {
                continue;
            }
            let window = std::mem::take(&mut sub.window);
            let channels = window.iter().map(|i| i.channels.len()).max().unwrap_or(0);
            let chosen = extreme_indices(window.len(), channels, usize::MAX, |i, c| {
                window[i].channels.get(c).copied()
            });
            for i in chosen {
                let item = &window[i];
                if let Some(label) = &item.label {
                    let fresh = match &sub.last_label {
                        Some((last, at)) => {
                            last != label || item.t_ns.saturating_sub(*at) >= 1_000_000_000
                        }
                        None => true,
                    };
                    if !fresh {
                        continue;
                    }
                    sub.last_label = Some((Arc::clone(label), item.t_ns));
                }
                out.push(message_data(id, item));
            }
        }
    }
}

/// A `messageData` frame.
pub fn message_data(subscription: u32, item: &Item) -> Message {
    let mut bytes = Vec::with_capacity(13 + item.json.len());
    bytes.push(0x01);
    bytes.extend_from_slice(&subscription.to_le_bytes());
    bytes.extend_from_slice(&item.t_ns.to_le_bytes());
    bytes.extend_from_slice(&item.json);
    Message::Binary(bytes.into())
}

fn text(value: &Value) -> Message {
    Message::Text(Utf8Bytes::from(value.to_string()))
}

async fn send(socket: &mut WebSocket, message: Message) -> Result<(), ()> {
    match tokio::time::timeout(SEND_TIMEOUT, socket.send(message)).await {
        Ok(Ok(())) => Ok(()),
        _ => Err(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn origins_are_the_services_own_or_allowed() {
        let allowed = vec!["http://lab.example:8080".to_string()];
        assert!(origin_allowed(
            "http://127.0.0.1:8080",
            Some("127.0.0.1:8080"),
            &[]
        ));
        assert!(origin_allowed(
            "https://ncs.lab:443",
            Some("ncs.lab:443"),
            &[]
        ));
        assert!(!origin_allowed(
            "http://evil.example",
            Some("127.0.0.1:8080"),
            &[]
        ));
        assert!(!origin_allowed(
            "http://127.0.0.1:8081",
            Some("127.0.0.1:8080"),
            &[]
        ));
        assert!(!origin_allowed("null", None, &[]));
        assert!(origin_allowed(
            "http://lab.example:8080",
            Some("x"),
            &allowed
        ));
    }

    #[test]
    fn every_topic_is_advertised_with_a_json_schema() {
        let ad = advertise();
        let channels = ad["channels"].as_array().unwrap();
        assert_eq!(channels.len(), TOPICS.len());
        for (i, c) in channels.iter().enumerate() {
            assert_eq!(c["id"], i + 1);
            assert_eq!(c["topic"], TOPICS[i]);
            assert_eq!(c["encoding"], "json");
            assert_eq!(c["schemaEncoding"], "jsonschema");
            let schema: Value = serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
            assert_eq!(schema["type"], "object");
            assert!(
                schema["required"]
                    .as_array()
                    .unwrap()
                    .contains(&json!("t_s"))
            );
        }
    }

    fn item(t_ns: u64, v: f64) -> Item {
        Item {
            t_ns,
            channels: vec![v],
            json: axum::body::Bytes::from(format!("{{\"t\":{t_ns}}}")),
            label: None,
        }
    }

    fn stamps(out: &[Message]) -> Vec<u64> {
        out.iter()
            .map(|m| match m {
                Message::Binary(b) => u64::from_le_bytes(b[5..13].try_into().unwrap()),
                _ => panic!("not binary"),
            })
            .collect()
    }

    #[test]
    fn a_lower_rate_keeps_each_windows_peaks_in_order() {
        let mut client = Client::new(10.0);
        assert_eq!(
            client.on_text(r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":1}]}"#),
            None
        );
        let mut out = Vec::new();
        // Points 10 ms apart, two per frame; a 10 Hz window is 100 ms: ten points.
        let values = [0.0, 1.0, 9.0, 2.0, -4.0, 3.0, 1.0, 1.0, 2.0, 0.5];
        for pair in 0..5u64 {
            let mut topics: [Vec<Item>; TOPICS.len()] = Default::default();
            for j in 0..2 {
                let k = pair * 2 + j;
                topics[0].push(item(k * 10_000_000, values[k as usize]));
            }
            client.on_frame(&topics, &mut out);
            if pair < 4 {
                assert!(out.is_empty(), "window closed early at frame {pair}");
            }
        }
        // The minimum (-4 at 40 ms), the maximum (9 at 20 ms) and the last (90 ms).
        assert_eq!(stamps(&out), [20_000_000, 40_000_000, 90_000_000]);
        let Message::Binary(b) = &out[0] else {
            panic!()
        };
        assert_eq!(b[0], 0x01);
        assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
    }

    #[test]
    fn each_subscription_decimates_at_its_own_rate_and_keeps_the_peaks() {
        let mut client = Client::new(50.0);
        // Two subscriptions to the same channel: the connection's 50 Hz and its own 10 Hz.
        let reply = client.on_text(
            r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":1},{"id":2,"channelId":1,"rate":10}]}"#,
        );
        assert_eq!(reply, None);
        let values = [0.0, 1.0, 9.0, 2.0, -4.0, 3.0, 1.0, 1.0, 2.0, 0.5];
        let mut by_id: HashMap<u32, Vec<u64>> = HashMap::new();
        for (k, v) in values.iter().enumerate() {
            let mut topics: [Vec<Item>; TOPICS.len()] = Default::default();
            topics[0].push(item(k as u64 * 10_000_000, *v));
            let mut out = Vec::new();
            client.on_frame(&topics, &mut out);
            for m in &out {
                let Message::Binary(b) = m else { panic!() };
                let id = u32::from_le_bytes(b[1..5].try_into().unwrap());
                by_id
                    .entry(id)
                    .or_default()
                    .extend(stamps(std::slice::from_ref(m)));
            }
        }
        // 50 Hz: windows of 20 ms, two points each, both kept or the extremes of each pair.
        assert!(by_id[&1].len() >= 5, "{by_id:?}");
        // 10 Hz: one window of the ten points: the maximum, the minimum and the last.
        assert_eq!(by_id[&2], [20_000_000, 40_000_000, 90_000_000]);
        // A bad rate is refused with its reason, and nothing is subscribed.
        let reply = client
            .on_text(r#"{"op":"subscribe","subscriptions":[{"id":3,"channelId":1,"rate":0.5}]}"#)
            .unwrap();
        assert!(
            reply["message"].as_str().unwrap().contains("rate"),
            "{reply}"
        );
        assert!(!client.subscriptions.contains_key(&3));
    }

    #[test]
    fn bad_subscriptions_get_an_error_status() {
        let mut client = Client::new(50.0);
        let reply =
            client.on_text(r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":99}]}"#);
        assert_eq!(reply.unwrap()["level"], 2);
        client.on_text(r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":1}]}"#);
        let reply =
            client.on_text(r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":2}]}"#);
        assert!(
            reply.unwrap()["message"]
                .as_str()
                .unwrap()
                .contains("in use")
        );
        assert!(client.on_text("nonsense").is_some());
        client.on_text(r#"{"op":"unsubscribe","subscriptionIds":[1]}"#);
        assert!(client.subscriptions.is_empty());
    }
}
