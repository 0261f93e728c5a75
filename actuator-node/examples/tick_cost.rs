//! Measure the actuator core's cost per plan and per tick in a thesis-like regime: two inputs,
//! 7-step plans arriving every step (some duplicated late), limits and rate limits on.
//!
//! `cargo run -p actuator-node --release --example tick_cost`

use std::time::Instant;

use actuator_node::{ActuatorConfig, ActuatorCore, Command};
use ncs_protocol::ControlSequence;
use ncs_protocol::time::{RefTime, TimeDelta};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let config = ActuatorConfig {
        input_min: vec![-42.0, -42.0],
        input_max: vec![42.0, 42.0],
        max_change_per_tick: vec![5.0, 5.0],
        watchdog_ms: 1e9,
        ..ActuatorConfig::default()
    };
    let mut core = ActuatorCore::new(config, 1)?;
    let ms = |v: i64| RefTime::from_nanos(v * 1_000_000);
    let _ = core.handle_command(
        Command::Start {
            epoch: ms(0),
            period: TimeDelta::from_millis(10),
        },
        ms(0),
    )?;
    let steps = 1_000_000u64;
    let plans: Vec<ControlSequence> = (0..steps)
        .map(|k| ControlSequence {
            computed_at: k,
            first_step: k,
            inputs: (0..14).map(|j| ((k + j) % 80) as f64 - 40.0).collect(),
            inputs_per_step: 2,
        })
        .collect();
    let mut plan_time = std::time::Duration::ZERO;
    let mut tick_time = std::time::Duration::ZERO;
    let mut fresh = 0u64;
    for k in 0..steps {
        // Plans arrive two steps late; every 5th tick a copy of the previous one arrives again
        // after the current one (a late duplicate).
        let order: &[u64] = if k % 5 == 0 && k >= 3 {
            &[k - 2, k - 3]
        } else if k >= 2 {
            &[k - 2]
        } else {
            &[]
        };
        let start = Instant::now();
        for &c in order {
            let plan = &plans[c as usize];
            let sent = ms(c as i64 * 10);
            if core
                .handle_plan(plan.view(), 1, sent, sent + TimeDelta::from_millis(17))
                .is_ok()
            {
                fresh += 1;
            }
        }
        plan_time += start.elapsed();
        let start = Instant::now();
        let out = core.handle_tick(k, ms(k as i64 * 10));
        tick_time += start.elapsed();
        std::hint::black_box(out);
    }
    let c = core.counters();
    println!(
        "{} ticks: {:.0} ns per tick, {:.0} ns per plan; {} plans accepted, {} fresh ticks, {} rate-limited values",
        steps,
        tick_time.as_nanos() as f64 / steps as f64,
        plan_time.as_nanos() as f64 / c.plans_received.max(1) as f64,
        fresh,
        c.ticks_fresh,
        c.rate_limited_values
    );
    Ok(())
}
