//! The Wireshark dissector `tools/wireshark/ncs.lua` against this crate's encoder, the DAQ
//! crate's and the relay's hop header.
//!
//! The test writes a capture of known datagrams (every message kind of ncs with postcard's edge
//! cases: multi-byte and ten-byte varints, negative zig-zag values, wrapping offsets, a 64-step
//! plan; every DAQ request and reply; hop-header packets; and datagrams the receivers refuse,
//! one per reason), has `tshark` decode it with the dissector (`-T json`), and checks every
//! decoded field against the values that were encoded. For ncs the receivers' own decoder is
//! the oracle of what is refused and why: the dissector's `ncsp.refused` must be the text of
//! the error `decode_packet` gives for the same bytes.
//!
//! It needs Debian's `tshark`, so it is ignored in `cargo test --workspace`; `.ci/run` installs
//! tshark and runs it: `cargo test -p ncs-protocol --test wireshark -- --ignored`.

// Test helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::fs::File;
use std::net::{IpAddr, SocketAddr};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ncs_daq::wire::{Refusal, Reply, Request, encode_reply, encode_request};
use ncs_daq::{LinkKey, wire as daq};
use ncs_protocol::auth::compute_tag;
use ncs_protocol::node_id::{CLOCK_SERVER, PROBE, SUPERVISION, SUPERVISOR};
use ncs_protocol::time::{LocalTime, RefTime, TimeDelta};
use ncs_protocol::wire::{FLAG_TAG, HEADER_LEN, MAX_PACKET_LEN, TAG_LEN};
use ncs_protocol::{
    ActuatorCounters, ActuatorReport, AppliedSource, ClockReply, ClockRequest, CommandAck,
    CommandAction, CommandOutcome, ControlSequence, Envelope, Key, Message, RunControl,
    SensorSample, SeqNum, decode_packet, encode_packet,
};
use pcap_file::DataLink;
use pcap_file::pcap::{PcapHeader, PcapPacket, PcapWriter};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

const KEY: Key = Key::from_bytes([0x5a; 32]);
/// UDP ports given to the dissectors' port preferences (`-o ...udp_ports:PORT`): datagrams to
/// them are dissected whatever their first bytes, so that those the heuristics leave alone
/// (bad magic, another version, reserved DAQ flags) are shown too.
const NCS_PORT: u16 = 47000;
const DAQ_PORT: u16 = 47001;
const HOP_PORT: u16 = 47002;
/// Ports of the datagrams the heuristics find.
const NODE_A: u16 = 47010;
const NODE_B: u16 = 47011;
const DAQ_SERVER: u16 = 47100;
const DAQ_CLIENT: u16 = 47101;
const RELAY_A: u16 = 47200;
const RELAY_B: u16 = 47201;
/// `_ws.expert.group` of Wireshark's "Malformed" group (PI_MALFORMED).
const GROUP_MALFORMED: &str = "117440512";

/// What tshark should show of a field: an exact text, or a double (Wireshark prints doubles
/// with 15 significant digits, `%.15g`).
#[derive(Debug, Clone)]
enum Want {
    Text(String),
    F64(f64),
}

fn t<T: ToString>(value: T) -> Want {
    Want::Text(value.to_string())
}

fn d(value: f64) -> Want {
    Want::F64(value)
}

fn f64s(values: &[f64]) -> Vec<Want> {
    values.iter().map(|&v| Want::F64(v)).collect()
}

fn matches(shown: &str, want: &Want) -> bool {
    match want {
        Want::Text(text) => shown == text,
        Want::F64(v) => {
            let Ok(got) = shown.parse::<f64>() else {
                return false;
            };
            if v.is_nan() {
                return got.is_nan();
            }
            let rounded: f64 = format!("{v:.14e}").parse().unwrap();
            got == rounded && got.is_sign_negative() == v.is_sign_negative()
        }
    }
}

/// One datagram of the capture and what the dissectors must show of it.
#[derive(Debug)]
struct Case {
    name: String,
    src_port: u16,
    dst_port: u16,
    payload: Vec<u8>,
    /// (layer, field) -> every value of that field in the layer, in order.
    fields: Vec<(&'static str, &'static str, Vec<Want>)>,
    /// (layer, field) that must not appear.
    absent: Vec<(&'static str, &'static str)>,
    /// The layer's `refused` text, or None for a datagram the receivers take.
    refused: Option<(&'static str, String)>,
    /// Whether a "Malformed" expert info is expected (a refusal of a well-formed datagram,
    /// the plant's refusal of a non-finite write, is not one).
    malformed: bool,
}

impl Case {
    fn new(name: impl Into<String>, ports: (u16, u16), payload: Vec<u8>) -> Case {
        Case {
            name: name.into(),
            src_port: ports.0,
            dst_port: ports.1,
            payload,
            fields: Vec::new(),
            absent: Vec::new(),
            refused: None,
            malformed: false,
        }
    }

    fn field(mut self, layer: &'static str, field: &'static str, values: Vec<Want>) -> Case {
        self.fields.push((layer, field, values));
        self
    }

    fn absent(mut self, layer: &'static str, fields: &[&'static str]) -> Case {
        self.absent.extend(fields.iter().map(|&f| (layer, f)));
        self
    }

    fn refused(mut self, layer: &'static str, reason: impl Into<String>) -> Case {
        self.refused = Some((layer, reason.into()));
        self.malformed = true;
        self
    }
}

// ------------------------------------------------------------------------------------- ncs

fn envelope(sender: u16, destination: u16, seq: u32, timestamp: i64) -> Envelope {
    Envelope {
        sender,
        destination,
        run_id: 0x2026_1212,
        seq: SeqNum(seq),
        timestamp: RefTime::from_nanos(timestamp),
    }
}

fn encode(envelope: &Envelope, message: &Message, key: Option<&Key>) -> Vec<u8> {
    let mut buf = [0u8; MAX_PACKET_LEN];
    let n = encode_packet(envelope, message, key, &mut buf).unwrap();
    buf[..n].to_vec()
}

fn node_name(id: u16) -> Option<&'static str> {
    match id {
        CLOCK_SERVER => Some("clock server"),
        SUPERVISION => Some("supervisor node"),
        SUPERVISOR => Some("supervisor"),
        PROBE => Some("probe"),
        _ => None,
    }
}

/// Every field the dissector shows for `message` in `envelope`, computed from the values (not
/// from the bytes): the header, then the body as `docs/protocol.md` lays it out.
fn ncs_fields(case: Case, envelope: &Envelope, message: &Message, tagged: bool) -> Case {
    const L: &str = "ncsp";
    let h = envelope.timestamp.as_nanos();
    // The receivers' offset arithmetic: modulo 2^64.
    let offset = |t: i64| t.wrapping_sub(h);
    let kind = message.kind().as_u8();
    let body_len = encode(envelope, message, None).len() - HEADER_LEN;
    let mut case = case
        .field(L, "ncsp.magic", vec![t("NC")])
        .field(L, "ncsp.version", vec![t(ncs_protocol::wire::VERSION)])
        .field(L, "ncsp.kind", vec![t(format!("0x{kind:02x}"))])
        .field(
            L,
            "ncsp.flags",
            vec![t(if tagged { "0x01" } else { "0x00" })],
        )
        .field(L, "ncsp.flags.tag", vec![t(u8::from(tagged))])
        .field(L, "ncsp.flags.reserved", vec![t("0x00")])
        .field(L, "ncsp.sender", vec![t(envelope.sender)])
        .field(L, "ncsp.destination", vec![t(envelope.destination)])
        .field(
            L,
            "ncsp.run_id",
            vec![t(format!("0x{:08x}", envelope.run_id))],
        )
        .field(L, "ncsp.seq", vec![t(envelope.seq.0)])
        .field(L, "ncsp.send_time", vec![t(h)])
        .field(L, "ncsp.body_len", vec![t(body_len)])
        .absent(L, &["ncsp.refused", "ncsp.undecoded"]);
    for (field, id) in [
        ("ncsp.sender.name", envelope.sender),
        ("ncsp.destination.name", envelope.destination),
    ] {
        case = match node_name(id) {
            Some(name) => case.field(L, field, vec![t(name)]),
            None => case.absent(L, &[field]),
        };
    }
    case = if tagged {
        let packet = encode(envelope, message, Some(&KEY));
        let tag: Vec<String> = packet[packet.len() - TAG_LEN..]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        case.field(L, "ncsp.tag", vec![t(tag.join(":"))])
    } else {
        case.absent(L, &["ncsp.tag"])
    };
    match message {
        Message::SensorSample(s) => {
            let at = s.sampled_at.as_nanos();
            let case = case
                .field(L, "ncsp.sensor.k", vec![t(s.k)])
                .field(L, "ncsp.sensor.sampled_offset", vec![t(offset(at))])
                .field(L, "ncsp.sensor.sampled_at", vec![t(at)])
                .field(L, "ncsp.sensor.outputs", vec![t(s.outputs.len())])
                .field(L, "ncsp.sensor.output", f64s(&s.outputs))
                .field(
                    L,
                    "ncsp.sensor.relayed_present",
                    vec![t(u8::from(s.actuator.is_some()))],
                );
            match &s.actuator {
                Some(r) => {
                    let case = case
                        .field(L, "ncsp.sensor.relayed.step", vec![t(r.step)])
                        .field(
                            L,
                            "ncsp.sensor.relayed.applied_count",
                            vec![t(r.applied.len())],
                        )
                        .field(L, "ncsp.sensor.relayed.applied", f64s(&r.applied))
                        .field(
                            L,
                            "ncsp.sensor.relayed.tau_ca_present",
                            vec![t(u8::from(r.tau_ca.is_some()))],
                        );
                    match r.tau_ca {
                        Some(tau) => {
                            case.field(L, "ncsp.sensor.relayed.tau_ca", vec![t(tau.as_nanos())])
                        }
                        None => case.absent(L, &["ncsp.sensor.relayed.tau_ca"]),
                    }
                }
                None => case.absent(
                    L,
                    &["ncsp.sensor.relayed.step", "ncsp.sensor.relayed.applied"],
                ),
            }
        }
        Message::ControlSequence(p) => {
            let m = usize::from(p.inputs_per_step);
            let steps = p.inputs.len() / m;
            case.field(L, "ncsp.plan.computed_at", vec![t(p.computed_at)])
                .field(L, "ncsp.plan.lead", vec![t(p.first_step - p.computed_at)])
                .field(L, "ncsp.plan.first_step", vec![t(p.first_step)])
                .field(L, "ncsp.plan.inputs_per_step", vec![t(m)])
                .field(L, "ncsp.plan.values", vec![t(p.inputs.len())])
                .field(L, "ncsp.plan.steps", vec![t(steps)])
                .field(
                    L,
                    "ncsp.plan.step",
                    (0..steps as u64).map(|j| t(p.first_step + j)).collect(),
                )
                .field(L, "ncsp.plan.input", f64s(&p.inputs))
        }
        Message::ActuatorReport(r) => {
            let source = match r.source {
                AppliedSource::FreshSlot => 0,
                AppliedSource::Hold => 1,
                AppliedSource::Fallback => 2,
                AppliedSource::Safe => 3,
            };
            let mut case = case
                .field(L, "ncsp.report.step", vec![t(r.step)])
                .field(L, "ncsp.report.applied_count", vec![t(r.applied.len())])
                .field(L, "ncsp.report.applied", f64s(&r.applied))
                .field(L, "ncsp.report.source", vec![t(source)])
                .field(
                    L,
                    "ncsp.report.newest_plan_present",
                    vec![t(u8::from(r.newest_plan.is_some()))],
                )
                .field(
                    L,
                    "ncsp.report.tau_ca_present",
                    vec![t(u8::from(r.tau_ca.is_some()))],
                )
                .field(L, "ncsp.report.buffer_depth", vec![t(r.buffer_depth)])
                .field(
                    L,
                    "ncsp.report.plans_received",
                    vec![t(r.counters.plans_received)],
                )
                .field(
                    L,
                    "ncsp.report.plans_discarded",
                    vec![t(r.counters.plans_discarded)],
                )
                .field(
                    L,
                    "ncsp.report.slots_missed",
                    vec![t(r.counters.slots_missed)],
                );
            case = match r.newest_plan {
                Some(plan) => case.field(L, "ncsp.report.newest_plan", vec![t(plan)]),
                None => case.absent(L, &["ncsp.report.newest_plan"]),
            };
            match r.tau_ca {
                Some(tau) => case.field(L, "ncsp.report.tau_ca", vec![t(tau.as_nanos())]),
                None => case.absent(L, &["ncsp.report.tau_ca"]),
            }
        }
        Message::ClockRequest(r) => case.field(L, "ncsp.clock.t1", vec![t(r.t1.as_nanos())]),
        Message::ClockReply(r) => {
            let (t2, t3) = (r.t2.as_nanos(), r.t3.as_nanos());
            case.field(L, "ncsp.clock.t1", vec![t(r.t1.as_nanos())])
                .field(L, "ncsp.clock.t2_offset", vec![t(offset(t2))])
                .field(L, "ncsp.clock.t2", vec![t(t2)])
                .field(L, "ncsp.clock.t3_offset", vec![t(offset(t3))])
                .field(L, "ncsp.clock.t3", vec![t(t3)])
        }
        Message::RunControlAck(m) => {
            let case = case.field(L, "ncsp.run_ack.seq", vec![t(m.seq.0)]).field(
                L,
                "ncsp.run_ack.state",
                vec![t(m.state as u32)],
            );
            let case = ncs_fields_of_run_control(case, &m.command);
            match &m.outcome {
                CommandOutcome::Applied => case
                    .field(L, "ncsp.ack.outcome", vec![t(0)])
                    .absent(L, &["ncsp.ack.reason"]),
                CommandOutcome::Refused { reason } => case
                    .field(L, "ncsp.ack.outcome", vec![t(1)])
                    .field(L, "ncsp.ack.reason", vec![t(reason)]),
            }
        }
        Message::RunControl(command) => ncs_fields_of_run_control(case, command),
        Message::Command(m) => {
            let case = case.field(L, "ncsp.command.id", vec![t(m.id)]);
            let all = [
                "ncsp.command.name",
                "ncsp.command.value",
                "ncsp.command.mode",
                "ncsp.command.strategy",
                "ncsp.command.references",
                "ncsp.command.reference",
                "ncsp.command.channel",
                "ncsp.command.gain",
            ];
            let (index, shown): (u32, Vec<&str>) = match &m.action {
                CommandAction::SetParameter { .. } => (0, vec![all[0], all[1]]),
                CommandAction::SetControlMode { .. } => (1, vec![all[2]]),
                CommandAction::SetLaw { .. } => (2, vec![all[3]]),
                CommandAction::SetReference { .. } => (3, vec![all[4], all[5]]),
                CommandAction::Rearm => (4, vec![]),
                CommandAction::SetGains { .. } => (5, vec![all[6], all[7]]),
            };
            let absent: Vec<&'static str> =
                all.into_iter().filter(|f| !shown.contains(f)).collect();
            let case = case
                .field(L, "ncsp.command.action", vec![t(index)])
                .absent(L, &absent);
            match &m.action {
                CommandAction::SetParameter { name, value } => case
                    .field(L, "ncsp.command.name", vec![t(name)])
                    .field(L, "ncsp.command.value", f64s(&[*value])),
                CommandAction::SetControlMode { mode } => {
                    case.field(L, "ncsp.command.mode", vec![t(mode)])
                }
                CommandAction::SetLaw { strategy } => {
                    case.field(L, "ncsp.command.strategy", vec![t(strategy)])
                }
                CommandAction::SetReference { values } => case
                    .field(L, "ncsp.command.references", vec![t(values.len())])
                    .field(L, "ncsp.command.reference", f64s(values)),
                CommandAction::Rearm => case,
                CommandAction::SetGains {
                    channel,
                    kp,
                    ki,
                    kd,
                } => case
                    .field(L, "ncsp.command.channel", vec![t(channel)])
                    .field(L, "ncsp.command.gain", f64s(&[*kp, *ki, *kd])),
            }
        }
        Message::CommandAck(m) => {
            let case = case.field(L, "ncsp.ack.id", vec![t(m.id)]);
            let case = match m.effective_tick {
                Some(k) => case.field(L, "ncsp.ack.effective_tick", vec![t(k)]),
                None => case.absent(L, &["ncsp.ack.effective_tick"]),
            };
            match &m.outcome {
                CommandOutcome::Applied => case
                    .field(L, "ncsp.ack.outcome", vec![t(0)])
                    .absent(L, &["ncsp.ack.reason"]),
                CommandOutcome::Refused { reason } => case
                    .field(L, "ncsp.ack.outcome", vec![t(1)])
                    .field(L, "ncsp.ack.reason", vec![t(reason)]),
            }
        }
        Message::Telemetry(m) => {
            let epoch = m.epoch.as_nanos();
            let ks: Vec<Want> = m.points.iter().map(|p| t(p.k)).collect();
            let ats: Vec<Want> = m.points.iter().map(|p| t(p.at.as_nanos())).collect();
            let ys: Vec<Want> = m.points.iter().flat_map(|p| p.y.iter().map(t)).collect();
            let case = case
                .field(L, "ncsp.telemetry.epoch_offset", vec![t(offset(epoch))])
                .field(L, "ncsp.telemetry.epoch", vec![t(epoch)])
                .field(L, "ncsp.telemetry.law", vec![t(&m.law)])
                .field(L, "ncsp.telemetry.points", vec![t(m.points.len())])
                .field(L, "ncsp.telemetry.point.k", ks)
                .field(L, "ncsp.telemetry.point.at", ats)
                .field(L, "ncsp.telemetry.point.y", ys)
                .field(L, "ncsp.telemetry.samples_lost", vec![t(m.samples_lost)])
                .field(L, "ncsp.telemetry.plans_lost", vec![t(m.plans_lost)])
                .field(
                    L,
                    "ncsp.telemetry.deadline_misses",
                    vec![t(m.health.deadline_misses)],
                )
                .field(L, "ncsp.telemetry.dropped", vec![t(m.dropped)]);
            let case = match &m.parameters {
                Some(ps) => case
                    .field(L, "ncsp.telemetry.parameters", vec![t(ps.len())])
                    .field(
                        L,
                        "ncsp.telemetry.parameter.name",
                        ps.iter().map(|p| t(&p.name)).collect(),
                    )
                    .field(
                        L,
                        "ncsp.telemetry.parameter.value",
                        ps.iter().map(|p| d(p.value)).collect(),
                    ),
                None => case.absent(L, &["ncsp.telemetry.parameters"]),
            };
            let case = match &m.supervision {
                Some(s) => case
                    .field(
                        L,
                        "ncsp.telemetry.supervision.mode",
                        s.mode.iter().map(t).collect(),
                    )
                    .field(L, "ncsp.telemetry.supervision.model", f64s(&s.model))
                    .field(
                        L,
                        "ncsp.telemetry.supervision.gain",
                        f64s(s.gains.as_flattened()),
                    )
                    .field(L, "ncsp.telemetry.supervision.refused", vec![t(s.refused)])
                    .field(
                        L,
                        "ncsp.telemetry.supervision.fallbacks",
                        vec![t(s.fallbacks)],
                    )
                    .field(
                        L,
                        "ncsp.telemetry.supervision.latched",
                        vec![t(u8::from(s.latched))],
                    ),
                None => case.absent(L, &["ncsp.telemetry.supervision.refused"]),
            };
            if m.attributes.is_empty() {
                case.absent(L, &["ncsp.telemetry.attributes.output"])
            } else {
                case.field(
                    L,
                    "ncsp.telemetry.attributes.output",
                    m.attributes.iter().map(|a| t(a.output)).collect(),
                )
                .field(
                    L,
                    "ncsp.telemetry.attributes.step_k",
                    m.attributes.iter().map(|a| t(a.step_k)).collect(),
                )
                .field(
                    L,
                    "ncsp.telemetry.attributes.value",
                    m.attributes
                        .iter()
                        .flat_map(|a| {
                            [
                                a.target,
                                a.rise_time_s,
                                a.settling_time_s,
                                a.overshoot,
                                a.offset,
                            ]
                        })
                        .map(d)
                        .collect(),
                )
                .field(
                    L,
                    "ncsp.telemetry.attributes.peak_time",
                    m.attributes
                        .iter()
                        .filter_map(|a| a.peak_time_s)
                        .map(d)
                        .collect(),
                )
            }
        }
        Message::ActuatorTelemetry(m) => {
            let epoch = m.epoch.as_nanos();
            let case = case
                .field(
                    L,
                    "ncsp.actuator_telemetry.epoch_offset",
                    vec![t(offset(epoch))],
                )
                .field(L, "ncsp.actuator_telemetry.epoch", vec![t(epoch)])
                .field(L, "ncsp.actuator_telemetry.state", vec![t(&m.state)])
                .field(L, "ncsp.actuator_telemetry.points", vec![t(m.points.len())])
                .field(
                    L,
                    "ncsp.actuator_telemetry.point.k",
                    m.points.iter().map(|p| t(p.k)).collect(),
                )
                .field(
                    L,
                    "ncsp.actuator_telemetry.point.at",
                    m.points.iter().map(|p| t(p.at.as_nanos())).collect(),
                )
                .field(
                    L,
                    "ncsp.actuator_telemetry.point.applied",
                    m.points
                        .iter()
                        .flat_map(|p| p.applied.iter().map(|v| d(*v)))
                        .collect(),
                )
                .field(
                    L,
                    "ncsp.actuator_telemetry.point.source",
                    m.points.iter().map(|p| t(p.source as u8)).collect(),
                )
                .field(
                    L,
                    "ncsp.actuator_telemetry.point.buffer_depth",
                    m.points.iter().map(|p| t(p.buffer_depth)).collect(),
                )
                .field(
                    L,
                    "ncsp.actuator_telemetry.point.steps_left",
                    m.points.iter().map(|p| t(p.steps_left)).collect(),
                )
                .field(
                    L,
                    "ncsp.actuator_telemetry.fallback_ticks",
                    vec![t(m.fallback_ticks)],
                )
                .field(
                    L,
                    "ncsp.actuator_telemetry.hold_ticks",
                    vec![t(m.hold_ticks)],
                )
                .field(L, "ncsp.actuator_telemetry.underruns", vec![t(m.underruns)])
                .field(
                    L,
                    "ncsp.actuator_telemetry.watchdog_trips",
                    vec![t(m.watchdog_trips)],
                )
                .field(
                    L,
                    "ncsp.actuator_telemetry.lateness_p99",
                    vec![t(m.health.lateness_p99_ns)],
                )
                .field(
                    L,
                    "ncsp.actuator_telemetry.deadline_misses",
                    vec![t(m.health.deadline_misses)],
                )
                .field(L, "ncsp.actuator_telemetry.dropped", vec![t(m.dropped)]);
            match m.watchdog_left {
                Some(left) => case.field(
                    L,
                    "ncsp.actuator_telemetry.watchdog_left",
                    vec![t(left.as_nanos())],
                ),
                None => case.absent(L, &["ncsp.actuator_telemetry.watchdog_left"]),
            }
        }
        Message::ServoState(m) => {
            let channels = m.ticks.iter().flat_map(|tick| tick.channels.iter());
            let ks: Vec<Want> = m.ticks.iter().map(|tick| t(tick.k)).collect();
            let widths: Vec<Want> = m.ticks.iter().map(|tick| t(tick.channels.len())).collect();
            let rs: Vec<f64> = channels.clone().map(|c| c.r).collect();
            let ys: Vec<f64> = channels.clone().map(|c| c.y).collect();
            let y_ms: Vec<f64> = channels.clone().filter_map(|c| c.y_m).collect();
            let gains: Vec<f64> = channels.clone().flat_map(|c| c.gains).collect();
            let mrfc: Vec<Want> = channels.map(|c| t(u8::from(c.mrfc))).collect();
            case.field(L, "ncsp.servo.ticks", vec![t(m.ticks.len())])
                .field(L, "ncsp.servo.k", ks)
                .field(L, "ncsp.servo.channels", widths)
                .field(L, "ncsp.servo.r", f64s(&rs))
                .field(L, "ncsp.servo.y", f64s(&ys))
                .field(L, "ncsp.servo.y_m", f64s(&y_ms))
                .field(L, "ncsp.servo.gain", f64s(&gains))
                .field(L, "ncsp.servo.mrfc", mrfc)
        }
    }
}

/// The RunControl fields, of a RunControl or of the command a RunControlAck answers.
fn ncs_fields_of_run_control(case: Case, command: &RunControl) -> Case {
    const L: &str = "ncsp";
    match *command {
        RunControl::Start { epoch, period } => case
            .field(L, "ncsp.run.command", vec![t(0)])
            .field(L, "ncsp.run.epoch", vec![t(epoch.as_nanos())])
            .field(L, "ncsp.run.period", vec![t(period.as_nanos())]),
        other => {
            let index = match other {
                RunControl::Stop => 1,
                RunControl::Hold => 2,
                RunControl::EmergencyStop => 3,
                _ => 4,
            };
            case.field(L, "ncsp.run.command", vec![t(index)])
                .absent(L, &["ncsp.run.epoch", "ncsp.run.period"])
        }
    }
}

fn ncs_case(name: &str, envelope: Envelope, message: Message, key: Option<&Key>) -> Case {
    let payload = encode(&envelope, &message, key);
    // The encoder's own decoder takes it back: a valid packet.
    assert_eq!(decode_packet(&payload, key).unwrap().1, message, "{name}");
    let case = Case::new(name, (NODE_A, NODE_B), payload);
    ncs_fields(case, &envelope, &message, key.is_some())
}

/// A datagram that the receivers refuse, with the reason their decoder gives
/// ([`ncs_verdict`]).
fn refused_ncs(name: &str, ports: (u16, u16), mut bytes: Vec<u8>) -> Case {
    let reason = ncs_verdict(&mut bytes).expect(name);
    Case::new(name, ports, bytes).refused("ncsp", reason)
}

/// The receivers' verdict on an ncs datagram: their decoder's error, or None if they take it.
/// A datagram whose flags announce a tag, and that can hold one, is tagged first (over the
/// bytes as they are), so that the checks behind the tag see it.
fn ncs_verdict(bytes: &mut [u8]) -> Option<String> {
    let tagged = bytes.get(4).is_some_and(|f| f & FLAG_TAG != 0);
    let key = (tagged && bytes.len() >= HEADER_LEN + TAG_LEN).then_some(&KEY);
    if let Some(key) = key {
        let end = bytes.len() - TAG_LEN;
        let tag = compute_tag(key, &bytes[..end]);
        bytes[end..].copy_from_slice(&tag);
    }
    decode_packet(bytes, key).err().map(|e| e.to_string())
}

fn sample(k: u64, sampled_at: i64, outputs: Vec<f64>) -> Message {
    SensorSample {
        k,
        sampled_at: RefTime::from_nanos(sampled_at),
        outputs,
        actuator: None,
    }
    .into()
}

const H: i64 = 10_000_000_000;

fn ncs_cases() -> Vec<Case> {
    let mut cases = Vec::new();
    // SensorSample: the vector of docs/protocol.md (2-byte varint k, negative offset).
    cases.push(ncs_case(
        "sensor sample, tagged",
        envelope(2, 3, 7, H),
        sample(1000, H - 2500, vec![12.5, -3.25]),
        Some(&KEY),
    ));
    // Ten-byte varints (k = 2^64 - 1; the offset from a negative send time to i64::MIN wraps),
    // sixteen outputs, doubles that need 17 digits, -0 and the extremes.
    cases.push(ncs_case(
        "sensor sample, extremes",
        envelope(2, 3, u32::MAX, -5),
        sample(
            u64::MAX,
            i64::MIN,
            vec![
                0.1,
                1.0 / 3.0,
                1e300,
                -0.0,
                5e-324,
                f64::MAX,
                f64::MIN,
                f64::MIN_POSITIVE,
                f64::EPSILON,
                -1.5e-7,
                123_456_789.123,
                9_007_199_254_740_993.0,
                -2.0,
                0.0,
                std::f64::consts::PI,
                -std::f64::consts::E,
            ],
        ),
        None,
    ));
    cases.push(ncs_case(
        "sensor sample, no outputs, offset +i64::MAX",
        envelope(2, 3, 0, i64::MIN),
        sample(0, -1, Vec::new()),
        Some(&KEY),
    ));
    // ControlSequence: 64 steps of 2 inputs (the longest plan), a 3-byte lead (u16::MAX) and a
    // multi-byte computed_at.
    let inputs: Vec<f64> = (0..128).map(|i| f64::from(i) * 0.25 - 16.0).collect();
    let steps: Vec<&[f64]> = inputs.chunks(2).collect();
    cases.push(ncs_case(
        "sensor sample relaying an actuator report",
        envelope(2, 3, 7, H),
        SensorSample {
            k: 1000,
            sampled_at: RefTime::from_nanos(H - 2500),
            outputs: vec![12.5, -3.25],
            actuator: Some(ncs_protocol::RelayedReport {
                step: 999,
                applied: vec![0.25, -0.5],
                tau_ca: Some(TimeDelta::from_micros(-300)),
            }),
        }
        .into(),
        Some(&KEY),
    ));
    cases.push(ncs_case(
        "plan, 64 steps of 2",
        envelope(3, 4, 1 << 20, H),
        ControlSequence::from_steps(1 << 35, (1 << 35) + 65_535, &steps).into(),
        Some(&KEY),
    ));
    cases.push(ncs_case(
        "plan, one step of 8",
        envelope(3, 4, 1, H),
        ControlSequence::from_steps(
            u64::MAX,
            u64::MAX,
            &[&[1.0, -1.0, 2.0, -2.0, 0.5, -0.5, 1e-9, -1e9]],
        )
        .into(),
        None,
    ));
    // ActuatorReport: every option present and absent, every source, counters at the ends.
    cases.push(ncs_case(
        "actuator report, safe, all present",
        envelope(4, 3, 99, H),
        ActuatorReport {
            step: 1002,
            applied: vec![0.5, -0.5],
            source: AppliedSource::Safe,
            newest_plan: Some(u64::MAX),
            tau_ca: Some(TimeDelta::from_nanos(-1)),
            buffer_depth: u32::MAX,
            counters: ActuatorCounters {
                plans_received: u64::MAX,
                plans_discarded: 128,
                slots_missed: 0,
            },
        }
        .into(),
        Some(&KEY),
    ));
    for (i, source) in [
        AppliedSource::FreshSlot,
        AppliedSource::Hold,
        AppliedSource::Fallback,
    ]
    .into_iter()
    .enumerate()
    {
        cases.push(ncs_case(
            &format!("actuator report, source {i}, options absent"),
            envelope(4, 3, 100 + i as u32, H),
            ActuatorReport {
                step: 0,
                applied: Vec::new(),
                source,
                newest_plan: None,
                tau_ca: None,
                buffer_depth: 0,
                counters: ActuatorCounters::default(),
            }
            .into(),
            None,
        ));
    }
    cases.push(ncs_case(
        "actuator report, plan only",
        envelope(4, 3, 104, H),
        ActuatorReport {
            step: 5,
            applied: vec![1.0; 8],
            source: AppliedSource::FreshSlot,
            newest_plan: Some(4),
            tau_ca: Some(TimeDelta::from_nanos(17_000_000)),
            buffer_depth: 3,
            counters: ActuatorCounters {
                plans_received: 300,
                plans_discarded: 1,
                slots_missed: 2,
            },
        }
        .into(),
        Some(&KEY),
    ));
    // Clock synchronisation, between a probe and the clock server: negative and extreme t1.
    cases.push(ncs_case(
        "clock request",
        envelope(PROBE, CLOCK_SERVER, 1, 0),
        ClockRequest {
            t1: LocalTime::from_nanos(-123_456_789),
        }
        .into(),
        Some(&KEY),
    ));
    cases.push(ncs_case(
        "clock request, i64::MIN",
        envelope(1, CLOCK_SERVER, 2, 0),
        ClockRequest {
            t1: LocalTime::from_nanos(i64::MIN),
        }
        .into(),
        None,
    ));
    cases.push(ncs_case(
        "clock reply",
        envelope(CLOCK_SERVER, PROBE, 1, H),
        ClockReply {
            t1: LocalTime::from_nanos(i64::MAX),
            t2: RefTime::from_nanos(H - 100),
            t3: RefTime::from_nanos(H + 7),
        }
        .into(),
        Some(&KEY),
    ));
    // RunControl from the supervisor: every command.
    cases.push(ncs_case(
        "run control start",
        envelope(SUPERVISOR, 2, 1, H),
        RunControl::Start {
            epoch: RefTime::from_nanos(20_000_000_000),
            period: TimeDelta::from_millis(10),
        }
        .into(),
        Some(&KEY),
    ));
    for (i, command) in [
        RunControl::Stop,
        RunControl::Hold,
        RunControl::EmergencyStop,
        RunControl::Resume,
    ]
    .into_iter()
    .enumerate()
    {
        cases.push(ncs_case(
            &format!("run control {command:?}"),
            envelope(SUPERVISOR, 1 + i as u16, 2 + i as u32, H),
            command.into(),
            if i % 2 == 0 { Some(&KEY) } else { None },
        ));
    }
    // Supervisory commands to the controller, every action, and their acknowledgements.
    for (i, action) in [
        CommandAction::SetParameter {
            name: "kp[1]".into(),
            value: -0.125,
        },
        CommandAction::SetControlMode { mode: 4 },
        CommandAction::SetLaw {
            strategy: "gpc-ncs".into(),
        },
        CommandAction::SetReference {
            values: vec![12.5, -3.0],
        },
        CommandAction::Rearm,
        CommandAction::SetGains {
            channel: 1,
            kp: 4.3,
            ki: 0.077,
            kd: -2.25,
        },
    ]
    .into_iter()
    .enumerate()
    {
        cases.push(ncs_case(
            &format!("command {}", action.name()),
            envelope(SUPERVISOR, 3, 40 + i as u32, H),
            ncs_protocol::Command {
                id: 200_000 + i as u32,
                action,
            }
            .into(),
            if i % 2 == 0 { Some(&KEY) } else { None },
        ));
    }
    for (i, (effective_tick, outcome)) in [
        (Some(u64::MAX), CommandOutcome::Applied),
        (
            None,
            CommandOutcome::refused("kp = 99: expected a finite value from 0 to 10"),
        ),
    ]
    .into_iter()
    .enumerate()
    {
        cases.push(ncs_case(
            &format!("command ack {i}"),
            envelope(3, SUPERVISOR, 50 + i as u32, H),
            CommandAck {
                id: 7 + i as u32,
                effective_tick,
                outcome,
            }
            .into(),
            Some(&KEY),
        ));
    }
    // Run-control acknowledgements from the actuator and the controller.
    for (i, (command, state, outcome)) in [
        (
            RunControl::Start {
                epoch: RefTime::from_nanos(H + 1_000_000_000),
                period: TimeDelta::from_millis(10),
            },
            ncs_protocol::NodeRunState::Running,
            CommandOutcome::Applied,
        ),
        (
            RunControl::Hold,
            ncs_protocol::NodeRunState::Idle,
            CommandOutcome::refused("hold refused: only a running controller can hold"),
        ),
    ]
    .into_iter()
    .enumerate()
    {
        cases.push(ncs_case(
            &format!("run-control ack {i}"),
            envelope(3 + i as u16, SUPERVISOR, 60 + i as u32, H),
            ncs_protocol::RunControlAck {
                seq: SeqNum(900 + i as u32),
                command,
                state,
                outcome,
            }
            .into(),
            Some(&KEY),
        ));
    }
    // Telemetry from the controller to the supervisor (the web service).
    cases.push(ncs_case(
        "telemetry",
        envelope(3, SUPERVISOR, 9, H),
        ncs_protocol::Telemetry {
            epoch: RefTime::from_nanos(H - 5_000_000_000),
            law: "gpc-ncs".into(),
            points: vec![
                ncs_protocol::TelemetryPoint {
                    k: 499,
                    at: RefTime::from_nanos(H - 10_000_000),
                    y: vec![9.5, -0.25],
                    r: vec![10.0, 0.0],
                    u: vec![0.5, -1.5],
                    tau_sc: Some(TimeDelta::from_micros(20_500)),
                    tau_ca: None,
                },
                ncs_protocol::TelemetryPoint {
                    k: 500,
                    at: RefTime::from_nanos(H),
                    y: vec![10.5, 0.25],
                    r: vec![10.0, 0.0],
                    u: vec![],
                    tau_sc: None,
                    tau_ca: Some(TimeDelta::from_micros(17_000)),
                },
            ],
            samples_lost: 3,
            plans_lost: 4,
            health: ncs_protocol::NodeHealth {
                lateness_p99_ns: 520_000,
                deadline_misses: 0,
                sync_bound_ns: Some(7_000),
            },
            dropped: 2,
            parameters: None,
            supervision: None,
            attributes: Vec::new(),
        }
        .into(),
        Some(&KEY),
    ));
    // The servo's window: its parameters, supervision and attributes.
    cases.push(ncs_case(
        "telemetry of the law's state",
        envelope(3, SUPERVISOR, 10, H),
        ncs_protocol::Telemetry {
            epoch: RefTime::from_nanos(H - 5_000_000_000),
            law: "servo".into(),
            points: vec![ncs_protocol::TelemetryPoint {
                k: 500,
                at: RefTime::from_nanos(H),
                y: vec![10.5],
                r: vec![10.0],
                u: vec![0.5],
                tau_sc: None,
                tau_ca: None,
            }],
            samples_lost: 0,
            plans_lost: 0,
            health: ncs_protocol::NodeHealth::default(),
            dropped: 0,
            parameters: Some(vec![
                ncs_protocol::LawParameter {
                    name: "kp".into(),
                    value: 2.5,
                },
                ncs_protocol::LawParameter {
                    name: "ki".into(),
                    value: -0.125,
                },
            ]),
            supervision: Some(ncs_protocol::SupervisionState {
                mode: vec![2],
                model: vec![9.75],
                gains: vec![[2.5, -0.125, 0.0]],
                refused: 300,
                fallbacks: 1,
                latched: true,
            }),
            attributes: vec![
                ncs_protocol::OutputAttributes {
                    output: 0,
                    step_k: 400,
                    target: 10.0,
                    rise_time_s: 0.35,
                    settling_time_s: 1.25,
                    overshoot: 0.0625,
                    offset: -0.001,
                    peak_time_s: Some(0.5),
                },
                ncs_protocol::OutputAttributes {
                    output: 1,
                    step_k: 401,
                    target: -1.0,
                    rise_time_s: 0.5,
                    settling_time_s: 0.0,
                    overshoot: 0.0,
                    offset: 0.0,
                    peak_time_s: None,
                },
            ],
        }
        .into(),
        Some(&KEY),
    ));
    // The actuator's telemetry to the supervisor.
    cases.push(ncs_case(
        "actuator telemetry",
        envelope(4, SUPERVISOR, 11, H),
        ncs_protocol::ActuatorTelemetry {
            epoch: RefTime::from_nanos(H - 5_000_000_000),
            state: "safe-watchdog".into(),
            points: vec![
                ncs_protocol::ActuatorPoint {
                    k: 499,
                    at: RefTime::from_nanos(H - 10_000_000),
                    applied: vec![0.5, -1.5],
                    source: AppliedSource::Fallback,
                    buffer_depth: 0,
                    steps_left: 0,
                },
                ncs_protocol::ActuatorPoint {
                    k: 500,
                    at: RefTime::from_nanos(H),
                    applied: vec![0.0, 0.0],
                    source: AppliedSource::Safe,
                    buffer_depth: 300,
                    steps_left: 2,
                },
            ],
            fallback_ticks: 12,
            hold_ticks: 1,
            underruns: 13,
            watchdog_trips: 1,
            watchdog_left: Some(TimeDelta::from_millis(-20)),
            health: ncs_protocol::NodeHealth {
                lateness_p99_ns: 520_000,
                deadline_misses: 3,
                sync_bound_ns: None,
            },
            dropped: 0,
        }
        .into(),
        Some(&KEY),
    ));
    // The servo's state from the controller to the supervisor node: two ticks, two channels,
    // one without the reference model's output.
    let channel = |y: f64, y_m: Option<f64>, mrfc: bool| ncs_protocol::ServoChannel {
        r: 5.0,
        y,
        y_m,
        gains: [4.3, 0.077, 2.2],
        mrfc,
    };
    cases.push(ncs_case(
        "servo state",
        envelope(3, SUPERVISION, 11, H),
        ncs_protocol::ServoState {
            ticks: vec![
                ncs_protocol::ServoTick {
                    k: 1_999,
                    channels: vec![channel(4.5, Some(4.75), false), channel(-0.5, None, true)],
                },
                ncs_protocol::ServoTick {
                    k: 2_001,
                    channels: vec![channel(4.625, Some(4.8), false), channel(-0.25, None, true)],
                },
            ],
        }
        .into(),
        Some(&KEY),
    ));
    cases
}

fn refused_ncs_cases() -> Vec<Case> {
    let heur = (NODE_A, NODE_B);
    let by_port = (NODE_A, NCS_PORT);
    let sensor = encode(
        &envelope(2, 3, 7, H),
        &sample(1000, H - 2500, vec![12.5, -3.25]),
        Some(&KEY),
    );
    let sensor_plain = encode(
        &envelope(2, 3, 7, H),
        &sample(1000, H - 2500, vec![12.5, -3.25]),
        None,
    );
    let header = &sensor_plain[..HEADER_LEN];
    let with_body = |kind: u8, body: &[u8]| {
        let mut bytes = header.to_vec();
        bytes[3] = kind;
        bytes.extend_from_slice(body);
        bytes
    };
    let mut cases = vec![
        refused_ncs(
            "truncated header",
            heur,
            sensor_plain[..HEADER_LEN - 1].to_vec(),
        ),
        refused_ncs("truncated tag", heur, sensor[..HEADER_LEN + 5].to_vec()),
    ];
    let mut bad_magic = sensor_plain.clone();
    bad_magic[1] = b'X';
    cases.push(refused_ncs("bad magic", by_port, bad_magic));
    let mut version = sensor_plain.clone();
    version[2] = 4;
    cases.push(refused_ncs("version 4", by_port, version));
    let mut reserved = sensor.clone();
    reserved[4] = 0x03;
    cases.push(refused_ncs("reserved flags", heur, reserved));
    let mut kind = sensor_plain.clone();
    kind[3] = 0x05;
    cases.push(refused_ncs("unknown kind", heur, kind));
    let mut oversize = sensor_plain.clone();
    oversize.resize(MAX_PACKET_LEN + 28, 0);
    cases.push(refused_ncs("oversize", heur, oversize));
    // NaN and infinity in the outputs, tagged (the tag re-computed).
    let mut nan = sensor.clone();
    nan[HEADER_LEN + 5..HEADER_LEN + 13].copy_from_slice(&f64::INFINITY.to_le_bytes());
    nan[HEADER_LEN + 13..HEADER_LEN + 21].copy_from_slice(&f64::NAN.to_le_bytes());
    cases.push(refused_ncs("non-finite outputs", heur, nan));
    cases.push(refused_ncs(
        "truncated outputs",
        heur,
        sensor_plain[..sensor_plain.len() - 1].to_vec(),
    ));
    let mut trailing = sensor_plain.clone();
    trailing.push(0);
    cases.push(refused_ncs("trailing byte", heur, trailing));
    // k as an eleven-byte varint: invalid; a ten-byte one whose last byte is over 1: invalid.
    let mut body = vec![0xff; 10];
    body.push(0x01);
    cases.push(refused_ncs("k of 11 bytes", heur, with_body(0x01, &body)));
    let mut body = vec![0xff; 9];
    body.extend_from_slice(&[0x02, 0, 0]);
    cases.push(refused_ncs("k over u64", heur, with_body(0x01, &body)));
    cases.push(refused_ncs(
        "k unterminated",
        heur,
        with_body(0x01, &[0x80, 0x80]),
    ));
    // Plans: 65 one-input steps (one more than the encoder sends), and 65 of 2.
    let mut body = vec![0xe6, 0x07, 0x02, 0x01, 65];
    (0..65).for_each(|_| body.extend_from_slice(&0.5f64.to_le_bytes()));
    cases.push(refused_ncs(
        "plan of 65 steps",
        heur,
        with_body(0x02, &body),
    ));
    let mut body = vec![0xe6, 0x07, 0x02, 0x02, 0x82, 0x01];
    (0..130).for_each(|_| body.extend_from_slice(&0.5f64.to_le_bytes()));
    cases.push(refused_ncs(
        "plan of 65 steps of 2",
        heur,
        with_body(0x02, &body),
    ));
    let one = 1.0f64.to_le_bytes();
    let plan = |m: u8, count: u8, lead: &[u8]| {
        let mut body = vec![0xe6, 0x07];
        body.extend_from_slice(lead);
        body.extend_from_slice(&[m, count]);
        (0..count).for_each(|_| body.extend_from_slice(&one));
        with_body(0x02, &body)
    };
    cases.push(refused_ncs("plan, m = 0", heur, plan(0, 2, &[0x02])));
    cases.push(refused_ncs("plan, m = 9", heur, plan(9, 9, &[0x02])));
    cases.push(refused_ncs(
        "plan, 3 values of m = 2",
        heur,
        plan(2, 3, &[0x02]),
    ));
    cases.push(refused_ncs("plan, no values", heur, plan(1, 0, &[0x02])));
    cases.push(refused_ncs(
        "plan, lead over u16",
        heur,
        plan(1, 1, &[0xff, 0xff, 0x04]),
    ));
    let mut body = vec![0xff; 9];
    body.extend_from_slice(&[0x01, 0x01, 0x01, 0x01]);
    body.extend_from_slice(&one);
    cases.push(refused_ncs(
        "plan, first step overflows",
        heur,
        with_body(0x02, &body),
    ));
    let mut plan_nan = with_body(0x02, &[0xe6, 0x07, 0x02, 0x02, 0x02]);
    plan_nan.extend_from_slice(&one);
    plan_nan.extend_from_slice(&f64::NAN.to_le_bytes());
    cases.push(refused_ncs("plan, NaN input", heur, plan_nan));
    // Actuator reports: source 4, option tag 2.
    let mut report = vec![0x05, 0x01];
    report.extend_from_slice(&one);
    let report_with = |tail: &[u8]| {
        let mut body = report.clone();
        body.extend_from_slice(tail);
        with_body(0x03, &body)
    };
    cases.push(refused_ncs(
        "report, source 4",
        heur,
        report_with(&[4, 0, 0, 0, 0, 0, 0]),
    ));
    cases.push(refused_ncs(
        "report, option tag 2",
        heur,
        report_with(&[0, 2, 0, 0, 0, 0, 0]),
    ));
    cases.push(refused_ncs(
        "report, truncated",
        heur,
        report_with(&[0, 1, 0x80]),
    ));
    // Run control: period 0 and negative, command 5, trailing bytes.
    cases.push(refused_ncs(
        "start, period 0",
        heur,
        with_body(0x20, &[0, 0, 0]),
    ));
    cases.push(refused_ncs(
        "start, period -1",
        heur,
        with_body(0x20, &[0, 0, 1]),
    ));
    cases.push(refused_ncs("command 5", heur, with_body(0x20, &[5])));
    cases.push(refused_ncs(
        "stop, trailing",
        heur,
        with_body(0x20, &[1, 0]),
    ));
    cases.push(refused_ncs(
        "clock reply, truncated",
        heur,
        with_body(0x11, &[2, 4]),
    ));
    cases
}

// ------------------------------------------------------------------------------------- DAQ

fn link_key() -> LinkKey {
    LinkKey::derive(&KEY)
}

fn daq_header_fields(case: Case, bytes: &[u8], client: u16, direction: &str) -> Case {
    const L: &str = "ncsdaq";
    let tagged = bytes[2] & daq::FLAG_TAG != 0;
    case.field(L, "ncsdaq.magic", vec![t("0xda")])
        .field(L, "ncsdaq.version", vec![t(2)])
        .field(
            L,
            "ncsdaq.flags",
            vec![t(if tagged { "0x01" } else { "0x00" })],
        )
        .field(L, "ncsdaq.flags.tag", vec![t(u8::from(tagged))])
        .field(L, "ncsdaq.client", vec![t(client)])
        .field(L, "ncsdaq.direction", vec![t(direction)])
}

fn daq_request_case(name: &str, request: Request, client: u16, key: Option<&LinkKey>) -> Case {
    const L: &str = "ncsdaq";
    let mut buf = [0u8; daq::MAX_PACKET_LEN];
    let n = encode_request(&request, client, key, &mut buf).unwrap();
    let bytes = buf[..n].to_vec();
    // Compared as text: NaN is not equal to itself.
    assert_eq!(
        format!("{:?}", daq::decode_request(&bytes, key).unwrap().message),
        format!("{request:?}"),
        "{name}"
    );
    let case = Case::new(name, (DAQ_CLIENT, DAQ_SERVER), bytes.clone());
    let case = daq_header_fields(case, &bytes, client, "request")
        .absent(L, &["ncsdaq.reply", "ncsdaq.undecoded"]);
    match request {
        Request::Describe { id } => case
            .field(L, "ncsdaq.request", vec![t(0)])
            .field(L, "ncsdaq.id", vec![t(id)])
            .absent(L, &["ncsdaq.refused"]),
        Request::ReadOutputs { id } => case
            .field(L, "ncsdaq.request", vec![t(1)])
            .field(L, "ncsdaq.id", vec![t(id)])
            .absent(L, &["ncsdaq.refused"]),
        Request::WriteInputs { id, ack, inputs } => {
            let case = case
                .field(L, "ncsdaq.request", vec![t(2)])
                .field(L, "ncsdaq.id", vec![t(id)])
                .field(L, "ncsdaq.ack", vec![t(u8::from(ack))])
                .field(L, "ncsdaq.inputs", vec![t(inputs.len())])
                .field(L, "ncsdaq.input", f64s(&inputs));
            // The plant refuses a non-finite input (Refusal::NonFiniteInput): well formed, not
            // malformed.
            match inputs.iter().position(|v| !v.is_finite()) {
                Some(index) => Case {
                    refused: Some((L, format!("input {index} is not finite"))),
                    ..case
                },
                None => case.absent(L, &["ncsdaq.refused"]),
            }
        }
    }
}

fn daq_reply_case(name: &str, reply: Reply, client: u16, key: Option<&LinkKey>) -> Case {
    const L: &str = "ncsdaq";
    let mut buf = [0u8; daq::MAX_PACKET_LEN];
    let n = encode_reply(&reply, client, key, &mut buf).unwrap();
    let bytes = buf[..n].to_vec();
    assert!(daq::decode_reply(&bytes, key).is_ok(), "{name}");
    let case = Case::new(name, (DAQ_SERVER, DAQ_CLIENT), bytes.clone());
    let case = daq_header_fields(case, &bytes, client, "reply")
        .absent(L, &["ncsdaq.request", "ncsdaq.undecoded", "ncsdaq.refused"]);
    match reply {
        Reply::Description {
            id,
            outputs,
            inputs,
        } => case
            .field(L, "ncsdaq.reply", vec![t(0)])
            .field(L, "ncsdaq.id", vec![t(id)])
            .field(L, "ncsdaq.output_channels", vec![t(outputs)])
            .field(L, "ncsdaq.input_channels", vec![t(inputs)]),
        Reply::Outputs {
            id,
            plant_time_ns,
            values,
        } => case
            .field(L, "ncsdaq.reply", vec![t(1)])
            .field(L, "ncsdaq.id", vec![t(id)])
            .field(L, "ncsdaq.plant_time", vec![t(plant_time_ns)])
            .field(L, "ncsdaq.values", vec![t(values.len())])
            .field(L, "ncsdaq.value", f64s(&values)),
        Reply::Written { id } => {
            case.field(L, "ncsdaq.reply", vec![t(2)])
                .field(L, "ncsdaq.id", vec![t(id)])
        }
        Reply::Refused { id, reason } => {
            let case = case
                .field(L, "ncsdaq.reply", vec![t(3)])
                .field(L, "ncsdaq.id", vec![t(id)]);
            match reason {
                Refusal::InputCount { expected, got } => case
                    .field(L, "ncsdaq.refusal", vec![t(0)])
                    .field(L, "ncsdaq.refusal.expected", vec![t(expected)])
                    .field(L, "ncsdaq.refusal.got", vec![t(got)]),
                Refusal::NonFiniteInput { index } => case
                    .field(L, "ncsdaq.refusal", vec![t(1)])
                    .field(L, "ncsdaq.refusal.index", vec![t(index)]),
            }
        }
    }
}

fn daq_cases() -> Vec<Case> {
    let key = link_key();
    let mut cases = vec![
        daq_request_case("describe", Request::Describe { id: 0 }, 2, None),
        daq_request_case("read", Request::ReadOutputs { id: 300 }, 2, Some(&key)),
        daq_request_case(
            "write",
            Request::WriteInputs {
                id: u32::MAX,
                ack: true,
                inputs: vec![1.0, -2.5],
            },
            4,
            Some(&key),
        ),
        daq_request_case(
            "write, 64 inputs",
            Request::WriteInputs {
                id: 1,
                ack: false,
                inputs: (0..64).map(f64::from).collect(),
            },
            4,
            None,
        ),
        daq_request_case(
            "write, NaN",
            Request::WriteInputs {
                id: 7,
                ack: false,
                inputs: vec![0.0, f64::NAN],
            },
            4,
            Some(&key),
        ),
        daq_reply_case(
            "description",
            Reply::Description {
                id: 0,
                outputs: 2,
                inputs: u16::MAX,
            },
            2,
            Some(&key),
        ),
        daq_reply_case(
            "outputs",
            Reply::Outputs {
                id: 300,
                plant_time_ns: -1,
                values: vec![0.5, 2.0],
            },
            2,
            None,
        ),
        // A failed channel's NaN travels (the sensor passes it on): not refused.
        daq_reply_case(
            "outputs, 64 NaN",
            Reply::Outputs {
                id: u32::MAX,
                plant_time_ns: i64::MIN,
                values: vec![f64::NAN; 64],
            },
            u16::MAX,
            Some(&key),
        ),
        daq_reply_case("written", Reply::Written { id: 9 }, 4, Some(&key)),
        daq_reply_case(
            "refused, input count",
            Reply::Refused {
                id: 3,
                reason: Refusal::InputCount {
                    expected: 2,
                    got: 3,
                },
            },
            4,
            None,
        ),
        daq_reply_case(
            "refused, non-finite",
            Reply::Refused {
                id: 7,
                reason: Refusal::NonFiniteInput { index: 1 },
            },
            4,
            Some(&key),
        ),
    ];
    // Datagrams the DAQ decoder refuses; the texts are the dissector's (the Rust decoder only
    // says "malformed body" for postcard errors), and the decoder must refuse them too.
    let to_server = (DAQ_CLIENT, DAQ_SERVER);
    let from_server = (DAQ_SERVER, DAQ_CLIENT);
    let mut long = vec![0xDA, 2, 0, 4, 0, 2, 0, 1, 65];
    long.extend(std::iter::repeat_n(0u8, 65 * 8));
    let refused = [
        (
            "write of 65 inputs",
            to_server,
            long,
            "field inputs has 65 elements, at most 64 allowed",
        ),
        (
            "ack 2",
            to_server,
            vec![0xDA, 2, 0, 4, 0, 2, 0, 2, 0],
            "invalid value in field ack",
        ),
        (
            "written, trailing",
            from_server,
            vec![0xDA, 2, 0, 4, 0, 2, 9, 0],
            "1 trailing bytes after the body",
        ),
        (
            "reply variant 4",
            from_server,
            vec![0xDA, 2, 0, 4, 0, 4, 9],
            "invalid value in field reply",
        ),
        (
            "tag announced, too short",
            to_server,
            vec![0xDA, 2, 1, 2, 0, 1, 0],
            "datagram of 7 bytes is too short for the tag its flags announce",
        ),
        (
            "reserved flags",
            (DAQ_CLIENT, DAQ_PORT),
            vec![0xDA, 2, 2, 2, 0, 1, 0],
            "reserved flag bits set: 0x02",
        ),
        (
            "version 1",
            (DAQ_CLIENT, DAQ_PORT),
            vec![0xDA, 1, 0, 2, 0, 1, 0],
            "unsupported virtual DAQ version 1",
        ),
        (
            "header cut",
            (DAQ_CLIENT, DAQ_PORT),
            vec![0xDA, 2, 0, 2],
            "datagram of 4 bytes is shorter than the header",
        ),
    ];
    for (name, ports, bytes, reason) in refused {
        let keyed = (bytes.len() > 2 && bytes[2] & daq::FLAG_TAG != 0).then_some(&key);
        assert!(
            daq::decode_request(&bytes, keyed).is_err()
                && daq::decode_reply(&bytes, keyed).is_err(),
            "{name}"
        );
        cases.push(Case::new(name, ports, bytes).refused("ncsdaq", reason));
    }
    cases
}

// ------------------------------------------------------------------------------ hop header

/// The relay's hop header before `payload`, as `ncs_shell::relay::hop_header::HopHeader::emit`
/// writes it (big endian: "NJ", version 1, flags, bounces left, flow, address kind, address,
/// port). That encoder lives in the daemons' shell, far too heavy a dependency for this crate;
/// `hop_header_writer_matches_the_relays_fixture` holds this copy to the relay's own fixture.
fn hop_packet(
    reverse: bool,
    bounces_left: u16,
    flow: u16,
    end: SocketAddr,
    payload: &[u8],
) -> Vec<u8> {
    let mut out = b"NJ".to_vec();
    out.push(1);
    out.push(u8::from(reverse));
    out.extend_from_slice(&bounces_left.to_be_bytes());
    out.extend_from_slice(&flow.to_be_bytes());
    match end.ip() {
        IpAddr::V4(ip) => {
            out.push(4);
            out.extend_from_slice(&ip.octets());
        }
        IpAddr::V6(ip) => {
            out.push(6);
            out.extend_from_slice(&ip.octets());
        }
    }
    out.extend_from_slice(&end.port().to_be_bytes());
    out.extend_from_slice(payload);
    out
}

#[test]
fn hop_header_writer_matches_the_relays_fixture() {
    // `V4_FORWARD` of shell/src/relay/hop_header.rs.
    let fixture = [
        b'N', b'J', 1, 0, 0, 3, 0, 7, 4, 127, 0, 0, 1, 0x23, 0x28, 0xaa, 0xbb, 0xcc,
    ];
    let end: SocketAddr = "127.0.0.1:9000".parse().unwrap();
    assert_eq!(hop_packet(false, 3, 7, end, &[0xaa, 0xbb, 0xcc]), fixture);
}

fn hop_cases() -> Vec<Case> {
    const L: &str = "ncshop";
    let mut cases = Vec::new();
    for (name, reverse, bounces, flow, end, message, envelope) in [
        (
            "hop, forward, IPv4, sensor sample",
            false,
            14u16,
            0u16,
            "127.0.0.1:40123",
            sample(77, H - 1_000, vec![1.5, -0.25]),
            envelope(2, 3, 11, H),
        ),
        (
            "hop, reverse, IPv6, plan",
            true,
            u16::MAX,
            1,
            "[::1]:5",
            ControlSequence::from_steps(10, 12, &[&[0.25], &[0.5], &[0.75]]).into(),
            envelope(3, 4, 12, H),
        ),
    ] {
        let end: SocketAddr = end.parse().unwrap();
        let payload = encode(&envelope, &message, Some(&KEY));
        let bytes = hop_packet(reverse, bounces, flow, end, &payload);
        let case = Case::new(name, (RELAY_A, RELAY_B), bytes)
            .field(L, "ncshop.magic", vec![t("NJ")])
            .field(L, "ncshop.version", vec![t(1)])
            .field(L, "ncshop.flags.reverse", vec![t(u8::from(reverse))])
            .field(L, "ncshop.bounces_left", vec![t(bounces)])
            .field(L, "ncshop.flow", vec![t(flow)])
            .field(L, "ncshop.end_port", vec![t(end.port())])
            .absent(L, &["ncshop.refused"]);
        let case = match end.ip() {
            IpAddr::V4(ip) => case.field(L, "ncshop.addr_kind", vec![t(4)]).field(
                L,
                "ncshop.end_ipv4",
                vec![t(ip)],
            ),
            IpAddr::V6(ip) => case.field(L, "ncshop.addr_kind", vec![t(6)]).field(
                L,
                "ncshop.end_ipv6",
                vec![t(ip)],
            ),
        };
        cases.push(ncs_fields(case, &envelope, &message, true));
    }
    let end: SocketAddr = "127.0.0.1:9000".parse().unwrap();
    let good = hop_packet(false, 3, 7, end, b"x");
    let mut flags = good.clone();
    flags[3] = 2;
    let mut kind = good.clone();
    kind[8] = 5;
    let mut version = good.clone();
    version[2] = 9;
    let relays = (RELAY_A, RELAY_B);
    for (name, ports, bytes, reason) in [
        (
            "hop, flags 2",
            relays,
            flags,
            "unknown hop-header flags 0x02",
        ),
        (
            "hop, address kind 5",
            relays,
            kind,
            "unknown end-address kind 5",
        ),
        (
            "hop, cut in the port",
            relays,
            good[..14].to_vec(),
            "datagram too short for a hop header",
        ),
        (
            "hop, version 9",
            (RELAY_A, HOP_PORT),
            version,
            "hop-header version 9 not supported (this relay speaks 1)",
        ),
    ] {
        cases.push(Case::new(name, ports, bytes).refused(L, reason));
    }
    cases
}

// ------------------------------------------------------------------------- capture, tshark

/// Ethernet II, IPv4 (127.0.0.1 to 127.0.0.2, header checksum set) and UDP (checksum 0: none)
/// around `payload`.
fn frame(src_port: u16, dst_port: u16, payload: &[u8]) -> Vec<u8> {
    let udp_len = u16::try_from(8 + payload.len()).unwrap();
    let ip_len = 20 + udp_len;
    let mut ip = vec![
        0x45, 0, 0, 0, 0, 0, 0x40, 0, 64, 17, 0, 0, 127, 0, 0, 1, 127, 0, 0, 2,
    ];
    ip[2..4].copy_from_slice(&ip_len.to_be_bytes());
    let sum = ip
        .chunks(2)
        .map(|w| u32::from(u16::from_be_bytes([w[0], w[1]])))
        .sum::<u32>();
    let folded = (sum & 0xffff) + (sum >> 16);
    let checksum = !u16::try_from((folded & 0xffff) + (folded >> 16)).unwrap();
    ip[10..12].copy_from_slice(&checksum.to_be_bytes());
    let mut out = vec![0x02, 0, 0, 0, 0, 2, 0x02, 0, 0, 0, 0, 1, 0x08, 0x00];
    out.extend_from_slice(&ip);
    out.extend_from_slice(&src_port.to_be_bytes());
    out.extend_from_slice(&dst_port.to_be_bytes());
    out.extend_from_slice(&udp_len.to_be_bytes());
    out.extend_from_slice(&[0, 0]);
    out.extend_from_slice(payload);
    out
}

fn write_capture<'a>(path: &Path, datagrams: impl IntoIterator<Item = &'a Case>) {
    let header = PcapHeader {
        datalink: DataLink::ETHERNET,
        ..PcapHeader::default()
    };
    let mut writer = PcapWriter::with_header(File::create(path).unwrap(), header).unwrap();
    for (i, case) in datagrams.into_iter().enumerate() {
        let data = frame(case.src_port, case.dst_port, &case.payload);
        let len = u32::try_from(data.len()).unwrap();
        let packet = PcapPacket::new(Duration::from_millis(1_000 + i as u64), len, data).unwrap();
        writer.write_packet(&packet).unwrap();
    }
}

/// Runs tshark on `capture` with the dissector, `-T json`, bounded in time; HOME points into
/// the scratch directory so that no personal preferences or plugins take part.
fn tshark_json(dir: &Path, capture: &Path) -> Vec<Value> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tools/wireshark/ncs.lua");
    let out_path = dir.join("tshark.json");
    let err_path = dir.join("tshark.err");
    let mut child = Command::new("tshark")
        .arg("-n")
        .arg("-X")
        .arg(format!("lua_script:{script}"))
        .arg("-o")
        .arg(format!("ncsp.udp_ports:{NCS_PORT}"))
        .arg("-o")
        .arg(format!("ncsdaq.udp_ports:{DAQ_PORT}"))
        .arg("-o")
        .arg(format!("ncshop.udp_ports:{HOP_PORT}"))
        .arg("-r")
        .arg(capture)
        .args(["-T", "json", "--no-duplicate-keys"])
        .env("HOME", dir)
        .env_remove("WIRESHARK_CONFIG_DIR")
        .stdin(Stdio::null())
        .stdout(File::create(&out_path).unwrap())
        .stderr(File::create(&err_path).unwrap())
        .spawn()
        .expect("tshark could not be started: install it (Debian: apt-get install tshark)");
    let deadline = Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("tshark did not finish within 120 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let stderr = std::fs::read_to_string(&err_path).unwrap();
    assert!(status.success(), "tshark failed ({status}): {stderr}");
    // tshark reports a Lua error in the script on stderr and goes on without the dissector.
    assert!(
        !stderr.contains("Lua") && !stderr.contains("lua"),
        "tshark's stderr mentions Lua: {stderr}"
    );
    serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap()
}

/// Every field under `value`, by name, in document order (tshark's `--no-duplicate-keys` makes
/// a repeated field one array).
fn collect(value: &Value, name: &str, out: &mut BTreeMap<String, Vec<String>>) {
    match value {
        Value::String(s) => out.entry(name.to_owned()).or_default().push(s.clone()),
        Value::Array(items) => items.iter().for_each(|v| collect(v, name, out)),
        Value::Object(map) => map.iter().for_each(|(k, v)| collect(v, k, out)),
        _ => out
            .entry(name.to_owned())
            .or_default()
            .push(value.to_string()),
    }
}

fn check(case: &Case, packet: &Value) -> Vec<String> {
    let layers = &packet["_source"]["layers"];
    let mut problems = Vec::new();
    let mut fields: BTreeMap<&str, BTreeMap<String, Vec<String>>> = BTreeMap::new();
    for layer in ["ncsp", "ncsdaq", "ncshop"] {
        if let Some(v) = layers.get(layer) {
            collect(v, layer, fields.entry(layer).or_default());
        }
    }
    let empty = BTreeMap::new();
    let layer = |name: &str| fields.get(name).unwrap_or(&empty);
    for (l, field, want) in &case.fields {
        let shown = layer(l).get(*field).cloned().unwrap_or_default();
        let ok = shown.len() == want.len() && shown.iter().zip(want).all(|(s, w)| matches(s, w));
        if !ok {
            problems.push(format!("{l} {field}: shown {shown:?}, want {want:?}"));
        }
    }
    for (l, field) in &case.absent {
        if let Some(shown) = layer(l).get(*field) {
            problems.push(format!("{l} {field}: shown {shown:?}, want none"));
        }
    }
    let malformed = fields.values().any(|f| {
        f.get("_ws.expert.group")
            .is_some_and(|g| g.iter().any(|g| g == GROUP_MALFORMED))
    });
    if malformed != case.malformed {
        problems.push(format!(
            "malformed expert info: {malformed}, want {}",
            case.malformed
        ));
    }
    if let Some((l, reason)) = &case.refused {
        let shown = layer(l)
            .get(&format!("{l}.refused"))
            .cloned()
            .unwrap_or_default();
        if shown != [reason.clone()] {
            problems.push(format!("{l}.refused: shown {shown:?}, want {reason:?}"));
        }
    }
    let bug = fields
        .values()
        .flat_map(|f| f.keys())
        .find(|k| k.ends_with(".dissector_bug"));
    if let Some(bug) = bug {
        let messages: Vec<&String> = fields
            .values()
            .filter_map(|f| f.get("_ws.expert.message"))
            .flatten()
            .collect();
        problems.push(format!("{bug}: {messages:?}"));
    }
    problems
}

#[test]
#[ignore = "needs tshark; .ci/run runs it"]
fn tshark_shows_every_field_as_encoded() {
    let mut cases = ncs_cases();
    cases.extend(refused_ncs_cases());
    cases.extend(daq_cases());
    cases.extend(hop_cases());
    let dir = tempfile::tempdir().unwrap();
    let capture = dir.path().join("ncs.pcap");
    write_capture(&capture, &cases);
    let packets = tshark_json(dir.path(), &capture);
    assert_eq!(
        packets.len(),
        cases.len(),
        "one decoded packet per datagram"
    );
    let mut failures = Vec::new();
    for (case, packet) in cases.iter().zip(&packets) {
        let problems = check(case, packet);
        if !problems.is_empty() {
            failures.push(format!("{}:\n  {}", case.name, problems.join("\n  ")));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} packets decoded wrongly:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    eprintln!("tshark decoded all {} packets as encoded", cases.len());
}

// ------------------------------------------------------------------------------- mutants

/// Changes a few bytes of `bytes`: bit flips, edge values (varint continuation and limits),
/// inserts, deletes, truncation. Never leaves `bytes` empty: Wireshark's UDP dissector hands no empty payload on.
fn mutate(rng: &mut ChaCha8Rng, bytes: &mut Vec<u8>) {
    let seed = bytes.clone();
    while bytes.is_empty() || *bytes == seed {
        bytes.clone_from(&seed);
        mutate_once(rng, bytes);
    }
}

fn mutate_once(rng: &mut ChaCha8Rng, bytes: &mut Vec<u8>) {
    for _ in 0..rng.random_range(1..=3) {
        let len = bytes.len();
        match rng.random_range(0..6) {
            0 if len > 0 => {
                let i = rng.random_range(0..len);
                bytes[i] ^= 1 << rng.random_range(0..8);
            }
            1 if len > 0 => {
                let i = rng.random_range(0..len);
                bytes[i] = [0x00, 0x01, 0x02, 0x03, 0x7f, 0x80, 0xff, rng.random()]
                    [rng.random_range(0..8)];
            }
            2 => {
                let i = rng.random_range(0..=len);
                let insert: Vec<u8> = (0..rng.random_range(1..=4)).map(|_| rng.random()).collect();
                bytes.splice(i..i, insert);
            }
            3 if len > 0 => {
                let i = rng.random_range(0..len);
                let n = rng.random_range(1..=(len - i).min(4));
                bytes.drain(i..i + n);
            }
            4 => bytes.truncate(rng.random_range(0..=len)),
            _ if len > HEADER_LEN => {
                let i = rng.random_range(HEADER_LEN..len);
                bytes[i] = [0x80, 0xff, 0x00, 0x01, 0x02][rng.random_range(0..5)];
            }
            _ => {}
        }
    }
}

#[derive(Debug)]
enum Verdict {
    /// ncs: the receivers' reason, or None if they take it.
    Ncs(Option<String>),
    /// DAQ, untagged: whether the Rust decoder takes it as a request or a reply.
    Daq(bool),
    /// Only that the dissector shows it without a bug (a hop header, or a tagged DAQ datagram
    /// whose tag cannot be recomputed here).
    NoBug(&'static str),
}

#[test]
#[ignore = "needs tshark; .ci/run runs it"]
fn tshark_agrees_with_the_decoders_on_mutants() {
    let mut rng = ChaCha8Rng::seed_from_u64(20);
    let ncs_seeds: Vec<Vec<u8>> = ncs_cases().into_iter().map(|c| c.payload).collect();
    let daq_seeds: Vec<Vec<u8>> = daq_cases()
        .into_iter()
        .filter(|c| c.refused.is_none())
        .map(|c| c.payload)
        .collect();
    let hop_seeds: Vec<Vec<u8>> = hop_cases()
        .into_iter()
        .filter(|c| c.refused.is_none())
        .map(|c| c.payload)
        .collect();
    let mut mutants: Vec<(Case, Verdict)> = Vec::new();
    for i in 0..4000 {
        let mut bytes = ncs_seeds[i % ncs_seeds.len()].clone();
        mutate(&mut rng, &mut bytes);
        let verdict = ncs_verdict(&mut bytes);
        mutants.push((
            Case::new(format!("ncs mutant {i}"), (NODE_A, NCS_PORT), bytes),
            Verdict::Ncs(verdict),
        ));
    }
    for i in 0..1000 {
        let mut bytes = daq_seeds[i % daq_seeds.len()].clone();
        mutate(&mut rng, &mut bytes);
        let verdict = if bytes.get(2).is_some_and(|f| f & daq::FLAG_TAG != 0) {
            Verdict::NoBug("ncsdaq")
        } else {
            Verdict::Daq(
                daq::decode_request(&bytes, None).is_ok()
                    || daq::decode_reply(&bytes, None).is_ok(),
            )
        };
        mutants.push((
            Case::new(format!("DAQ mutant {i}"), (DAQ_CLIENT, DAQ_PORT), bytes),
            verdict,
        ));
    }
    for i in 0..400 {
        let mut bytes = hop_seeds[i % hop_seeds.len()].clone();
        mutate(&mut rng, &mut bytes);
        mutants.push((
            Case::new(format!("hop mutant {i}"), (RELAY_A, HOP_PORT), bytes),
            Verdict::NoBug("ncshop"),
        ));
    }
    let dir = tempfile::tempdir().unwrap();
    let capture = dir.path().join("mutants.pcap");
    write_capture(&capture, mutants.iter().map(|(case, _)| case));
    let packets = tshark_json(dir.path(), &capture);
    assert_eq!(
        packets.len(),
        mutants.len(),
        "one decoded packet per datagram"
    );
    let (mut refused, mut failures) = (0, Vec::new());
    for ((case, verdict), packet) in mutants.iter().zip(&packets) {
        let layers = &packet["_source"]["layers"];
        let layer_name = match verdict {
            Verdict::Ncs(_) => "ncsp",
            Verdict::Daq(_) => "ncsdaq",
            Verdict::NoBug(layer) => layer,
        };
        let mut fields = BTreeMap::new();
        collect(&layers[layer_name], layer_name, &mut fields);
        let mut problems = Vec::new();
        if fields.is_empty() {
            problems.push(format!("no {layer_name} layer"));
        }
        if let Some(bug) = fields.keys().find(|k| k.ends_with(".dissector_bug")) {
            problems.push(format!("{bug}: {:?}", fields.get("_ws.expert.message")));
        }
        let malformed = fields
            .get("_ws.expert.group")
            .is_some_and(|g| g.iter().any(|g| g == GROUP_MALFORMED));
        let shown = fields
            .get(&format!("{layer_name}.refused"))
            .cloned()
            .unwrap_or_default();
        match verdict {
            Verdict::Ncs(reason) => {
                let want: Vec<String> = reason.iter().cloned().collect();
                if shown != want || malformed != reason.is_some() {
                    problems.push(format!(
                        "refused {shown:?} (malformed: {malformed}), the decoder: {reason:?}"
                    ));
                }
                refused += usize::from(reason.is_some());
            }
            Verdict::Daq(taken) => {
                if malformed == *taken {
                    problems.push(format!(
                        "malformed: {malformed}, the decoder takes it: {taken}; refused {shown:?}"
                    ));
                }
            }
            Verdict::NoBug(_) => {}
        }
        if !problems.is_empty() {
            let hex: String = case.payload.iter().map(|b| format!("{b:02x}")).collect();
            failures.push(format!(
                "{} ({hex}):\n  {}",
                case.name,
                problems.join("\n  ")
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} mutants disagree:\n{}",
        failures.len(),
        mutants.len(),
        failures.join("\n")
    );
    eprintln!(
        "tshark agrees with the decoders on {} mutants ({refused} ncs ones refused)",
        mutants.len()
    );
}
