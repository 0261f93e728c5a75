//! `[actuator] apply = "on-arrival"` end to end in virtual time: the plant's input changes when
//! the control packet arrives (the paper's event-driven zero-order hold), not at the next
//! actuator tick, and the traces say so.
//!
//! The loop is the paper's Example 1 (`configs/hinf-example1-case1.toml`: the DC motor under
//! the `hinf` law, h = 15 ms, the controller 0.5 ms after the sample), for 3 s, with the
//! downlink delay uniform in (2, 6) ms and no loss. Everything is measured from the run
//! directory: the sample behind each plant input (the controller tick whose `u0` it is, bit
//! for bit), the step at which the plant's commanded input changes (`plant-trace.csv`, 1 ms
//! steps), and the packet's true delivery (`network-trace.csv`).

// Test helpers outside #[test] functions: panicking on a broken run is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::collections::BTreeMap;
use std::path::Path;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::engine;

use support::Csv;
use support::config_path;

const H_NS: i64 = 15_000_000;
const STEP_NS: i64 = 1_000_000;
/// The controller's tick offset in the config: a plan leaves 0.5 ms after its sample.
const SEND_OFFSET_NS: i64 = 500_000;
/// The downlink delay interval set below.
const DELAY_NS: (i64, i64) = (2_000_000, 6_000_000);

fn experiment(apply: &str) -> Experiment {
    let sets = [
        "run.duration=3s".to_owned(),
        // The whole profile: uniform (2, 6) ms, no loss.
        "network.downlink.profile={delay={base=\"4ms\",jitter=\"2ms\",distribution=\"uniform\"}}"
            .to_owned(),
        format!("actuator.apply=\"{apply}\""),
    ];
    let overrides: Vec<Override> = sets.iter().map(|s| Override::parse(s).unwrap()).collect();
    Experiment::load_with_overrides(config_path("hinf-example1-case1.toml"), &overrides).unwrap()
}

/// One new plant input: the sample it was computed from and when it took effect.
#[derive(Debug)]
struct Change {
    k: i64,
    /// Start of the first plant step with this input (reference time, ns).
    at_ns: i64,
}

struct Measured {
    epoch: i64,
    changes: Vec<Change>,
    /// Sample step -> true delivery time of its control packet.
    delivered: BTreeMap<i64, i64>,
}

fn measure(dir: &Path) -> Measured {
    let actuator = Csv::read(&dir.join("actuator-trace.csv"));
    let epoch: i64 = actuator
        .get(&actuator.rows[0], "deadline_ns")
        .parse()
        .unwrap();
    // The input computed from each sample, as text (the traces write floats round-trip).
    let controller = Csv::read(&dir.join("controller-trace.csv"));
    let mut sample_of = BTreeMap::new();
    for row in &controller.rows {
        if controller.get(row, "outcome") == "sent" {
            let k: i64 = controller.get(row, "k").parse().unwrap();
            sample_of
                .entry(controller.get(row, "u0").to_owned())
                .or_insert(k);
        }
    }
    let plant = Csv::read(&dir.join("plant-trace.csv"));
    let mut changes = Vec::new();
    let mut previous = plant.get(&plant.rows[0], "u_cmd0").to_owned();
    for row in &plant.rows {
        let u = plant.get(row, "u_cmd0");
        if u != previous {
            let end: i64 = plant.get(row, "t_ns").parse().unwrap();
            let k = *sample_of
                .get(u)
                .unwrap_or_else(|| panic!("plant input {u} is no controller output"));
            changes.push(Change {
                k,
                at_ns: end - STEP_NS,
            });
            previous = u.to_owned();
        }
    }
    let network = Csv::read(&dir.join("network-trace.csv"));
    let mut delivered = BTreeMap::new();
    for row in &network.rows {
        if network.get(row, "kind") != "control-sequence" {
            continue;
        }
        let Ok(at) = network.get(row, "delivered_ns").parse::<i64>() else {
            continue;
        };
        let sent: i64 = network.get(row, "sent_ns").parse().unwrap();
        delivered.insert((sent - epoch).div_euclid(H_NS), at);
    }
    Measured {
        epoch,
        changes,
        delivered,
    }
}

#[test]
fn on_arrival_inputs_act_when_their_packet_arrives() {
    let dir = tempfile::Builder::new()
        .prefix("ncs-on-arrival-")
        .tempdir()
        .unwrap();
    let summary = engine::run(&experiment("on-arrival"), dir.path()).unwrap();
    assert_eq!(summary.downlink.lost, 0);
    let m = measure(dir.path());
    assert!(m.changes.len() > 150, "{} input changes", m.changes.len());
    for change in &m.changes {
        let sample_at = m.epoch + change.k * H_NS;
        let delay = change.at_ns - sample_at;
        // The packet left 0.5 ms after the sample and spent (2, 6) ms on the downlink; the
        // plant takes a write from the start of the 1 ms step it falls in.
        assert!(
            delay > SEND_OFFSET_NS + DELAY_NS.0 - STEP_NS
                && delay < SEND_OFFSET_NS + DELAY_NS.1
                && delay < H_NS,
            "sample {}: input took effect {} us after it",
            change.k,
            delay / 1000
        );
        // Written at the midpoint of the DAQ round trip after the delivery, as a tick's write.
        let written = m.delivered[&change.k] + engine::DAQ_ROUND_TRIP.as_nanos() / 2;
        assert!(
            change.at_ns <= written && written - change.at_ns < STEP_NS,
            "sample {}: written at {written}, input from {}",
            change.k,
            change.at_ns
        );
    }
    // The actuator's own record: one row per plan applied on arrival, at the true delivery
    // (the actuator is the reference clock), with the input the plant received.
    let arrivals = Csv::read(&dir.path().join("actuator-arrivals.csv"));
    assert_eq!(
        arrivals.header.join(","),
        format!("t_s,{}", actuator_node::record::arrival_header(1))
    );
    assert_eq!(arrivals.rows.len(), m.delivered.len());
    for row in &arrivals.rows {
        let computed_at: i64 = arrivals.get(row, "computed_at").parse().unwrap();
        let arrived_at: i64 = arrivals.get(row, "arrived_at_ns").parse().unwrap();
        assert_eq!(arrived_at, m.delivered[&computed_at]);
        assert_eq!(arrivals.get(row, "current_k"), computed_at.to_string());
    }
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("actuator-stats.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        stats["core"]["applied-on-arrival"].as_u64(),
        Some(m.delivered.len() as u64)
    );
    // The report says how many inputs were applied on arrival, and how fast.
    let report = ncs_testbed::report::build_with(
        dir.path(),
        &ncs_testbed::report::ReportOptions {
            skip_plots: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(
        report.faults.actuator_applied_on_arrival,
        Some(m.delivered.len() as u64)
    );
    assert!(report.faults.on_arrival_write_us.is_some());
    assert!(ncs_testbed::report::text(&report).contains("inputs applied on arrival"));
}

#[test]
fn on_tick_inputs_wait_for_the_next_tick() {
    let dir = tempfile::Builder::new()
        .prefix("ncs-on-tick-")
        .tempdir()
        .unwrap();
    engine::run(&experiment("on-tick"), dir.path()).unwrap();
    let m = measure(dir.path());
    assert!(m.changes.len() > 150, "{} input changes", m.changes.len());
    // Every plan arrived within the period and is applied at the next tick: exactly h.
    for change in &m.changes {
        assert_eq!(
            change.at_ns - (m.epoch + change.k * H_NS),
            H_NS,
            "sample {}",
            change.k
        );
    }
    assert!(!dir.path().join("actuator-arrivals.csv").exists());
    let report = ncs_testbed::report::build_with(
        dir.path(),
        &ncs_testbed::report::ReportOptions {
            skip_plots: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(report.faults.actuator_applied_on_arrival, None);
}
