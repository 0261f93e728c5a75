//! `[actuator] apply = "on-arrival"`: the paper's event-driven zero-order hold on top of the
//! buffered actuator (module docs of `actuator_node::actuator`).

use actuator_node::{
    ActuatorConfig, ActuatorCore, ActuatorState, AppliedOnArrival, ApplyMode, Command, InputSource,
    PlanError, PlanOutcome,
};
use ncs_protocol::ControlSequence;
use ncs_protocol::time::{RefTime, TimeDelta};

const RUN: u32 = 42;
const H_MS: i64 = 10;

fn at_us(us: i64) -> RefTime {
    RefTime::from_nanos(us * 1_000)
}

fn at_ms(ms: i64) -> RefTime {
    at_us(ms * 1_000)
}

/// Reference time of tick k (no tick offset).
fn tick_time(k: u64) -> RefTime {
    at_ms(k as i64 * H_MS)
}

fn config(apply: ApplyMode) -> ActuatorConfig {
    ActuatorConfig {
        inputs: 1,
        watchdog_ms: 1e6,
        apply,
        ..ActuatorConfig::default()
    }
}

fn started(config: ActuatorConfig) -> ActuatorCore {
    let mut core = match ActuatorCore::new(config, RUN) {
        Ok(core) => core,
        Err(error) => panic!("test config refused: {error}"),
    };
    let start = Command::Start {
        epoch: at_ms(0),
        period: TimeDelta::from_millis(H_MS),
    };
    match core.handle_command(start, at_ms(0)) {
        Ok(outcome) => assert_eq!(outcome.state, ActuatorState::Running),
        Err(error) => panic!("start refused: {error}"),
    }
    core
}

/// A single-input plan computed at `k_c` for steps `k_c..` with these values.
fn plan(k_c: u64, values: &[f64]) -> ControlSequence {
    ControlSequence {
        computed_at: k_c,
        first_step: k_c,
        inputs: values.to_vec(),
        inputs_per_step: 1,
    }
}

/// Hand a plan over at `at`, sent at its computation tick.
fn arrive(
    core: &mut ActuatorCore,
    p: &ControlSequence,
    at: RefTime,
) -> Result<PlanOutcome, PlanError> {
    core.handle_plan(p.view(), RUN, tick_time(p.computed_at), at)
}

fn applied_now(outcome: Result<PlanOutcome, PlanError>) -> Option<AppliedOnArrival> {
    match outcome {
        Ok(outcome) => outcome.applied_now,
        Err(error) => panic!("plan refused: {error}"),
    }
}

#[test]
fn a_newest_plan_mid_period_is_applied_at_once_through_the_limits() {
    let mut core = started(ActuatorConfig {
        input_min: vec![-42.0],
        input_max: vec![3.0],
        max_change_per_tick: vec![10.0],
        ..config(ApplyMode::OnArrival)
    });
    assert_eq!(core.handle_tick(0, tick_time(0)).applied, vec![0.0]);
    // ControlSequence 0 arrives 7.3 ms into step 0: clamped to 3 and applied now, not at tick 1.
    let outcome = arrive(&mut core, &plan(0, &[7.0]), at_us(7_300));
    assert_eq!(
        applied_now(outcome),
        Some(AppliedOnArrival {
            current_step: Some(0),
            plan_step: 0
        })
    );
    assert_eq!(core.last_applied(), &[3.0]);
    assert_eq!(core.counters().clamped_values, 1);
    assert_eq!(core.counters().applied_on_arrival, 1);
    // Tick 1 holds it (the slot for 1 is empty, the plan counts as applied).
    let tick = core.handle_tick(1, tick_time(1));
    assert_eq!((tick.source, tick.applied), (InputSource::Hold, vec![3.0]));
    assert_eq!(tick.counters.late_plan_holds, 0);
    // ControlSequence 1 asks for -50: clamped to -42, then rate limited from the last applied 3 to -7.
    let outcome = arrive(&mut core, &plan(1, &[-50.0]), at_us(13_000));
    assert_eq!(applied_now(outcome).map(|a| a.plan_step), Some(1));
    assert_eq!(core.last_applied(), &[-7.0]);
    assert_eq!(core.counters().rate_limited_values, 1);
    // The ticks' rate limit continues from the value applied on arrival.
    let tick = core.handle_tick(2, tick_time(2));
    assert_eq!((tick.source, tick.applied), (InputSource::Hold, vec![-7.0]));
    assert_eq!(tick.counters.applied_on_arrival, 2);
}

#[test]
fn stale_and_duplicate_plans_are_not_applied_but_still_fill_slots() {
    let mut core = started(config(ApplyMode::OnArrival));
    core.handle_tick(0, tick_time(0));
    core.handle_tick(1, tick_time(1));
    // ControlSequence 1 (one input) arrives first and acts; plan 0 (five inputs) arrives after it.
    let newer = plan(1, &[10.0]);
    assert!(applied_now(arrive(&mut core, &newer, at_us(14_000))).is_some());
    let older = plan(0, &[0.0, 0.1, 0.2, 0.3, 0.4]);
    let outcome = arrive(&mut core, &older, at_us(16_000));
    let outcome = outcome.unwrap_or_else(|e| panic!("refused: {e}"));
    assert!(!outcome.newest);
    assert_eq!(outcome.applied_now, None);
    assert_eq!(outcome.slots.written, 3, "steps 2..=4 of the older plan");
    assert_eq!(core.last_applied(), &[10.0]);
    // A duplicate of the newest plan is not newest either.
    assert_eq!(applied_now(arrive(&mut core, &newer, at_us(17_000))), None);
    assert_eq!(core.counters().applied_on_arrival, 1);
    // The ticks apply the older plan's slots as the buffer always did.
    let tick = core.handle_tick(2, tick_time(2));
    assert_eq!(
        (tick.source, tick.applied, tick.plan_computed_at),
        (InputSource::FreshSlot, vec![0.2], Some(0))
    );
}

#[test]
fn nothing_is_applied_on_arrival_outside_running() {
    let mut core = started(config(ApplyMode::OnArrival));
    core.handle_tick(0, tick_time(0));
    assert!(applied_now(arrive(&mut core, &plan(0, &[5.0]), at_us(3_000))).is_some());
    let _ = core.handle_command(Command::Hold, at_us(4_000));
    assert_eq!(core.state(), ActuatorState::Holding);
    let refused = arrive(&mut core, &plan(1, &[6.0]), at_us(12_000));
    assert!(matches!(refused, Err(PlanError::NotAccepting { .. })));
    assert_eq!(core.last_applied(), &[5.0]);
    let _ = core.handle_command(Command::EmergencyStop, at_us(13_000));
    assert_eq!(core.last_applied(), &[0.0], "the safe input");
    let refused = arrive(&mut core, &plan(2, &[7.0]), at_us(22_000));
    assert!(matches!(refused, Err(PlanError::NotAccepting { .. })));
    assert_eq!(core.last_applied(), &[0.0]);
    assert_eq!(core.counters().applied_on_arrival, 1);
    let mut idle = match ActuatorCore::new(config(ApplyMode::OnArrival), RUN) {
        Ok(core) => core,
        Err(error) => panic!("{error}"),
    };
    let refused = arrive(&mut idle, &plan(0, &[1.0]), at_us(1_000));
    assert!(matches!(refused, Err(PlanError::NotAccepting { .. })));
    assert_eq!(idle.counters().applied_on_arrival, 0);
}

#[test]
fn on_tick_never_applies_on_arrival() {
    let mut core = started(config(ApplyMode::OnTick));
    core.handle_tick(0, tick_time(0));
    let outcome = arrive(&mut core, &plan(0, &[5.0, 6.0]), at_us(3_000));
    let outcome = outcome.unwrap_or_else(|e| panic!("refused: {e}"));
    assert!(outcome.newest && outcome.fresh);
    assert_eq!(outcome.applied_now, None);
    assert_eq!(core.last_applied(), &[0.0], "nothing until the tick");
    let tick = core.handle_tick(1, tick_time(1));
    assert_eq!(
        (tick.source, tick.applied),
        (InputSource::FreshSlot, vec![6.0])
    );
    assert_eq!(tick.counters.applied_on_arrival, 0);
}

#[test]
fn the_next_tick_takes_the_plans_next_input_when_it_has_one() {
    let mut core = started(config(ApplyMode::OnArrival));
    core.handle_tick(0, tick_time(0));
    core.handle_tick(1, tick_time(1));
    let outcome = arrive(&mut core, &plan(1, &[1.0, 2.0, 3.0]), at_us(15_000));
    assert_eq!(applied_now(outcome).map(|a| a.plan_step), Some(1));
    assert_eq!(core.last_applied(), &[1.0]);
    for (k, want) in [(2, 2.0), (3, 3.0)] {
        let tick = core.handle_tick(k, tick_time(k));
        assert_eq!(
            (tick.source, tick.applied),
            (InputSource::FreshSlot, vec![want])
        );
    }
    // Then dry: the hold fallback keeps the last slot's value.
    let tick = core.handle_tick(4, tick_time(4));
    assert_eq!((tick.source, tick.applied), (InputSource::Hold, vec![3.0]));
}

#[test]
fn the_input_for_the_current_step_or_the_nearest_one() {
    let mut core = started(config(ApplyMode::OnArrival));
    // Before tick 0 is due: the plan's first input.
    let early = arrive(&mut core, &plan(0, &[1.0, 2.0]), at_ms(-1));
    assert_eq!(
        applied_now(early),
        Some(AppliedOnArrival {
            current_step: None,
            plan_step: 0
        })
    );
    assert_eq!(core.last_applied(), &[1.0]);
    // Late: plan 1 (steps 1..=2) arrives in step 4 (no tick run since): its last input.
    let late = arrive(&mut core, &plan(1, &[10.0, 20.0]), at_us(45_000));
    assert_eq!(
        applied_now(late),
        Some(AppliedOnArrival {
            current_step: Some(4),
            plan_step: 2
        })
    );
    assert_eq!(core.last_applied(), &[20.0]);
    // A plan whose first step is after the current step: its first input.
    let ahead = ControlSequence {
        computed_at: 5,
        first_step: 7,
        inputs: vec![70.0, 80.0],
        inputs_per_step: 1,
    };
    let outcome = arrive(&mut core, &ahead, at_us(51_000));
    assert_eq!(applied_now(outcome).map(|a| a.plan_step), Some(7));
    assert_eq!(core.last_applied(), &[70.0]);
}

#[test]
fn the_current_step_follows_the_tick_offset() {
    let mut core = started(ActuatorConfig {
        tick_offset_us: 5_000,
        ..config(ApplyMode::OnArrival)
    });
    // Ticks at 5, 15, 25 ms: at 12 ms the current step is 0, at 16 ms it is 1.
    let p = plan(0, &[1.0, 2.0, 3.0]);
    assert_eq!(
        applied_now(arrive(&mut core, &p, at_ms(12))).map(|a| a.current_step),
        Some(Some(0))
    );
    assert_eq!(core.last_applied(), &[1.0]);
    let q = plan(1, &[11.0, 12.0]);
    let outcome = applied_now(arrive(&mut core, &q, at_ms(16)));
    assert_eq!(
        outcome,
        Some(AppliedOnArrival {
            current_step: Some(1),
            plan_step: 1
        })
    );
    assert_eq!(core.last_applied(), &[11.0]);
}

#[test]
fn the_watchdog_still_trips_without_newest_plans() {
    let mut core = started(ActuatorConfig {
        watchdog_ms: 30.0,
        ..config(ApplyMode::OnArrival)
    });
    core.handle_tick(0, tick_time(0));
    assert!(applied_now(arrive(&mut core, &plan(0, &[4.0]), at_us(2_000))).is_some());
    // Duplicates arriving later are not newest: they feed neither the watchdog nor the DAQ.
    for k in 1..=3 {
        assert_eq!(
            applied_now(arrive(&mut core, &plan(0, &[4.0]), tick_time(k))),
            None
        );
        let tick = core.handle_tick(k, tick_time(k) + TimeDelta::from_micros(1));
        assert_eq!(tick.state, ActuatorState::Running, "tick {k}");
    }
    let tick = core.handle_tick(4, tick_time(4));
    assert_eq!(
        tick.state,
        ActuatorState::Safe(actuator_node::SafeReason::Watchdog)
    );
    assert_eq!(tick.applied, vec![0.0]);
}
