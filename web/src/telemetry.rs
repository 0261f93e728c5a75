//! Live telemetry: the UDP receiver of the nodes' [`Telemetry`] and [`ActuatorTelemetry`]
//! windows and the hub that
//! hands them, as ready-made topic messages, to every WebSocket client ([`crate::foxglove`]).
//!
//! The receiver authenticates every datagram with the run's key exactly as a node does
//! ([`Codec::decode`]: tag, run id, destination = the supervisor's node id, sender = one of the
//! run's nodes, freshness, replay window); whatever it refuses is counted by cause and dropped.
//! An accepted window becomes one [`Frame`]: for each topic, its items in time order, each with
//! its time stamp (the tick's own reference time, ns), its numeric channels (for the clients'
//! min/max decimation) and its JSON payload, serialized once for every client. Frames go out on
//! a `tokio::sync::broadcast` channel: the receiver never waits for a client, a client that
//! falls behind loses frames and sees it (`Lagged`).
//!
//! Only points newer than the newest already published from the same node go out, so each
//! topic's time stamps strictly increase even when the network reorders two windows.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use axum::body::Bytes;
use ncs_experiment::{Experiment, Role};
use ncs_protocol::time::RefTime;
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    ActuatorTelemetry, AppliedSource, Codec, CodecConfig, DropCounters, Key, Message, Telemetry,
    node_id,
};
use serde::Serialize;
use serde_json::json;
use tokio::sync::broadcast;

/// The topics, in channel-id order (channel id = index + 1).
pub const TOPICS: [&str; 10] = [
    "/loop/tracking",
    "/loop/input",
    "/loop/delays",
    "/loop/losses",
    "/node/health",
    "/controller/law",
    "/loop/law",
    "/loop/supervision",
    "/loop/attributes",
    "/actuator/state",
];

/// Channel indices of the topics this module fills by name.
const HEALTH: usize = 4;
const LAW_PARAMETERS: usize = 6;
const SUPERVISION: usize = 7;
const ATTRIBUTES: usize = 8;
const ACTUATOR: usize = 9;

/// Frames the broadcast channel keeps for a slow client (at 50 Hz, 5 s).
const CHANNEL_FRAMES: usize = 256;

/// One topic message: its time stamp, its numeric channels, its JSON payload.
#[derive(Debug, Clone)]
pub struct Item {
    /// The sample's own time stamp, reference time, ns.
    pub t_ns: u64,
    /// The values min/max decimation looks at.
    pub channels: Vec<f64>,
    /// The JSON payload.
    pub json: Bytes,
    /// A value a client sends only when it changes (and once a second): the law's name.
    pub label: Option<Arc<str>>,
}

/// One window of one node, per topic ([`TOPICS`] order).
#[derive(Debug, Clone)]
pub struct Frame {
    /// The sending node's role name (or `node-ID`).
    pub node: String,
    /// The items of each topic, in time order.
    pub topics: [Vec<Item>; TOPICS.len()],
    /// When the receiver took the datagram, this host's `CLOCK_MONOTONIC` (reference time on
    /// the reference node's host), ns: for latency measurements only.
    pub received_ns: i64,
}

/// The receiver's counts.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReceiverCounters {
    /// Datagrams read from the socket.
    pub datagrams: u64,
    /// Accepted windows.
    pub windows: u64,
    /// Accepted packets of another kind (dropped).
    pub other_kinds: u64,
    /// Windows with nothing newer than what was already published (dropped).
    pub out_of_order: u64,
    /// The codec's counts: accepted and refused by cause.
    pub decode: DropCounters,
}

/// Where the telemetry meets the clients.
#[derive(Debug)]
pub struct Hub {
    frames: broadcast::Sender<Arc<Frame>>,
    counters: Mutex<ReceiverCounters>,
    /// Clients connected now.
    pub clients: AtomicU64,
    /// Clients dropped to a lower rate because they fell behind.
    pub slowed: AtomicU64,
    /// Clients disconnected because they fell behind at the lowest rate or stopped reading.
    pub disconnected: AtomicU64,
    /// Upgrades refused for their `Origin`.
    pub refused_origin: AtomicU64,
    /// Upgrades refused without a live session.
    pub refused_session: AtomicU64,
}

impl Default for Hub {
    fn default() -> Hub {
        Hub::new()
    }
}

impl Hub {
    /// A hub with no frames yet.
    pub fn new() -> Hub {
        let (frames, _) = broadcast::channel(CHANNEL_FRAMES);
        Hub {
            frames,
            counters: Mutex::new(ReceiverCounters::default()),
            clients: AtomicU64::new(0),
            slowed: AtomicU64::new(0),
            disconnected: AtomicU64::new(0),
            refused_origin: AtomicU64::new(0),
            refused_session: AtomicU64::new(0),
        }
    }

    /// A new client's end of the channel.
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<Frame>> {
        self.frames.subscribe()
    }

    /// Publishes a frame to every client (none connected: it is dropped).
    pub fn publish(&self, frame: Frame) {
        let _ = self.frames.send(Arc::new(frame));
    }

    /// The receiver's counts.
    pub fn counters(&self) -> ReceiverCounters {
        self.counters.lock().map(|c| c.clone()).unwrap_or_default()
    }

    /// The counts and the clients, for `GET /api/telemetry`.
    pub fn report(&self) -> serde_json::Value {
        json!({
            "receiver": self.counters(),
            "clients": self.clients.load(Ordering::Relaxed),
            "clients_slowed": self.slowed.load(Ordering::Relaxed),
            "clients_disconnected": self.disconnected.load(Ordering::Relaxed),
            "refused_origin": self.refused_origin.load(Ordering::Relaxed),
            "refused_session": self.refused_session.load(Ordering::Relaxed),
        })
    }
}

/// The receiver's settings.
#[derive(Debug, Clone)]
pub struct ReceiverConfig {
    /// The codec: the supervisor's node id, the run id, the key, and the senders telemetry
    /// is taken from ([`CodecConfig::accepting`] `Telemetry`).
    pub codec: CodecConfig,
    /// The names of the senders by node id (`controller`, ...).
    pub names: HashMap<u16, String>,
}

impl ReceiverConfig {
    /// The receiver of `exp`'s run: the supervisor's node id, the run id and `key`, the
    /// controller's and the actuator's [`Telemetry`] and the actuator's
    /// [`ActuatorTelemetry`], each sender named by its role.
    pub fn of_experiment(exp: &Experiment, key: Option<Key>) -> Self {
        let mut codec = CodecConfig::new(node_id::SUPERVISOR, exp.run.effective_run_id());
        let mut names = HashMap::new();
        for role in [Role::Controller, Role::Actuator] {
            let id = exp.nodes.node(role).id;
            codec = codec.accepting(MessageKind::Telemetry, id);
            names.insert(id, role.to_string());
        }
        codec = codec.accepting(
            MessageKind::ActuatorTelemetry,
            exp.nodes.node(Role::Actuator).id,
        );
        if let Some(key) = key {
            codec = codec.with_key(key);
        }
        ReceiverConfig { codec, names }
    }
}

/// Seconds from the run's epoch to `at`.
fn seconds_since(epoch: RefTime, at: RefTime) -> f64 {
    (at.as_nanos() - epoch.as_nanos()) as f64 / 1e9
}

/// A sample's time stamp on the wire: reference time in ns (0 before the clock's zero).
fn stamp_ns(at: RefTime) -> u64 {
    u64::try_from(at.as_nanos()).unwrap_or(0)
}

/// Turns accepted windows into frames; the newest time stamp published per node.
#[derive(Debug)]
pub struct Framer {
    codec: Codec,
    names: HashMap<u16, String>,
    newest: HashMap<u16, RefTime>,
}

impl Framer {
    /// A framer with `config`'s codec.
    pub fn new(config: ReceiverConfig) -> Framer {
        Framer {
            codec: Codec::new(config.codec),
            names: config.names,
            newest: HashMap::new(),
        }
    }

    /// One datagram received at `now` (reference time): the frame to publish, if any; every
    /// refusal is counted in `counters`.
    pub fn datagram(
        &mut self,
        bytes: &[u8],
        now: RefTime,
        counters: &mut ReceiverCounters,
    ) -> Option<Frame> {
        counters.datagrams += 1;
        let received = self.codec.decode(bytes, now);
        counters.decode = *self.codec.counters();
        let received = match received {
            Ok(received) => received,
            Err(error) => {
                tracing::debug!(%error, "Refused a telemetry datagram");
                return None;
            }
        };
        let sender = received.header.sender;
        let newest = self.newest.get(&sender).copied();
        let frame = match received.message {
            Message::Telemetry(telemetry) => self.frame(sender, &telemetry, newest, now),
            Message::ActuatorTelemetry(telemetry) => {
                self.actuator_frame(sender, &telemetry, newest, now)
            }
            _ => {
                counters.other_kinds += 1;
                return None;
            }
        };
        match frame {
            Some((frame, last)) => {
                self.newest.insert(sender, last);
                counters.windows += 1;
                Some(frame)
            }
            None => {
                counters.out_of_order += 1;
                None
            }
        }
    }

    /// The sender's name (its role), or `node-ID` for one not named.
    fn node_name(&self, sender: u16) -> String {
        self.names
            .get(&sender)
            .cloned()
            .unwrap_or_else(|| format!("node-{sender}"))
    }

    fn frame(
        &self,
        sender: u16,
        t: &Telemetry,
        newest: Option<RefTime>,
        now: RefTime,
    ) -> Option<(Frame, RefTime)> {
        let points: Vec<_> = t
            .points
            .iter()
            .filter(|p| newest.is_none_or(|n| p.at > n))
            .collect();
        let last = points.last()?;
        let node = self.node_name(sender);
        let seconds = |at: RefTime| seconds_since(t.epoch, at);
        let ms = |d: ncs_protocol::time::TimeDelta| d.as_nanos() as f64 / 1e6;
        let item = |at: RefTime, channels: Vec<f64>, value: serde_json::Value| Item {
            t_ns: stamp_ns(at),
            channels,
            json: Bytes::from(value.to_string()),
            label: None,
        };
        let mut topics: [Vec<Item>; TOPICS.len()] = Default::default();
        for p in &points {
            let t_s = seconds(p.at);
            if !p.y.is_empty() {
                let mut channels = p.y.clone();
                channels.extend_from_slice(&p.r);
                topics[0].push(item(
                    p.at,
                    channels,
                    json!({ "t_s": t_s, "y": p.y, "r": p.r }),
                ));
            }
            if !p.u.is_empty() {
                topics[1].push(item(p.at, p.u.clone(), json!({ "t_s": t_s, "u": p.u })));
            }
            if let (Some(sc), Some(ca)) = (p.tau_sc, p.tau_ca) {
                let (sc, ca) = (ms(sc), ms(ca));
                topics[2].push(item(
                    p.at,
                    vec![sc, ca, sc + ca],
                    json!({ "t_s": t_s, "tau_sc_ms": sc, "tau_ca_ms": ca, "rtt_ms": sc + ca }),
                ));
            }
        }
        let t_s = seconds(last.at);
        topics[3].push(item(
            last.at,
            vec![t.samples_lost as f64, t.plans_lost as f64],
            json!({ "t_s": t_s, "samples_lost": t.samples_lost, "plans_lost": t.plans_lost }),
        ));
        let h = t.health;
        let p99_us = h.lateness_p99_ns as f64 / 1e3;
        topics[4].push(item(
            last.at,
            vec![p99_us, h.deadline_misses as f64],
            json!({
                "t_s": t_s,
                "node": node,
                "lateness_p99_us": p99_us,
                "deadline_misses": h.deadline_misses,
                "sync_bound_us": h.sync_bound_ns.map(|b| b as f64 / 1e3),
            }),
        ));
        let mut law = item(last.at, Vec::new(), json!({ "t_s": t_s, "law": t.law }));
        law.label = Some(Arc::from(t.law.as_str()));
        topics[5].push(law);
        if let Some(parameters) = &t.parameters {
            let list: Vec<serde_json::Value> = parameters
                .iter()
                .map(|p| json!({ "name": p.name, "value": p.value }))
                .collect();
            topics[LAW_PARAMETERS].push(item(
                last.at,
                parameters.iter().map(|p| p.value).collect(),
                json!({ "t_s": t_s, "law": t.law, "parameters": list }),
            ));
        }
        if let Some(s) = &t.supervision {
            let mut channels = s.model.clone();
            channels.extend([
                s.refused as f64,
                s.fallbacks as f64,
                f64::from(u8::from(s.latched)),
            ]);
            topics[SUPERVISION].push(item(
                last.at,
                channels,
                json!({
                    "t_s": t_s,
                    "mode": s.mode,
                    "y_m": s.model,
                    "gains": s.gains,
                    "safety_refused": s.refused,
                    "safety_fallbacks": s.fallbacks,
                    "safety_latched": s.latched,
                }),
            ));
        }
        if !t.attributes.is_empty() {
            let outputs: Vec<serde_json::Value> = t
                .attributes
                .iter()
                .map(|a| {
                    json!({
                        "output": a.output,
                        "step_k": a.step_k,
                        "target": a.target,
                        "rise_time_s": a.rise_time_s,
                        "settling_time_s": a.settling_time_s,
                        "overshoot": a.overshoot,
                        "offset": a.offset,
                        "peak_time_s": a.peak_time_s,
                    })
                })
                .collect();
            topics[ATTRIBUTES].push(item(
                last.at,
                t.attributes
                    .iter()
                    .flat_map(|a| [a.rise_time_s, a.settling_time_s, a.overshoot, a.offset])
                    .collect(),
                json!({ "t_s": t_s, "outputs": outputs }),
            ));
        }
        Some((
            Frame {
                node,
                topics,
                received_ns: now.as_nanos(),
            },
            last.at,
        ))
    }

    fn actuator_frame(
        &self,
        sender: u16,
        t: &ActuatorTelemetry,
        newest: Option<RefTime>,
        now: RefTime,
    ) -> Option<(Frame, RefTime)> {
        let points: Vec<_> = t
            .points
            .iter()
            .filter(|p| newest.is_none_or(|n| p.at > n))
            .collect();
        let last = points.last()?;
        let node = self.node_name(sender);
        let seconds = |at: RefTime| seconds_since(t.epoch, at);
        let mut topics: [Vec<Item>; TOPICS.len()] = Default::default();
        let watchdog_left_ms = t.watchdog_left.map(|d| d.as_nanos() as f64 / 1e6);
        for p in &points {
            let (source, severity) = match p.source {
                AppliedSource::FreshSlot => ("fresh-slot", 0.0),
                AppliedSource::Hold => ("hold", 1.0),
                AppliedSource::Fallback => ("fallback", 2.0),
                AppliedSource::Safe => ("safe", 3.0),
            };
            let mut channels = p.applied.clone();
            channels.extend([severity, f64::from(p.buffer_depth), f64::from(p.steps_left)]);
            topics[ACTUATOR].push(Item {
                t_ns: stamp_ns(p.at),
                channels,
                json: Bytes::from(
                    json!({
                        "t_s": seconds(p.at),
                        "state": t.state,
                        "u": p.applied,
                        "source": source,
                        "buffer_depth": p.buffer_depth,
                        "steps_left": p.steps_left,
                        "fallback_ticks": t.fallback_ticks,
                        "hold_ticks": t.hold_ticks,
                        "underruns": t.underruns,
                        "watchdog_trips": t.watchdog_trips,
                        "watchdog_left_ms": watchdog_left_ms,
                    })
                    .to_string(),
                ),
                label: None,
            });
        }
        let h = t.health;
        let p99_us = h.lateness_p99_ns as f64 / 1e3;
        topics[HEALTH].push(Item {
            t_ns: stamp_ns(last.at),
            channels: vec![p99_us, h.deadline_misses as f64],
            json: Bytes::from(
                json!({
                    "t_s": seconds(last.at),
                    "node": node,
                    "lateness_p99_us": p99_us,
                    "deadline_misses": h.deadline_misses,
                    "sync_bound_us": h.sync_bound_ns.map(|b| b as f64 / 1e3),
                })
                .to_string(),
            ),
            label: None,
        });
        Some((
            Frame {
                node,
                topics,
                received_ns: now.as_nanos(),
            },
            last.at,
        ))
    }
}

/// Receives telemetry on `socket` until the task is dropped, publishing into `hub`. `now`
/// reads reference time (this host's `CLOCK_MONOTONIC`: the service runs on the reference
/// node's host, as for run control).
pub async fn receive(
    socket: tokio::net::UdpSocket,
    config: ReceiverConfig,
    hub: Arc<Hub>,
    now: impl Fn() -> RefTime + Send + 'static,
) {
    let mut framer = Framer::new(config);
    let mut buf = vec![0u8; ncs_protocol::BUFFER_LEN + 1];
    loop {
        let (len, from) = match socket.recv_from(&mut buf).await {
            Ok(got) => got,
            Err(error) => {
                tracing::warn!(%error, "Telemetry socket error");
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                continue;
            }
        };
        let at = now();
        let frame = {
            let Ok(mut counters) = hub.counters.lock() else {
                return;
            };
            framer.datagram(&buf[..len], at, &mut counters)
        };
        match frame {
            Some(frame) => hub.publish(frame),
            None => tracing::trace!(%from, "Telemetry datagram dropped"),
        }
    }
}

/// Binds the telemetry socket.
pub async fn bind(addr: SocketAddr) -> std::io::Result<tokio::net::UdpSocket> {
    tokio::net::UdpSocket::bind(addr).await
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use ncs_protocol::time::TimeDelta;
    use ncs_protocol::{ActuatorPoint, BUFFER_LEN, NodeHealth};

    use super::*;

    fn window(at: RefTime) -> ActuatorTelemetry {
        ActuatorTelemetry {
            epoch: at,
            state: "running".into(),
            points: vec![ActuatorPoint {
                k: 1,
                at,
                applied: vec![0.5],
                source: AppliedSource::FreshSlot,
                buffer_depth: 3,
                steps_left: 2,
            }],
            fallback_ticks: 0,
            hold_ticks: 0,
            underruns: 0,
            watchdog_trips: 0,
            watchdog_left: Some(TimeDelta::from_millis(100)),
            health: NodeHealth {
                lateness_p99_ns: 1_000,
                deadline_misses: 0,
                sync_bound_ns: None,
            },
            dropped: 0,
        }
    }

    /// The service's receiver of a run takes the actuator's own windows from the actuator,
    /// named by its role, and from no other node.
    #[test]
    fn the_receiver_of_a_run_takes_the_actuators_windows_from_the_actuator_only() {
        let exp = Experiment::from_toml_str("", "experiment.toml").unwrap();
        let key = Key::from_bytes([3; 32]);
        let config = ReceiverConfig::of_experiment(&exp, Some(key.clone()));
        let mut framer = Framer::new(config);
        let run = exp.run.effective_run_id();
        let now = RefTime::from_nanos(1_000_000_000);
        let mut counters = ReceiverCounters::default();
        let mut buf = [0u8; BUFFER_LEN];
        for (role, accepted) in [(Role::Sensor, false), (Role::Actuator, true)] {
            let mut sender = Codec::new(
                CodecConfig::new(exp.nodes.node(role).id, run)
                    .with_key(key.clone())
                    .sending(MessageKind::ActuatorTelemetry, node_id::SUPERVISOR),
            );
            let bytes = sender
                .encode(&Message::ActuatorTelemetry(window(now)), now, &mut buf)
                .unwrap();
            let frame = framer.datagram(bytes, now, &mut counters);
            assert_eq!(frame.is_some(), accepted, "{role}");
            if let Some(frame) = frame {
                assert_eq!(frame.node, "actuator");
                assert_eq!(frame.topics[ACTUATOR].len(), 1);
            }
        }
        assert_eq!((counters.datagrams, counters.windows), (2, 1));
    }
}
