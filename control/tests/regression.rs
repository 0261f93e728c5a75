//! Deterministic closed-loop regressions R0, R1, R2 (this project's regression vectors, checked
//! against an independent implementation; not thesis results), with a discrete timing model
//! (the thesis describes the timing in prose only): every node ticks at `k`; a packet sent at
//! tick `j` with a delay of `d` whole steps is processed at tick `j + d` (same tick for
//! `d = 0`); within a tick the order is sensor → controller → actuator. The actuator is the buffer
//! of thesis §3.1.7 (newer plans overwrite slot by slot, older never overwrite newer; hold-last on
//! underrun is this project's choice).

// Test helpers outside #[test] functions: panicking on a broken loop is the point.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use ncs_protocol::time::TimeDelta;
use std::collections::{BTreeMap, VecDeque};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use ncs_control::carima::{Carima, Simulator};
use ncs_control::estimator::EstimatorMode;
use ncs_control::gpc_local::GpcLocal;
use ncs_control::gpc_ncs::{GpcNcs, GpcNcsConfig, InputHistoryMode};
use ncs_control::reference::{ReferenceConfig, ReferenceList};

const H: TimeDelta = TimeDelta::from_millis(10);
const H_S: f64 = 0.01;
const Y_SCALE: f64 = 25.0;
const U_SCALE: f64 = 42.0;

struct SensorPacket {
    k: u64,
    y_mm: Vec<f64>,
    tau_ca: Option<TimeDelta>,
    u_applied_prev: Option<Vec<f64>>,
}

struct PlanPacket {
    k_c: i64,
    inputs_ma: Vec<f64>,
}

#[derive(Debug, Default)]
struct Outcome {
    iae: [f64; 2],
    max_err: [f64; 2],
    y_mm: Vec<[f64; 2]>,
    u_applied: Vec<[f64; 2]>,
    hu: Vec<usize>,
    no_plan: usize,
    underruns: usize,
    older_rejected: usize,
}

fn run(
    plant: Carima,
    d_sc: usize,
    d_ca: usize,
    mode: InputHistoryMode,
    est: EstimatorMode,
    h1: usize,
    n: usize,
) -> Outcome {
    let mut config = GpcNcsConfig {
        input_history: mode,
        ..Default::default()
    };
    config.estimator.mode = est;
    config.gpc.h1 = h1;
    let mut ctrl = GpcNcs::new(&config, H).unwrap();
    let out = run_with(&mut ctrl, plant, d_sc, d_ca, n);
    assert_eq!(ctrl.counters().non_finite, 0);
    out
}

fn run_with(ctrl: &mut GpcNcs, plant: Carima, d_sc: usize, d_ca: usize, n: usize) -> Outcome {
    run_links(ctrl, plant, &mut || Some(d_sc), &mut || Some(d_ca), n)
}

/// A delay in whole steps per packet, or `None` for a lost packet.
type Link<'a> = &'a mut dyn FnMut() -> Option<usize>;

fn run_links(ctrl: &mut GpcNcs, plant: Carima, sc: Link<'_>, ca: Link<'_>, n: usize) -> Outcome {
    let reference = ReferenceConfig::default().build(H).unwrap();
    let mut sim = Simulator::new(plant);
    let mut to_ctrl: Vec<(usize, SensorPacket)> = Vec::new();
    let mut to_act: Vec<(usize, PlanPacket)> = Vec::new();
    let mut buffer: BTreeMap<i64, (i64, [f64; 2])> = BTreeMap::new();
    let mut last_applied = [0.0; 2];
    let mut tau_ca_measured: Option<TimeDelta> = None;
    let mut applied_prev: Option<Vec<f64>> = None;
    let mut out = Outcome::default();
    for k in 0..n {
        // Sensor: y(k), the actuator's state as of its tick k−1.
        let y_norm = sim.output().to_vec();
        let y_mm = [y_norm[0] * Y_SCALE, y_norm[1] * Y_SCALE];
        if let Some(d) = sc() {
            to_ctrl.push((
                k + d,
                SensorPacket {
                    k: k as u64,
                    y_mm: y_mm.to_vec(),
                    tau_ca: tau_ca_measured,
                    u_applied_prev: applied_prev.clone(),
                },
            ));
        }
        // Controller.
        // Packets delivered at k, in increasing sample index (program step 1 of
        // thesis §3.1.6).
        let (mut due, rest): (Vec<_>, Vec<_>) = to_ctrl.drain(..).partition(|(at, _)| *at == k);
        to_ctrl = rest;
        due.sort_by_key(|(_, s)| s.k);
        for (_, s) in due {
            ctrl.handle_sample(s.k, &s.y_mm).unwrap();
            if let Some(u) = &s.u_applied_prev {
                ctrl.handle_actuator_report(s.k - 1, u, s.tau_ca).unwrap();
            }
        }
        if let Some(plan) = ctrl.tick(k as u64) {
            assert!(plan.inputs.iter().all(|v| v.is_finite()));
            if let Some(d) = ca() {
                to_act.push((
                    k + d,
                    PlanPacket {
                        k_c: k as i64,
                        inputs_ma: plan.inputs.to_vec(),
                    },
                ));
            }
        } else {
            out.no_plan += 1;
        }
        out.hu.push(ctrl.last_tick_info().hu);
        // Actuator.
        // Plans delivered at k, in the order they were sent.
        let (due, rest): (Vec<_>, Vec<_>) = to_act.drain(..).partition(|(at, _)| *at == k);
        to_act = rest;
        for (_, p) in due {
            tau_ca_measured = Some(H.saturating_mul(k as i64 - p.k_c));
            for (j, u) in p.inputs_ma.chunks(2).enumerate() {
                let slot = p.k_c + j as i64;
                if slot < k as i64 {
                    continue;
                }
                match buffer.get(&slot) {
                    Some((kc, _)) if *kc > p.k_c => out.older_rejected += 1,
                    _ => {
                        buffer.insert(slot, (p.k_c, [u[0], u[1]]));
                    }
                }
            }
        }
        match buffer.get(&(k as i64)) {
            Some((_, u)) => last_applied = *u,
            None => out.underruns += 1,
        }
        buffer.retain(|slot, _| *slot > k as i64);
        applied_prev = Some(last_applied.to_vec());
        let u_norm = [last_applied[0] / U_SCALE, last_applied[1] / U_SCALE];
        // Errors at sample k.
        let r = reference.value(k as i64);
        for i in 0..2 {
            let e = (y_mm[i] - r).abs();
            out.iae[i] += e * H_S;
            out.max_err[i] = out.max_err[i].max(e);
        }
        out.y_mm.push(y_mm);
        out.u_applied.push(u_norm);
        sim.advance(&u_norm);
    }
    out
}

fn assert_close(got: f64, want: f64, what: &str) {
    let tol = (2e-6 * want.abs()).max(1e-6);
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got:.7}, want {want}"
    );
}

#[test]
fn r1_nominal_plant_two_plus_two_steps() {
    for (mode, est, h1) in [
        (InputHistoryMode::Expected, EstimatorMode::Bias, 2),
        (InputHistoryMode::Reported, EstimatorMode::Bias, 2),
        (InputHistoryMode::Reported, EstimatorMode::Recursive, 1),
    ] {
        let o = run(Carima::manipulator_nominal(), 2, 2, mode, est, h1, 1200);
        let what = format!("R1 {mode:?} {est:?} H1={h1}");
        assert_close(o.iae[0], 4.597076, &format!("{what} IAE_x"));
        assert_close(o.iae[1], 2.260017, &format!("{what} IAE_y"));
        assert_close(o.max_err[0], 1.254130, &format!("{what} max e_x"));
        assert_close(o.max_err[1], 0.616678, &format!("{what} max e_y"));
        assert_close(o.y_mm[100][0], 0.656489, "y_x(100)");
        assert_close(o.y_mm[100][1], 0.837755, "y_y(100)");
        assert_close(o.u_applied[100][0], 0.077823357, "u_x(100)");
        assert_close(o.u_applied[100][1], 0.068923124, "u_y(100)");
        assert_close(o.y_mm[150][0], 4.374690, "y_x(150)");
        assert_close(o.y_mm[150][1], 4.693926, "y_y(150)");
        assert_close(o.u_applied[150][0], 0.325325832, "u_x(150)");
        assert_close(o.u_applied[150][1], 0.261936989, "u_y(150)");
        assert_close(o.y_mm[260][0], 10.028406, "y_x(260)");
        assert_close(o.y_mm[260][1], 10.003617, "y_y(260)");
        assert!(
            o.hu[20..].iter().all(|hu| *hu == 6),
            "Hu = 6 after start-up"
        );
    }
}

#[test]
fn r0_local_zero_delay() {
    let o = run(
        Carima::manipulator_nominal(),
        0,
        0,
        InputHistoryMode::Reported,
        EstimatorMode::Bias,
        2,
        1200,
    );
    assert_close(o.iae[0], 7.982965, "R0 IAE_x");
    assert_close(o.iae[1], 3.846678, "R0 IAE_y");
    assert_close(o.max_err[0], 2.182532, "R0 max e_x");
    assert_close(o.max_err[1], 1.049580, "R0 max e_y");
    for (k, want) in [
        (100, [0.478279, 0.712501]),
        (150, [3.908752, 4.477080]),
        (260, [10.078170, 10.017407]),
    ] {
        assert_close(o.y_mm[k][0], want[0], "R0 y_x");
        assert_close(o.y_mm[k][1], want[1], "R0 y_y");
    }
    assert!(o.hu.iter().all(|hu| *hu == 4));
}

#[test]
fn r2_integrating_plant_three_plus_three_steps() {
    let o = run(
        Carima::manipulator_integrating(),
        3,
        3,
        InputHistoryMode::Reported,
        EstimatorMode::Bias,
        2,
        1200,
    );
    assert_close(o.iae[0], 2.274432, "R2 bias IAE_x");
    assert_close(o.iae[1], 1.523679, "R2 bias IAE_y");
    assert_close(o.max_err[0], 0.624625, "R2 bias max e_x");
    assert_close(o.max_err[1], 0.408412, "R2 bias max e_y");
    for (k, want) in [
        (100, [1.028476, 1.091791]),
        (150, [5.185764, 5.188724]),
        (260, [9.924236, 9.983916]),
    ] {
        assert_close(o.y_mm[k][0], want[0], "R2 y_x");
        assert_close(o.y_mm[k][1], want[1], "R2 y_y");
    }
    assert!(o.hu[20..].iter().all(|hu| *hu == 7));
    let o = run(
        Carima::manipulator_integrating(),
        3,
        3,
        InputHistoryMode::Reported,
        EstimatorMode::Recursive,
        2,
        1200,
    );
    assert_close(o.iae[0], 1.380307, "R2 recursive IAE_x");
    assert_close(o.max_err[0], 0.352536, "R2 recursive max e_x");
    assert_close(o.iae[1], 0.799717, "R2 recursive IAE_y");
    assert_close(o.max_err[1], 0.217514, "R2 recursive max e_y");
}

/// The naive remote GPC (thesis §3.3.1, Fig. 3.4, as this project defines it): newest measurement
/// as y(k), only u(k) sent, the actuator applies the newest-stamped input and holds it otherwise.
fn run_naive(plant: Carima, d_sc: usize, d_ca: usize, n: usize) -> Outcome {
    let mut ctrl = GpcLocal::new(&GpcNcsConfig::default(), H).unwrap();
    let reference = ReferenceConfig::default().build(H).unwrap();
    let mut sim = Simulator::new(plant);
    let mut to_ctrl: VecDeque<(usize, u64, [f64; 2])> = VecDeque::new();
    let mut to_act: VecDeque<(usize, i64, [f64; 2])> = VecDeque::new();
    let (mut applied, mut applied_stamp) = ([0.0; 2], -1i64);
    let mut out = Outcome::default();
    for k in 0..n {
        let y = sim.output().to_vec();
        let y_mm = [y[0] * Y_SCALE, y[1] * Y_SCALE];
        to_ctrl.push_back((k + d_sc, k as u64, y_mm));
        while to_ctrl.front().is_some_and(|(at, _, _)| *at == k) {
            let (_, j, y) = to_ctrl.pop_front().unwrap();
            ctrl.handle_sample(j, &y).unwrap();
        }
        let plan = ctrl.tick(k as u64).unwrap();
        assert_eq!(plan.steps(), 1);
        to_act.push_back((k + d_ca, k as i64, [plan.inputs[0], plan.inputs[1]]));
        while to_act.front().is_some_and(|(at, _, _)| *at == k) {
            let (_, stamp, u) = to_act.pop_front().unwrap();
            if stamp > applied_stamp {
                (applied, applied_stamp) = (u, stamp);
            }
        }
        let r = reference.value(k as i64);
        for i in 0..2 {
            let e = (y_mm[i] - r).abs();
            out.iae[i] += e * H_S;
            out.max_err[i] = out.max_err[i].max(e);
        }
        sim.advance(&[applied[0] / U_SCALE, applied[1] / U_SCALE]);
    }
    out
}

#[test]
fn naive_remote_gpc_is_the_local_loop_at_zero_delay_and_fails_with_delay() {
    // Zero delay: no estimation is needed, so the naive controller is R0 exactly.
    let local = run_naive(Carima::manipulator_nominal(), 0, 0, 1200);
    assert_close(local.iae[0], 7.982965, "naive at zero delay = R0 IAE_x");
    assert_close(
        local.max_err[0],
        2.182532,
        "naive at zero delay = R0 max e_x",
    );
    // On the integrating plant (the setting for the trends, AT-2c in docs/reproduction.md): one
    // step each way already costs the naive controller; two steps each way make it oscillate, while
    // the buffered strategy tracks better than the local loop at every delay.
    let plant = Carima::manipulator_integrating();
    let local = run_naive(plant.clone(), 0, 0, 1200).iae[0];
    let naive: Vec<f64> = (1..=3)
        .map(|d| run_naive(plant.clone(), d, d, 1200).iae[0])
        .collect();
    let ncs: Vec<f64> = (1..=3)
        .map(|d| {
            run(
                plant.clone(),
                d,
                d,
                InputHistoryMode::Reported,
                EstimatorMode::Bias,
                2,
                1200,
            )
            .iae[0]
        })
        .collect();
    assert!(
        naive[0] > 1.5 * local,
        "naive 1+1 {} vs local {local}",
        naive[0]
    );
    assert!(
        naive[1] > 10.0 * local && naive[2] > 10.0 * local,
        "naive {naive:?} vs local {local}"
    );
    assert!(
        ncs.iter().all(|v| *v < local),
        "ncs {ncs:?} vs local {local}"
    );
    assert!(
        naive[1] > 10.0 * ncs[1],
        "NCS beats naive by 10x at 2+2: {naive:?} {ncs:?}"
    );
}

#[test]
fn rls_identifies_the_integrator_in_closed_loop() {
    // RLS on from the nominal model, integrating plant, 2 + 2 steps, no noise:
    // the identified X pole converges to the integrator and tracking stays at about 0.3 mm.
    let mut config = GpcNcsConfig::default();
    config.rls.enabled = true;
    let mut ctrl = GpcNcs::new(&config, H).unwrap();
    let o = run_with(&mut ctrl, Carima::manipulator_integrating(), 2, 2, 1500);
    let a = ctrl.model().a();
    let (a1, a2) = (a[0][(0, 0)], a[1][(0, 0)]);
    // Poles of z² + a1 z + a2.
    let disc = a1 * a1 - 4.0 * a2;
    assert!(disc >= 0.0, "real poles expected, a1={a1} a2={a2}");
    let slow = (-a1 + disc.sqrt()) / 2.0;
    assert!((slow - 1.0).abs() < 5e-3, "identified slow X pole {slow}");
    assert!(
        o.max_err[0] < 0.6 && o.max_err[1] < 0.6,
        "max errors {:?}",
        o.max_err
    );
    assert!(ctrl.counters().rls_updates > 1400);
    assert_eq!(ctrl.counters().non_finite, 0);
}

#[test]
fn jittered_delays_loss_and_reordering_stay_bounded() {
    // Per-packet delays drawn each way (so packets reorder) plus loss, integrating plant.
    // Moderate: 1..=3 steps, 5 % loss: tracking stays close (about 1 mm). Harsh, a miniature of
    // AT-7: 1..=4 steps, 10 % loss: it degrades (an independent simulation of the full AT-7 gave
    // 7.7–13.2 mm) but
    // stays bounded. Nothing non-finite is ever sent and an older plan never overwrites a newer.
    for (seed, loss, max_delay, max_err) in [
        (1u64, 0.05, 3, 2.0),
        (2, 0.05, 3, 2.0),
        (1, 0.1, 4, 15.0),
        (2, 0.1, 4, 15.0),
    ] {
        let mut rng_sc = ChaCha8Rng::seed_from_u64(seed);
        let mut rng_ca = ChaCha8Rng::seed_from_u64(seed + 100);
        let mut sc =
            || (rng_sc.random::<f64>() >= loss).then(|| rng_sc.random_range(1..=max_delay));
        let mut ca =
            || (rng_ca.random::<f64>() >= loss).then(|| rng_ca.random_range(1..=max_delay));
        let mut ctrl = GpcNcs::new(&GpcNcsConfig::default(), H).unwrap();
        let o = run_links(
            &mut ctrl,
            Carima::manipulator_integrating(),
            &mut sc,
            &mut ca,
            1500,
        );
        let what = format!("seed {seed} loss {loss} delay 1..={max_delay}");
        assert_eq!(ctrl.counters().non_finite, 0, "{what}");
        assert_eq!(o.no_plan, 0, "{what}");
        assert!(
            o.y_mm
                .iter()
                .all(|y| y[0].abs() < 25.0 && y[1].abs() < 25.0),
            "{what}: left the stroke"
        );
        assert!(
            o.max_err[0] < max_err && o.max_err[1] < max_err,
            "{what}: max errors {:?}",
            o.max_err
        );
        assert!(
            o.older_rejected > 0,
            "{what}: reordering should have been exercised"
        );
        assert!(
            o.hu.iter().any(|h| *h >= 6) && o.hu.iter().any(|h| *h <= 5),
            "{what}: horizon should vary"
        );
    }
}

#[test]
fn rls_keeps_updating_under_persistent_excitation() {
    let mut config = GpcNcsConfig::default();
    config.rls.enabled = true;
    config.reference = ReferenceList::All(ReferenceConfig::Sine {
        amplitude: 5.0,
        period: TimeDelta::from_millis(3000),
        phase: 0.0,
        offset: 0.0,
    });
    let mut ctrl = GpcNcs::new(&config, H).unwrap();
    run_with(&mut ctrl, Carima::manipulator_nominal(), 2, 2, 2000);
    let c = ctrl.counters();
    assert!(c.rls_updates >= 1990, "{c:?}");
    assert_eq!(c.rls_rejected, 0, "{c:?}");
    assert_eq!(c.plans, 2000);
    // Identifying the plant it runs on, the model stays at the nominal parameters.
    let a1 = ctrl.model().a()[0][(0, 0)];
    assert!((a1 + 1.562).abs() < 1e-3, "A1_x = {a1}");
}
