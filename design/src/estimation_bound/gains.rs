//! Steps 5–19 of Table 5.1: the grid searches for `K_z,max` (Lemma 5.3) and `K_B,max`
//! ((5.25), (5.29)) over a bounded state set `X` (thesis §5.4).
//!
//! "Solve (5.11) from x" (steps 7, 11, 12, 14, 15) uses the online MPC's own condensed QP
//! ([`CondensedMpc`]): with equality constraints only, the plan is its unconstrained optimum
//! `U = K x` ([`CondensedMpc::unconstrained_gain`]) and the states follow from its `Φ`, `Γ`, so
//! the whole solution is one linear map `χ*_{k+i} = S_i x`, built once per `(H, P0)` and then
//! evaluated at every grid point. [`super::problem::EqualityMpc::kkt_solution_map`] gives the
//! same `S` from the KKT system of (5.11); the tests hold the two together.
//!
//! Readings of the thesis used here (this project's):
//! - `X` is a grid over a box of normalised states, the origin excluded; the thesis's §5.5
//!   plots the `x1`–`x2` plane with `x3 = x4 = 0` (41 points per axis on `[−1, 1]`
//!   is this project's choice).
//! - Steps 11–12 and 14–15 evaluate one function, `g(x) = V*_H(A x + B u*_0(x))`, so it is
//!   computed once per grid point and `K_B(x, x̂) = |g(x̂) − g(x)| / ‖x‖²` (the pairs then cost
//!   no QP solves).
//! - Step 17 read per pair gives `K_B,max → max ‖x‖²_Q/‖x‖²`, which contradicts the thesis's
//!   location-independent `K_B ≈ 1`; the uniform reading `min(max K_B, min_x ‖x‖²_Q/‖x‖²)`
//!   reproduces it (docs/estimation-bound.md). Both are [`KbMode`]s; pairs may be restricted to
//!   `‖x̂ − x‖ ≤ ρ‖x‖`.

use nalgebra::{DMatrix, DVector};

use super::EstimationBoundError;
use super::problem::EqualityMpc;
use super::sensitivity::NormKind;
use ncs_control::mpc::condensed::CondensedMpc;
use ncs_control::mpc::model::StateSpace;

/// How step 17's stability condition `‖x‖²_Q − K_B‖x‖² > 0` limits `K_B,max`
/// (docs/estimation-bound.md).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum KbMode {
    /// `K_B` must satisfy (5.25) at every `x` in `X`: `min(max_pairs K_B, min_x ‖x‖²_Q/‖x‖²)`.
    /// Reproduces the thesis's `K_B ≈ 1`, independent of location.
    #[default]
    Uniform,
    /// Literal step 17: the largest pair value that satisfies (5.25) at its own `x`.
    PerPair,
}

impl KbMode {
    /// Name in the CSV and the configuration.
    pub fn name(self) -> &'static str {
        match self {
            Self::Uniform => "uniform",
            Self::PerPair => "per-pair",
        }
    }
}

/// The bounded state set `X` of steps 6, 10 and 13: a regular grid over `states` (the other
/// states are zero) on `[−extent, extent]`, the origin excluded.
#[derive(Clone, Debug, PartialEq)]
pub struct StateGrid {
    points: Vec<DVector<f64>>,
}

impl StateGrid {
    /// `points_per_axis ≥ 2` values per axis over the listed states of an `n`-state model.
    pub fn new(
        n: usize,
        states: &[usize],
        points_per_axis: usize,
        extent: f64,
    ) -> Result<Self, EstimationBoundError> {
        if states.is_empty() || states.iter().any(|&s| s >= n) {
            return Err(EstimationBoundError::Range(
                "grid-states must name states of the model",
            ));
        }
        if states
            .iter()
            .enumerate()
            .any(|(i, s)| states[..i].contains(s))
        {
            return Err(EstimationBoundError::Range(
                "grid-states must not repeat a state",
            ));
        }
        if points_per_axis < 2 {
            return Err(EstimationBoundError::Range("grid-points must be >= 2"));
        }
        if !(extent.is_finite() && extent > 0.0) {
            return Err(EstimationBoundError::Range("grid-extent must be > 0"));
        }
        let total = u32::try_from(states.len())
            .ok()
            .and_then(|d| points_per_axis.checked_pow(d))
            .filter(|t| *t <= 4_000_000)
            .ok_or(EstimationBoundError::Range(
                "the grid has more than 4e6 points",
            ))?;
        let step = 2.0 * extent / (points_per_axis - 1) as f64;
        let mut points = Vec::with_capacity(total);
        for flat in 0..total {
            let mut x = DVector::zeros(n);
            let mut rest = flat;
            for &s in states {
                x[s] = -extent + step * (rest % points_per_axis) as f64;
                rest /= points_per_axis;
            }
            if x.norm() > 1e-9 * extent {
                points.push(x);
            }
        }
        Ok(Self { points })
    }

    /// The grid points.
    pub fn points(&self) -> &[DVector<f64>] {
        &self.points
    }
}

/// The optimal solution of (5.11) as a linear map of the initial state: `χ*_{k+i} = S_i x`
/// for i = 0..=H (`χ_{k+H} = [x_{k+H}; 0]`, `u_{k+H}` being dropped).
#[derive(Clone, Debug)]
pub struct SolutionMap {
    n: usize,
    m: usize,
    horizon: usize,
    /// `z* = S x` in [`EqualityMpc`]'s layout.
    s: DMatrix<f64>,
    /// `V*_H(x) = xᵀ W x`.
    value: DMatrix<f64>,
    /// `g(x) = V*_H(x*_{k+1}(x)) = xᵀ G x`.
    next_value: DMatrix<f64>,
}

impl SolutionMap {
    /// Steps 7/11/14 through the online MPC's condensed QP: `U = K x` from
    /// [`CondensedMpc::unconstrained_gain`], `x_{k+1..k+H} = Φ x + Γ U`.
    pub fn from_condensed(
        model: &StateSpace,
        qp: &CondensedMpc,
        problem: &EqualityMpc,
    ) -> Result<Self, EstimationBoundError> {
        let (n, m, h) = (model.states(), model.inputs(), qp.horizon());
        if problem.horizon() != h || problem.states() != n || problem.inputs() != m {
            return Err(EstimationBoundError::Range(
                "the condensed QP and (5.11) describe different problems",
            ));
        }
        let gain = qp
            .unconstrained_gain()
            .ok_or(EstimationBoundError::Singular("the condensed QP Hessian"))?;
        let states = qp.phi() + qp.gamma() * &gain; // x_{k+1..k+H} per unit x
        let mut s = DMatrix::zeros(problem.variables(), n);
        s.view_mut((0, 0), (n, n))
            .copy_from(&DMatrix::identity(n, n));
        for i in 0..h {
            let xo = problem.state_offset(i);
            s.view_mut((xo + n, 0), (m, n))
                .copy_from(&gain.rows(i * m, m));
            s.view_mut((problem.state_offset(i + 1), 0), (n, n))
                .copy_from(&states.rows(i * n, n));
        }
        Ok(Self::from_map(problem, s))
    }

    /// The same map from the KKT system of (5.11) (the independent route).
    pub fn from_kkt(problem: &EqualityMpc) -> Result<Self, EstimationBoundError> {
        Ok(Self::from_map(problem, problem.kkt_solution_map()?))
    }

    fn from_map(problem: &EqualityMpc, s: DMatrix<f64>) -> Self {
        let (n, m) = (problem.states(), problem.inputs());
        let value = s.transpose() * problem.cost_hessian() * &s * 0.5;
        let value = (&value + value.transpose()) * 0.5;
        let next = s.rows(problem.state_offset(1), n).into_owned();
        let next_value = next.transpose() * &value * &next;
        Self {
            n,
            m,
            horizon: problem.horizon(),
            s,
            value,
            next_value: (&next_value + next_value.transpose()) * 0.5,
        }
    }

    /// The full map `S` (rows in [`EqualityMpc`]'s layout).
    pub fn matrix(&self) -> &DMatrix<f64> {
        &self.s
    }

    /// Rows of `χ_{k+i}` in `S` (i = 0..=H).
    fn block(&self, i: usize) -> (usize, usize) {
        let w = self.n + self.m;
        (i * w, if i == self.horizon { self.n } else { w })
    }

    /// `V*_H(x)`, the optimal cost of (5.11) from `x`.
    pub fn value(&self, x: &DVector<f64>) -> f64 {
        x.dot(&(&self.value * x))
    }

    /// `g(x) = V*_H(A x + B u*_0(x))` (steps 11–12 and 14–15).
    pub fn next_value(&self, x: &DVector<f64>) -> f64 {
        x.dot(&(&self.next_value * x))
    }

    /// The first planned input `u*_0(x)` (what the receding-horizon loop applies).
    pub fn first_input(&self, x: &DVector<f64>) -> DVector<f64> {
        self.s.rows(self.n, self.m) * x
    }

    /// Step 8 at one state: `max_i ‖χ*_{k+i}‖ / ‖x‖` over i = 0..=H.
    pub fn kz_at(&self, x: &DVector<f64>) -> f64 {
        let z = &self.s * x;
        let norm = x.norm();
        (0..=self.horizon)
            .map(|i| {
                let (o, len) = self.block(i);
                z.rows(o, len).norm() / norm
            })
            .fold(0.0, f64::max)
    }

    /// `sup_x K_z(x)` over all of `Rⁿ`: `max_i ‖S_i‖₂` (an upper bound for any grid).
    pub fn kz_supremum(&self) -> f64 {
        (0..=self.horizon)
            .map(|i| {
                let (o, len) = self.block(i);
                NormKind::Spectral.of(&self.s.rows(o, len).into_owned())
            })
            .fold(0.0, f64::max)
    }
}

/// Steps 5–9: `K_z,max = max over x̂ ∈ X, i = 0..=H of ‖χ*_{k+i}‖ / ‖x̂‖`, and the surface
/// `K_z(x̂)` (Fig. 5.1).
pub fn kz_search(map: &SolutionMap, grid: &StateGrid) -> (f64, Vec<f64>) {
    let surface: Vec<f64> = grid.points().iter().map(|x| map.kz_at(x)).collect();
    let max = surface.iter().copied().fold(0.0, f64::max); // step 5: K_z,max = 0
    (max, surface)
}

/// How the pairs `(x, x̂)` of steps 10–19 are searched.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairSearch {
    /// Step 17's reading.
    pub mode: KbMode,
    /// Only pairs with `‖x̂ − x‖ ≤ ρ‖x‖` (None: all pairs, as the thesis).
    pub ratio: Option<f64>,
}

/// Steps 10–19: `K_B,max` and the surface of the largest stable `K_B` at each actual state
/// `x` (Fig. 5.2). `q` is the stage weight of (5.25).
pub fn kb_search(
    map: &SolutionMap,
    grid: &StateGrid,
    q: &DMatrix<f64>,
    search: PairSearch,
) -> (f64, Vec<f64>) {
    let points = grid.points();
    let g: Vec<f64> = points.iter().map(|x| map.next_value(x)).collect();
    let q_ratio: Vec<f64> = points.iter().map(|x| x.dot(&(q * x)) / x.dot(x)).collect();
    let mut surface = Vec::with_capacity(points.len());
    for (i, x) in points.iter().enumerate() {
        // Step 10: actual state x; steps 11–12: g(x).
        let norm2 = x.dot(x);
        let mut best: f64 = 0.0;
        for (j, x_hat) in points.iter().enumerate() {
            // Step 13: estimate x̂; steps 14–15: g(x̂); step 16: K_B.
            if let Some(rho) = search.ratio
                && (x_hat - x).norm() > rho * norm2.sqrt()
            {
                continue;
            }
            let kb = (g[j] - g[i]).abs() / norm2;
            // Step 17 (per-pair reading: (5.25) at this x).
            let admissible = match search.mode {
                KbMode::PerPair => q_ratio[i] - kb > 0.0,
                KbMode::Uniform => true,
            };
            if admissible && kb > best {
                best = kb;
            }
        }
        surface.push(best);
    }
    let pair_max = surface.iter().copied().fold(0.0, f64::max);
    match search.mode {
        KbMode::PerPair => (pair_max, surface),
        KbMode::Uniform => {
            // (5.25) at every x of X: K_B below min_x ‖x‖²_Q/‖x‖² (its supremum).
            let cap = q_ratio.iter().copied().fold(f64::INFINITY, f64::min);
            let surface = surface.into_iter().map(|v| v.min(cap)).collect();
            (pair_max.min(cap), surface)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation_bound::problem::HessianKind;
    use crate::estimation_bound::tests::{condensed, thesis_weights};

    fn maps(h: usize, fraction: f64) -> (SolutionMap, SolutionMap) {
        let model = StateSpace::thesis_x_axis();
        let (q, r, u_inf) = thesis_weights();
        let p0 = &u_inf * fraction;
        let problem = EqualityMpc::new(&model, &q, &r, &p0, h, HessianKind::Full).unwrap();
        let qp = condensed(&model, &q, &r, &p0, h);
        (
            SolutionMap::from_condensed(&model, &qp, &problem).unwrap(),
            SolutionMap::from_kkt(&problem).unwrap(),
        )
    }

    #[test]
    fn condensed_qp_and_kkt_give_the_same_solution() {
        for (h, f) in [(1, 0.01), (5, 0.5), (10, 1.0)] {
            let (cond, kkt) = maps(h, f);
            let diff = (cond.matrix() - kkt.matrix()).amax();
            assert!(diff < 1e-8 * kkt.matrix().amax(), "H={h}: {diff}");
            let x = DVector::from_vec(vec![0.7, -0.4, 0.2, 0.1]);
            let (a, b) = (cond.value(&x), kkt.value(&x));
            assert!((a - b).abs() < 1e-9 * b, "{a} vs {b}");
        }
    }

    #[test]
    fn value_is_the_cost_of_the_simulated_plan() {
        let (map, _) = maps(3, 0.5);
        let model = StateSpace::thesis_x_axis();
        let (q, r, u_inf) = thesis_weights();
        let p0 = &u_inf * 0.5;
        let x0 = DVector::from_vec(vec![0.5, 0.2, -0.1, 0.3]);
        let z = map.matrix() * &x0;
        let (mut x, mut cost) = (x0.clone(), 0.0);
        for i in 0..3 {
            let u = z.rows(i * 5 + 4, 1).into_owned();
            cost += x.dot(&(&q * &x)) + u.dot(&(&r * &u));
            x = model.a() * &x + model.b() * &u;
        }
        cost += x.dot(&(&p0 * &x));
        assert!((cost - map.value(&x0)).abs() < 1e-9 * cost);
        // g(x) is the value at the successor.
        let x1 = model.a() * &x0 + model.b() * map.first_input(&x0);
        assert!((map.next_value(&x0) - map.value(&x1)).abs() < 1e-9 * cost);
    }

    #[test]
    fn kz_reproduces_the_reference_grid_and_supremum() {
        let grid = StateGrid::new(4, &[0, 1], 41, 1.0).unwrap();
        assert_eq!(grid.points().len(), 41 * 41 - 1);
        // Regression values from an independent prototype: (H, fraction, K_z grid, K_z over Rⁿ).
        for (h, f, on_grid, sup) in [
            (1, 0.01, 1.117, 2.198),
            (1, 1.0, 1.413, 2.219),
            (2, 0.01, 1.364, 3.879),
            (5, 0.01, 4.148, 7.482),
            (5, 0.25, 4.190, 7.439),
            (10, 0.01, 12.915, 14.707),
            (10, 1.0, 13.370, 15.337),
        ] {
            let (map, _) = maps(h, f);
            let (kz, surface) = kz_search(&map, &grid);
            assert!((kz - on_grid).abs() < 2e-3 * on_grid, "H={h} c={f}: {kz}");
            assert!((map.kz_supremum() - sup).abs() < 2e-3 * sup, "H={h} c={f}");
            assert!(surface.iter().all(|v| *v >= 1.0 && *v <= kz));
        }
    }

    #[test]
    fn kz_is_higher_along_x1_than_along_x2() {
        // Fig. 5.1 (H = 5, P0 = 0.5·U∞): low along the x2 axis, high along x1.
        let (map, _) = maps(5, 0.5);
        let along = |s: usize| {
            let mut x = DVector::zeros(4);
            x[s] = 1.0;
            map.kz_at(&x)
        };
        assert!(along(0) > 1.5 * along(1), "{} vs {}", along(0), along(1));
    }

    #[test]
    fn kb_modes_give_the_two_readings_of_step_17() {
        let (q, _, _) = thesis_weights();
        let grid = StateGrid::new(4, &[0, 1], 21, 1.0).unwrap();
        let (map, _) = maps(3, 0.1);
        let all = |mode| PairSearch { mode, ratio: None };
        // Uniform: min over the x1–x2 plane of ‖x‖²_Q/‖x‖² is Q_11 = 1, everywhere (Fig. 5.2).
        let (kb, surface) = kb_search(&map, &grid, &q, all(KbMode::Uniform));
        assert!((kb - 1.0).abs() < 1e-12, "{kb}");
        assert!(surface.iter().all(|v| (v - 1.0).abs() < 1e-12));
        // Per pair: close to max ‖x‖²_Q/‖x‖² = 10, and below it.
        let (kb, _) = kb_search(&map, &grid, &q, all(KbMode::PerPair));
        assert!(kb > 9.0 && kb < 10.0, "{kb}");
        // Restricting the pairs to ‖x̂ − x‖ ≤ ρ‖x‖ can only lower the per-pair value; with
        // ρ below the grid spacing only x̂ = x is left and K_B = 0.
        let near = |ratio| PairSearch {
            mode: KbMode::PerPair,
            ratio: Some(ratio),
        };
        let (kb_near, _) = kb_search(&map, &grid, &q, near(0.3));
        assert!(kb_near > 0.0 && kb_near <= kb, "{kb_near} vs {kb}");
        let (kb_none, _) = kb_search(&map, &grid, &q, near(1e-3));
        assert_eq!(kb_none, 0.0);
    }

    #[test]
    fn bad_grids_are_errors() {
        assert!(StateGrid::new(4, &[4], 41, 1.0).is_err());
        assert!(StateGrid::new(4, &[0, 0], 41, 1.0).is_err());
        assert!(StateGrid::new(4, &[0], 1, 1.0).is_err());
        assert!(StateGrid::new(4, &[0], 5, f64::NAN).is_err());
        assert!(StateGrid::new(4, &[0, 1, 2, 3], 100, 1.0).is_err());
    }
}
