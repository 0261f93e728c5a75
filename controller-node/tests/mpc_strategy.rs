//! The `mpc` strategy (thesis Ch. 4) driven through the node's datagrams, on the thesis's
//! four-state X-axis model.
//!
//! The loop is the thesis's experiment in discrete time (thesis §4.5
//! and §4.6): the sensor publishes the full state `[mm, mm/s, psi, psi]` every tick with no
//! delay (`τ_sc = 0`); the controller's packets pass a FIFO of `d` entries (each arrival is
//! pushed, then the oldest is forwarded while more than `d` are held), so a plan computed at
//! `k` arrives at `k + d`; the actuator keeps the newest plan, applies its element `k − k_c`,
//! and applies zero once the plan is exhausted (as the thesis's analysis pads the plan, §4.3.2). It
//! reports what it applied and the plan's measured delay. Within a tick the order is sensor,
//! controller, FIFO, actuator.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use std::collections::VecDeque;

use controller_node::{
    ControllerConfig, ControllerNode, DropReason, Handled, NoPlan, RunState, Silence,
    StrategyCounters, StrategyKind, TickOutcome,
};
use ncs_control::mpc::model::{
    THESIS_X_AXIS_A, THESIS_X_AXIS_B, THESIS_X_AXIS_INPUT_SCALE, THESIS_X_AXIS_STATE_SCALE,
};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    ActuatorCounters, ActuatorReport, AppliedSource, BUFFER_LEN, Codec, CodecConfig,
    ControlSequence, Message, RunControl, SensorSample,
};

const H: TimeDelta = TimeDelta::from_millis(10);
const RUN: u32 = 11;
const SENSOR: u16 = 2;
const CONTROLLER: u16 = 3;
const ACTUATOR: u16 = 4;
const SUPERVISOR: u16 = 9;

fn at(k: u64) -> RefTime {
    RefTime::from_nanos(0) + H.saturating_mul(k as i64)
}

fn mpc_config() -> ControllerConfig {
    ControllerConfig {
        strategy: StrategyKind::Mpc,
        ..ControllerConfig::default()
    }
}

/// The peers' codecs.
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

    fn sample(&mut self, k: u64, outputs: &[f64]) -> Vec<u8> {
        let m = Message::SensorSample(SensorSample {
            k,
            sampled_at: at(k),
            outputs: outputs.to_vec(),
            actuator: None,
        });
        self.sensor
            .encode_to(&m, CONTROLLER, at(k), &mut self.buf)
            .unwrap()
            .to_vec()
    }

    fn report(&mut self, step: u64, applied: f64, tau_ca: Option<TimeDelta>, k: u64) -> Vec<u8> {
        let m = Message::ActuatorReport(ActuatorReport {
            step,
            applied: vec![applied],
            source: AppliedSource::FreshSlot,
            newest_plan: None,
            tau_ca,
            buffer_depth: 0,
            counters: ActuatorCounters::default(),
        });
        self.actuator
            .encode_to(&m, CONTROLLER, at(k), &mut self.buf)
            .unwrap()
            .to_vec()
    }

    fn plan(&mut self, bytes: &[u8], k: u64) -> ControlSequence {
        match self.actuator.decode(bytes, at(k)).unwrap().message {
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

/// The thesis's X-axis model in its normalised units, driven in mA, read in physical units.
struct Plant {
    x: [f64; 4],
}

impl Plant {
    fn from_mm(y_mm: f64) -> Self {
        Plant {
            x: [y_mm / THESIS_X_AXIS_STATE_SCALE[0], 0.0, 0.0, 0.0],
        }
    }

    fn state(&self) -> [f64; 4] {
        let mut out = [0.0; 4];
        for i in 0..4 {
            out[i] = self.x[i] * THESIS_X_AXIS_STATE_SCALE[i];
        }
        out
    }

    fn advance(&mut self, u_ma: f64) {
        let u = u_ma / THESIS_X_AXIS_INPUT_SCALE;
        let mut next = [0.0; 4];
        for i in 0..4 {
            next[i] = (0..4)
                .map(|j| THESIS_X_AXIS_A[i][j] * self.x[j])
                .sum::<f64>()
                + THESIS_X_AXIS_B[i] * u;
        }
        self.x = next;
    }
}

/// What a run shows.
#[derive(Debug)]
struct Run {
    /// Position in mm at each tick.
    y: Vec<f64>,
    /// The input the actuator applied at each tick (mA).
    u: Vec<f64>,
    /// Steps in each plan sent.
    steps: Vec<usize>,
    /// Ticks on which the actuator's plan was exhausted (zero applied).
    exhausted: usize,
    node: ControllerNode,
}

impl Run {
    /// The first time after which `|y|` stays within `band` mm, in seconds.
    fn settling_s(&self, band: f64) -> Option<f64> {
        let last_out = self.y.iter().rposition(|y| y.abs() > band);
        match last_out {
            None => Some(0.0),
            Some(i) if i + 1 < self.y.len() => Some((i + 1) as f64 * H.as_secs_f64()),
            Some(_) => None,
        }
    }
}

/// Regulation from `y0_mm` through a downlink FIFO of `depth` entries for `ticks` ticks.
fn closed_loop(config: &ControllerConfig, y0_mm: f64, depth: usize, ticks: u64) -> Run {
    let mut peers = Peers::new();
    let mut node = peers.started(config);
    let mut plant = Plant::from_mm(y0_mm);
    let mut fifo: VecDeque<Vec<u8>> = VecDeque::new();
    let mut newest: Option<(ControlSequence, TimeDelta)> = None;
    let mut previous: Option<(u64, f64)> = None;
    let mut run = Run {
        y: Vec::new(),
        u: Vec::new(),
        steps: Vec::new(),
        exhausted: 0,
        node: ControllerNode::new(
            config,
            CodecConfig::new(CONTROLLER, RUN).sending(MessageKind::ControlSequence, ACTUATOR),
            H,
        )
        .unwrap(),
    };
    let mut datagram = [0u8; BUFFER_LEN];
    for k in 0..ticks {
        let x = plant.state();
        let bytes = peers.sample(k, &x);
        node.handle_datagram(at(k), &bytes).unwrap();
        if let Some((step, u)) = previous {
            let tau = newest.as_ref().map(|(_, tau)| *tau);
            let bytes = peers.report(step, u, tau, k);
            node.handle_datagram(at(k), &bytes).unwrap();
        }
        match node.handle_tick(k, at(k), &mut datagram) {
            TickOutcome::Send { len, steps } => {
                run.steps.push(steps);
                fifo.push_back(datagram[..len].to_vec());
            }
            TickOutcome::Silent(why) => panic!("tick {k} sent nothing: {why:?}"),
        }
        while fifo.len() > depth {
            let bytes = fifo.pop_front().unwrap();
            let plan = peers.plan(&bytes, k);
            let tau = H.saturating_mul((k - plan.computed_at) as i64);
            if newest
                .as_ref()
                .is_none_or(|(p, _)| p.computed_at < plan.computed_at)
            {
                newest = Some((plan, tau));
            }
        }
        let u = match &newest {
            Some((plan, _)) => {
                let a = (k - plan.first_step) as usize;
                if a < plan.steps() {
                    plan.inputs[a]
                } else {
                    run.exhausted += 1;
                    0.0
                }
            }
            None => 0.0,
        };
        run.y.push(x[0]);
        run.u.push(u);
        previous = Some((k, u));
        plant.advance(u);
    }
    run.node = node;
    run
}

/// The thesis's design with the input bound only: its `|ẏ| ≤ 0.1` cannot hold from 5 mm on
/// the identified model (docs/mpc.md), and the steady state of a saturated input already
/// violates it (`ẏ = 0.8727 u`), which the soft bound turns into a plan that holds the bound
/// at zero and one step of delay (see docs/mpc.md, "Fig. 4.6 in virtual time").
fn input_bound_only() -> ControllerConfig {
    let mut config = mpc_config();
    config.mpc.state_bounds.clear();
    config
}

#[test]
fn mpc_through_the_node_regulates_from_5_mm_without_delay() {
    let run = closed_loop(&input_bound_only(), 5.0, 0, 300);
    // Every tick sends the whole plan of H = 15 inputs, within the thesis's |u| ≤ 0.2 (8.4 mA).
    assert!(run.steps.iter().all(|s| *s == 15), "{:?}", &run.steps[..5]);
    assert!(run.u.iter().all(|u| u.abs() <= 8.4 + 1e-9));
    assert!(
        run.u.iter().any(|u| u.abs() > 8.0),
        "the input bound is reached"
    );
    assert_eq!(run.exhausted, 0);
    let settle = run.settling_s(0.05).expect("settles");
    assert!(settle < 2.0, "settling {settle} s");
    let record = run.node.record();
    assert_eq!((record.hu, record.h2), (Some(15), Some(15)));
    assert_eq!(record.tau_sc_steps, Some(0));
    assert_eq!(record.tau_ca, Some(TimeDelta::ZERO));
    // The observer's estimate at k is the measured state (τ_sc = 0, C = I).
    assert!(record.estimated_valid);
    for (e, m) in record.estimated.iter().zip(&record.measured) {
        assert!(
            (e - m).abs() < 1e-9,
            "{:?} vs {:?}",
            record.estimated,
            record.measured
        );
    }
    let snapshot = run.node.snapshot();
    assert_eq!(snapshot.strategy, StrategyKind::Mpc);
    let StrategyCounters::Mpc(c) = snapshot.core else {
        panic!("{:?}", snapshot.core)
    };
    assert_eq!(
        (c.ticks, c.plans, c.samples, c.reports),
        (300, 300, 300, 299)
    );
    assert_eq!(
        (
            c.solver_failed,
            c.sensor_link_failed,
            c.soft_constraint_active
        ),
        (0, 0, 0)
    );
}

#[test]
fn mpc_with_the_soft_velocity_bound_regulates_through_a_three_step_fifo() {
    let run = closed_loop(&mpc_config(), 5.0, 3, 400);
    let settle = run.settling_s(0.05).expect("settles at 3 steps");
    assert!(settle < 3.0, "settling {settle} s at 3 steps");
    // The first three ticks have no plan yet: the actuator applies zero.
    assert_eq!(&run.u[..3], &[0.0; 3]);
    assert_eq!(run.exhausted, 0);
    assert_eq!(run.node.record().tau_ca, Some(TimeDelta::from_millis(30)));
    let StrategyCounters::Mpc(c) = run.node.snapshot().core else {
        panic!("not mpc")
    };
    // The bound is infeasible early on: softened and counted, not a failure.
    assert!(
        c.soft_constraint_active > 0 && c.soft_constraint_active < 400,
        "{c:?}"
    );
    assert_eq!((c.plans, c.solver_failed), (400, 0));
}

#[test]
fn mpc_sends_nothing_before_a_state_and_drops_partial_states() {
    let mut peers = Peers::new();
    let mut node = peers.started(&mpc_config());
    let mut datagram = [0u8; BUFFER_LEN];
    assert_eq!(
        node.handle_tick(0, at(0), &mut datagram),
        TickOutcome::Silent(Silence::NoPlan(NoPlan::NoMeasurement))
    );
    // The two axis positions of the manipulator's sensor are not a state.
    let bytes = peers.sample(1, &[5.0, 0.0]);
    assert!(matches!(
        node.handle_datagram(at(1), &bytes),
        Err(DropReason::TooFewOutputs { got: 2, want: 4 })
    ));
    assert_eq!(
        node.handle_tick(1, at(1), &mut datagram),
        TickOutcome::Silent(Silence::NoPlan(NoPlan::NoMeasurement))
    );
    let bytes = peers.sample(2, &[5.0, 0.0, 0.0, 0.0]);
    node.handle_datagram(at(2), &bytes).unwrap();
    let TickOutcome::Send { len, steps } = node.handle_tick(2, at(2), &mut datagram) else {
        panic!("no plan once a state arrived");
    };
    let plan = peers.plan(&datagram[..len], 2);
    assert_eq!((plan.computed_at, plan.first_step, steps), (2, 2, 15));
    // From +5 mm the plan stays inside the input bound and uses it (|ẏ| ≤ 0.1 cannot hold
    // from here, so the core regulates first: docs/mpc.md).
    assert!(
        plan.inputs.iter().all(|u| u.abs() <= 8.4 + 1e-9)
            && plan.inputs.iter().any(|u| u.abs() > 8.4 - 1e-9),
        "{:?}",
        plan.inputs
    );
    // A tick that does not advance is refused.
    assert_eq!(
        node.handle_tick(2, at(2), &mut datagram),
        TickOutcome::Silent(Silence::NoPlan(NoPlan::NotMonotonic))
    );
    // A state much older than tau-max (20 steps) no longer drives a plan.
    assert_eq!(
        node.handle_tick(40, at(40), &mut datagram),
        TickOutcome::Silent(Silence::NoPlan(NoPlan::SensorLinkFailed))
    );
}
