//! Print the thesis's 5th-order 80 Hz / 1 kHz Butterworth as designed here, next to the
//! printed coefficients, and measure the cost of the sensor core per fast sample.
//!
//! `cargo run -p sensor-node --release --example thesis_filter`

use std::time::Instant;

use ncs_protocol::time::RefTime;
use sensor_node::{ButterworthDesign, SensorConfig, SensorCore};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cascade = ButterworthDesign::THESIS_LOW_PASS.design()?;
    let tf = cascade.transfer_function();
    let printed_a = [1.0, -3.3780, 4.7518, -3.4397, 1.2740, -0.1924];
    let printed_b = [
        4.8944e-4, 2.4472e-3, 4.8944e-3, 4.8944e-3, 2.4472e-3, 4.8944e-4,
    ];
    println!("coefficient  designed                 thesis");
    for (i, (a, p)) in tf.a.iter().zip(printed_a).enumerate() {
        println!("a{i}           {a:+.16e}  {p:+.4e}");
    }
    for (i, (b, p)) in tf.b.iter().zip(printed_b).enumerate() {
        println!("b{i}           {b:+.16e}  {p:+.4e}");
    }
    for (i, s) in cascade.sections.iter().enumerate() {
        println!(
            "section {i}: b = {:?}, a = [1, {}, {}]",
            s.b, s.a[0], s.a[1]
        );
    }
    println!(
        "|H| at 0 Hz {:.12}, at 80 Hz {:.12} (1/sqrt 2 = {:.12}), at 160 Hz {:.6}",
        cascade.magnitude_at(0.0, 1000.0),
        cascade.magnitude_at(80.0, 1000.0),
        std::f64::consts::FRAC_1_SQRT_2,
        cascade.magnitude_at(160.0, 1000.0),
    );
    println!("largest pole radius {:.6}", cascade.max_pole_radius());

    let mut config = SensorConfig::default();
    config.velocity.channels = vec![0, 1];
    let mut core = SensorCore::new(&config)?;
    let samples = 2_000_000u64;
    let mut emitted = 0u64;
    let start = Instant::now();
    for k_fast in 0..samples {
        let t = k_fast as f64 * 1e-3;
        let raw = [10.0 * (t * 3.0).sin(), -5.0 + (t * 7.0).cos()];
        if core
            .handle_sample(RefTime::from_nanos(k_fast as i64 * 1_000_000), k_fast, &raw)?
            .is_some()
        {
            emitted += 1;
        }
    }
    let elapsed = start.elapsed();
    println!(
        "sensor core, 2 channels + 2 velocities: {:.1} ns per fast sample ({} samples, {} emitted)",
        elapsed.as_nanos() as f64 / samples as f64,
        samples,
        emitted
    );
    Ok(())
}
