//! The four runs of the case study of thesis Ch. 7 on the `hydraulic` plant's X axis, in one
//! process (no network): prints, per run, the two energies of thesis Table 7.8, the time in
//! each mode and the final gains (with `verbose`, every measured step), and a fifth run,
//! auto-switching with the selector's hysteresis band and dwell time (`auto-h`).
//!
//! `cargo run --release -p ncs-supervisor --example ch7_replay -- [NOISE_MM] [SEEDS] [verbose]`
//! (`NOISE_MM`: the standard deviation of white measurement noise before the transducer's
//! 0.025 mm resolution, default 0; `SEEDS`: how many seeds, default 1).
#![forbid(unsafe_code)]

use ncs_protocol::time::TimeDelta;
use ncs_supervisor::replay::{ReplayConfig, ReplaySummary, Supervision, run};
use plant_sim::{Hydraulic, HydraulicConfig, Measurement, MeasurementConfig, Plant, Uncertainty};
use rand::SeedableRng;

/// One run on the X axis of the default `hydraulic` plant, measured through the rig's sensor
/// (white noise of `noise` mm, then the transducer's 0.025 mm resolution).
fn replay(config: &ReplayConfig, s: Supervision, noise: f64, seed: u64) -> ReplaySummary {
    let Ok(mut plant) = Hydraulic::from_config(&HydraulicConfig::default(), &Uncertainty::NOMINAL)
    else {
        panic!("the default hydraulic plant builds");
    };
    let sensor = MeasurementConfig {
        noise_std: vec![noise; 2],
        quantisation: vec![0.025; 2],
    };
    let Ok(sensor) = Measurement::new(&sensor, 2) else {
        panic!("the sensor builds");
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut faults = Vec::new();
    let mut measured = [0.0; 2];
    let h: TimeDelta = config.period;
    let result = run(config, s, 0.0, |i| {
        if plant.step(h, &[i, 0.0], &mut faults).is_err() {
            return f64::NAN;
        }
        sensor.measure(plant.outputs(), &mut rng, &mut measured);
        measured[0]
    });
    match result {
        Ok(summary) => summary,
        Err(e) => panic!("replay: {e}"),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let noise: f64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(0.0);
    let seeds: u64 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(1);
    let verbose = args.iter().any(|a| a == "verbose");
    let config = ReplayConfig::thesis();
    println!(
        "noise {noise} mm, {seeds} seed(s), {} s",
        config.steps as f64 * 0.005
    );
    println!(
        "run     sum(du)^2 [mA^2]     sum(ym-y)^2 [mm^2]   sum(r-y)^2 [mm^2]   s in ALL-OFF/MRFC/MRAFC   final gains"
    );
    // The four runs of thesis Table 7.8, then auto-switching with the selector's hysteresis
    // band (0.2) and minimum dwell time (20 s).
    let mut held = config.clone();
    held.selector.hysteresis = 0.2;
    held.selector.min_dwell = TimeDelta::from_millis(20_000);
    let cases = Supervision::ALL
        .iter()
        .map(|&s| (s.name(), &config, s))
        .chain([("auto-h", &held, Supervision::Auto)]);
    for (name, config, s) in cases {
        let mut runs: Vec<ReplaySummary> = (0..seeds)
            .map(|seed| replay(config, s, noise, seed))
            .collect();
        runs.sort_by(|a, b| a.control_energy.total_cmp(&b.control_energy));
        let mid = &runs[runs.len() / 2];
        let mut errs: Vec<f64> = runs.iter().map(|r| r.model_error_energy).collect();
        errs.sort_by(f64::total_cmp);
        let g = mid.events.last().map(|e| e.gains_after.as_array());
        println!(
            "{:6}  {:>9.1} [{:.1}..{:.1}]  {:>9.2} [{:.2}..{:.2}]  {:>9.2}  {:>5.1}/{:>5.1}/{:>5.1}  {:?}",
            name,
            mid.control_energy,
            runs[0].control_energy,
            runs[runs.len() - 1].control_energy,
            errs[errs.len() / 2],
            errs[0],
            errs[errs.len() - 1],
            mid.tracking_error_energy,
            mid.time_in_mode[0],
            mid.time_in_mode[1],
            mid.time_in_mode[2],
            g,
        );
        if verbose {
            for e in &mid.events {
                let di: Vec<String> = e.indices.0.iter().map(|v| format!("{v:+.2}")).collect();
                let a = &e.record.system;
                println!(
                    "    t={:6.2}s during {:7} -> {:7} itae {:7.3}  tr {:.2} ts {:.2} M {:.3} of {:+.4} wd {:.2} dr {:.2}  DI [{}]  K {:?}",
                    e.at as f64 * 0.005,
                    e.mode_during.name(),
                    e.mode_after.name(),
                    e.record.itae,
                    a.rise_time,
                    a.settling_time,
                    a.overshoot,
                    a.offset,
                    a.damped_frequency,
                    a.damping_ratio,
                    di.join(" "),
                    e.gains_after
                        .as_array()
                        .map(|v| (v * 1000.0).round() / 1000.0),
                );
            }
        }
    }
}
