//! Behaviour of the actuator core under every ordering and fault, step by step.

use actuator_node::{
    ActuatorConfig, ActuatorCore, ActuatorState, Command, CommandError, Fallback, InputSource,
    PlanError, SafeReason, TauCaFrom, TauCaPlans,
};
use ncs_protocol::ControlSequence;
use ncs_protocol::time::{RefTime, TimeDelta};

const RUN: u32 = 42;
const H_MS: i64 = 10;

fn at_ms(ms: i64) -> RefTime {
    RefTime::from_nanos(ms * 1_000_000)
}

/// Reference time of tick k.
fn tick_time(k: u64) -> RefTime {
    at_ms(k as i64 * H_MS)
}

fn one_input(config: ActuatorConfig) -> ActuatorConfig {
    ActuatorConfig {
        inputs: 1,
        watchdog_ms: 1e6,
        ..config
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

/// A single-input plan computed at `k_c` for steps `k_c..`, with values `k_c * 100 + j`.
fn plan(k_c: u64, len: usize) -> ControlSequence {
    ControlSequence {
        computed_at: k_c,
        first_step: k_c,
        inputs: (0..len).map(|j| (k_c * 100 + j as u64) as f64).collect(),
        inputs_per_step: 1,
    }
}

/// Deliver a plan sent at its computation tick, arriving `delay_ms` later.
fn deliver(core: &mut ActuatorCore, p: &ControlSequence, delay_ms: i64) -> Result<bool, PlanError> {
    let sent = tick_time(p.computed_at);
    core.handle_plan(p.view(), RUN, sent, sent + TimeDelta::from_millis(delay_ms))
        .map(|o| o.fresh)
}

#[test]
fn applies_the_slot_for_each_step_and_measures_tau_ca() {
    let mut core = started(one_input(ActuatorConfig::default()));
    let first = core.handle_tick(0, tick_time(0));
    assert_eq!(
        (first.source, first.applied.clone()),
        (InputSource::Hold, vec![0.0])
    );
    assert!(deliver(&mut core, &plan(0, 6), 3).unwrap());
    for k in 1..6 {
        let out = core.handle_tick(k, tick_time(k));
        assert_eq!(out.source, InputSource::FreshSlot);
        assert_eq!(out.applied, vec![k as f64]);
        assert_eq!(out.plan_computed_at, Some(0));
        assert_eq!(out.tau_ca, Some(TimeDelta::from_millis(3)));
        assert_eq!(out.steps_covered, 5 - k as usize);
        assert_eq!(out.buffer_depth, 5 - k as usize);
    }
    let dry = core.handle_tick(6, tick_time(6));
    assert_eq!((dry.source, dry.applied), (InputSource::Hold, vec![5.0]));
    assert_eq!(dry.counters.underruns, 2);
    assert_eq!(dry.counters.ticks_fresh, 5);
}

#[test]
fn thesis_fig_3_2_uses_element_tau_ca_of_the_delayed_plan() {
    // tau_ca = 4 steps: at step k the slot comes from the plan computed at k - 4, element 4;
    // a 7-element plan tolerates two more steps of loss.
    let mut core = started(one_input(ActuatorConfig::default()));
    for k in 0..20u64 {
        if k >= 4 && k != 12 && k != 13 {
            // ControlSequence computed at k - 4 arrives just before tick k (delay 4 h - 1 ms); the plans
            // computed at 8 and 9 are lost.
            deliver(&mut core, &plan(k - 4, 7), 4 * H_MS - 1).unwrap();
        }
        let out = core.handle_tick(k, tick_time(k));
        if k >= 4 {
            let (k_c, element) = if k == 12 || k == 13 {
                (7, k - 7)
            } else {
                (k - 4, 4)
            };
            assert_eq!(out.applied, vec![(k_c * 100 + element) as f64], "step {k}");
            assert_eq!(out.source, InputSource::FreshSlot);
        }
    }
    assert_eq!(core.counters().underruns, 4); // ticks 0..4, before any plan
}

#[test]
fn duplicates_change_nothing() {
    let mut once = started(one_input(ActuatorConfig::default()));
    let mut thrice = started(one_input(ActuatorConfig::default()));
    for k in 0..10u64 {
        let p = plan(k, 3);
        deliver(&mut once, &p, 1).unwrap();
        assert!(deliver(&mut thrice, &p, 1).unwrap());
        assert!(!deliver(&mut thrice, &p, 2).unwrap());
        assert!(!deliver(&mut thrice, &p, 9).unwrap());
        let a = once.handle_tick(k + 1, tick_time(k + 1));
        let b = thrice.handle_tick(k + 1, tick_time(k + 1));
        assert_eq!((a.applied, a.source), (b.applied, b.source));
        // Every delivered copy is measured, in arrival order: the last took 9 ms.
        assert_eq!(b.tau_ca, Some(TimeDelta::from_millis(9)));
    }
    // Two extra copies of each plan; each copy's slots still in the window are duplicates: all
    // three of plan 0 (no tick yet), two of every later plan (its first step has passed).
    assert_eq!(thrice.counters().slots.duplicate, 2 * 3 + 9 * 2 * 2);
}

#[test]
fn a_late_older_plan_never_overwrites_a_newer_one() {
    let mut core = started(one_input(ActuatorConfig::default()));
    core.handle_tick(0, tick_time(0));
    // ControlSequence 2 overtakes plan 1 on the network.
    let newer = plan(2, 5); // steps 2..=6
    let older = plan(1, 8); // steps 1..=8
    core.handle_plan(newer.view(), RUN, tick_time(2), at_ms(25))
        .unwrap();
    let outcome = core
        .handle_plan(older.view(), RUN, tick_time(1), at_ms(26))
        .unwrap();
    assert!(!outcome.fresh && !outcome.newest);
    assert_eq!(outcome.slots.kept_newer, 5);
    // Older fills the steps newer does not cover: 1 and 7, 8.
    assert_eq!(outcome.slots.written, 3);
    // The overtaken plan is measured too: it arrived last, 16 ms after its tick.
    assert_eq!(core.tau_ca(), Some(TimeDelta::from_millis(16)));
    let applied: Vec<f64> = (1..10)
        .map(|k| core.handle_tick(k, tick_time(k)).applied[0])
        .collect();
    assert_eq!(
        applied,
        vec![
            100.0, 200.0, 201.0, 202.0, 203.0, 204.0, 106.0, 107.0, 107.0
        ]
    );
}

#[test]
fn a_newer_shorter_plan_leaves_the_older_tail() {
    let mut core = started(one_input(ActuatorConfig::default()));
    deliver(&mut core, &plan(0, 10), 1).unwrap(); // covers 0..=9
    deliver(&mut core, &plan(3, 2), 1).unwrap(); // covers 3, 4 only
    let applied: Vec<f64> = (0..11)
        .map(|k| {
            core.handle_tick(k, tick_time(k) + TimeDelta::from_millis(35))
                .applied[0]
        })
        .collect();
    assert_eq!(
        applied,
        vec![0.0, 1.0, 2.0, 300.0, 301.0, 5.0, 6.0, 7.0, 8.0, 9.0, 9.0]
    );
}

#[test]
fn plans_longer_than_the_gap_bridge_it_and_shorter_ones_run_dry() {
    for (len, expect_underruns) in [(8usize, 0u64), (3, 3)] {
        let mut core = started(one_input(ActuatorConfig::default()));
        deliver(&mut core, &plan(0, 1), 1).unwrap();
        core.handle_tick(0, tick_time(0));
        deliver(&mut core, &plan(1, len), 1).unwrap();
        // Plans 2..=6 are lost: a gap of five steps.
        for k in 1..7 {
            core.handle_tick(k, tick_time(k));
        }
        deliver(&mut core, &plan(7, len), 1).unwrap();
        core.handle_tick(7, tick_time(7) + TimeDelta::from_millis(2));
        assert_eq!(core.counters().underruns, expect_underruns, "len {len}");
    }
}

#[test]
fn plans_for_another_run_are_refused() {
    let mut core = started(one_input(ActuatorConfig::default()));
    let error = core
        .handle_plan(plan(0, 5).view(), RUN + 1, tick_time(0), at_ms(1))
        .unwrap_err();
    assert_eq!(
        error,
        PlanError::WrongRun {
            expected: RUN,
            got: RUN + 1
        }
    );
    let out = core.handle_tick(1, tick_time(1));
    assert_eq!(out.source, InputSource::Hold);
    assert_eq!(out.tau_ca, None);
    assert_eq!(out.counters.plans_wrong_run, 1);
    assert_eq!(out.buffer_depth, 0);
}

#[test]
fn non_finite_plans_are_refused_whole_and_never_applied() {
    let mut core = started(one_input(ActuatorConfig::default()));
    deliver(&mut core, &plan(0, 4), 1).unwrap();
    for (i, bad) in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY]
        .into_iter()
        .enumerate()
    {
        let mut p = plan(1 + i as u64, 4);
        p.inputs[2] = bad;
        assert!(matches!(
            deliver(&mut core, &p, 1),
            Err(PlanError::NonFinite { index: 2, .. })
        ));
    }
    for k in 0..6 {
        let out = core.handle_tick(k, tick_time(k) + TimeDelta::from_millis(20));
        assert!(out.applied.iter().all(|v| v.is_finite()));
        if k < 4 {
            assert_eq!(out.applied, vec![k as f64], "the good plan is untouched");
        }
    }
    assert_eq!(core.counters().plans_non_finite, 3);
    // A refused plan is not the newest: the good plan's delay is still the one reported.
    assert_eq!(core.tau_ca(), Some(TimeDelta::from_millis(1)));
}

#[test]
fn wrong_shape_is_refused() {
    let mut core = started(ActuatorConfig {
        watchdog_ms: 1e6,
        ..ActuatorConfig::default()
    });
    let odd = ControlSequence {
        computed_at: 0,
        first_step: 0,
        inputs: vec![1.0, 2.0, 3.0],
        inputs_per_step: 2,
    };
    assert!(matches!(
        core.handle_plan(odd.view(), RUN, at_ms(0), at_ms(1)),
        Err(PlanError::Shape { .. })
    ));
    assert_eq!(core.counters().plans_bad_shape, 1);
}

#[test]
fn the_buffer_is_bounded() {
    let mut core = started(one_input(ActuatorConfig {
        buffer_capacity: 8,
        ..ActuatorConfig::default()
    }));
    let long = deliver(&mut core, &plan(0, 20), 1);
    assert!(long.is_ok());
    let counters = core.counters();
    assert_eq!(counters.slots.written, 8);
    assert_eq!(counters.slots.beyond_capacity, 12);
    // A plan claiming to be computed beyond the buffer's reach is refused outright: it would
    // otherwise make every genuine plan look older.
    let from_the_future = ControlSequence {
        computed_at: 1_000_000,
        first_step: 1_000_000,
        inputs: vec![1.0],
        inputs_per_step: 1,
    };
    assert!(matches!(
        core.handle_plan(from_the_future.view(), RUN, at_ms(0), at_ms(1)),
        Err(PlanError::TooFarAhead { .. })
    ));
    assert!(deliver(&mut core, &plan(1, 3), 1).unwrap());
    for k in 0..30 {
        assert!(core.handle_tick(k, tick_time(k)).buffer_depth <= 8);
    }
}

#[test]
fn fallback_modes_on_an_empty_slot() {
    let cases = [
        (Fallback::Hold, InputSource::Hold, 1.0),
        (Fallback::Zero, InputSource::Fallback, 0.0),
        (Fallback::Safe, InputSource::Fallback, -0.5),
    ];
    for (fallback, source, value) in cases {
        let mut core = started(one_input(ActuatorConfig {
            fallback,
            safe_input: vec![-0.5],
            ..ActuatorConfig::default()
        }));
        core.handle_plan(
            ControlSequence {
                computed_at: 0,
                first_step: 0,
                inputs: vec![1.0, 1.0],
                inputs_per_step: 1,
            }
            .view(),
            RUN,
            at_ms(0),
            at_ms(1),
        )
        .unwrap();
        assert_eq!(core.handle_tick(0, at_ms(1)).applied, vec![1.0]);
        assert_eq!(core.handle_tick(1, tick_time(1)).applied, vec![1.0]);
        let dry = core.handle_tick(2, tick_time(2));
        assert_eq!(
            (dry.source, dry.applied),
            (source, vec![value]),
            "{fallback:?}"
        );
        assert_eq!(dry.state, ActuatorState::Running);
    }
}

#[test]
fn watchdog_fires_after_exactly_watchdog_ms_and_latches_until_resume() {
    let mut core = started(ActuatorConfig {
        inputs: 1,
        watchdog_ms: 35.0,
        safe_input: vec![-1.0],
        ..ActuatorConfig::default()
    });
    // The last fresh plan arrives at 12 ms.
    let p = plan(1, 50);
    assert!(
        core.handle_plan(p.view(), RUN, tick_time(1), at_ms(12))
            .unwrap()
            .fresh
    );
    // A duplicate at 30 ms is not fresh and must not re-arm the watchdog.
    assert!(
        !core
            .handle_plan(p.view(), RUN, tick_time(1), at_ms(30))
            .unwrap()
            .fresh
    );
    assert_eq!(core.watchdog_deadline(), Some(at_ms(47)));
    let just_before = core.handle_tick(4, at_ms(47) - TimeDelta::from_nanos(1));
    assert_eq!(just_before.state, ActuatorState::Running);
    assert_eq!(just_before.source, InputSource::FreshSlot);
    let at_deadline = core.handle_tick(5, at_ms(47));
    assert_eq!(at_deadline.state, ActuatorState::Safe(SafeReason::Watchdog));
    assert_eq!(
        (at_deadline.source, at_deadline.applied),
        (InputSource::Safe, vec![-1.0])
    );
    assert_eq!(at_deadline.buffer_depth, 0);
    assert_eq!(at_deadline.counters.watchdog_trips, 1);
    // Latched: new plans are refused, ticks stay safe, Start is refused.
    assert!(matches!(
        core.handle_plan(plan(6, 5).view(), RUN, tick_time(6), at_ms(61)),
        Err(PlanError::NotAccepting { .. })
    ));
    assert_eq!(core.handle_tick(7, tick_time(7)).source, InputSource::Safe);
    assert!(matches!(
        core.handle_command(
            Command::Start {
                epoch: at_ms(0),
                period: TimeDelta::from_millis(H_MS)
            },
            at_ms(75)
        ),
        Err(CommandError::NotAllowed { .. })
    ));
    // Resume: running again, the watchdog restarted from the Resume time.
    let resumed = core.handle_command(Command::Resume, at_ms(80)).unwrap();
    assert_eq!(resumed.state, ActuatorState::Running);
    assert!(
        core.handle_plan(plan(8, 5).view(), RUN, tick_time(8), at_ms(82))
            .unwrap()
            .fresh
    );
    let out = core.handle_tick(9, tick_time(9));
    assert_eq!(
        (out.source, out.applied),
        (InputSource::FreshSlot, vec![801.0])
    );
    // With no further plans it trips again 35 ms after the last fresh one (82 ms).
    assert_eq!(
        core.handle_tick(11, at_ms(116)).state,
        ActuatorState::Running
    );
    assert_eq!(
        core.handle_tick(12, at_ms(117)).state,
        ActuatorState::Safe(SafeReason::Watchdog)
    );
}

#[test]
fn watchdog_runs_from_the_start_when_no_plan_ever_arrives() {
    let mut core = ActuatorCore::new(
        ActuatorConfig {
            inputs: 1,
            watchdog_ms: 50.0,
            ..ActuatorConfig::default()
        },
        RUN,
    )
    .unwrap();
    // Start received before the epoch: the watchdog counts from the epoch.
    let _ = core
        .handle_command(
            Command::Start {
                epoch: at_ms(100),
                period: TimeDelta::from_millis(H_MS),
            },
            at_ms(20),
        )
        .unwrap();
    assert_eq!(
        core.handle_tick(4, at_ms(149)).state,
        ActuatorState::Running
    );
    assert_eq!(
        core.handle_tick(5, at_ms(150)).state,
        ActuatorState::Safe(SafeReason::Watchdog)
    );
}

#[test]
fn emergency_stop_applies_the_safe_input_at_once_and_latches() {
    let mut core = started(ActuatorConfig {
        inputs: 1,
        watchdog_ms: 1e6,
        safe_input: vec![0.25],
        max_change_per_tick: vec![0.01],
        ..ActuatorConfig::default()
    });
    deliver(&mut core, &plan(0, 40), 1).unwrap();
    core.handle_tick(0, at_ms(1));
    let outcome = core
        .handle_command(Command::EmergencyStop, at_ms(3))
        .unwrap();
    assert_eq!(
        outcome.state,
        ActuatorState::Safe(SafeReason::EmergencyStop)
    );
    // Immediately, and not rate limited.
    assert_eq!(outcome.apply_now, Some(vec![0.25]));
    let out = core.handle_tick(1, tick_time(1));
    assert_eq!((out.source, out.applied), (InputSource::Safe, vec![0.25]));
    assert_eq!(out.buffer_depth, 0, "buffered plans are discarded");
    // Stop does not release the latch, Hold is refused, plans are refused.
    let stop = core.handle_command(Command::Stop, at_ms(12)).unwrap();
    assert_eq!(stop.state, ActuatorState::Safe(SafeReason::EmergencyStop));
    assert!(core.handle_command(Command::Hold, at_ms(13)).is_err());
    assert!(deliver(&mut core, &plan(2, 5), 1).is_err());
    assert_eq!(core.handle_tick(2, tick_time(2)).source, InputSource::Safe);
    // Resume: plans computed before it are gone; new ones apply, rate limited from 0.25.
    let _ = core.handle_command(Command::Resume, at_ms(25)).unwrap();
    let out = core.handle_tick(3, tick_time(3));
    assert_eq!((out.source, out.applied), (InputSource::Hold, vec![0.25]));
    deliver(&mut core, &plan(3, 5), 1).unwrap();
    let out = core.handle_tick(4, tick_time(4));
    assert_eq!(out.source, InputSource::FreshSlot);
    assert!((out.applied[0] - 0.26).abs() < 1e-12, "{:?}", out.applied);
    assert_eq!(core.counters().emergency_stops, 1);
}

#[test]
fn hold_freezes_the_last_value_ignores_plans_and_suspends_the_watchdog() {
    let mut core = started(ActuatorConfig {
        inputs: 1,
        watchdog_ms: 30.0,
        ..ActuatorConfig::default()
    });
    deliver(&mut core, &plan(0, 20), 1).unwrap();
    core.handle_tick(0, at_ms(1));
    assert_eq!(core.handle_tick(1, tick_time(1)).applied, vec![1.0]);
    let _ = core.handle_command(Command::Hold, at_ms(12)).unwrap();
    assert!(matches!(
        deliver(&mut core, &plan(2, 5), 1),
        Err(PlanError::NotAccepting { .. })
    ));
    for k in 2..30 {
        let out = core.handle_tick(k, tick_time(k));
        assert_eq!(
            out.state,
            ActuatorState::Holding,
            "no watchdog trip while holding"
        );
        assert_eq!((out.source, out.applied), (InputSource::Hold, vec![1.0]));
    }
    let resumed = core.handle_command(Command::Resume, at_ms(295)).unwrap();
    assert_eq!(resumed.state, ActuatorState::Running);
    // The pre-Hold plan covered up to step 19 only, and is gone anyway; a new plan applies.
    deliver(&mut core, &plan(30, 3), 1).unwrap();
    let out = core.handle_tick(30, at_ms(301));
    assert_eq!(
        (out.source, out.applied),
        (InputSource::FreshSlot, vec![3000.0])
    );
    // Hold is only for a running actuator.
    let _ = core.handle_command(Command::Stop, at_ms(305)).unwrap();
    assert!(core.handle_command(Command::Hold, at_ms(306)).is_err());
}

#[test]
fn inputs_are_clamped_and_rate_limited() {
    let mut core = started(ActuatorConfig {
        inputs: 2,
        watchdog_ms: 1e6,
        input_min: vec![-1.0, -10.0],
        input_max: vec![1.0, 10.0],
        max_change_per_tick: vec![0.4, 100.0],
        ..ActuatorConfig::default()
    });
    let p = ControlSequence {
        computed_at: 0,
        first_step: 0,
        inputs: [[5.0, 50.0]; 6].concat(),
        inputs_per_step: 2,
    };
    core.handle_plan(p.view(), RUN, at_ms(0), at_ms(1)).unwrap();
    let first: Vec<Vec<f64>> = (0..5)
        .map(|k| {
            core.handle_tick(k, tick_time(k) + TimeDelta::from_millis(1))
                .applied
        })
        .collect();
    let expected = [
        [0.4, 10.0],
        [0.8, 10.0],
        [1.0, 10.0],
        [1.0, 10.0],
        [1.0, 10.0],
    ];
    for (got, want) in first.iter().zip(expected) {
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{first:?}");
        }
    }
    let counters = core.counters();
    // Input 0 is clamped to 1 on every tick and rate limited on the first two; input 1 is
    // clamped to 10 and within its rate limit.
    assert_eq!(counters.rate_limited_values, 2);
    assert_eq!(counters.clamped_values, 5 + 5);
}

#[test]
fn idle_and_stopped_apply_the_safe_input_and_refuse_plans() {
    let mut core = ActuatorCore::new(
        ActuatorConfig {
            inputs: 1,
            safe_input: vec![0.5],
            ..ActuatorConfig::default()
        },
        RUN,
    )
    .unwrap();
    assert!(matches!(
        deliver(&mut core, &plan(0, 3), 1),
        Err(PlanError::NotAccepting { .. })
    ));
    let idle = core.handle_tick(0, at_ms(0));
    assert_eq!(
        (idle.state, idle.source, idle.applied),
        (ActuatorState::Idle, InputSource::Safe, vec![0.5])
    );
    // Start with a bad period is refused.
    assert!(matches!(
        core.handle_command(
            Command::Start {
                epoch: at_ms(0),
                period: TimeDelta::ZERO
            },
            at_ms(0)
        ),
        Err(CommandError::InvalidPeriod(_))
    ));
    let _ = core
        .handle_command(
            Command::Start {
                epoch: at_ms(0),
                period: TimeDelta::from_millis(H_MS),
            },
            at_ms(0),
        )
        .unwrap();
    let stop = core.handle_command(Command::Stop, at_ms(5)).unwrap();
    assert_eq!(stop.apply_now, Some(vec![0.5]));
    assert_eq!(core.handle_tick(1, tick_time(1)).source, InputSource::Safe);
    assert_eq!(core.counters().plans_not_accepting, 1);
}

#[test]
fn start_is_idempotent_but_not_silently_replaced() {
    let mut core = started(one_input(ActuatorConfig::default()));
    let same = Command::Start {
        epoch: at_ms(0),
        period: TimeDelta::from_millis(H_MS),
    };
    assert!(core.handle_command(same, at_ms(3)).is_ok());
    let other = Command::Start {
        epoch: at_ms(5),
        period: TimeDelta::from_millis(H_MS),
    };
    assert_eq!(
        core.handle_command(other, at_ms(4)),
        Err(CommandError::AlreadyRunning)
    );
    assert_eq!(core.counters().commands_refused, 1);
}

#[test]
fn repeated_and_skipped_ticks() {
    let mut core = started(one_input(ActuatorConfig::default()));
    deliver(&mut core, &plan(0, 10), 1).unwrap();
    core.handle_tick(0, at_ms(1));
    let a = core.handle_tick(1, tick_time(1));
    let again = core.handle_tick(1, tick_time(1));
    assert_eq!((a.applied.clone(), a.source), (again.applied, again.source));
    let after_gap = core.handle_tick(5, tick_time(5));
    assert_eq!(after_gap.applied, vec![5.0]);
    let counters = core.counters();
    assert_eq!(counters.repeated_ticks, 1);
    assert_eq!(counters.skipped_ticks, 3);
}

#[test]
fn resume_returns_to_the_state_the_safe_state_interrupted() {
    // Stopped, then an emergency stop: Resume must not restart the finished run.
    let mut core = started(one_input(ActuatorConfig::default()));
    let _ = core.handle_command(Command::Stop, at_ms(5)).unwrap();
    let _ = core
        .handle_command(Command::EmergencyStop, at_ms(6))
        .unwrap();
    let resumed = core.handle_command(Command::Resume, at_ms(7)).unwrap();
    assert_eq!(resumed.state, ActuatorState::Stopped);
    // Idle, then an emergency stop: back to Idle.
    let mut idle = ActuatorCore::new(one_input(ActuatorConfig::default()), RUN).unwrap();
    let _ = idle
        .handle_command(Command::EmergencyStop, at_ms(0))
        .unwrap();
    assert_eq!(
        idle.handle_command(Command::Resume, at_ms(1))
            .unwrap()
            .state,
        ActuatorState::Idle
    );
    // Holding, then an emergency stop: back to Running (the hold is over).
    let mut holding = started(one_input(ActuatorConfig::default()));
    let _ = holding.handle_command(Command::Hold, at_ms(1)).unwrap();
    let _ = holding
        .handle_command(Command::EmergencyStop, at_ms(2))
        .unwrap();
    assert_eq!(
        holding
            .handle_command(Command::Resume, at_ms(3))
            .unwrap()
            .state,
        ActuatorState::Running
    );
}

#[test]
fn a_naive_remote_controller_is_applied_one_step_late_and_keeps_the_watchdog_fed() {
    // gpc-local / pid send only u(k), computed at tick k; it always arrives after tick k, so
    // no slot is ever filled. The actuator applies the newest input at the next tick and
    // holds it (the naive remote baseline of thesis §3.3.1, as this project runs it), and the live
    // controller keeps the watchdog from tripping.
    let mut core = started(ActuatorConfig {
        inputs: 1,
        watchdog_ms: 25.0,
        ..ActuatorConfig::default()
    });
    for k in 0..20u64 {
        let out = core.handle_tick(k, tick_time(k));
        if k == 0 {
            assert_eq!(out.applied, vec![0.0]);
        } else {
            assert_eq!(out.source, InputSource::Hold, "step {k}");
            assert_eq!(out.applied, vec![((k - 1) * 100) as f64], "step {k}");
        }
        // u(k) leaves at tick k and arrives 4 ms later, after the tick.
        deliver(&mut core, &plan(k, 1), 4).unwrap();
    }
    assert_eq!(core.state(), ActuatorState::Running);
    assert_eq!(core.counters().watchdog_trips, 0);
    assert_eq!(core.counters().late_plan_holds, 19);
    // Once the controller falls silent, the last value is held, then the watchdog trips.
    let out = core.handle_tick(20, tick_time(20));
    assert_eq!(out.applied, vec![1900.0]);
    let out = core.handle_tick(21, tick_time(21));
    assert_eq!(out.applied, vec![1900.0]);
    let out = core.handle_tick(23, tick_time(23));
    assert_eq!(out.source, InputSource::Safe);
}

/// `ceil(delay / h)`, 0 for a delay of at most zero (as the controller's horizon rule).
fn delay_steps(delay: TimeDelta, h: TimeDelta) -> usize {
    let (d, h) = (delay.as_nanos().max(0) as u64, h.as_nanos() as u64);
    usize::try_from(d.div_ceil(h)).unwrap_or(0)
}

/// The step of the first tick at or after `t` on a grid `epoch + k h + offset`.
fn first_tick_at_or_after(t: RefTime, offset: TimeDelta) -> u64 {
    let since = (t - at_ms(0) - offset).as_nanos().max(0) as u64;
    let h = TimeDelta::from_millis(H_MS).as_nanos() as u64;
    since.div_ceil(h)
}

/// Plans sent 0.5 ms after their tick (`controller.tick-offset = "500us"`), arriving at every
/// 0.1 ms from 0.6 to 40 ms after their tick: the steps `ceil(tau_ca / h)` that the controller
/// plans for are the actuator ticks that really pass before the plan's slots can be applied.
fn tau_ca_steps_match_the_ticks(config: ActuatorConfig) -> Vec<(i64, usize, u64)> {
    let offset = config.tick_offset();
    let mut wrong = Vec::new();
    for arrive_us in (600..40_000).step_by(100) {
        let mut core = started(one_input(config.clone()));
        let k_c = 5u64;
        let tick = tick_time(k_c);
        let sent = tick + TimeDelta::from_micros(500);
        let now = tick + TimeDelta::from_micros(arrive_us);
        if let Err(error) = core.handle_plan(plan(k_c, 8).view(), RUN, sent, now) {
            panic!("plan refused: {error}");
        }
        let Some(tau_ca) = core.tau_ca() else {
            panic!("no tau_ca measured at {arrive_us} us");
        };
        let steps = delay_steps(tau_ca, TimeDelta::from_millis(H_MS));
        let passed = first_tick_at_or_after(now, offset) - k_c;
        if steps as u64 != passed {
            wrong.push((arrive_us, steps, passed));
        }
    }
    wrong
}

#[test]
fn tau_ca_is_measured_from_the_tick_of_the_plan() {
    assert_eq!(
        tau_ca_steps_match_the_ticks(ActuatorConfig::default()),
        vec![]
    );
    // With an actuator tick offset too: the tick the plan was computed for is the actuator's.
    let offset = ActuatorConfig {
        tick_offset_us: 2_000,
        ..ActuatorConfig::default()
    };
    assert_eq!(tau_ca_steps_match_the_ticks(offset), vec![]);
    // From the send time, a plan that arrives up to 0.5 ms after a tick has missed it but
    // counts a step less: arrivals 10.1 ... 10.5 ms after its tick, and so on past 20 and 30 ms.
    let send_time = ActuatorConfig {
        tau_ca_from: TauCaFrom::SendTime,
        ..ActuatorConfig::default()
    };
    let wrong = tau_ca_steps_match_the_ticks(send_time);
    assert_eq!(wrong.len(), 3 * 5, "{wrong:?}");
    assert!(
        wrong
            .iter()
            .all(|&(_, steps, passed)| steps as u64 + 1 == passed)
    );
}

#[test]
fn tau_ca_is_measured_on_every_plan_in_arrival_order() {
    // Plans 3, 1, 2 arrive in that order, 4, 25 and 15 ms after their ticks: the latest
    // measurement is the last arrival's.
    let run = |plans: TauCaPlans| {
        let mut core = started(one_input(ActuatorConfig {
            tau_ca_plans: plans,
            ..ActuatorConfig::default()
        }));
        let mut seen = Vec::new();
        for (k_c, delay_ms) in [(3u64, 4i64), (1, 25), (2, 15)] {
            deliver(&mut core, &plan(k_c, 8), delay_ms).unwrap();
            seen.push(core.tau_ca().map(TimeDelta::as_millis_f64));
        }
        seen
    };
    assert_eq!(
        run(TauCaPlans::Every),
        vec![Some(4.0), Some(25.0), Some(15.0)]
    );
    // Newest only: the overtaken plans, the slow ones, are never measured.
    assert_eq!(
        run(TauCaPlans::Newest),
        vec![Some(4.0), Some(4.0), Some(4.0)]
    );
}
