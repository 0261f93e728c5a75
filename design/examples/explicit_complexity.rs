//! The explicit MPC's complexity on the thesis's problems (issue 8, thesis §4.6 and Table
//! B.3): build time, regions, hyperplanes, tree nodes and depth, and the online lookup's time
//! against the online QP's on the same states, with the largest plan difference.
//!
//! ```text
//! cargo run --release -p ncs-control --example explicit_complexity            # all but H=15 hard
//! cargo run --release -p ncs-control --example explicit_complexity -- thesis  # adds H=15 hard (minutes)
//! ```
//!
//! Cases: the thesis's X-axis design (Q = diag(1, 10, 0.001, 0.001), R = 100, P0 = 0.5 U∞,
//! |u| ≤ 0.2) with the input bound only (Table B.3's first rows); with the soft bound
//! |ẏ| ≤ 0.1 over the whole box (slack regions included); and with that bound explored only
//! where it holds without slack (`feasible_only`, the hard problem the thesis partitioned).
//! Timing states: uniform in the box, except for `feasible_only`, whose feasible set is a thin
//! slab of the box: there the states are the Chebyshev centres of randomly chosen regions.
//! The online QP is solved from the zero plan made feasible (a cold start; the running
//! controller warm-starts from its shifted plan, which is faster).

use std::time::{Duration, Instant};

use ncs_control::mpc::MpcConfig;
use ncs_control::mpc::explicit::{Hit, ParametricQp};
use ncs_control::mpc::qp::{DenseQp, QpSettings};
use ncs_design::explicit::{ExplorationSettings, explore, from_partition, lp};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const LEAF_REGIONS: usize = 100;
const TIMED_STATES: usize = 2000;

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort_unstable();
    v[v.len() / 2]
}

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn run(label: &str, horizon: usize, soft: bool, feasible_only: bool) -> Result<()> {
    let mut cfg = MpcConfig {
        horizon,
        ..MpcConfig::default()
    };
    if !soft {
        cfg.state_bounds.clear();
    }
    let (model, design) = cfg.design()?;
    let qp = ParametricQp::new(&model, &design)?;
    let settings = ExplorationSettings {
        feasible_only,
        ..ExplorationSettings::default()
    };
    let t0 = Instant::now();
    let partition = match explore(&qp, &settings) {
        Ok(p) => p,
        Err(e) => {
            println!("| {label} | {horizon} | exploration stopped: {e} |");
            return Ok(());
        }
    };
    let t_explore = t0.elapsed();
    let t1 = Instant::now();
    let (ctrl, stats) = from_partition(partition, horizon, LEAF_REGIONS)?;
    let t_tree = t1.elapsed();

    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let mut states: Vec<Vec<f64>> = Vec::with_capacity(TIMED_STATES);
    for _ in 0..TIMED_STATES {
        states.push(if feasible_only {
            let r = &ctrl.regions[rng.random_range(0..ctrl.regions.len())];
            lp::chebyshev(&r.polyhedron, 10.0, &[0.0; 4])?.0
        } else {
            (0..4).map(|_| rng.random_range(-1.0..1.0)).collect()
        });
    }
    let p = qp.problem();
    let mut solver = DenseQp::new(p.hessian(), p.constraint_matrix())?;
    let qs = QpSettings {
        max_iterations: 1000,
        ..QpSettings::default()
    };
    let (mut f, mut w, mut z) = (
        vec![0.0; p.variables()],
        vec![0.0; p.constraints()],
        vec![0.0; p.variables()],
    );
    let zero = vec![0.0; p.plan_len()];
    let mut plan = vec![0.0; ctrl.plan_len];
    let (mut t_lookup, mut t_qp) = (Vec::new(), Vec::new());
    let (mut worst_diff, mut nearest) = (0.0f64, 0);
    for x in &states {
        let s = Instant::now();
        let hit = ctrl.lookup(x, &mut plan)?;
        t_lookup.push(s.elapsed());
        if matches!(hit, Hit::Nearest { .. }) {
            nearest += 1;
        }
        let s = Instant::now();
        p.fill(x, &[0.0], &mut f, &mut w);
        p.feasible_start(&zero, x, &[0.0], &mut z);
        let out = solver.solve(&f, &w, &mut z, &qs, || false);
        t_qp.push(s.elapsed());
        if out.is_ok() {
            for (a, b) in plan.iter().zip(&z) {
                worst_diff = worst_diff.max((a - b).abs());
            }
        }
    }
    let e = stats.exploration;
    println!(
        "| {label} | {horizon} | {} | {} | {} | {} | {} | {} | {:.2} | {:.2} | {:.2?} | {:.2?} | {:.1e} | {nearest} | {} | {} |",
        ctrl.regions.len(),
        stats.facet_hyperplanes,
        ctrl.tree_hyperplanes(),
        ctrl.nodes(),
        ctrl.depth(),
        ctrl.tree.largest_leaf(),
        t_explore.as_secs_f64(),
        t_tree.as_secs_f64(),
        median(t_lookup),
        median(t_qp),
        worst_diff,
        e.thin_regions + e.kkt_rejected + e.lp_failures + e.qp_failures,
        e.uncovered_samples,
    );
    Ok(())
}

fn main() -> Result<()> {
    let thesis = std::env::args().any(|a| a == "thesis");
    println!(
        "| case | H | regions | facet hyperplanes | tree hyperplanes | nodes | depth | largest leaf | explore s | tree s | lookup median | QP median | max plan diff | states outside every region | candidates dropped | uncovered samples |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for h in [5, 10, 13, 15] {
        run("input bound only", h, false, false)?;
    }
    for h in [5, 10] {
        run("soft |ẏ| ≤ 0.1, whole box", h, true, false)?;
    }
    for h in [5, 10] {
        run("|ẏ| ≤ 0.1 hard-feasible set", h, true, true)?;
    }
    if thesis {
        run("|ẏ| ≤ 0.1 hard-feasible set", 15, true, true)?;
    }
    Ok(())
}
