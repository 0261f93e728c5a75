//! The `mpc` QP, ours against clarabel, on the same problems in one run (issue 8).
//!
//! Problems: the thesis's H = 15 design (Q = diag(1, 10, 0.001, 0.001), R = 100,
//! P0 = 0.5·U∞, |u| ≤ 0.2, soft |ẏ| ≤ 0.1 with one slack per predicted step: 30 variables, 75 rows) at the states of a
//! closed-loop regulation from the 5 mm offset and at random states in the normalised box.
//! Ours is warm-started as the controller does (the previous plan shifted by one step, clamped
//! and made feasible); clarabel keeps one solver and gets `q` and `b` updated per problem (its
//! fastest path: no setup, no warm start since interior-point methods do not take one).
//!
//! Criterion reports the mean per solve over the problem set; after it, a per-problem timing
//! pass prints the median and the 99th percentile of single solves and the ratio.
//!
//! Run: `cargo bench -p ncs-control --bench mpc_qp`.
// A benchmark is a test harness: a setup failure should stop it loudly.
#![allow(clippy::expect_used)]
use std::hint::black_box;
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SupportedConeT,
};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::DMatrix;
use ncs_control::mpc::MpcConfig;
use ncs_control::mpc::condensed::CondensedMpc;
use ncs_control::mpc::qp::{DenseQp, QpSettings};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Instance {
    f: Vec<f64>,
    w: Vec<f64>,
    start: Vec<f64>,
}

fn csc(m: &DMatrix<f64>, upper_only: bool) -> CscMatrix<f64> {
    let (rows, cols) = m.shape();
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for c in 0..cols {
        for r in 0..rows {
            if (upper_only && r > c) || m[(r, c)] == 0.0 {
                continue;
            }
            rowval.push(r);
            nzval.push(m[(r, c)]);
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

fn instances(problem: &CondensedMpc, qp: &mut DenseQp) -> Vec<Instance> {
    let model = ncs_control::mpc::model::StateSpace::thesis_x_axis();
    let (nz, rows, nu) = (
        problem.variables(),
        problem.constraints(),
        problem.plan_len(),
    );
    let mut out = Vec::new();
    let settings = QpSettings::default();
    // 1. A closed-loop regulation from 5 mm (0.2 normalised), plan applied at once.
    let mut x = vec![0.2, 0.0, 0.0, 0.0];
    let mut prev = vec![0.0; nu];
    for _ in 0..150 {
        let mut f = vec![0.0; nz];
        let mut w = vec![0.0; rows];
        problem.fill(&x, &prev[..1], &mut f, &mut w);
        let mut guess = prev.clone();
        guess.rotate_left(1);
        guess[nu - 1] = guess[nu - 2];
        let mut start = vec![0.0; nz];
        problem.feasible_start(&guess, &x, &prev[..1], &mut start);
        let mut z = start.clone();
        if qp.solve(&f, &w, &mut z, &settings, || false).is_err() {
            continue;
        }
        out.push(Instance { f, w, start });
        prev.copy_from_slice(&z[..nu]);
        let mut next = vec![0.0; 4];
        model.step_into(&x, &z[..1], &mut next);
        x = next;
    }
    // 2. Random states in the normalised box, cold-started from zero.
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..100 {
        let x: Vec<f64> = (0..4).map(|_| rng.random_range(-0.5..0.5)).collect();
        let mut f = vec![0.0; nz];
        let mut w = vec![0.0; rows];
        problem.fill(&x, &[0.0], &mut f, &mut w);
        let mut start = vec![0.0; nz];
        problem.feasible_start(&vec![0.0; nu], &x, &[0.0], &mut start);
        out.push(Instance { f, w, start });
    }
    out
}

fn clarabel_solver(problem: &CondensedMpc, inst: &Instance) -> DefaultSolver<f64> {
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .build()
        .expect("valid clarabel settings");
    let cones: [SupportedConeT<f64>; 1] = [NonnegativeConeT(problem.constraints())];
    DefaultSolver::new(
        &csc(problem.hessian(), true),
        &inst.f,
        &csc(problem.constraint_matrix(), false),
        &inst.w,
        &cones,
        settings,
    )
    .expect("clarabel accepts the problem")
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn bench(c: &mut Criterion) {
    let (model, design) = MpcConfig::default().design().expect("default design");
    let problem = CondensedMpc::new(&model, &design).expect("thesis design");
    let mut qp = DenseQp::new(problem.hessian(), problem.constraint_matrix()).expect("convex");
    let set = instances(&problem, &mut qp);
    let settings = QpSettings::default();
    let mut z = vec![0.0; problem.variables()];
    let mut solver = clarabel_solver(&problem, &set[0]);

    let mut group = c.benchmark_group("mpc_qp_h15");
    let mut i = 0;
    group.bench_function("active_set", |b| {
        b.iter(|| {
            let inst = &set[i % set.len()];
            i += 1;
            z.copy_from_slice(&inst.start);
            black_box(qp.solve(&inst.f, &inst.w, &mut z, &settings, || false).ok());
        })
    });
    let mut i = 0;
    group.bench_function("clarabel", |b| {
        b.iter(|| {
            let inst = &set[i % set.len()];
            i += 1;
            solver.update_q(&inst.f).expect("update q");
            solver.update_b(&inst.w).expect("update b");
            solver.solve();
            black_box(solver.solution.x[0]);
        })
    });
    // The whole controller tick (observer, QP data, warm start, solve, plan store), in a
    // closed loop from 5 mm that restarts every 300 ticks.
    let config = MpcConfig::default();
    let mut ctrl =
        ncs_control::mpc::Mpc::new(&config, ncs_protocol::time::TimeDelta::from_millis(10))
            .expect("default mpc");
    let mut x = [0.2, 0.0, 0.0, 0.0];
    let mut k = 0u64;
    let mut base = 0u64;
    group.bench_function("mpc_tick", |b| {
        b.iter(|| {
            if k - base == 300 {
                ctrl = ncs_control::mpc::Mpc::new(
                    &config,
                    ncs_protocol::time::TimeDelta::from_millis(10),
                )
                .expect("default mpc");
                x = [0.2, 0.0, 0.0, 0.0];
                base = k;
            }
            let j = k - base;
            let phys = [x[0] * 25.0, x[1] * 200.0, x[2] * 500.0, x[3] * 500.0];
            let _ = ctrl.handle_sample(j, &phys);
            let u = ctrl.tick(j).map(|p| p.inputs[0]).unwrap_or(0.0);
            let _ = ctrl.handle_actuator_report(j, &[u], Some(ncs_protocol::time::TimeDelta::ZERO));
            let mut next = [0.0; 4];
            model.step_into(&x, &[u / 42.0], &mut next);
            x = next;
            k += 1;
        })
    });
    group.finish();

    // Per-problem single-solve timings and agreement, both solvers, same problems.
    let (mut ours, mut theirs, mut worst_diff, mut iters) = (vec![], vec![], 0.0f64, vec![]);
    // (clarabel − ours) / (1 + |ours|) of the objective: positive where ours is lower.
    let (mut gap_min, mut gap_max) = (f64::INFINITY, f64::NEG_INFINITY);
    for _round in 0..5 {
        for inst in &set {
            z.copy_from_slice(&inst.start);
            let t0 = Instant::now();
            let out = qp.solve(&inst.f, &inst.w, &mut z, &settings, || false);
            ours.push(t0.elapsed().as_secs_f64() * 1e6);
            iters.push(out.map(|o| o.iterations as f64).unwrap_or(f64::NAN));
            let t0 = Instant::now();
            solver.update_q(&inst.f).expect("update q");
            solver.update_b(&inst.w).expect("update b");
            solver.solve();
            theirs.push(t0.elapsed().as_secs_f64() * 1e6);
            let ours_obj = qp.objective(&inst.f, &z);
            let gap =
                (qp.objective(&inst.f, &solver.solution.x) - ours_obj) / (1.0 + ours_obj.abs());
            gap_min = gap_min.min(gap);
            gap_max = gap_max.max(gap);
            let scale = 1.0 + z.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for (a, b) in z.iter().zip(&solver.solution.x) {
                worst_diff = worst_diff.max((a - b).abs() / scale);
            }
        }
    }
    let (om, op) = (percentile(&mut ours, 0.5), percentile(&mut ours, 0.99));
    let (cm, cp) = (percentile(&mut theirs, 0.5), percentile(&mut theirs, 0.99));
    println!(
        "mpc_qp_h15 per-solve over {} problems x5: active-set median {om:.1} us p99 {op:.1} us \
         (median {:.0} iterations); clarabel median {cm:.1} us p99 {cp:.1} us; \
         median ratio clarabel/ours {:.1}; max |z_ours - z_clarabel|/(1+|z|) {worst_diff:.1e}; \
         objective (clarabel - ours)/(1+|ours|) in [{gap_min:.1e}, {gap_max:.1e}]; \
         max iterations {:.0}",
        set.len(),
        percentile(&mut iters, 0.5),
        cm / om,
        percentile(&mut iters, 1.0)
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
