//! The `hinf` strategy (the paper's controller (3)) driven through the node's datagrams, on the
//! paper's Example 1: the Quanser DC motor, h = 15 ms, r = 5 sin t, delays in (5, 15) ms and
//! the dropout pattern `011011…` on the controller-to-actuator path (paper
//! §4, Example 1).
//!
//! The loop, in continuous time: the sensor samples the full state `[θ, θ']` at `k h` and the
//! controller has it before its tick at `k h + 0.5 ms`; control packet `k` is delivered iff
//! `k mod 3 == 0`, after a delay from a fixed sequence in (5, 15) ms. The actuator is
//! time-triggered, as actuator-node is: at its tick `j h` it applies, of the newest plan that
//! has arrived, the input for step `j`, or the plan's last input when the plan does not reach
//! `j` (a held value). The motor is integrated in closed form between ticks.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use controller_node::{
    ControllerConfig, ControllerNode, DropReason, Handled, RunState, StrategyCounters,
    StrategyKind, TickOutcome,
};
use ncs_control::gpc_ncs::SampleError;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    BUFFER_LEN, Codec, CodecConfig, ControlSequence, Message, RunControl, SensorSample,
};

const H: TimeDelta = TimeDelta::from_millis(15);
const H_S: f64 = 0.015;
const RUN: u32 = 21;
const SENSOR: u16 = 2;
const CONTROLLER: u16 = 3;
const ACTUATOR: u16 = 4;
const SUPERVISOR: u16 = 9;
const A0: f64 = 24.15;
const B0: f64 = 36.96;

fn at(k: u64) -> RefTime {
    RefTime::from_nanos(0) + H.saturating_mul(k as i64)
}

fn config(sequence_length: usize) -> ControllerConfig {
    let text = format!(
        r#"
        strategy = "hinf"
        tick-offset = "500us"
        input-limit = [100.0]
        [reference]
        kind = "sine"
        amplitude = 5.0
        period = "6.283185307s"
        [hinf]
        sequence-length = {sequence_length}
        [hinf.gains]
        k1 = [[-12.984, -0.5767]]
        k2 = [[6.3553]]
        gamma = 0.061
        source = "given"
        tau1 = "5ms"
        tau2 = "60ms"
        period = "15ms"
        max-consecutive-dropouts = 2
        robust = false
        "#
    );
    let config: ControllerConfig = toml::from_str(&text).unwrap();
    assert_eq!(config.strategy, StrategyKind::Hinf);
    config
}

struct Peers {
    sensor: Codec,
    actuator: Codec,
    supervisor: Codec,
    buf: Vec<u8>,
}

impl Peers {
    fn new() -> Self {
        Peers {
            sensor: Codec::new(CodecConfig::new(SENSOR, RUN)),
            actuator: Codec::new(CodecConfig::new(ACTUATOR, RUN)),
            supervisor: Codec::new(CodecConfig::new(SUPERVISOR, RUN)),
            buf: vec![0; BUFFER_LEN],
        }
    }

    fn sample(&mut self, k: u64, state: [f64; 2], now: RefTime) -> Vec<u8> {
        let m = Message::SensorSample(SensorSample {
            k,
            sampled_at: at(k),
            outputs: state.to_vec(),
            actuator: None,
        });
        self.sensor
            .encode_to(&m, CONTROLLER, now, &mut self.buf)
            .unwrap()
            .to_vec()
    }

    fn plan(&mut self, bytes: &[u8], now: RefTime) -> ControlSequence {
        match self.actuator.decode(bytes, now).unwrap().message {
            Message::ControlSequence(s) => s,
            other => panic!("expected a control sequence, got {other:?}"),
        }
    }

    fn started(&mut self, config: &ControllerConfig) -> ControllerNode {
        let mut node = ControllerNode::new(
            config,
            CodecConfig::new(CONTROLLER, RUN).sending(MessageKind::ControlSequence, ACTUATOR),
            H,
        )
        .unwrap();
        let start = RunControl::Start {
            epoch: at(0),
            period: H,
        };
        let bytes = self
            .supervisor
            .encode_to(
                &Message::RunControl(start),
                CONTROLLER,
                at(0),
                &mut self.buf,
            )
            .unwrap()
            .to_vec();
        let handled = node.handle_datagram(at(0), &bytes).unwrap();
        assert!(matches!(
            handled,
            Handled::Command {
                state: RunState::Running,
                ..
            }
        ));
        node
    }
}

/// `θ'' = −a0 θ' + b0 u`, `u` constant over `dt`: the closed form.
fn motor_step(x: [f64; 2], u: f64, dt: f64) -> [f64; 2] {
    let steady = B0 * u / A0;
    let decay = (-A0 * dt).exp();
    let omega = steady + (x[1] - steady) * decay;
    let theta = x[0] + steady * dt + (x[1] - steady) * (1.0 - decay) / A0;
    [theta, omega]
}

/// `y_r(t)` of `ẋ_r = −x_r + 5 sin t`, `x_r(0) = 0`, `y_r = 0.5 x_r`.
fn y_r(t: f64) -> f64 {
    1.25 * (t.sin() - t.cos() + (-t).exp())
}

/// A fixed sequence of delays in (5, 15) ms (a small LCG; the test needs no RNG crate).
fn delays(n: usize) -> Vec<f64> {
    let mut state: u64 = 0x2545_f491_4f6c_dd1d;
    (0..n)
        .map(|_| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            let unit = (state >> 11) as f64 / (1u64 << 53) as f64;
            0.005 + 0.010 * unit
        })
        .collect()
}

/// The tracking error `e(k h) = θ(k h) − y_r(k h)` of a 10 s run.
struct Run {
    errors: Vec<f64>,
    counters: ncs_control::hinf::HinfCounters,
    plan_steps: usize,
}

impl Run {
    fn rms(&self) -> f64 {
        (self.errors.iter().map(|e| e * e).sum::<f64>() / self.errors.len() as f64).sqrt()
    }

    fn max_abs(&self) -> f64 {
        self.errors.iter().fold(0.0, |m, e| m.max(e.abs()))
    }
}

fn run(sequence_length: usize) -> Run {
    run_on(sequence_length, true)
}

fn run_on(sequence_length: usize, network: bool) -> Run {
    let steps = 667; // 10 s
    let mut peers = Peers::new();
    let mut node = peers.started(&config(sequence_length));
    let mut out = vec![0u8; BUFFER_LEN];
    let delays = delays(steps);
    let offset = 0.0005;
    // Plans in flight: (arrival time, plan); delivered: the newest plan that has arrived.
    let mut in_flight: Vec<(f64, ControlSequence)> = Vec::new();
    let mut newest: Option<ControlSequence> = None;
    let mut x = [0.0, 0.0];
    let mut applied = 0.0;
    let mut errors = Vec::with_capacity(steps);
    let mut plan_steps = 0;
    for k in 0..steps as u64 {
        let t = k as f64 * H_S;
        errors.push(x[0] - y_r(t));
        // The actuator's tick at k h: the plans that have arrived, then the slot for k.
        in_flight.retain(|(arrival, plan)| {
            if *arrival <= t {
                if newest
                    .as_ref()
                    .is_none_or(|n| plan.first_step > n.first_step)
                {
                    newest = Some(plan.clone());
                }
                false
            } else {
                true
            }
        });
        if let Some(plan) = &newest
            && plan.first_step <= k
        {
            let last = plan.inputs.len() - 1;
            applied = plan.inputs[((k - plan.first_step) as usize).min(last)];
        }
        // The sensor's sample k, in before the controller's tick.
        let now = at(k) + TimeDelta::from_micros(100);
        let bytes = peers.sample(k, x, now);
        node.handle_datagram(now, &bytes).unwrap();
        let now = at(k) + TimeDelta::from_micros(500);
        if let TickOutcome::Send { len, steps } = node.handle_tick(k, now, &mut out) {
            plan_steps = steps;
            let plan = peers.plan(&out[..len], now);
            if !network {
                // Applied at the sample instant: the delay-free sampled loop.
                applied = plan.inputs[0];
            } else if k % 3 == 0 {
                in_flight.push((t + offset + delays[k as usize], plan));
            }
        }
        x = motor_step(x, applied, H_S);
    }
    let StrategyCounters::Hinf(counters) = node.snapshot().core else {
        panic!("not the hinf core");
    };
    Run {
        errors,
        counters,
        plan_steps,
    }
}

#[test]
fn the_held_law_tracks_the_reference_model_through_delays_and_dropouts() {
    let held = run(1);
    assert_eq!(held.plan_steps, 1);
    let c = held.counters;
    assert_eq!(
        (c.ticks, c.plans, c.samples, c.samples_used),
        (667, 667, 667, 667)
    );
    assert_eq!((c.ticks_without_sample, c.stale_discarded), (0, 0));
    // An independent simulation (RK4 with event-driven hold; the paper prints no such numbers)
    // gives max |e| 0.171, RMS 0.113 for this case; the time-triggered actuator adds up to a period
    // of delay.
    assert!(held.max_abs() < 0.35, "max |e| = {}", held.max_abs());
    assert!(held.rms() < 0.2, "RMS e = {}", held.rms());
}

/// RMS distance of two runs' tracking errors.
fn distance(a: &Run, b: &Run) -> f64 {
    let sum: f64 = a
        .errors
        .iter()
        .zip(&b.errors)
        .map(|(x, y)| (x - y) * (x - y))
        .sum();
    (sum / a.errors.len() as f64).sqrt()
}

#[test]
fn a_predicted_sequence_recovers_the_delay_free_loop() {
    // At r = 5 sin t the error is the design's own (C_r = 0.5 against K2/(-K11) = 0.4895, and
    // the loop's lag): delays and dropouts move it little. What they change is the trajectory;
    // a plan that covers the dropped steps and the wait for the actuator's tick applies, at
    // each tick, the law on the (here exact) predicted state: the delay-free sampled loop.
    let ideal = run_on(1, false);
    let held = run(1);
    let short = run(4);
    let covering = run(6);
    assert_eq!((short.plan_steps, covering.plan_steps), (4, 6));
    let (d_held, d_short, d_covering) = (
        distance(&held, &ideal),
        distance(&short, &ideal),
        distance(&covering, &ideal),
    );
    assert!(
        d_held > 1e-3,
        "the network should move the held loop: {d_held}"
    );
    assert!(d_short < 0.1 * d_held, "N = 4: {d_short} vs held {d_held}");
    assert!(d_covering < 1e-9, "N = 6: {d_covering}");
    // An independent simulation's numbers for case 1 (not in the paper): max |e| 0.171,
    // RMS 0.113.
    assert!(
        (ideal.max_abs() - 0.171).abs() < 0.005,
        "{}",
        ideal.max_abs()
    );
    assert!((ideal.rms() - 0.113).abs() < 0.003, "{}", ideal.rms());
    assert!((held.rms() - ideal.rms()).abs() < 0.01);
}

#[test]
fn zero_before_the_first_sample_and_stale_samples_dropped() {
    let mut peers = Peers::new();
    let mut node = peers.started(&config(1));
    let mut out = vec![0u8; BUFFER_LEN];
    // No sample yet: the paper's default u = 0 is sent.
    let TickOutcome::Send { len, steps } = node.handle_tick(0, at(0), &mut out) else {
        panic!("no plan before the first sample");
    };
    let plan = peers.plan(&out[..len], at(0));
    assert_eq!(
        (plan.first_step, steps, plan.inputs.clone()),
        (0, 1, vec![0.0])
    );
    let _ = node.handle_tick(1, at(1), &mut out);
    let _ = node.handle_tick(2, at(2), &mut out);
    let bytes = peers.sample(2, [0.1, 0.0], at(2));
    node.handle_datagram(at(2), &bytes).unwrap();
    // Sample 1 arrives after sample 2: out of order, discarded (A1).
    let bytes = peers.sample(1, [5.0, 5.0], at(2));
    assert!(matches!(
        node.handle_datagram(at(2), &bytes),
        Err(DropReason::Sample(SampleError::Stale(1)))
    ));
    let TickOutcome::Send { len, .. } = node.handle_tick(3, at(3), &mut out) else {
        panic!("no plan");
    };
    let u = peers.plan(&out[..len], at(3)).inputs[0];
    // K1 x_p(2h) + K2 x_r(2h), x_r(2h) = 5 ∫0^2h e^{-(2h-s)} sin s ds.
    let t: f64 = 2.0 * H_S;
    let x_r = 2.5 * (t.sin() - t.cos() + (-t).exp());
    assert!((u - (-12.984 * 0.1 + 6.3553 * x_r)).abs() < 1e-9, "{u}");
    let StrategyCounters::Hinf(c) = node.snapshot().core else {
        panic!("not the hinf core");
    };
    assert_eq!(c.ticks_without_sample, 3);
    assert_eq!(c.stale_discarded, 1);
    assert_eq!(c.samples_used, 1);
    assert_eq!(node.counters().samples_stale, 1);
}
