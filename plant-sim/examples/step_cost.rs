//! How long one 1 ms step of each model takes on this machine, through `SimulatedPlant`
//! (disturbance, saturation, noise, quantisation and the ground-truth record included).
//!
//! `cargo run --release -p plant-sim --example step_cost`

#![allow(clippy::print_stdout)] // a measurement tool: printing is its output

use std::time::Instant;

use ncs_protocol::time::TimeDelta;
use plant_sim::{PlantConfig, SimulatedPlant};

const MODELS: [(&str, &str); 5] = [
    ("thesis-arx", "kind = \"thesis-arx\""),
    ("hydraulic", "kind = \"hydraulic\""),
    ("dc-motor", "kind = \"dc-motor\""),
    ("satellite", "kind = \"satellite\""),
    (
        "state-space (discrete 4x4)",
        "kind = \"state-space\"\na = [[0.9,0,0,0],[0,0.9,0,0],[0,0,0.9,0],[0,0,0,0.9]]\nb = [[1.0],[0],[0],[0]]\nc = [[1.0,0,0,0]]\nsample-period = \"1ms\"",
    ),
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    const STEPS: u32 = 200_000;
    for (name, model) in MODELS {
        let text = format!("[model]\n{model}\n[measurement]\nnoise-std = []\n");
        let config: PlantConfig = toml::from_str(&text)?;
        let mut plant = SimulatedPlant::new(&config, 1)?;
        let n = plant.model().n_inputs();
        let dt = TimeDelta::from_millis(1);
        let start = Instant::now();
        let mut checksum = 0.0;
        for k in 0..STEPS {
            let u = vec![5.0 * (f64::from(k) * 1e-3).sin(); n];
            let record = plant.step(dt, &u)?;
            checksum += record.measured_outputs[0];
        }
        let per_step = start.elapsed().as_secs_f64() / f64::from(STEPS);
        println!("{name:28} {:8.3} µs/step  ({checksum:.3e})", per_step * 1e6);
    }
    Ok(())
}
