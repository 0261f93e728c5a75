//! The controller node core driven only through encoded datagrams, as the daemon and the
//! testbed drive it.
//!
//! The closed loop uses the discrete timing model of the control crate's regressions
//! (`control/tests/regression.rs`): every node ticks at `k`; a packet sent at tick `j` with a delay
//! of `d` whole steps is handled at tick `j + d`; within a tick the order is sensor, controller,
//! actuator. The actuator is a slot buffer (newer plans overwrite, older never overwrite newer,
//! hold-last on underrun) that reports what it applied and the measured `tau_ca`. With the thesis's
//! plant and 2 + 2 steps of delay, the loop through the node must reproduce the control crate's R1
//! regression exactly: the node only translates.

// Test helpers outside #[test] functions: panicking on a broken loop is the point.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use std::collections::{BTreeMap, VecDeque};

use controller_node::{
    ControllerConfig, ControllerNode, DropReason, Handled, NoPlan, RunState, Silence, StrategyKind,
    TickOutcome,
};
use ncs_control::carima::{Carima, Simulator};
use ncs_control::gpc_ncs::SampleError;
use ncs_control::reference::ReferenceConfig;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    ActuatorCounters, ActuatorReport, AppliedSource, BUFFER_LEN, Codec, CodecConfig,
    ControlSequence, DecodeError, Key, Message, RunControl, SensorSample,
};

const H: TimeDelta = TimeDelta::from_millis(10);
const RUN: u32 = 7;
const SENSOR: u16 = 2;
const CONTROLLER: u16 = 3;
const ACTUATOR: u16 = 4;
const SUPERVISOR: u16 = 9;
const Y_SCALE: f64 = 25.0;
const U_SCALE: f64 = 42.0;

fn at(k: u64) -> RefTime {
    RefTime::from_nanos(0) + H.saturating_mul(k as i64)
}

/// The other ends of the controller's links.
struct Peers {
    sensor: Codec,
    actuator: Codec,
    supervisor: Codec,
    buf: Vec<u8>,
}

impl Peers {
    fn new(key: Option<Key>) -> Self {
        let cfg = |node| {
            let c = CodecConfig::new(node, RUN);
            match &key {
                Some(k) => c.with_key(k.clone()),
                None => c,
            }
        };
        Peers {
            sensor: Codec::new(cfg(SENSOR)),
            actuator: Codec::new(cfg(ACTUATOR)),
            supervisor: Codec::new(cfg(SUPERVISOR)),
            buf: vec![0; BUFFER_LEN],
        }
    }

    fn sample(&mut self, k: u64, outputs: &[f64], now: RefTime) -> Vec<u8> {
        let m = Message::SensorSample(SensorSample {
            k,
            sampled_at: now,
            outputs: outputs.to_vec(),
            actuator: None,
        });
        self.sensor
            .encode_to(&m, CONTROLLER, now, &mut self.buf)
            .unwrap()
            .to_vec()
    }

    fn report(&mut self, step: u64, applied: &[f64], tau_ca: Option<i64>, now: RefTime) -> Vec<u8> {
        let m = Message::ActuatorReport(ActuatorReport {
            step,
            applied: applied.to_vec(),
            source: AppliedSource::FreshSlot,
            newest_plan: None,
            tau_ca: tau_ca.map(TimeDelta::from_nanos),
            buffer_depth: 0,
            counters: ActuatorCounters::default(),
        });
        self.actuator
            .encode_to(&m, CONTROLLER, now, &mut self.buf)
            .unwrap()
            .to_vec()
    }

    fn command(&mut self, command: RunControl, now: RefTime) -> Vec<u8> {
        self.supervisor
            .encode_to(
                &Message::RunControl(command),
                CONTROLLER,
                now,
                &mut self.buf,
            )
            .unwrap()
            .to_vec()
    }

    /// The actuator decodes what the controller sent.
    fn plan(&mut self, bytes: &[u8], now: RefTime) -> ControlSequence {
        match self.actuator.decode(bytes, now).unwrap().message {
            Message::ControlSequence(s) => s,
            other => panic!("expected a control sequence, got {other:?}"),
        }
    }
}

fn node_with(config: &ControllerConfig, key: Option<Key>) -> ControllerNode {
    let mut codec =
        CodecConfig::new(CONTROLLER, RUN).sending(MessageKind::ControlSequence, ACTUATOR);
    if let Some(k) = key {
        codec = codec.with_key(k);
    }
    ControllerNode::new(config, codec, H).unwrap()
}

fn started(config: &ControllerConfig, peers: &mut Peers) -> ControllerNode {
    let mut node = node_with(config, None);
    let start = peers.command(
        RunControl::Start {
            epoch: at(0),
            period: H,
        },
        at(0),
    );
    assert_eq!(
        node.handle_datagram(at(0), &start),
        Ok(Handled::Command {
            command: RunControl::Start {
                epoch: at(0),
                period: H
            },
            state: RunState::Running
        })
    );
    node
}

#[derive(Debug, Default)]
struct Outcome {
    iae: [f64; 2],
    max_err: [f64; 2],
    last_err: [f64; 2],
    hu: Vec<usize>,
    steps: Vec<usize>,
}

/// The closed loop of the module docs, `n` ticks, all traffic as datagrams.
fn closed_loop(
    config: &ControllerConfig,
    d_sc: u64,
    d_ca: u64,
    n: u64,
) -> (Outcome, ControllerNode) {
    let reference = ReferenceConfig::default().build(H).unwrap();
    let mut peers = Peers::new(None);
    let mut node = started(config, &mut peers);
    let mut plant = Simulator::new(Carima::manipulator_nominal());
    let mut to_ctrl: VecDeque<(u64, Vec<u8>)> = VecDeque::new();
    let mut to_act: VecDeque<(u64, Vec<u8>)> = VecDeque::new();
    let mut buffer: BTreeMap<u64, (u64, [f64; 2])> = BTreeMap::new();
    let mut last_applied = [0.0; 2];
    let mut tau_ca: Option<i64> = None;
    let mut applied_prev: Option<[f64; 2]> = None;
    let mut out = Outcome::default();
    let mut datagram = [0u8; BUFFER_LEN];
    for k in 0..n {
        let now = at(k);
        let y_mm = [plant.output()[0] * Y_SCALE, plant.output()[1] * Y_SCALE];
        to_ctrl.push_back((k + d_sc, peers.sample(k, &y_mm, now)));
        if let Some(u) = applied_prev {
            to_ctrl.push_back((k + d_sc, peers.report(k - 1, &u, tau_ca, now)));
        }
        while to_ctrl.front().is_some_and(|(due, _)| *due == k) {
            let (_, bytes) = to_ctrl.pop_front().unwrap();
            node.handle_datagram(now, &bytes).unwrap();
        }
        match node.handle_tick(k, now, &mut datagram) {
            TickOutcome::Send { len, steps } => {
                out.steps.push(steps);
                out.hu.push(node.record().hu.unwrap_or(0));
                to_act.push_back((k + d_ca, datagram[..len].to_vec()));
            }
            TickOutcome::Silent(why) => panic!("tick {k} sent nothing: {why:?}"),
        }
        while to_act.front().is_some_and(|(due, _)| *due == k) {
            let (_, bytes) = to_act.pop_front().unwrap();
            let plan = peers.plan(&bytes, now);
            assert_eq!(plan.first_step, plan.computed_at);
            tau_ca = Some((k - plan.computed_at) as i64 * H.as_nanos());
            for (j, u) in plan.step_vectors().enumerate() {
                let slot = plan.computed_at + j as u64;
                if slot >= k
                    && buffer
                        .get(&slot)
                        .is_none_or(|(kc, _)| *kc < plan.computed_at)
                {
                    buffer.insert(slot, (plan.computed_at, [u[0], u[1]]));
                }
            }
        }
        if let Some((_, u)) = buffer.get(&k) {
            last_applied = *u;
        }
        buffer.retain(|slot, _| *slot > k);
        applied_prev = Some(last_applied);
        let r = reference.value(k as i64);
        for i in 0..2 {
            let e = (y_mm[i] - r).abs();
            out.iae[i] += e * H.as_secs_f64();
            out.max_err[i] = out.max_err[i].max(e);
            out.last_err[i] = e;
        }
        plant.advance(&[last_applied[0] / U_SCALE, last_applied[1] / U_SCALE]);
    }
    (out, node)
}

fn assert_close(got: f64, want: f64, what: &str) {
    let tol = (2e-6 * want.abs()).max(1e-6);
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got:.7}, want {want}"
    );
}

#[test]
fn gpc_ncs_through_the_node_reproduces_r1_and_sends_hu_plus_one_steps() {
    let (o, node) = closed_loop(&ControllerConfig::default(), 2, 2, 1200);
    // The control crate's R1 (tests/regression.rs): same plant, delays and defaults.
    assert_close(o.iae[0], 4.597076, "IAE_x");
    assert_close(o.iae[1], 2.260017, "IAE_y");
    assert_close(o.max_err[0], 1.254130, "max e_x");
    assert_close(o.max_err[1], 0.616678, "max e_y");
    // Hu = alpha + ceil(tau_ca/h) + beta = 1 + 2 + 3 once the first report with tau_ca is in,
    // and every plan is the whole sequence u(k..k+Hu).
    assert_eq!(o.hu[0], 4);
    assert!(o.hu[20..].iter().all(|hu| *hu == 6), "{:?}", &o.hu[..30]);
    assert!(
        o.hu.iter()
            .zip(&o.steps)
            .all(|(hu, steps)| *steps == hu + 1)
    );
    let c = node.counters();
    assert_eq!((c.ticks, c.plans, c.decode_dropped), (1200, 1200, 0));
    assert_eq!(node.record().tau_ca, Some(TimeDelta::from_millis(20)));
    assert_eq!(node.record().tau_sc_steps, Some(2));
    assert_eq!(node.record().tau_sc, Some(TimeDelta::from_millis(20)));
}

#[test]
fn hu_follows_the_reported_tau_ca() {
    let mut peers = Peers::new(None);
    let mut node = started(&ControllerConfig::default(), &mut peers);
    let mut datagram = [0u8; BUFFER_LEN];
    for (k, tau_ms, want_hu) in [
        (0u64, None, 4),
        (1, Some(20), 6),
        (2, Some(35), 8),
        (3, Some(5), 5),
    ] {
        let bytes = peers.sample(k, &[0.0, 0.0], at(k));
        node.handle_datagram(at(k), &bytes).unwrap();
        if k > 0 {
            let bytes = peers.report(k - 1, &[0.0, 0.0], tau_ms.map(|ms| ms * 1_000_000), at(k));
            node.handle_datagram(at(k), &bytes).unwrap();
        }
        let TickOutcome::Send { len, steps } = node.handle_tick(k, at(k), &mut datagram) else {
            panic!("no plan at {k}");
        };
        let plan = peers.plan(&datagram[..len], at(k));
        assert_eq!(
            (plan.computed_at, plan.steps(), steps),
            (k, want_hu + 1, want_hu + 1)
        );
        assert_eq!(node.record().hu, Some(want_hu));
    }
}

#[test]
fn gpc_local_sends_only_u_k_and_tracks_without_delay() {
    let config = ControllerConfig {
        strategy: StrategyKind::GpcLocal,
        ..Default::default()
    };
    // 640 ticks: the end of the dwell after the second move.
    let (o, _) = closed_loop(&config, 0, 0, 640);
    assert!(o.steps.iter().all(|s| *s == 1));
    assert!(o.max_err[0] < 3.0 && o.max_err[1] < 3.0, "{:?}", o.max_err);
    assert!(
        o.last_err[0] < 0.05 && o.last_err[1] < 0.05,
        "{:?}",
        o.last_err
    );
}

#[test]
fn pid_sends_only_u_k_and_tracks_without_delay() {
    let config = ControllerConfig {
        strategy: StrategyKind::Pid,
        ..Default::default()
    };
    let (o, node) = closed_loop(&config, 0, 0, 1200);
    assert!(o.steps.iter().all(|s| *s == 1));
    // Integral action: the error settles after each move.
    assert!(o.max_err[0] < 3.0 && o.max_err[1] < 3.0, "{:?}", o.max_err);
    assert!(
        o.last_err[0] < 0.1 && o.last_err[1] < 0.1,
        "{:?}",
        o.last_err
    );
    assert_eq!(node.record().hu, None);
}

#[test]
fn pid_sends_nothing_before_the_first_measurement() {
    let config = ControllerConfig {
        strategy: StrategyKind::Pid,
        ..Default::default()
    };
    let mut peers = Peers::new(None);
    let mut node = started(&config, &mut peers);
    let mut datagram = [0u8; BUFFER_LEN];
    assert_eq!(
        node.handle_tick(0, at(0), &mut datagram),
        TickOutcome::Silent(Silence::NoPlan(NoPlan::NoMeasurement))
    );
    assert_eq!(node.counters().ticks_no_measurement, 1);
}

/// Feeds the same clean loop to two nodes, one of which also receives every kind of bad
/// input; their output datagrams must stay byte-identical.
#[test]
fn bad_input_is_counted_and_never_changes_what_is_sent() {
    let key = Key::from_bytes([5; 32]);
    let config = ControllerConfig::default();
    let mut clean = node_with(&config, Some(key.clone()));
    let mut dirty = node_with(&config, Some(key.clone()));
    let mut peers = Peers::new(Some(key.clone()));
    let start = peers.command(
        RunControl::Start {
            epoch: at(0),
            period: H,
        },
        at(0),
    );
    clean.handle_datagram(at(0), &start).unwrap();
    dirty.handle_datagram(at(0), &start).unwrap();
    let mut other_run = Codec::new(CodecConfig::new(SENSOR, RUN + 1).with_key(key.clone()));
    let mut no_key = Codec::new(CodecConfig::new(SENSOR, RUN));
    let mut wrong_key =
        Codec::new(CodecConfig::new(SENSOR, RUN).with_key(Key::from_bytes([6; 32])));
    let mut buf = [0u8; BUFFER_LEN];
    let (mut out_clean, mut out_dirty) = ([0u8; BUFFER_LEN], [0u8; BUFFER_LEN]);
    let expect_drop =
        |node: &mut ControllerNode, now, bytes: &[u8], want: fn(&DropReason) -> bool| {
            let got = node.handle_datagram(now, bytes).unwrap_err();
            assert!(want(&got), "unexpected drop reason {got:?}");
        };
    for k in 0..400u64 {
        let now = at(k);
        let y = [(k as f64 * 0.05).sin(), (k as f64 * 0.03).cos()];
        let sample = peers.sample(k, &y, now);
        clean.handle_datagram(now, &sample).unwrap();
        dirty.handle_datagram(now, &sample).unwrap();
        if k > 0 {
            let report = peers.report(k - 1, &[0.5, -0.5], Some(15_000_000), now);
            clean.handle_datagram(now, &report).unwrap();
            dirty.handle_datagram(now, &report).unwrap();
        }
        if k == 10 {
            // Replayed bytes.
            expect_drop(&mut dirty, now, &sample, |e| {
                matches!(e, DropReason::Decode(DecodeError::Replayed { .. }))
            });
            // Another run.
            let m = Message::SensorSample(SensorSample {
                k,
                sampled_at: now,
                outputs: vec![9.0, 9.0],
                actuator: None,
            });
            let bytes = other_run
                .encode_to(&m, CONTROLLER, now, &mut buf)
                .unwrap()
                .to_vec();
            expect_drop(&mut dirty, now, &bytes, |e| {
                matches!(e, DropReason::Decode(DecodeError::WrongRun { .. }))
            });
            // Unauthenticated and forged.
            let bytes = no_key
                .encode_to(&m, CONTROLLER, now, &mut buf)
                .unwrap()
                .to_vec();
            expect_drop(&mut dirty, now, &bytes, |e| {
                matches!(e, DropReason::Decode(DecodeError::MissingTag))
            });
            let bytes = wrong_key
                .encode_to(&m, CONTROLLER, now, &mut buf)
                .unwrap()
                .to_vec();
            expect_drop(&mut dirty, now, &bytes, |e| {
                matches!(e, DropReason::Decode(DecodeError::BadTag))
            });
            // Garbage, empty, truncated.
            expect_drop(&mut dirty, now, b"not a packet at all, just bytes", |e| {
                matches!(e, DropReason::Decode(_))
            });
            expect_drop(&mut dirty, now, &[], |e| matches!(e, DropReason::Decode(_)));
            expect_drop(&mut dirty, now, &sample[..sample.len() - 3], |e| {
                matches!(e, DropReason::Decode(_))
            });
            // The same k again under a fresh sequence number: a duplicate for the core.
            let again = peers.sample(k, &[9.0, 9.0], now);
            expect_drop(&mut dirty, now, &again, |e| {
                matches!(e, DropReason::Sample(SampleError::Duplicate(10)))
            });
            // From the future: far ahead of the current step.
            let future = peers.sample(k + 50, &[9.0, 9.0], now);
            expect_drop(&mut dirty, now, &future, |e| {
                matches!(e, DropReason::Sample(SampleError::Future(60)))
            });
            // Too few outputs; a report of the wrong width; a duplicate report.
            let short = peers.sample(k + 1, &[9.0], now);
            expect_drop(&mut dirty, now, &short, |e| {
                matches!(e, DropReason::TooFewOutputs { got: 1, want: 2 })
            });
            let report = peers.report(k - 1, &[1.0], None, now);
            expect_drop(&mut dirty, now, &report, |e| {
                matches!(e, DropReason::Report(_))
            });
            let report = peers.report(k - 1, &[7.0, 7.0], Some(90_000_000), now);
            expect_drop(&mut dirty, now, &report, |e| {
                matches!(e, DropReason::Report(SampleError::Duplicate(9)))
            });
            // A packet of a kind the controller does not take.
            let plan = Message::ControlSequence(ControlSequence::from_steps(k, k, &[&[1.0, 1.0]]));
            let bytes = peers
                .actuator
                .encode_to(&plan, CONTROLLER, now, &mut buf)
                .unwrap()
                .to_vec();
            expect_drop(&mut dirty, now, &bytes, |e| {
                matches!(e, DropReason::UnexpectedKind(_))
            });
            // A Start with another period or epoch while running.
            let bad = peers.command(
                RunControl::Start {
                    epoch: at(0),
                    period: TimeDelta::from_millis(5),
                },
                now,
            );
            expect_drop(&mut dirty, now, &bad, |e| {
                matches!(e, DropReason::CommandRefused { .. })
            });
            let bad = peers.command(
                RunControl::Start {
                    epoch: at(1),
                    period: H,
                },
                now,
            );
            expect_drop(&mut dirty, now, &bad, |e| {
                matches!(e, DropReason::CommandRefused { .. })
            });
            // A header stamp far from now (stale, or from the future beyond the bound).
            let m = Message::SensorSample(SensorSample {
                k,
                sampled_at: now,
                outputs: vec![9.0, 9.0],
                actuator: None,
            });
            let bytes = peers
                .sensor
                .encode_to(
                    &m,
                    CONTROLLER,
                    now + TimeDelta::from_millis(5_000),
                    &mut buf,
                )
                .unwrap()
                .to_vec();
            expect_drop(&mut dirty, now, &bytes, |e| {
                matches!(e, DropReason::Decode(DecodeError::Stale { .. }))
            });
        }
        if k == 399 {
            // Older than the history.
            let old = peers.sample(3, &[9.0, 9.0], now);
            expect_drop(&mut dirty, now, &old, |e| {
                matches!(e, DropReason::Sample(SampleError::Stale(3)))
            });
        }
        let a = clean.handle_tick(k, now, &mut out_clean);
        let b = dirty.handle_tick(k, now, &mut out_dirty);
        assert_eq!(a, b, "tick {k}");
        let TickOutcome::Send { len, .. } = a else {
            panic!("tick {k}: {a:?}")
        };
        assert_eq!(out_clean[..len], out_dirty[..len], "tick {k}");
    }
    let c = dirty.counters();
    assert_eq!(
        (
            c.samples_duplicate,
            c.samples_future,
            c.samples_bad_width,
            c.samples_stale
        ),
        (1, 1, 1, 1)
    );
    assert_eq!(
        (c.reports_dropped, c.unexpected_kind, c.commands_refused),
        (2, 1, 2)
    );
    assert_eq!(c.decode_dropped, 8);
    let d = dirty.decode_counters();
    assert_eq!(
        (d.replayed, d.wrong_run, d.missing_tag, d.bad_tag, d.stale),
        // The truncated packet's last 16 bytes are read as its tag: a bad tag too.
        (1, 1, 1, 2, 1)
    );
    assert_eq!(clean.counters().decode_dropped, 0);
}

#[test]
fn a_nan_in_a_sample_is_refused_by_the_codec() {
    let mut peers = Peers::new(None);
    let mut node = started(&ControllerConfig::default(), &mut peers);
    let mut bytes = peers.sample(0, &[12.5, 1.0], at(0));
    // No key: the body can be altered in place. Replace 12.5 by a NaN.
    let pattern = 12.5f64.to_le_bytes();
    let pos = bytes.windows(8).position(|w| w == pattern).unwrap();
    bytes[pos..pos + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    assert!(matches!(
        node.handle_datagram(at(0), &bytes),
        Err(DropReason::Decode(DecodeError::NonFinite { .. }))
    ));
    assert_eq!(node.decode_counters().non_finite, 1);
    assert_eq!(node.counters().samples, 0);
}

#[test]
fn non_finite_plans_are_never_sent() {
    // A violently unstable model: the estimator's chain overflows after a few dozen missing
    // samples. The node must send nothing rather than NaN or a clipped infinity.
    let config: ControllerConfig = toml::from_str(
        r#"
        [reference]
        kind = "constant"
        value = 0.0
        [gpc.model]
        kind = "diagonal"
        a = [[-1e10]]
        b = [[0.0, 1.0]]
        "#,
    )
    .unwrap();
    let mut peers = Peers::new(None);
    let mut node = started(&config, &mut peers);
    let bytes = peers.sample(0, &[1.0], at(0));
    node.handle_datagram(at(0), &bytes).unwrap();
    let mut datagram = [0u8; BUFFER_LEN];
    let mut silent = 0;
    for k in 0..45u64 {
        match node.handle_tick(k, at(k), &mut datagram) {
            TickOutcome::Send { len, .. } => {
                let plan = peers.plan(&datagram[..len], at(k));
                assert!(plan.inputs.iter().all(|v| v.is_finite() && v.abs() <= 42.0));
            }
            TickOutcome::Silent(Silence::NoPlan(NoPlan::NonFinite)) => silent += 1,
            other => panic!("tick {k}: {other:?}"),
        }
    }
    assert!(silent > 0);
    assert_eq!(node.counters().ticks_non_finite, silent);
    assert_eq!(node.record().outcome, "non-finite");
}

#[test]
fn run_control_gates_the_ticks() {
    let mut peers = Peers::new(None);
    let mut node = node_with(&ControllerConfig::default(), None);
    let mut datagram = [0u8; BUFFER_LEN];
    assert_eq!(
        node.handle_tick(0, at(0), &mut datagram),
        TickOutcome::Silent(Silence::NotRunning)
    );
    let hold = peers.command(RunControl::Hold, at(0));
    assert!(matches!(
        node.handle_datagram(at(0), &hold),
        Err(DropReason::CommandRefused { .. })
    ));
    let start = peers.command(
        RunControl::Start {
            epoch: at(0),
            period: H,
        },
        at(0),
    );
    node.handle_datagram(at(0), &start).unwrap();
    assert_eq!(node.epoch(), Some(at(0)));
    let send = |node: &mut ControllerNode, peers: &mut Peers, k: u64, datagram: &mut [u8]| {
        let s = peers.sample(k, &[0.0, 0.0], at(k));
        node.handle_datagram(at(k), &s).unwrap();
        node.handle_tick(k, at(k), datagram)
    };
    assert!(matches!(
        send(&mut node, &mut peers, 1, &mut datagram),
        TickOutcome::Send { .. }
    ));
    for (command, state) in [
        (RunControl::Hold, RunState::Holding),
        (RunControl::EmergencyStop, RunState::EmergencyStopped),
        (RunControl::Resume, RunState::Running),
    ] {
        let bytes = peers.command(command, at(2));
        node.handle_datagram(at(2), &bytes).unwrap();
        assert_eq!(node.state(), state);
    }
    let bytes = peers.command(RunControl::Hold, at(2));
    node.handle_datagram(at(2), &bytes).unwrap();
    assert_eq!(
        send(&mut node, &mut peers, 2, &mut datagram),
        TickOutcome::Silent(Silence::Suspended)
    );
    let bytes = peers.command(RunControl::Resume, at(3));
    node.handle_datagram(at(3), &bytes).unwrap();
    assert!(matches!(
        send(&mut node, &mut peers, 3, &mut datagram),
        TickOutcome::Send { .. }
    ));
    let stop = peers.command(RunControl::Stop, at(4));
    node.handle_datagram(at(4), &stop).unwrap();
    assert_eq!(
        send(&mut node, &mut peers, 4, &mut datagram),
        TickOutcome::Silent(Silence::NotRunning)
    );
    // A new run starts from fresh histories: tick 0 of the new epoch is accepted.
    let start = peers.command(
        RunControl::Start {
            epoch: at(10),
            period: H,
        },
        at(10),
    );
    node.handle_datagram(at(10), &start).unwrap();
    let s = peers.sample(0, &[0.0, 0.0], at(10));
    node.handle_datagram(at(10), &s).unwrap();
    assert!(matches!(
        node.handle_tick(0, at(10), &mut datagram),
        TickOutcome::Send { .. }
    ));
    assert_eq!(node.counters().ticks_suspended, 1);
}

#[test]
fn samples_and_reports_that_outrun_a_late_tick_are_kept_for_the_next_one() {
    let mut peers = Peers::new(None);
    let mut node = started(&ControllerConfig::default(), &mut peers);
    let mut datagram = [0u8; BUFFER_LEN];
    for k in 0..2u64 {
        let s = peers.sample(k, &[0.0, 0.0], at(k));
        node.handle_datagram(at(k), &s).unwrap();
        assert!(matches!(
            node.handle_tick(k, at(k), &mut datagram),
            TickOutcome::Send { .. }
        ));
    }
    // The tick thread stalls for 5 periods; samples 2..=6 and reports 1..=5 keep arriving.
    for k in 2..=6u64 {
        let s = peers.sample(k, &[1.0, 1.0], at(k));
        assert_eq!(node.handle_datagram(at(k), &s), Ok(Handled::Sample { k }));
        let r = peers.report(k - 1, &[0.5, 0.5], Some(20_000_000), at(k));
        assert_eq!(
            node.handle_datagram(at(k), &r),
            Ok(Handled::Report { step: k - 1 })
        );
    }
    // The core (last tick 1) took sample 2 and report 1..=2; the rest waited.
    assert_eq!(node.counters().deferred, 4 + 3);
    assert!(matches!(
        node.handle_tick(6, at(6), &mut datagram),
        TickOutcome::Send { .. }
    ));
    // Delivered after tick 6: nothing was lost.
    let c = *node.counters();
    assert_eq!(
        (c.samples, c.samples_future, c.reports, c.reports_dropped),
        (7, 0, 5, 0)
    );
    assert!(matches!(
        node.handle_tick(7, at(7), &mut datagram),
        TickOutcome::Send { .. }
    ));
    assert_eq!(node.record().measured_k, Some(6));
    assert_eq!(node.record().tau_ca, Some(TimeDelta::from_millis(20)));
}
