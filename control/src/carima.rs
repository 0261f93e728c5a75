//! The controller's plant model: multivariable CARIMA (thesis (3.1), (3.5), (3.6)).
//!
//! `A(z⁻¹) y(k) = B(z⁻¹) u(k−1) + e(k)/Δ` with `A = I + A1 z⁻¹ + … + A_na z⁻ⁿᵃ` (p×p, monic) and
//! `B = B0 + B1 z⁻¹ + … + B_nb z⁻ⁿᵇ` (p×m). One model serves the estimator, the predictor and
//! the identifier, so the same struct is used everywhere and every recursion is written once,
//! in the incremental form `Ã y(t) = B Δu(t−1)` with `Ã = ΔA` (thesis §3.1.2).
//!
//! Index convention (the matrices of thesis §3.2): `B_q` multiplies `u(k−1−q)`, so the thesis's ARX
//! coefficients `b_0 … b_4` (dead time `nc = 2`, first effect at `u(k−2)`) land in
//! `B_1 … B_5` and `B_0 = 0`.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::ring::{IndexedRing, SlotState};

/// Why a model could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// The model needs at least one output and one input.
    #[error("a model needs at least one output and one input")]
    Empty,
    /// A coefficient matrix has the wrong shape.
    #[error("coefficient {name} is {rows}x{cols}, expected {want_rows}x{want_cols}")]
    Shape {
        /// Which coefficient (e.g. `A2`, `B0`).
        name: String,
        /// Rows found.
        rows: usize,
        /// Columns found.
        cols: usize,
        /// Rows expected.
        want_rows: usize,
        /// Columns expected.
        want_cols: usize,
    },
    /// A coefficient is NaN or infinite.
    #[error("coefficient {0} is not finite")]
    NotFinite(String),
    /// `B` has no coefficient at all.
    #[error("B needs at least one coefficient (B0)")]
    NoB,
}

/// A multivariable CARIMA model with `p` outputs and `m` inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct Carima {
    p: usize,
    m: usize,
    /// `A1 … A_na` (the leading identity is implied).
    a: Vec<DMatrix<f64>>,
    /// `B0 … B_nb`.
    b: Vec<DMatrix<f64>>,
    /// `Ã1 … Ã_{na+1}` of `Ã = (1 − z⁻¹) A`.
    a_tilde: Vec<DMatrix<f64>>,
}

impl Carima {
    /// A model from `A1 … A_na` (each p×p; may be empty for `A = I`) and `B0 … B_nb` (each p×m).
    pub fn new(a: Vec<DMatrix<f64>>, b: Vec<DMatrix<f64>>) -> Result<Self, ModelError> {
        let first = b.first().ok_or(ModelError::NoB)?;
        let (p, m) = first.shape();
        if p == 0 || m == 0 {
            return Err(ModelError::Empty);
        }
        for (i, ai) in a.iter().enumerate() {
            check(&format!("A{}", i + 1), ai, p, p)?;
        }
        for (i, bi) in b.iter().enumerate() {
            check(&format!("B{i}"), bi, p, m)?;
        }
        let na = a.len();
        let eye = DMatrix::<f64>::identity(p, p);
        let zero = DMatrix::<f64>::zeros(p, p);
        // Ã_i = A_i − A_{i−1} with A_0 = I and A_{na+1} = 0.
        let a_tilde = (1..=na + 1)
            .map(|i| {
                let cur = if i <= na { &a[i - 1] } else { &zero };
                let prev = if i == 1 { &eye } else { &a[i - 2] };
                cur - prev
            })
            .collect();
        Ok(Self {
            p,
            m,
            a,
            b,
            a_tilde,
        })
    }

    /// A diagonal (uncoupled) square model: output `i` has `A_ii = 1 + a[i][0] z⁻¹ + …` and is
    /// driven by input `i` through `B_ii = b[i][0] + b[i][1] z⁻¹ + …`. Shorter lists are padded
    /// with zeros.
    pub fn diagonal(a: &[Vec<f64>], b: &[Vec<f64>]) -> Result<Self, ModelError> {
        let p = a.len();
        if p == 0 || b.len() != p {
            return Err(ModelError::Empty);
        }
        let na = a.iter().map(Vec::len).max().unwrap_or(0);
        let nb1 = b.iter().map(Vec::len).max().unwrap_or(0);
        if nb1 == 0 {
            return Err(ModelError::NoB);
        }
        let am = (0..na)
            .map(|i| {
                DMatrix::from_fn(p, p, |r, c| {
                    if r == c {
                        a[r].get(i).copied().unwrap_or(0.0)
                    } else {
                        0.0
                    }
                })
            })
            .collect();
        let bm = (0..nb1)
            .map(|i| {
                DMatrix::from_fn(p, p, |r, c| {
                    if r == c {
                        b[r].get(i).copied().unwrap_or(0.0)
                    } else {
                        0.0
                    }
                })
            })
            .collect();
        Self::new(am, bm)
    }

    /// The thesis's nominal 2×2 manipulator model (thesis §3.2): X and Y axes, uncoupled,
    /// normalised units (`u = i/42 mA`, `y = position/25 mm`), h = 10 ms. The X-axis `B4`, `B5`
    /// carry the minus signs of the Ch. 3 listing (the §2.4.2 listing prints them positive;
    /// plant-sim's `thesis_arx` module gives the reasons for the negative reading).
    pub fn manipulator_nominal() -> Self {
        Self::manipulator_with_a([-1.5620, 0.5885], [-1.6600, 0.6796])
    }

    /// The `integrating` plant variant (this project's, not in the thesis): the slow pole of each
    /// axis replaced by an integrator, `B` unchanged. For simulation only; the controller keeps the
    /// nominal model.
    pub fn manipulator_integrating() -> Self {
        Self::manipulator_with_a([-1.634504, 0.634504], [-1.733563, 0.733563])
    }

    fn manipulator_with_a(ax: [f64; 2], ay: [f64; 2]) -> Self {
        let bx = vec![0.0, 0.007691, 0.01608, 0.004824, -0.006505, -0.002786];
        let by = vec![0.0, 0.01153, 0.02643, 0.003392, -0.01742, -0.005612];
        match Self::diagonal(&[ax.to_vec(), ay.to_vec()], &[bx, by]) {
            Ok(model) => model,
            // The coefficients above are constants with consistent shapes.
            Err(_) => unreachable!("constant manipulator model is well formed"),
        }
    }

    /// Number of outputs `p`.
    pub fn outputs(&self) -> usize {
        self.p
    }
    /// Number of inputs `m`.
    pub fn inputs(&self) -> usize {
        self.m
    }
    /// Degree of `A`.
    pub fn na(&self) -> usize {
        self.a.len()
    }
    /// Degree of `B`.
    pub fn nb(&self) -> usize {
        self.b.len() - 1
    }
    /// `A1 … A_na`.
    pub fn a(&self) -> &[DMatrix<f64>] {
        &self.a
    }
    /// `B0 … B_nb`.
    pub fn b(&self) -> &[DMatrix<f64>] {
        &self.b
    }
    /// `Ã1 … Ã_{na+1}`.
    pub fn a_tilde(&self) -> &[DMatrix<f64>] {
        &self.a_tilde
    }

    /// The same model with `B_q = 0` for `q < h1 − 1`: the dead-time bookkeeping of (3.18),
    /// applied to every use of the model so that estimator, free response and dynamic matrix
    /// agree (the thesis states the rule for (3.18) only; the rest is this project's choice).
    pub fn with_dead_time(&self, h1: usize) -> Self {
        let mut out = self.clone();
        for bq in out.b.iter_mut().take(h1.saturating_sub(1)) {
            bq.fill(0.0);
        }
        out
    }

    /// True when every coefficient is finite.
    pub fn is_finite(&self) -> bool {
        self.a
            .iter()
            .chain(self.b.iter())
            .all(|x| x.iter().all(|v| v.is_finite()))
    }

    /// One step of the incremental model: `out = −Σ Ã_l y(t−l) + Σ B_j Δu(t−1−j)`.
    ///
    /// `y_past` is time-ordered and ends with `y(t−1)` (at least `(na+1)·p` values are read from
    /// its end); `du_past` is time-ordered and ends with `Δu(t−1)` (at least `(nb+1)·m` values
    /// are read from its end; a shorter slice reads as zeros before its start).
    pub fn incremental_step(&self, y_past: &[f64], du_past: &[f64], out: &mut [f64]) {
        let (p, m) = (self.p, self.m);
        out[..p].fill(0.0);
        let ny = y_past.len() / p;
        for (l, at) in self.a_tilde.iter().enumerate() {
            // Ã_{l+1} multiplies y(t−1−l), the (l+1)-th block from the end.
            if l + 1 > ny {
                break;
            }
            let y = &y_past[(ny - 1 - l) * p..(ny - l) * p];
            for r in 0..p {
                let mut acc = 0.0;
                for c in 0..p {
                    acc += at[(r, c)] * y[c];
                }
                out[r] -= acc;
            }
        }
        let nu = du_past.len() / m;
        for (j, bj) in self.b.iter().enumerate() {
            if j + 1 > nu {
                break;
            }
            let du = &du_past[(nu - 1 - j) * m..(nu - j) * m];
            for r in 0..p {
                let mut acc = 0.0;
                for c in 0..m {
                    acc += bj[(r, c)] * du[c];
                }
                out[r] += acc;
            }
        }
    }

    /// Step-response matrices `G_0 … G_{n−1}` (each p×m): column `i` of `G_q` is the output
    /// `y(k+q+1)` after a unit step on input `i` at `k`, from rest (thesis (3.18)).
    pub fn step_response(&self, n: usize) -> Vec<DMatrix<f64>> {
        self.response(n, true)
    }

    /// Impulse-response matrices `h_0 … h_{n−1}`: column `i` of `h_q` is `y(k+q+1)` after a unit
    /// pulse on input `i` at `k` only.
    pub fn impulse_response(&self, n: usize) -> Vec<DMatrix<f64>> {
        self.response(n, false)
    }

    fn response(&self, n: usize, step: bool) -> Vec<DMatrix<f64>> {
        let mut out = vec![DMatrix::zeros(self.p, self.m); n];
        let mut u = vec![0.0; self.m];
        for i in 0..self.m {
            let mut sim = Simulator::new(self.clone());
            for (q, g) in out.iter_mut().enumerate() {
                u.fill(0.0);
                if step || q == 0 {
                    u[i] = 1.0;
                }
                let y = sim.advance(&u);
                for r in 0..self.p {
                    g[(r, i)] = y[r];
                }
            }
        }
        out
    }
}

fn check(name: &str, mat: &DMatrix<f64>, rows: usize, cols: usize) -> Result<(), ModelError> {
    if mat.shape() != (rows, cols) {
        return Err(ModelError::Shape {
            name: name.to_owned(),
            rows: mat.nrows(),
            cols: mat.ncols(),
            want_rows: rows,
            want_cols: cols,
        });
    }
    if mat.iter().any(|v| !v.is_finite()) {
        return Err(ModelError::NotFinite(name.to_owned()));
    }
    Ok(())
}

/// Runs a [`Carima`] model forward in its positional form
/// `y(t) = −Σ A_i y(t−i) + Σ B_j u(t−1−j)` (noise-free), from rest.
///
/// `output()` is `y(k)`; `advance(u(k))` records `u(k)` and returns `y(k+1)`. This is the
/// sample-and-hold plant of the discrete timing model of `tests/regression.rs` (this project's):
/// the plant integrates over `[t_k, t_{k+1})` with `u(k)` held.
#[derive(Clone, Debug)]
pub struct Simulator {
    model: Carima,
    k: i64,
    y: IndexedRing,
    u: IndexedRing,
    scratch: Vec<f64>,
}

impl Simulator {
    /// A simulator at `k = 0` with the plant at rest (`y(0) = 0`).
    pub fn new(model: Carima) -> Self {
        let depth = model.na().max(model.nb() + 1) + 2;
        let (p, m) = (model.outputs(), model.inputs());
        let mut y = IndexedRing::new(p, depth);
        y.set(0, &vec![0.0; p], SlotState::Measured);
        Self {
            model,
            k: 0,
            y,
            u: IndexedRing::new(m, depth),
            scratch: vec![0.0; p],
        }
    }

    /// The model being simulated.
    pub fn model(&self) -> &Carima {
        &self.model
    }

    /// The current sample index `k`.
    pub fn k(&self) -> i64 {
        self.k
    }

    /// `y(k)`.
    pub fn output(&self) -> &[f64] {
        self.y.get(self.k)
    }

    /// Applies `u(k)` (length m), steps to `k + 1` and returns `y(k+1)`.
    pub fn advance(&mut self, u: &[f64]) -> &[f64] {
        self.u.set(self.k, u, SlotState::Measured);
        let t = self.k + 1;
        let p = self.model.p;
        self.scratch.fill(0.0);
        for (i, ai) in self.model.a.iter().enumerate() {
            let yp = self.y.get(t - 1 - i as i64);
            for r in 0..p {
                for c in 0..p {
                    self.scratch[r] -= ai[(r, c)] * yp[c];
                }
            }
        }
        for (j, bj) in self.model.b.iter().enumerate() {
            let up = self.u.get(t - 1 - j as i64);
            for r in 0..p {
                for c in 0..self.model.m {
                    self.scratch[r] += bj[(r, c)] * up[c];
                }
            }
        }
        self.y.set(t, &self.scratch, SlotState::Measured);
        self.k = t;
        self.y.get(t)
    }
}

/// Which model the controller uses, as written in the experiment file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, tag = "kind")]
pub enum ModelConfig {
    /// The thesis's nominal 2×2 manipulator model (thesis §3.2).
    #[default]
    ManipulatorNominal,
    /// The integrating variant, this project's (a plant, rarely a controller model).
    ManipulatorIntegrating,
    /// A diagonal model: per output, `a = [a1 … a_na]` and `b = [b0 … b_nb]` (the input with
    /// the same index).
    Diagonal {
        /// Per output: `A_ii` coefficients after the leading 1.
        a: Vec<Vec<f64>>,
        /// Per output: `B_ii` coefficients from `B0`.
        b: Vec<Vec<f64>>,
    },
    /// Full matrices: `a[i]` is `A_{i+1}` as rows, `b[j]` is `B_j` as rows.
    Full {
        /// `A1 … A_na`, each a list of p rows of p values.
        a: Vec<Vec<Vec<f64>>>,
        /// `B0 … B_nb`, each a list of p rows of m values.
        b: Vec<Vec<Vec<f64>>>,
    },
}

impl ModelConfig {
    /// Builds the model.
    pub fn build(&self) -> Result<Carima, ModelError> {
        match self {
            Self::ManipulatorNominal => Ok(Carima::manipulator_nominal()),
            Self::ManipulatorIntegrating => Ok(Carima::manipulator_integrating()),
            Self::Diagonal { a, b } => Carima::diagonal(a, b),
            Self::Full { a, b } => {
                let to_mat =
                    |rows: &Vec<Vec<f64>>, name: String| -> Result<DMatrix<f64>, ModelError> {
                        let r = rows.len();
                        let c = rows.first().map_or(0, Vec::len);
                        if r == 0 || c == 0 {
                            return Err(ModelError::Empty);
                        }
                        if let Some(bad) = rows.iter().find(|row| row.len() != c) {
                            return Err(ModelError::Shape {
                                name,
                                rows: r,
                                cols: bad.len(),
                                want_rows: r,
                                want_cols: c,
                            });
                        }
                        Ok(DMatrix::from_fn(r, c, |i, j| rows[i][j]))
                    };
                let am = a
                    .iter()
                    .enumerate()
                    .map(|(i, rows)| to_mat(rows, format!("A{}", i + 1)))
                    .collect::<Result<Vec<_>, _>>()?;
                let bm = b
                    .iter()
                    .enumerate()
                    .map(|(i, rows)| to_mat(rows, format!("B{i}")))
                    .collect::<Result<Vec<_>, _>>()?;
                Carima::new(am, bm)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn a_tilde_matches_reference_3_3() {
        let m = Carima::manipulator_nominal();
        let x = [-2.5620, 2.1505, -0.5885];
        let y = [-2.6600, 2.3396, -0.6796];
        for i in 0..3 {
            assert!(close(m.a_tilde()[i][(0, 0)], x[i], 1e-12));
            assert!(close(m.a_tilde()[i][(1, 1)], y[i], 1e-12));
            assert_eq!(m.a_tilde()[i][(0, 1)], 0.0);
        }
    }

    #[test]
    fn step_response_matches_reference_table() {
        let m = Carima::manipulator_nominal();
        let g = m.step_response(12);
        let x = [
            0.0, 0.007691, 0.03578434, 0.07996399, 0.12593467, 0.16895514, 0.20909938, 0.24648713,
            0.28126191, 0.31357743, 0.34358931, 0.37145019,
        ];
        let y = [
            0.0, 0.01153, 0.0570998, 0.12830188, 0.1981081, 0.25998548, 0.31526164, 0.36496819,
            0.40991538, 0.45074715, 0.48798178, 0.52204199,
        ];
        for q in 0..12 {
            assert!(
                close(g[q][(0, 0)], x[q], 5e-9),
                "X g_{q} = {}",
                g[q][(0, 0)]
            );
            assert!(
                close(g[q][(1, 1)], y[q], 5e-9),
                "Y g_{q} = {}",
                g[q][(1, 1)]
            );
            assert_eq!(g[q][(0, 1)], 0.0);
        }
    }

    #[test]
    fn poles_and_zeros_match_reference_3_3() {
        let m = Carima::manipulator_nominal();
        // Poles: roots of z² + a1 z + a2.
        for (axis, want) in [(0, [0.927496, 0.634504]), (1, [0.926437, 0.733563])] {
            let (a1, a2) = (m.a()[0][(axis, axis)], m.a()[1][(axis, axis)]);
            let disc = (a1 * a1 - 4.0 * a2).sqrt();
            assert!(
                close((-a1 + disc) / 2.0, want[0], 1e-6)
                    && close((-a1 - disc) / 2.0, want[1], 1e-6)
            );
        }
        // Zeros of b0 + b1 z⁻¹ + … + b4 z⁻⁴ (= B1 … B5): residual of b0 z⁴ + … + b4 at each.
        let eval = |b: &[f64], re: f64, im: f64| {
            let (mut pr, mut pi) = (0.0, 0.0);
            for c in b {
                (pr, pi) = (pr * re - pi * im + c, pr * im + pi * re);
            }
            (pr * pr + pi * pi).sqrt()
        };
        let bx: Vec<f64> = (1..6).map(|q| m.b()[q][(0, 0)]).collect();
        let by: Vec<f64> = (1..6).map(|q| m.b()[q][(1, 1)]).collect();
        for (re, im) in [
            (-1.12614, 0.08313),
            (-1.12614, -0.08313),
            (0.61984, 0.0),
            (-0.45833, 0.0),
        ] {
            assert!(eval(&bx, re, im) < 1e-6, "X zero {re}+{im}j");
        }
        for z in [-1.69013, -1.03274, 0.78556, -0.35498] {
            assert!(eval(&by, z, 0.0) < 1e-6, "Y zero {z}");
        }
        // Non-minimum phase: zeros outside the unit circle on both axes.
        assert!(eval(&bx, -1.12614, 0.08313) < 1e-6 && eval(&by, -1.69013, 0.0) < 1e-6);
    }

    #[test]
    fn dc_gain_matches_reference() {
        let m = Carima::manipulator_nominal();
        let g = m.step_response(3000);
        assert!(close(g[2999][(0, 0)], 0.728453, 1e-6));
        assert!(close(g[2999][(1, 1)], 0.934694, 1e-6));
    }

    #[test]
    fn impulse_response_is_difference_of_step_response() {
        let m = Carima::manipulator_nominal();
        let g = m.step_response(20);
        let h = m.impulse_response(20);
        for q in 1..20 {
            let d = &g[q] - &g[q - 1];
            assert!((d - &h[q]).abs().max() < 1e-15);
        }
    }

    #[test]
    fn incremental_step_equals_positional_simulation() {
        // A coupled 2x2 model: the incremental recursion must reproduce the positional one.
        let a1 = DMatrix::from_row_slice(2, 2, &[-1.2, 0.1, 0.05, -0.9]);
        let a2 = DMatrix::from_row_slice(2, 2, &[0.35, -0.02, 0.0, 0.2]);
        let b0 = DMatrix::from_row_slice(2, 2, &[0.1, 0.02, -0.03, 0.2]);
        let b1 = DMatrix::from_row_slice(2, 2, &[0.05, 0.0, 0.01, -0.1]);
        let model = Carima::new(vec![a1, a2], vec![b0, b1]).unwrap();
        let mut sim = Simulator::new(model.clone());
        let n = 40;
        let mut ys = vec![0.0; 2]; // y(0)
        let mut dus = Vec::new();
        let mut u_prev = [0.0, 0.0];
        for t in 0..n {
            let u = [(0.3 * t as f64).sin(), (0.17 * t as f64).cos()];
            dus.extend_from_slice(&[u[0] - u_prev[0], u[1] - u_prev[1]]);
            u_prev = u;
            let y = sim.advance(&u).to_vec();
            // Predict y(t+1) from padded histories.
            let mut yp = vec![0.0; 6];
            yp.extend_from_slice(&ys);
            let mut out = [0.0; 2];
            model.incremental_step(&yp, &dus, &mut out);
            assert!(
                (out[0] - y[0]).abs() < 1e-12 && (out[1] - y[1]).abs() < 1e-12,
                "t={t}"
            );
            ys.extend_from_slice(&y);
        }
    }

    #[test]
    fn dead_time_zeroes_leading_b() {
        let m = Carima::diagonal(&[vec![-0.5]], &[vec![0.3, 0.2]]).unwrap();
        let z = m.with_dead_time(2);
        assert_eq!(z.b()[0][(0, 0)], 0.0);
        assert_eq!(z.b()[1][(0, 0)], 0.2);
        assert_eq!(m.with_dead_time(1), m);
    }

    #[test]
    fn bad_shapes_are_errors() {
        let a1 = DMatrix::zeros(2, 3);
        let b0 = DMatrix::zeros(2, 2);
        assert!(matches!(
            Carima::new(vec![a1], vec![b0]),
            Err(ModelError::Shape { .. })
        ));
        assert_eq!(Carima::new(vec![], vec![]), Err(ModelError::NoB));
        let nan = DMatrix::from_element(1, 1, f64::NAN);
        assert!(matches!(
            Carima::new(vec![], vec![nan]),
            Err(ModelError::NotFinite(_))
        ));
    }

    #[test]
    fn config_builds_full_and_diagonal() {
        let cfg: ModelConfig = toml::from_str(
            "kind = \"full\"\na = [[[-0.5, 0.0], [0.1, -0.4]]]\nb = [[[0.0, 0.0], [0.0, 0.0]], [[1.0, 0.2], [0.0, 1.0]]]\n",
        )
        .unwrap();
        let m = cfg.build().unwrap();
        assert_eq!((m.outputs(), m.inputs(), m.na(), m.nb()), (2, 2, 1, 1));
        assert_eq!(m.a()[0][(1, 0)], 0.1);
        let cfg: ModelConfig = toml::from_str("kind = \"manipulator-nominal\"").unwrap();
        assert_eq!(cfg.build().unwrap(), Carima::manipulator_nominal());
        assert!(
            toml::from_str::<ModelConfig>("kind = \"diagonal\"\na = [[1.0]]\nb = [[1.0]]\nc = 1")
                .is_err()
        );
    }
}
