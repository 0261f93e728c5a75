//! Property tests: every message round-trips, and no input makes the decoder panic.

// Test helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used)]

use ncs_protocol::messages::limits::{MAX_INPUTS_PER_STEP, MAX_OUTPUTS};
use ncs_protocol::time::{LocalTime, RefTime, TimeDelta};
use ncs_protocol::wire::{HEADER_LEN, MAGIC, MAX_PACKET_LEN, MessageKind, VERSION};
use ncs_protocol::{
    ActuatorCounters, ActuatorReport, AppliedSource, ClockReply, ClockRequest, Codec, CodecConfig,
    ControlSequence, DecodeError, EncodeError, Envelope, Key, Message, RunControl, SensorSample,
    SeqNum, decode_packet, encode_packet,
};
use proptest::prelude::*;

const KEY: Key = Key::from_bytes([0x77; 32]);

fn finite() -> impl Strategy<Value = f64> {
    use proptest::num::f64::{NEGATIVE, NORMAL, POSITIVE, SUBNORMAL, ZERO};
    POSITIVE | NEGATIVE | NORMAL | SUBNORMAL | ZERO
}

fn ref_time() -> impl Strategy<Value = RefTime> {
    any::<i64>().prop_map(RefTime::from_nanos)
}

fn sensor_sample() -> impl Strategy<Value = Message> {
    (
        any::<u64>(),
        ref_time(),
        prop::collection::vec(finite(), 0..=MAX_OUTPUTS),
    )
        .prop_map(|(k, sampled_at, outputs)| {
            SensorSample {
                k,
                sampled_at,
                outputs,
                actuator: None,
            }
            .into()
        })
}

fn control_sequence() -> impl Strategy<Value = Message> {
    (1..=MAX_INPUTS_PER_STEP as u8, 1usize..=20)
        .prop_flat_map(|(m, steps)| {
            (
                any::<u64>(),
                any::<u16>(),
                Just(m),
                prop::collection::vec(finite(), usize::from(m) * steps),
            )
        })
        .prop_map(|(computed_at, lead, m, inputs)| {
            let computed_at = computed_at.min(u64::MAX - u64::from(lead));
            ControlSequence {
                computed_at,
                first_step: computed_at + u64::from(lead),
                inputs_per_step: m,
                inputs,
            }
            .into()
        })
}

fn actuator_report() -> impl Strategy<Value = Message> {
    (
        any::<u64>(),
        prop::collection::vec(finite(), 0..=MAX_INPUTS_PER_STEP),
        prop_oneof![
            Just(AppliedSource::FreshSlot),
            Just(AppliedSource::Hold),
            Just(AppliedSource::Fallback),
            Just(AppliedSource::Safe)
        ],
        any::<Option<u64>>(),
        any::<Option<i64>>(),
        any::<u32>(),
        any::<(u64, u64, u64)>(),
    )
        .prop_map(
            |(step, applied, source, newest_plan, tau, buffer_depth, c)| {
                ActuatorReport {
                    step,
                    applied,
                    source,
                    newest_plan,
                    tau_ca: tau.map(TimeDelta::from_nanos),
                    buffer_depth,
                    counters: ActuatorCounters {
                        plans_received: c.0,
                        plans_discarded: c.1,
                        slots_missed: c.2,
                    },
                }
                .into()
            },
        )
}

fn clock() -> impl Strategy<Value = Message> {
    prop_oneof![
        any::<i64>().prop_map(|t1| ClockRequest {
            t1: LocalTime::from_nanos(t1)
        }
        .into()),
        (any::<i64>(), ref_time(), ref_time()).prop_map(|(t1, t2, t3)| ClockReply {
            t1: LocalTime::from_nanos(t1),
            t2,
            t3
        }
        .into()),
    ]
}

fn run_control() -> impl Strategy<Value = Message> {
    prop_oneof![
        (ref_time(), 1..i64::MAX).prop_map(|(epoch, p)| RunControl::Start {
            epoch,
            period: TimeDelta::from_nanos(p)
        }
        .into()),
        Just(RunControl::Stop.into()),
        Just(RunControl::Hold.into()),
        Just(RunControl::EmergencyStop.into()),
        Just(RunControl::Resume.into()),
    ]
}

fn telemetry() -> impl Strategy<Value = Message> {
    let point = (
        any::<u64>(),
        ref_time(),
        prop::collection::vec(finite(), 0..=4),
        prop::collection::vec(finite(), 0..=4),
        prop::collection::vec(finite(), 0..=3),
        prop::option::of(any::<i64>()),
        prop::option::of(any::<i64>()),
    )
        .prop_map(|(k, at, y, r, u, sc, ca)| ncs_protocol::TelemetryPoint {
            k,
            at,
            y,
            r,
            u,
            tau_sc: sc.map(TimeDelta::from_nanos),
            tau_ca: ca.map(TimeDelta::from_nanos),
        });
    (
        ref_time(),
        "[a-z-]{0,32}",
        prop::collection::vec(point, 1..=6),
        any::<(u64, u64, u64, u64, Option<u64>, u64)>(),
        prop::option::of(prop::collection::vec(
            ("[a-z\\[\\]0-9]{1,32}", finite())
                .prop_map(|(name, value)| ncs_protocol::LawParameter { name, value }),
            0..=8,
        )),
        prop::option::of(
            (
                prop::collection::vec(0u8..=2, 0..=4),
                prop::collection::vec(finite(), 0..=4),
                prop::collection::vec((finite(), finite(), finite()), 0..=4),
                any::<(u64, u64, bool)>(),
            )
                .prop_map(|(mode, model, gains, c)| ncs_protocol::SupervisionState {
                    mode,
                    model,
                    gains: gains.into_iter().map(|(a, b, c)| [a, b, c]).collect(),
                    refused: c.0,
                    fallbacks: c.1,
                    latched: c.2,
                }),
        ),
        prop::collection::vec(
            (
                any::<(u8, u64)>(),
                (finite(), finite(), finite(), finite(), finite()),
                prop::option::of(finite()),
            )
                .prop_map(|((output, step_k), v, peak)| {
                    ncs_protocol::OutputAttributes {
                        output,
                        step_k,
                        target: v.0,
                        rise_time_s: v.1,
                        settling_time_s: v.2,
                        overshoot: v.3,
                        offset: v.4,
                        peak_time_s: peak,
                    }
                }),
            0..=3,
        ),
    )
        .prop_map(
            |(epoch, law, points, c, parameters, supervision, attributes)| {
                ncs_protocol::Telemetry {
                    epoch,
                    law,
                    points,
                    samples_lost: c.0,
                    plans_lost: c.1,
                    health: ncs_protocol::NodeHealth {
                        lateness_p99_ns: c.2,
                        deadline_misses: c.3,
                        sync_bound_ns: c.4,
                    },
                    dropped: c.5,
                    parameters,
                    supervision,
                    attributes,
                }
                .into()
            },
        )
}

fn command() -> impl Strategy<Value = Message> {
    use ncs_protocol::CommandAction;
    let action = prop_oneof![
        ("[a-z_\\[\\]0-9]{0,32}", finite())
            .prop_map(|(name, value)| CommandAction::SetParameter { name, value }),
        (0u8..=4).prop_map(|mode| CommandAction::SetControlMode { mode }),
        "[a-z-]{0,32}".prop_map(|strategy| CommandAction::SetLaw { strategy }),
        prop::collection::vec(finite(), 1..=16)
            .prop_map(|values| CommandAction::SetReference { values }),
        Just(CommandAction::Rearm),
        (0u8..16, finite(), finite(), finite()).prop_map(|(channel, kp, ki, kd)| {
            CommandAction::SetGains {
                channel,
                kp,
                ki,
                kd,
            }
        }),
    ];
    (any::<u32>(), action).prop_map(|(id, action)| ncs_protocol::Command { id, action }.into())
}

fn command_ack() -> impl Strategy<Value = Message> {
    use ncs_protocol::CommandOutcome;
    let outcome = prop_oneof![
        Just(CommandOutcome::Applied),
        "\\PC{0,40}".prop_map(CommandOutcome::refused),
    ];
    (any::<u32>(), any::<Option<u64>>(), outcome).prop_map(|(id, effective_tick, outcome)| {
        ncs_protocol::CommandAck {
            id,
            effective_tick,
            outcome,
        }
        .into()
    })
}

fn servo_state() -> impl Strategy<Value = Message> {
    let channel = (
        finite(),
        finite(),
        prop::option::of(finite()),
        (finite(), finite(), finite()),
        any::<bool>(),
    )
        .prop_map(
            |(r, y, y_m, (kp, ki, kd), mrfc)| ncs_protocol::ServoChannel {
                r,
                y,
                y_m,
                gains: [kp, ki, kd],
                mrfc,
            },
        );
    (
        any::<u64>(),
        prop::collection::vec(1u64..1000, 1..=8),
        prop::collection::vec(channel, 1..=2),
    )
        .prop_map(|(first, steps, channels)| {
            let mut k = first % (u64::MAX / 2);
            let ticks = steps
                .into_iter()
                .map(|step| {
                    k += step;
                    ncs_protocol::ServoTick {
                        k,
                        channels: channels.clone(),
                    }
                })
                .collect();
            ncs_protocol::ServoState { ticks }.into()
        })
}

fn run_control_ack() -> impl Strategy<Value = Message> {
    use ncs_protocol::{CommandOutcome, NodeRunState, RunControl};
    let command = prop_oneof![
        (ref_time(), 1..i64::MAX).prop_map(|(epoch, p)| RunControl::Start {
            epoch,
            period: TimeDelta::from_nanos(p)
        }),
        Just(RunControl::Stop),
        Just(RunControl::Hold),
        Just(RunControl::EmergencyStop),
        Just(RunControl::Resume),
    ];
    let state = prop_oneof![
        Just(NodeRunState::Idle),
        Just(NodeRunState::Running),
        Just(NodeRunState::Holding),
        Just(NodeRunState::EmergencyStopped),
        Just(NodeRunState::WatchdogSafe),
        Just(NodeRunState::Stopped),
    ];
    let outcome = prop_oneof![
        Just(CommandOutcome::Applied),
        "\\PC{0,40}".prop_map(CommandOutcome::refused),
    ];
    (any::<u32>(), command, state, outcome).prop_map(|(seq, command, state, outcome)| {
        ncs_protocol::RunControlAck {
            seq: ncs_protocol::SeqNum(seq),
            command,
            state,
            outcome,
        }
        .into()
    })
}

fn actuator_telemetry() -> impl Strategy<Value = Message> {
    let point = (
        any::<u64>(),
        ref_time(),
        prop::collection::vec(finite(), 0..=MAX_INPUTS_PER_STEP),
        prop_oneof![
            Just(AppliedSource::FreshSlot),
            Just(AppliedSource::Hold),
            Just(AppliedSource::Fallback),
            Just(AppliedSource::Safe)
        ],
        any::<(u32, u32)>(),
    )
        .prop_map(|(k, at, applied, source, b)| ncs_protocol::ActuatorPoint {
            k,
            at,
            applied,
            source,
            buffer_depth: b.0,
            steps_left: b.1,
        });
    (
        ref_time(),
        "[a-z-]{0,32}",
        prop::collection::vec(point, 1..=6),
        any::<(u64, u64, u64, u64, Option<i64>)>(),
        any::<(u64, u64, Option<u64>, u64)>(),
    )
        .prop_map(|(epoch, state, points, c, h)| {
            ncs_protocol::ActuatorTelemetry {
                epoch,
                state,
                points,
                fallback_ticks: c.0,
                hold_ticks: c.1,
                underruns: c.2,
                watchdog_trips: c.3,
                watchdog_left: c.4.map(TimeDelta::from_nanos),
                health: ncs_protocol::NodeHealth {
                    lateness_p99_ns: h.0,
                    deadline_misses: h.1,
                    sync_bound_ns: h.2,
                },
                dropped: h.3,
            }
            .into()
        })
}

fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        servo_state(),
        command(),
        command_ack(),
        run_control_ack(),
        telemetry(),
        actuator_telemetry(),
        sensor_sample(),
        control_sequence(),
        actuator_report(),
        clock(),
        run_control()
    ]
}

fn envelope() -> impl Strategy<Value = Envelope> {
    (
        any::<u16>(),
        any::<u16>(),
        any::<u32>(),
        any::<u32>(),
        ref_time(),
    )
        .prop_map(|(sender, destination, run_id, seq, timestamp)| Envelope {
            sender,
            destination,
            run_id,
            seq: SeqNum(seq),
            timestamp,
        })
}

/// Bytes that start with a valid header (any kind, either flag) so that the body parsers get
/// exercised, not only the magic check.
fn plausible_packet() -> impl Strategy<Value = Vec<u8>> {
    (
        prop::sample::select(MessageKind::ALL.to_vec()),
        any::<bool>(),
        prop::collection::vec(any::<u8>(), HEADER_LEN - 5..HEADER_LEN - 5 + 1),
        prop::collection::vec(any::<u8>(), 0..200),
    )
        .prop_map(|(kind, tagged, rest_of_header, body)| {
            let mut p = MAGIC.to_vec();
            p.push(VERSION);
            p.push(kind.as_u8());
            p.push(u8::from(tagged));
            p.extend(rest_of_header);
            p.extend(body);
            p
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn every_message_round_trips(env in envelope(), msg in message(), tagged in any::<bool>()) {
        let key = tagged.then_some(&KEY);
        let mut buf = [0u8; MAX_PACKET_LEN];
        match encode_packet(&env, &msg, key, &mut buf) {
            Ok(n) => {
                prop_assert!(n <= MAX_PACKET_LEN);
                let (header, back) = decode_packet(&buf[..n], key).unwrap();
                prop_assert_eq!(back, msg);
                prop_assert_eq!(header.sender, env.sender);
                prop_assert_eq!(header.run_id, env.run_id);
                prop_assert_eq!(header.seq, env.seq);
                prop_assert_eq!(header.timestamp, env.timestamp);
                prop_assert_eq!(header.tagged, tagged);
            }
            // Large plans may exceed one datagram; that is the only refusal allowed here.
            Err(EncodeError::Oversize { .. }) => {
                prop_assert_eq!(msg.kind(), MessageKind::ControlSequence);
            }
            Err(e) => prop_assert!(false, "unexpected {:?}", e),
        }
    }

    #[test]
    fn codec_round_trips_in_order(msgs in prop::collection::vec(message(), 1..20)) {
        let mut tx = Codec::new(CodecConfig::new(1, 5).with_key(KEY));
        let mut rx = Codec::new(CodecConfig::new(2, 5).with_key(KEY));
        let now = RefTime::from_nanos(1_000_000_000);
        let mut buf = [0u8; MAX_PACKET_LEN];
        for m in msgs {
            let Ok(bytes) = tx.encode_to(&m, 2, now, &mut buf) else { continue };
            prop_assert_eq!(rx.decode(bytes, now).unwrap().message, m);
        }
        prop_assert_eq!(rx.counters().dropped(), 0);
    }

    #[test]
    fn non_finite_values_are_refused_at_encode(
        k in any::<u64>(),
        mut outputs in prop::collection::vec(finite(), 1..=MAX_OUTPUTS),
        at in any::<prop::sample::Index>(),
        bad in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)],
    ) {
        let i = at.index(outputs.len());
        outputs[i] = bad;
        let msg: Message = SensorSample { k, sampled_at: RefTime::default(), outputs, actuator: None }.into();
        let env = Envelope { sender: 0, destination: 1, run_id: 0, seq: SeqNum(0), timestamp: RefTime::default() };
        let mut buf = [0u8; MAX_PACKET_LEN];
        prop_assert_eq!(
            encode_packet(&env, &msg, None, &mut buf),
            Err(EncodeError::NonFinite { field: "outputs", index: i })
        );
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..1600)) {
        let _ = decode_packet(&bytes, None);
        let _ = decode_packet(&bytes, Some(&KEY));
        let mut rx = Codec::new(CodecConfig::new(2, 5));
        let _ = rx.decode(&bytes, RefTime::default());
        prop_assert_eq!(rx.counters().accepted + rx.counters().dropped(), 1);
    }

    #[test]
    fn plausible_packets_never_panic_and_what_decodes_re_encodes(bytes in plausible_packet()) {
        let _ = decode_packet(&bytes, Some(&KEY));
        if let Ok((header, msg)) = decode_packet(&bytes, None) {
            let env = Envelope {
                sender: header.sender,
                destination: header.destination,
                run_id: header.run_id,
                seq: header.seq,
                timestamp: header.timestamp,
            };
            let mut buf = [0u8; MAX_PACKET_LEN];
            let n = encode_packet(&env, &msg, None, &mut buf).unwrap();
            prop_assert_eq!(decode_packet(&buf[..n], None).unwrap(), (header, msg));
        }
    }

    #[test]
    fn any_change_to_a_tagged_packet_is_detected(
        env in envelope(),
        msg in message(),
        at in any::<prop::sample::Index>(),
        flip in 1u8..=255,
    ) {
        let mut buf = [0u8; MAX_PACKET_LEN];
        let Ok(n) = encode_packet(&env, &msg, Some(&KEY), &mut buf) else { return Ok(()) };
        let i = at.index(n);
        buf[i] ^= flip;
        let r = decode_packet(&buf[..n], Some(&KEY));
        prop_assert!(r.is_err());
        // Truncation is detected too.
        buf[i] ^= flip;
        let r = decode_packet(&buf[..i], Some(&KEY));
        prop_assert!(matches!(
            r,
            Err(DecodeError::Truncated { .. }
                | DecodeError::BadTag
                | DecodeError::MissingTag)
        ), "{:?}", r);
    }
}
