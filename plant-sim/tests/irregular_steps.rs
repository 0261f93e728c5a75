//! Models with a sample grid give the same samples however the simulator slices time.
//!
//! The daemon advances the plant to whatever instant a DAQ request arrives at, so steps are
//! irregular. A grid model must then behave as if it had been stepped once per period with the
//! input that was in effect at each grid instant (see the `sample_clock` module). This test
//! slices 2 s into random steps (seeded), records which input was in effect at each grid
//! instant, and replays those inputs with whole-period steps.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns: a failure here is a test failure

use ncs_protocol::time::TimeDelta;
use plant_sim::{
    ArxVariant, Hydraulic, HydraulicConfig, Plant, StateSpaceConfig, ThesisArx, Uncertainty,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

const RUN_NS: i64 = 2_000_000_000;

fn check(make: impl Fn() -> Box<dyn Plant>, seed: u64) {
    let mut irregular = make();
    let mut regular = make();
    let period = irregular.sample_period().unwrap().as_nanos();
    let n = irregular.n_inputs();
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    let mut faults = Vec::new();
    // Irregular run; remember the input in effect at each grid instant and the outputs seen
    // right after each grid instant.
    let mut in_effect: Vec<Vec<f64>> = Vec::new();
    let mut samples: Vec<(i64, Vec<f64>)> = Vec::new();
    let mut t = 0i64;
    while t < RUN_NS {
        let dt = rng.random_range(0..=3 * period + period / 2);
        let u: Vec<f64> = (0..n).map(|_| rng.random_range(-15.0..15.0)).collect();
        let t1 = (t + dt).min(RUN_NS);
        // Grid instants k·period in [t, t1) see this input.
        let mut k = (t + period - 1) / period;
        while k * period < t1 {
            assert_eq!(in_effect.len() as i64, k);
            in_effect.push(u.clone());
            k += 1;
        }
        irregular
            .step(TimeDelta::from_nanos(t1 - t), &u, &mut faults)
            .unwrap();
        t = t1;
        samples.push((t / period, irregular.outputs().to_vec()));
    }
    // Regular replay, one period at a time.
    let mut reference = vec![regular.outputs().to_vec()];
    for u in &in_effect {
        regular
            .step(TimeDelta::from_nanos(period), u, &mut faults)
            .unwrap();
        reference.push(regular.outputs().to_vec());
    }
    for (k, y) in samples {
        assert_eq!(y, reference[k as usize], "sample {k}");
    }
}

#[test]
fn thesis_arx_is_indifferent_to_step_slicing() {
    check(|| Box::new(ThesisArx::new(ArxVariant::Integrating)), 1);
    check(|| Box::new(ThesisArx::new(ArxVariant::Nominal)), 2);
}

#[test]
fn hydraulic_is_indifferent_to_step_slicing() {
    check(
        || {
            Box::new(
                Hydraulic::from_config(&HydraulicConfig::default(), &Uncertainty::NOMINAL).unwrap(),
            )
        },
        3,
    );
}

#[test]
fn discrete_state_space_is_indifferent_to_step_slicing() {
    let config: StateSpaceConfig = toml::from_str(
        "a = [[0.9, 0.1], [-0.2, 0.7]]\nb = [[1.0], [0.5]]\nc = [[1.0, 0.0]]\nsample-period = \"15ms\"",
    )
    .unwrap();
    check(|| Box::new(config.build(&Uncertainty::NOMINAL).unwrap()), 4);
}
