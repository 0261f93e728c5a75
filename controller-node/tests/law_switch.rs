//! Switching the node's control law during a run, and tuning it, through the node core:
//! the schedule's checks, the switch at its tick with the hand-over of the loop's history,
//! the rate limit on the first plans, and run-time parameters of the running law.
//!
//! The loop is small on purpose: two decoupled first-order channels `y(k+1) = 0.9 y(k) +
//! 0.05 u(k)` in the node's units, no network delay (the sample of step `k` and the report of
//! step `k - 1` arrive before tick `k`), the actuator applying `u(k)` of the newest plan.

// Test helpers outside #[test] functions: panicking on a broken loop is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use controller_node::{
    ConfigError, ControllerConfig, ControllerNode, ParameterError, StrategyKind, SwitchError,
    TickOutcome,
};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{
    ActuatorCounters, ActuatorReport, AppliedSource, BUFFER_LEN, Codec, CodecConfig, Message,
    RunControl, SensorSample,
};

const H: TimeDelta = TimeDelta::from_millis(10);
const RUN: u32 = 7;

fn at(k: u64) -> RefTime {
    RefTime::from_nanos(0) + H.saturating_mul(k as i64)
}

fn parse(text: &str) -> ControllerConfig {
    toml::from_str(text).unwrap()
}

fn check(text: &str) -> String {
    parse(text).check(H).unwrap_err().to_string()
}

const PID_TO_GPC: &str = r#"
strategy = "pid"
[reference]
kind = "constant"
value = 2.0
[[switch]]
at = "200ms"
strategy = "gpc-ncs"
"#;

#[test]
fn the_schedule_is_checked_entry_by_entry() {
    parse(PID_TO_GPC).check(H).unwrap();
    let e = check(
        "strategy = \"pid\"\n[[switch]]\nat = \"2s\"\nstrategy = \"gpc-ncs\"\n[[switch]]\nat = \"1s\"\nstrategy = \"pid\"",
    );
    assert!(
        e.starts_with("controller.switch[1].at = 1s: switches must be in time order, after the switch before it (2s)"),
        "{e}"
    );
    let e = check("strategy = \"pid\"\n[[switch]]\nat = \"0s\"\nstrategy = \"gpc-ncs\"");
    assert!(
        e.contains("controller.switch[0].at = 0s") && e.contains("after the start"),
        "{e}"
    );
    // Two switches inside one period would map to the same tick.
    let e = check(
        "strategy = \"pid\"\n[[switch]]\nat = \"1001ms\"\nstrategy = \"gpc-ncs\"\n[[switch]]\nat = \"1005ms\"\nstrategy = \"pid\"",
    );
    assert!(e.contains("by at least one period (10ms)"), "{e}");
    let e = check("strategy = \"pid\"\n[[switch]]\nat = \"1s\"\nstrategy = \"pid\"");
    assert!(
        e.contains("controller.switch[0].strategy = \"pid\": that law is already running"),
        "{e}"
    );
    // mpc drives one input from four states; the manipulator's pid two from two.
    let e = check("strategy = \"pid\"\n[[switch]]\nat = \"1s\"\nstrategy = \"mpc\"");
    assert!(
        e.contains(
            "uses 4 outputs and 1 inputs, but the run's first strategy \"pid\" uses 2 and 2"
        ),
        "{e}"
    );
    // A switched-to law's own section is checked, under its entry.
    let e = check("strategy = \"pid\"\n[[switch]]\nat = \"1s\"\nstrategy = \"hinf\"");
    assert!(
        e.starts_with("controller.switch[0] (strategy \"hinf\"): controller.hinf.gains is missing"),
        "{e}"
    );
    let e = check(&format!("{PID_TO_GPC}\n").replace(
        "strategy = \"pid\"\n",
        "strategy = \"pid\"\nswitch-rate-limit = [0.5, -1.0]\n",
    ));
    assert!(
        e.contains("controller.switch-rate-limit[1] = -1: expected a positive, finite number"),
        "{e}"
    );
    let e = check(&PID_TO_GPC.replace(
        "strategy = \"pid\"\n",
        "strategy = \"pid\"\nswitch-rate-limit = [1.0, 2.0, 3.0]\n",
    ));
    assert!(
        e.contains("controller.switch-rate-limit has 3 values; give 1 or 2"),
        "{e}"
    );
    // Parse errors name what a duration looks like, and unknown keys.
    let e = toml::from_str::<ControllerConfig>("[[switch]]\nat = \"6\"\nstrategy = \"pid\"")
        .unwrap_err()
        .to_string();
    assert!(e.contains("\"6\" is not a duration with a unit"), "{e}");
    assert!(
        toml::from_str::<ControllerConfig>(
            "[[switch]]\nat = \"6s\"\nstrategy = \"pid\"\nbogus = 1"
        )
        .is_err()
    );
    // The resolved form reads back to the same schedule.
    let c = parse(PID_TO_GPC);
    assert_eq!(parse(&toml::to_string(&c).unwrap()), c);
    assert!(matches!(
        parse("switch-rate-limit = [0.0]").check(H),
        Err(ConfigError::SwitchRateLimit { index: 0, .. })
    ));
}

/// The node, its peers and the two-channel plant.
struct Loop {
    node: ControllerNode,
    sensor: Codec,
    actuator: Codec,
    buf: Vec<u8>,
    y: [f64; 2],
    applied: [f64; 2],
    /// `u0` applied per step.
    history: Vec<[f64; 2]>,
    plan_steps: Vec<usize>,
    /// The node's count of values cut by the rate limit after each step.
    cut: Vec<u64>,
}

impl Loop {
    fn new(config: &ControllerConfig) -> Loop {
        let mut node = ControllerNode::new(
            config,
            CodecConfig::new(3, RUN).sending(MessageKind::ControlSequence, 4),
            H,
        )
        .unwrap();
        let mut supervisor = Codec::new(CodecConfig::new(9, RUN));
        let mut buf = vec![0; BUFFER_LEN];
        let start = Message::RunControl(RunControl::Start {
            epoch: at(0),
            period: H,
        });
        let bytes = supervisor
            .encode_to(&start, 3, at(0), &mut buf)
            .unwrap()
            .to_vec();
        node.handle_datagram(at(0), &bytes).unwrap();
        Loop {
            node,
            sensor: Codec::new(CodecConfig::new(2, RUN)),
            actuator: Codec::new(CodecConfig::new(4, RUN)),
            buf,
            y: [0.0; 2],
            applied: [0.0; 2],
            history: Vec::new(),
            plan_steps: Vec::new(),
            cut: Vec::new(),
        }
    }

    fn step(&mut self, k: u64) {
        let now = at(k);
        let sample = Message::SensorSample(SensorSample {
            k,
            sampled_at: now,
            outputs: self.y.to_vec(),
            actuator: None,
        });
        let bytes = self
            .sensor
            .encode_to(&sample, 3, now, &mut self.buf)
            .unwrap()
            .to_vec();
        self.node.handle_datagram(now, &bytes).unwrap();
        if k > 0 {
            let report = Message::ActuatorReport(ActuatorReport {
                step: k - 1,
                applied: self.applied.to_vec(),
                source: AppliedSource::FreshSlot,
                newest_plan: None,
                tau_ca: None,
                buffer_depth: 0,
                counters: ActuatorCounters::default(),
            });
            let bytes = self
                .actuator
                .encode_to(&report, 3, now, &mut self.buf)
                .unwrap()
                .to_vec();
            self.node.handle_datagram(now, &bytes).unwrap();
        }
        let mut out = [0u8; BUFFER_LEN];
        match self.node.handle_tick(k, now, &mut out) {
            TickOutcome::Send { len, steps } => {
                let Message::ControlSequence(plan) =
                    self.actuator.decode(&out[..len], now).unwrap().message
                else {
                    panic!("not a control sequence");
                };
                self.applied.copy_from_slice(&plan.inputs[..2]);
                self.plan_steps.push(steps);
            }
            TickOutcome::Silent(why) => panic!("tick {k} silent: {why:?}"),
        }
        self.history.push(self.applied);
        self.cut.push(self.node.counters().values_rate_limited);
        for i in 0..2 {
            self.y[i] = 0.9 * self.y[i] + 0.05 * self.applied[i];
        }
    }

    fn largest_move(&self, steps: std::ops::Range<usize>) -> f64 {
        steps
            .map(|k| {
                (0..2)
                    .map(|i| (self.history[k][i] - self.history[k - 1][i]).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max)
    }
}

#[test]
fn the_node_switches_at_the_scheduled_tick_and_the_gpc_continues_from_the_applied_input() {
    let config = parse(PID_TO_GPC);
    let mut lp = Loop::new(&config);
    assert_eq!(lp.node.strategy(), StrategyKind::Pid);
    for k in 0..20 {
        lp.step(k);
    }
    assert_eq!(lp.node.strategy(), StrategyKind::Pid);
    assert_eq!(lp.node.counters().law_switches, 0);
    let before = lp.applied;
    lp.step(20);
    assert_eq!(lp.node.strategy(), StrategyKind::GpcNcs);
    assert_eq!(lp.node.snapshot().strategy, StrategyKind::GpcNcs);
    assert_eq!(lp.node.counters().law_switches, 1);
    assert_eq!(lp.node.law().name(), "gpc-ncs");
    // The whole GPC sequence from the switch on (alpha + beta + 1 = 5 steps with no delay).
    assert_eq!(lp.plan_steps[19..21], [1, 5]);
    // The GPC's plan is u(k - 1) plus its moves: it starts from the PID's applied input, not
    // from rest (a GPC started cold would begin its moves from zero).
    let first = lp.applied;
    for i in 0..2 {
        assert!(
            (first[i] - before[i]).abs() < 0.5 * before[i].abs().max(1.0),
            "input {i}: {} then {}",
            before[i],
            first[i]
        );
    }
    assert!(before.iter().all(|u| u.abs() > 1.0), "{before:?}");
    for k in 21..200 {
        lp.step(k);
    }
    // And it tracks the constant reference 2.0 under the GPC.
    assert!(lp.y.iter().all(|y| (y - 2.0).abs() < 0.05), "{:?}", lp.y);
}

/// A switch during the PID's rise from rest, where the GPC's plan differs from the PID's
/// input even from the same history.
const EARLY: &str = r#"
strategy = "pid"
[reference]
kind = "constant"
value = 2.0
[[switch]]
at = "50ms"
strategy = "gpc-ncs"
"#;

#[test]
fn the_rate_limit_bounds_the_first_plans_of_the_new_law_until_its_plan_is_reached() {
    let rate = 0.05;
    let limited = EARLY.replace(
        "strategy = \"pid\"\n",
        &format!("strategy = \"pid\"\nswitch-rate-limit = [{rate}]\n"),
    );
    let mut lp = Loop::new(&parse(&limited));
    let mut free = Loop::new(&parse(EARLY));
    for k in 0..150 {
        lp.step(k);
        free.step(k);
    }
    // The hand-over: from the switch (tick 5) to the first plan the limit did not cut.
    let end = (5..150).find(|&k| lp.cut[k] == lp.cut[k - 1]).unwrap();
    let (limited_move, free_move) = (lp.largest_move(5..end + 1), free.largest_move(5..6));
    assert!(limited_move <= rate * (1.0 + 1e-9), "{limited_move}");
    assert!(
        free_move > rate,
        "without the limit the GPC's first input moves only {free_move}"
    );
    let cut = lp.node.counters().values_rate_limited;
    assert!(cut > 0);
    // The hand-over ended: no more values are cut, and both runs settle alike.
    lp.step(150);
    assert_eq!(lp.node.counters().values_rate_limited, cut);
    for i in 0..2 {
        assert!((lp.y[i] - 2.0).abs() < 0.05, "{:?} {:?}", lp.y, free.y);
    }
}

#[test]
fn the_running_laws_parameters_are_listed_read_and_changed_with_checks() {
    let mut lp = Loop::new(&parse(PID_TO_GPC));
    let names: Vec<String> = lp
        .node
        .law()
        .parameters()
        .into_iter()
        .map(|p| p.name)
        .collect();
    assert_eq!(
        names,
        ["kp[0]", "ki[0]", "kd[0]", "kp[1]", "ki[1]", "kd[1]"]
    );
    lp.node.law_mut().set_parameter("ki[0]", 12.5).unwrap();
    assert_eq!(lp.node.law().parameter("ki[0]").unwrap(), 12.5);
    let e = lp.node.law_mut().set_parameter("kp[1]", 2e6).unwrap_err();
    assert!(matches!(e, ParameterError::OutOfRange { .. }));
    assert_eq!(
        e.to_string(),
        "kp[1] = 2000000: expected a finite value from 0 to 1000000"
    );
    for k in 0..=20 {
        lp.step(k);
    }
    // After the switch the GPC's weights and horizon rule are what can be tuned.
    let gpc = lp.node.law().parameters();
    let names: Vec<&str> = gpc.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["q[0]", "q[1]", "r[0]", "r[1]", "alpha", "beta"]);
    lp.node.law_mut().set_parameter("r[1]", 0.5).unwrap();
    assert_eq!(lp.node.law().parameter("r[1]").unwrap(), 0.5);
    let e = lp.node.law_mut().set_parameter("alpha", 1.5).unwrap_err();
    assert_eq!(e.to_string(), "alpha = 1.5: expected a whole number");
    let e = lp.node.law_mut().set_parameter("beta", 20.0).unwrap_err();
    assert!(
        e.to_string()
            .contains("alpha + beta must not exceed hu-max = 20"),
        "{e}"
    );
    let e = lp.node.law().parameter("lambda").unwrap_err().to_string();
    assert!(
        e.starts_with("gpc-ncs has no parameter \"lambda\"; it has: q[0], q[1]"),
        "{e}"
    );
    // The loop runs on with the changed weight.
    for k in 21..60 {
        lp.step(k);
    }
}

#[test]
fn a_switch_asked_for_during_the_run_takes_place_at_the_next_tick() {
    let config = parse(
        r#"
strategy = "pid"
[reference]
kind = "constant"
value = 2.0
"#,
    );
    let mut lp = Loop::new(&config);
    for k in 0..20 {
        lp.step(k);
    }
    // Refused: the running law, a law of another shape, a law whose section does not build.
    assert!(matches!(
        lp.node.switch_law(StrategyKind::Pid),
        Err(SwitchError::SameStrategy(StrategyKind::Pid))
    ));
    let e = lp.node.switch_law(StrategyKind::Mpc).unwrap_err();
    assert!(
        matches!(
            e,
            SwitchError::Shape {
                p: 4,
                m: 1,
                want_p: 2,
                want_m: 2,
                ..
            }
        ),
        "{e}"
    );
    assert!(matches!(
        lp.node.switch_law(StrategyKind::Hinf),
        Err(SwitchError::Build {
            strategy: StrategyKind::Hinf,
            ..
        })
    ));
    // Asked for, cancelled, asked for again: one switch, at the next tick.
    lp.node.switch_law(StrategyKind::GpcNcs).unwrap();
    lp.node.switch_law(StrategyKind::Pid).unwrap();
    lp.node.switch_law(StrategyKind::GpcNcs).unwrap();
    assert!(matches!(
        lp.node.switch_law(StrategyKind::GpcNcs),
        Err(SwitchError::SameStrategy(StrategyKind::GpcNcs))
    ));
    assert_eq!(lp.node.strategy(), StrategyKind::Pid);
    assert_eq!(lp.node.record().law, "pid", "the trace's law column");
    lp.step(20);
    assert_eq!(lp.node.strategy(), StrategyKind::GpcNcs);
    assert_eq!(lp.node.record().law, "gpc-ncs");
    assert_eq!(lp.node.counters().law_switches, 1);
    assert_eq!(lp.plan_steps[19..21], [1, 5]);
    for k in 21..200 {
        lp.step(k);
    }
    assert!(lp.y.iter().all(|y| (y - 2.0).abs() < 0.05), "{:?}", lp.y);
    // And back, from a running GPC.
    lp.node.switch_law(StrategyKind::Pid).unwrap();
    lp.step(200);
    assert_eq!(lp.node.strategy(), StrategyKind::Pid);
    assert_eq!(lp.node.counters().law_switches, 2);
}
