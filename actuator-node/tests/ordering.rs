//! Property tests: older data never overwrite newer, whatever the arrival order.
//!
//! Each property compares the real buffer or core with a deliberately simple reference model
//! (a `BTreeMap` of slots, or "the newest delivered plan that covers this step") over random
//! plans, random duplicates, random loss and random arrival orders.

use std::collections::BTreeMap;

use actuator_node::{ActuatorConfig, ActuatorCore, Command, InputSource, PlanBuffer};
use ncs_protocol::ControlSequence;
use ncs_protocol::time::{RefTime, TimeDelta};
use proptest::prelude::*;

/// Values encode their origin, so a wrong slot is visible: plan `k_c`, element `j`.
fn value(k_c: u64, j: usize) -> f64 {
    (k_c * 1000 + j as u64) as f64
}

fn make_plan(computed_at: u64, offset: u64, len: usize) -> ControlSequence {
    ControlSequence {
        computed_at,
        first_step: computed_at + offset,
        inputs: (0..len).map(|j| value(computed_at, j)).collect(),
        inputs_per_step: 1,
    }
}

/// Plans with distinct `computed_at` (same step, same content: a duplicate is a copy).
fn plans() -> impl Strategy<Value = Vec<ControlSequence>> {
    proptest::sample::subsequence((0..60u64).collect::<Vec<_>>(), 1..15).prop_flat_map(|stamps| {
        let n = stamps.len();
        (
            Just(stamps),
            proptest::collection::vec((0..4u64, 1..10usize), n),
        )
            .prop_map(|(stamps, shapes)| {
                stamps
                    .into_iter()
                    .zip(shapes)
                    .map(|(k_c, (offset, len))| make_plan(k_c, offset, len))
                    .collect()
            })
    })
}

#[derive(Clone, Debug)]
enum Event {
    Deliver(proptest::sample::Index),
    Advance(u64),
}

fn events() -> impl Strategy<Value = Vec<Event>> {
    proptest::collection::vec(
        prop_oneof![
            3 => any::<proptest::sample::Index>().prop_map(Event::Deliver),
            1 => (0..5u64).prop_map(Event::Advance),
        ],
        1..80,
    )
}

/// The rule written as plainly as possible.
struct Model {
    floor: u64,
    capacity: u64,
    slots: BTreeMap<u64, (u64, f64)>,
}

impl Model {
    fn insert(&mut self, plan: &ControlSequence) {
        for (j, v) in plan.inputs.iter().enumerate() {
            let step = plan.first_step + j as u64;
            if step < self.floor || step >= self.floor + self.capacity {
                continue;
            }
            let newer_present = self
                .slots
                .get(&step)
                .is_some_and(|(writer, _)| *writer >= plan.computed_at);
            if !newer_present {
                self.slots.insert(step, (plan.computed_at, *v));
            }
        }
    }

    fn advance(&mut self, by: u64) {
        self.floor += by;
        let floor = self.floor;
        self.slots.retain(|step, _| *step >= floor);
    }
}

fn buffer_content(buffer: &PlanBuffer, steps: core::ops::Range<u64>) -> Vec<(u64, u64, f64)> {
    steps
        .filter_map(|s| {
            buffer
                .slot(s)
                .map(|slot| (s, slot.computed_at, slot.inputs[0]))
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn buffer_matches_the_reference_model_under_any_interleaving(
        plans in plans(),
        events in events(),
        capacity in 4..24usize,
    ) {
        let mut buffer = PlanBuffer::new(capacity, 1);
        let mut model = Model { floor: 0, capacity: capacity as u64, slots: BTreeMap::new() };
        for event in &events {
            match event {
                Event::Deliver(index) => {
                    let plan = index.get(&plans);
                    let report = buffer.insert(plan.view()).unwrap();
                    prop_assert_eq!(
                        report.written + report.overwritten + report.kept_newer
                            + report.duplicate + report.conflicting + report.past
                            + report.beyond_capacity,
                        plan.inputs.len() as u64
                    );
                    prop_assert_eq!(report.conflicting, 0);
                    model.insert(plan);
                }
                Event::Advance(by) => {
                    buffer.advance_to(buffer.floor() + by);
                    model.advance(*by);
                }
            }
            let window = model.floor.saturating_sub(5)..model.floor + capacity as u64 + 5;
            let expected: Vec<(u64, u64, f64)> = model
                .slots
                .iter()
                .map(|(s, (writer, v))| (*s, *writer, *v))
                .collect();
            prop_assert_eq!(buffer_content(&buffer, window), expected);
            prop_assert_eq!(buffer.depth(), model.slots.len());
        }
    }

    #[test]
    fn final_buffer_is_the_newest_plan_per_slot_in_any_order(
        (plans, order) in plans().prop_flat_map(|plans| {
            // Every plan one to three times, in a random order.
            let copies: Vec<usize> = (0..plans.len()).flat_map(|i| [i, i, i]).collect();
            let n = plans.len();
            (Just(plans), Just(copies).prop_shuffle().prop_map(move |c| {
                let mut seen = vec![0u8; n];
                c.into_iter().filter(|&i| { seen[i] += 1; seen[i] == 1 || i % 3 != 0 }).collect::<Vec<_>>()
            }))
        }),
    ) {
        let mut buffer = PlanBuffer::new(256, 1);
        for &i in &order {
            buffer.insert(plans[i].view()).unwrap();
        }
        for step in 0..80u64 {
            let newest = plans
                .iter()
                .filter(|p| step >= p.first_step && step < p.first_step + p.inputs.len() as u64)
                .max_by_key(|p| p.computed_at);
            let expected = newest.map(|p| (p.computed_at, value(p.computed_at, (step - p.first_step) as usize)));
            let got = buffer.slot(step).map(|s| (s.computed_at, s.inputs[0]));
            prop_assert_eq!(got, expected, "step {}", step);
        }
    }
}

/// One plan's fate on the network: lost, or delivered (possibly twice) some ticks late.
#[derive(Clone, Debug)]
struct Flight {
    lost: bool,
    delay: u64,
    second_copy_delay: Option<u64>,
    offset: u64,
    len: usize,
}

fn flights() -> impl Strategy<Value = Vec<Flight>> {
    proptest::collection::vec(
        (
            proptest::bool::weighted(0.25),
            0..6u64,
            proptest::option::weighted(0.3, 0..8u64),
            0..2u64,
            1..8usize,
        )
            .prop_map(|(lost, delay, second_copy_delay, offset, len)| Flight {
                lost,
                delay,
                second_copy_delay,
                offset,
                len,
            }),
        40,
    )
}

fn at_ms(ms: i64) -> RefTime {
    RefTime::from_nanos(ms * 1_000_000)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn core_applies_the_newest_delivered_plan_covering_each_step(
        flights in flights(),
        tie_break in proptest::collection::vec(any::<u32>(), 80),
    ) {
        const RUN: u32 = 3;
        let mut core = ActuatorCore::new(
            ActuatorConfig { inputs: 1, watchdog_ms: 1e9, ..ActuatorConfig::default() },
            RUN,
        )
        .unwrap();
        let _ = core
            .handle_command(Command::Start { epoch: at_ms(0), period: TimeDelta::from_millis(10) }, at_ms(0))
            .unwrap();
        // (arrival tick, tie-break, plan): a plan computed at k_c and delayed d ticks arrives
        // just before tick k_c + d.
        let mut deliveries: Vec<(u64, u32, ControlSequence)> = Vec::new();
        for (k_c, flight) in flights.iter().enumerate() {
            if flight.lost {
                continue;
            }
            let plan = make_plan(k_c as u64, flight.offset, flight.len);
            let copies = std::iter::once(flight.delay).chain(flight.second_copy_delay);
            for (n, delay) in copies.enumerate() {
                let arrival = k_c as u64 + delay;
                deliveries.push((arrival, tie_break[2 * k_c + n], plan.clone()));
            }
        }
        deliveries.sort_by_key(|(arrival, tie, _)| (*arrival, *tie));

        let mut delivered: Vec<&ControlSequence> = Vec::new();
        let mut next = 0;
        let mut expected_applied = 0.0;
        let mut newest: Option<u64> = None;
        // The hold rule: an empty slot holds the newest plan's input for the nearest step
        // once, if that plan has not been applied yet, else the last applied value.
        let mut newest_plan: Option<ControlSequence> = None;
        let mut newest_used = false;
        let mut expected_tau = None;
        for k in 0..50u64 {
            while next < deliveries.len() && deliveries[next].0 <= k {
                let (arrival, _, plan) = &deliveries[next];
                let sent = at_ms(plan.computed_at as i64 * 10);
                let received = at_ms(*arrival as i64 * 10 - 1).max(sent);
                core.handle_plan(plan.view(), RUN, sent, received).unwrap();
                if newest.is_none_or(|n| plan.computed_at > n) {
                    newest = Some(plan.computed_at);
                    newest_plan = Some((*plan).clone());
                    newest_used = false;
                }
                // Every delivered plan is measured, in arrival order (sent at its tick).
                expected_tau = Some(received - sent);
                delivered.push(plan);
                next += 1;
            }
            let out = core.handle_tick(k, at_ms(k as i64 * 10));
            let covering = delivered
                .iter()
                .filter(|p| k >= p.first_step && k < p.first_step + p.inputs.len() as u64)
                .max_by_key(|p| p.computed_at);
            match covering {
                Some(p) => {
                    expected_applied = value(p.computed_at, (k - p.first_step) as usize);
                    if Some(p.computed_at) == newest {
                        newest_used = true;
                    }
                    prop_assert_eq!(out.source, InputSource::FreshSlot);
                    prop_assert_eq!(out.plan_computed_at, Some(p.computed_at));
                }
                None => {
                    if let Some(p) = newest_plan.as_ref().filter(|p| !newest_used && p.first_step <= k) {
                        let index = ((k - p.first_step) as usize).min(p.inputs.len() - 1);
                        expected_applied = value(p.computed_at, index);
                        newest_used = true;
                    }
                    prop_assert_eq!(out.source, InputSource::Hold);
                }
            }
            prop_assert_eq!(out.applied[0], expected_applied, "step {}", k);
            prop_assert_eq!(out.tau_ca, expected_tau);
        }
    }
}
