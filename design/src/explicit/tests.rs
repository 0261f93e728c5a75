//! Cross-module tests of the explicit MPC: the lookup against the online QP on random states,
//! coverage of the box, the file round trip and its typed errors.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use ncs_control::mpc::MpcConfig;
use ncs_control::mpc::explicit::{ExplicitMpc, FileError, Hit, ParametricQp};
use ncs_control::mpc::qp::{DenseQp, QpSettings, QpStatus};

use super::build;
use super::exploration::ExplorationSettings;

fn qp_for(horizon: usize, soft: bool) -> ParametricQp {
    let mut cfg = MpcConfig {
        horizon,
        ..MpcConfig::default()
    };
    if !soft {
        cfg.state_bounds.clear();
    }
    let (model, design) = cfg.design().unwrap();
    ParametricQp::new(&model, &design).unwrap()
}

/// The online MPC's plan at `x`: the same condensed QP, solved by the online solver to
/// optimality from the controller's kind of feasible start.
fn online_plan(qp: &ParametricQp, solver: &mut DenseQp, x: &[f64]) -> Vec<f64> {
    let p = qp.problem();
    let (mut f, mut w) = (vec![0.0; p.variables()], vec![0.0; p.constraints()]);
    let mut z = vec![0.0; p.variables()];
    p.fill(x, &[0.0], &mut f, &mut w);
    p.feasible_start(&vec![0.0; p.plan_len()], x, &[0.0], &mut z);
    let settings = QpSettings {
        max_iterations: 1000,
        ..QpSettings::default()
    };
    let out = solver.solve(&f, &w, &mut z, &settings, || false).unwrap();
    assert_eq!(out.status, QpStatus::Optimal);
    z.truncate(p.plan_len());
    z
}

/// Lookup and online QP agree on uniformly random states of the box.
///
/// Tolerance: both are the unique minimiser of the same strictly convex QP, so they differ
/// only by round-off. The online solver stops at a relative optimality tolerance of 1e-10;
/// the law is `−J⁻¹(F x + f + G_Aᵀλ)`, a difference of terms as large as the slack penalty
/// (1e5) times `‖J⁻¹‖` (~1e-2), so its round-off is ~1e5·1e-2·1e-16·cond ≈ 1e-10 on inputs
/// of size 0.2. 1e-7 leaves three orders of margin and is still far below the 42 mA / 0.025
/// mm resolution of the plant (1e-7 normalised = 4 nA).
fn lookup_matches_online_qp(horizon: usize, soft: bool, leaf_regions: usize, states: usize) {
    let qp = qp_for(horizon, soft);
    let (ctrl, stats) = build(&qp, &ExplorationSettings::default(), leaf_regions).unwrap();
    assert!(ctrl.regions.len() > 10, "{} regions", ctrl.regions.len());
    assert!(ctrl.tree.largest_leaf() <= leaf_regions || stats.tree.unsplittable_leaves > 0);
    let mut solver =
        DenseQp::new(qp.problem().hessian(), qp.problem().constraint_matrix()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut plan = vec![0.0; ctrl.plan_len];
    let (mut worst, mut nearest) = (0.0f64, 0);
    for _ in 0..states {
        let x: Vec<f64> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let hit = ctrl.lookup(&x, &mut plan).unwrap();
        if matches!(hit, Hit::Nearest { .. }) {
            nearest += 1;
        }
        let want = online_plan(&qp, &mut solver, &x);
        for (a, b) in plan.iter().zip(&want) {
            worst = worst.max((a - b).abs());
        }
    }
    assert!(worst < 1e-7, "largest plan difference {worst:e}");
    // A state outside every region only where a sliver was dropped (thin or KKT-rejected).
    let dropped = stats.exploration.thin_regions + stats.exploration.kkt_rejected;
    assert!(
        nearest == 0 || dropped > 0,
        "{nearest} states outside every region"
    );
    assert!(
        nearest * 100 <= states,
        "{nearest} of {states} states outside every region"
    );
}

#[test]
fn lookup_matches_online_qp_input_bound_only() {
    lookup_matches_online_qp(8, false, 4, 400);
}

#[test]
fn lookup_matches_online_qp_with_the_soft_velocity_bound() {
    lookup_matches_online_qp(2, true, 10, 400);
}

#[test]
fn regions_cover_the_box() {
    let qp = qp_for(6, false);
    let (ctrl, stats) = build(&qp, &ExplorationSettings::default(), 8).unwrap();
    assert_eq!(stats.exploration.uncovered_samples, 0);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..2000 {
        let x: Vec<f64> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let inside = ctrl.regions.iter().filter(|r| r.contains(&x, 1e-9)).count();
        assert!(inside >= 1, "{x:?} in no region");
        // Regions overlap only on boundaries: a random point is in exactly one.
        assert_eq!(inside, 1, "{x:?} in {inside} regions");
    }
}

#[test]
fn feasible_only_keeps_the_regions_without_slack() {
    let qp = qp_for(2, true);
    let settings = ExplorationSettings {
        feasible_only: true,
        ..ExplorationSettings::default()
    };
    let (ctrl, stats) = build(&qp, &settings, 10).unwrap();
    let (all, _) = build(&qp, &ExplorationSettings::default(), 10).unwrap();
    assert!(stats.exploration.outside_feasible > 0);
    assert!(ctrl.regions.len() < all.regions.len());
    let slack_row = qp.problem().constraints() as u32 - 1;
    for r in &ctrl.regions {
        assert!(r.active.contains(&slack_row));
    }
    // |ẏ| = 0.9 is far outside the velocity bound: no hard-feasible region holds it.
    let mut plan = vec![0.0; ctrl.plan_len];
    let hit = ctrl.lookup(&[0.0, 0.9, 0.0, 0.0], &mut plan).unwrap();
    assert!(matches!(hit, Hit::Nearest { violation, .. } if violation > 0.0));
}

#[test]
fn fingerprint_tells_designs_apart() {
    assert_eq!(
        qp_for(4, false).fingerprint(),
        qp_for(4, false).fingerprint()
    );
    assert_ne!(
        qp_for(4, false).fingerprint(),
        qp_for(4, true).fingerprint()
    );
    assert_ne!(
        qp_for(4, false).fingerprint(),
        qp_for(5, false).fingerprint()
    );
}

fn small_tree() -> ExplicitMpc {
    build(&qp_for(2, true), &ExplorationSettings::default(), 4)
        .unwrap()
        .0
}

#[test]
fn file_round_trip_is_exact() {
    let ctrl = small_tree();
    let text = ctrl.to_text();
    let back = ExplicitMpc::from_text(&text).unwrap();
    assert_eq!(back, ctrl);
    assert_eq!(back.to_text(), text);
}

#[test]
fn bad_files_are_typed_errors() {
    let text = small_tree().to_text();
    assert!(matches!(
        ExplicitMpc::from_text("hello 1\n"),
        Err(FileError::NotATreeFile { line: 1 })
    ));
    assert_eq!(
        ExplicitMpc::from_text(&text.replacen("ncs-explicit-mpc 1", "ncs-explicit-mpc 7", 1)),
        Err(FileError::Version { found: 7 })
    );
    let cut = &text[..text.len() / 2];
    let cut = &cut[..cut.rfind('\n').unwrap() + 1];
    assert_eq!(ExplicitMpc::from_text(cut), Err(FileError::Truncated));
    assert!(matches!(
        ExplicitMpc::from_text(&format!("{text}extra\n")),
        Err(FileError::Trailing { .. })
    ));
    // A non-finite law entry.
    let law_at = text.find("\nlaw ").unwrap() + 5;
    let end = law_at + text[law_at..].find(' ').unwrap();
    let nan = format!("{}NaN{}", &text[..law_at], &text[end..]);
    assert!(matches!(
        ExplicitMpc::from_text(&nan),
        Err(FileError::Number { token, .. }) if token == "NaN"
    ));
    // A child that points back up the tree (a cycle).
    let split = text.find("node split ").unwrap();
    let line_end = split + text[split..].find('\n').unwrap();
    let mut w: Vec<&str> = text[split..line_end].split(' ').collect();
    w[3] = "0";
    let back = format!("{}{}{}", &text[..split], w.join(" "), &text[line_end..]);
    assert!(matches!(
        ExplicitMpc::from_text(&back),
        Err(FileError::Reference {
            what: "child node",
            ..
        })
    ));
    // A region id beyond the table.
    let leaf = text.find("node leaf ").unwrap();
    let leaf_end = leaf + text[leaf..].find('\n').unwrap();
    let bad_leaf = format!("{}node leaf 1 999999{}", &text[..leaf], &text[leaf_end..]);
    assert!(matches!(
        ExplicitMpc::from_text(&bad_leaf),
        Err(FileError::Reference { what: "region", .. })
    ));
    // Counts that would allocate more than the text can hold.
    let counts = text.find("counts ").unwrap();
    let counts_end = counts + text[counts..].find('\n').unwrap();
    let huge = format!(
        "{}counts 1 1 999999999999{}",
        &text[..counts],
        &text[counts_end..]
    );
    assert!(matches!(
        ExplicitMpc::from_text(&huge),
        Err(FileError::Header(_))
    ));
}

#[test]
fn lookup_refuses_bad_input() {
    let ctrl = small_tree();
    let mut plan = vec![0.0; ctrl.plan_len];
    assert!(ctrl.lookup(&[0.0; 3], &mut plan).is_err());
    assert!(ctrl.lookup(&[f64::NAN, 0.0, 0.0, 0.0], &mut plan).is_err());
    assert!(ctrl.lookup(&[0.0; 4], &mut plan[..1]).is_err());
    // Outside the box: the nearest region's law, flagged.
    let hit = ctrl.lookup(&[3.0, 0.0, 0.0, 0.0], &mut plan).unwrap();
    assert!(matches!(hit, Hit::Nearest { violation, .. } if violation > 0.0));
    assert!(plan.iter().all(|v| v.is_finite()));
}

#[test]
fn mpc_strategy_with_a_tree_sends_the_online_plan() {
    use ncs_control::mpc::{Mpc, MpcConfig};
    let cfg = MpcConfig {
        horizon: 4,
        state_bounds: vec![],
        ..MpcConfig::default()
    };
    let (model, design) = cfg.design().unwrap();
    let qp = ParametricQp::new(&model, &design).unwrap();
    let (tree, _) = build(&qp, &ExplorationSettings::default(), 8).unwrap();
    let mut online = Mpc::new(&cfg, ncs_protocol::time::TimeDelta::from_millis(10)).unwrap();
    let mut explicit = Mpc::new(&cfg, ncs_protocol::time::TimeDelta::from_millis(10)).unwrap();
    explicit.set_explicit(&cfg, tree.clone()).unwrap();
    // A tree for another design is refused.
    let other = MpcConfig {
        horizon: 5,
        ..cfg.clone()
    };
    let mut wrong = Mpc::new(&other, ncs_protocol::time::TimeDelta::from_millis(10)).unwrap();
    assert!(wrong.set_explicit(&other, tree).is_err());
    let scale = [25.0, 200.0, 500.0, 500.0];
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for k in 0..50u64 {
        // Physical state packets; every fifth one far outside the box (falls back to the QP).
        let far = if k % 5 == 4 { 3.0 } else { 1.0 };
        let x: Vec<f64> = scale
            .iter()
            .map(|s| far * s * rng.random_range(-1.0..1.0))
            .collect();
        online.handle_sample(k, &x).unwrap();
        explicit.handle_sample(k, &x).unwrap();
        let a = online.tick(k).unwrap().inputs.to_vec();
        let b = explicit.tick(k).unwrap().inputs.to_vec();
        for (p, q) in a.iter().zip(&b) {
            // mA: 1e-7 normalised is 4.2e-6 mA.
            assert!((p - q).abs() < 1e-5, "k {k}: {a:?} vs {b:?}");
        }
    }
    assert_eq!(online.counters().explicit_plans, 0);
    assert_eq!(explicit.counters().explicit_plans, 40);
}
