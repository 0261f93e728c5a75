//! The cores together on `plant-sim`'s hydraulic X axis: the case study of thesis Ch. 7 in a
//! direct loop (no network), with the rig's sensor (0.025 mm resolution) and seeded white
//! noise of 0.01 mm before it.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns: a failure here is a test failure

use ncs_protocol::time::TimeDelta;
use ncs_supervisor::replay::{ReplayConfig, ReplaySummary, Supervision, run};
use ncs_supervisor::selector::Mode;
use ncs_supervisor::servo::THESIS_GOOD_GAINS;
use plant_sim::{Hydraulic, HydraulicConfig, Measurement, MeasurementConfig, Plant, Uncertainty};
use rand::SeedableRng;

fn replay(config: &ReplayConfig, s: Supervision, noise: f64, seed: u64) -> ReplaySummary {
    let mut plant =
        Hydraulic::from_config(&HydraulicConfig::default(), &Uncertainty::NOMINAL).unwrap();
    let sensor = Measurement::new(
        &MeasurementConfig {
            noise_std: vec![noise; 2],
            quantisation: vec![0.025; 2],
        },
        2,
    )
    .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut faults, mut measured) = (Vec::new(), [0.0; 2]);
    let h: TimeDelta = config.period;
    run(config, s, 0.0, |i| {
        plant.step(h, &[i, 0.0], &mut faults).unwrap();
        sensor.measure(plant.outputs(), &mut rng, &mut measured);
        measured[0]
    })
    .unwrap()
}

#[test]
fn the_thesis_gains_on_the_hydraulic_axis() {
    // The good gains alone, noise-free: a well-damped response without overshoot, a little
    // faster than the reference model, no offset.
    let config = ReplayConfig {
        steps: 4_000,
        schedule: Vec::new(),
        ..ReplayConfig::thesis()
    };
    let s = replay(&config, Supervision::PidOnly, 0.0, 0);
    // 20 s of the square wave: the steps at 0, 5, 10 s are measured at 5, 10, 15 s.
    assert_eq!(s.events.len(), 3);
    for e in &s.events {
        let a = &e.record.system;
        assert!(a.rise_time > 0.5 && a.rise_time < 0.8, "{a:?}");
        assert!(a.overshoot < 0.01, "{a:?}");
        assert!(a.offset.abs() < 0.005, "{a:?}");
        assert_eq!(e.gains_after, THESIS_GOOD_GAINS);
    }
}

#[test]
fn table_7_8_orderings_and_mrafc_retuning() {
    let config = ReplayConfig::thesis();
    let runs: Vec<ReplaySummary> = Supervision::ALL
        .iter()
        .map(|&s| replay(&config, s, 0.01, 0))
        .collect();
    let [pid, mrafc, mrfc, auto] = [&runs[0], &runs[1], &runs[2], &runs[3]];
    let energy: Vec<f64> = runs.iter().map(|r| r.control_energy).collect();
    let error: Vec<f64> = runs.iter().map(|r| r.model_error_energy).collect();
    // Control energy: PID < MRAFC < auto < MRFC (thesis Table 7.8).
    assert!(
        pid.control_energy < mrafc.control_energy
            && mrafc.control_energy < auto.control_energy
            && auto.control_energy < mrfc.control_energy,
        "{energy:?}"
    );
    // Model error: MRFC < auto < MRAFC < PID.
    assert!(
        mrfc.model_error_energy < auto.model_error_energy
            && auto.model_error_energy < mrafc.model_error_energy
            && mrafc.model_error_energy < pid.model_error_energy,
        "{error:?}"
    );
    // MRAFC moves K_P back from the oscillatory phase's 0.1 towards the good 4.3 before the
    // second detuning, and K_I from the over-damped phase's 0.02 towards the good 0.077 by the
    // end; each phase's last step tracks the model better than its first.
    // A phase's steps: the windows that began after its gain change, measured before the next.
    let phase = |from: u64, to: u64| -> Vec<_> {
        mrafc
            .events
            .iter()
            .filter(|e| e.record.first_sample >= from && e.at <= to)
            .collect()
    };
    let second = phase(7_500, 16_500);
    let third = phase(16_500, u64::MAX);
    let kp = second.last().unwrap().gains_after.kp;
    assert!((kp - 4.3).abs() < (0.1_f64 - 4.3).abs() / 2.0, "{kp}");
    let ki = third.last().unwrap().gains_after.ki;
    assert!((ki - 0.077).abs() < (0.02_f64 - 0.077).abs() / 2.0, "{ki}");
    for p in [&second, &third] {
        let (first, last) = (p[0].record.itae, p[p.len() - 1].record.itae);
        assert!(last < first / 2.0, "ITAE {first} then {last}");
    }
    // The auto run never changed the gains after a step recorded under MRFC (except where the
    // schedule did), and it used all three modes.
    for pair in auto.events.windows(2) {
        let scheduled = config
            .schedule
            .iter()
            .any(|(k, _)| *k > pair[0].at && *k <= pair[1].at);
        if pair[1].mode_during == Mode::Mrfc && !scheduled {
            assert_eq!(
                pair[1].gains_after, pair[0].gains_after,
                "at {}",
                pair[1].at
            );
        }
    }
    assert!(
        auto.time_in_mode.iter().all(|&t| t > 0.0),
        "{:?}",
        auto.time_in_mode
    );
}
