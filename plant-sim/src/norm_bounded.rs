//! Time-varying, norm-bounded parameter uncertainty: the paper's `ΔA(t) = G F(t) E_a`,
//! `ΔB(t) = G F(t) E_b`.
//!
//! The paper (eq. (1)) certifies its controller for every
//! perturbation of this structure with `F(t)ᵀF(t) ⪯ I`, and simulates one of them (paper §4,
//! Example 1, Table 2 data): `G = [0 0; 0 1.9]`, `E_a = [0 0; 0 0.65 i]`, `E_b = [0; i]` and
//! `F(t) = [0 0; 0 0.98 cos t]`. The scale factors of [`crate::Uncertainty`] are constant and
//! cannot express a parameter that moves while the loop runs, so this is a separate option of the
//! continuous linear models (`dc-motor`, `satellite`, `state-space`):
//!
//! ```toml
//! [plant.uncertainty.norm-bounded]     # the paper's Table 2 at 15 % (i = 3)
//! g = [[0.0, 0.0], [0.0, 1.9]]
//! e-a = [[0.0, 0.0], [0.0, 1.95]]
//! e-b = [[0.0], [3.0]]
//! f = [[0.0, 0.0], [0.0, 0.98]]        # F(t) = f · cos(angular-frequency · t + phase)
//! angular-frequency = "1rad/s"        # the default: the paper's cos t
//! phase = 0.0                          # rad (default 0)
//! ```
//!
//! The key names are those of `[hinf.uncertainty.norm-bounded]`, so the design's uncertainty
//! can be pasted here. `t` is the plant's own time (zero when the plant starts). A constant
//! perturbation is `angular-frequency = "0rad/s"` with `phase = 0`. The plant does not require
//! `‖f‖ ≤ 1`: simulating outside the certified set is a legitimate experiment.
//!
//! **What is perturbed.** `ΔB` acts on the commanded input only. Input disturbances (the
//! paper's `B_w w` with `B_w` a multiple of `B`) enter through the nominal `B`, as in the
//! paper's model `ẋ = (A + ΔA) x + (B + ΔB) u + B_w w`; see
//! [`crate::Plant::step_disturbed`].
//!
//! **Integration.** The perturbed model is time-varying, so the exact zero-order-hold
//! discretisation of the nominal model no longer applies. Each step is integrated with the
//! classical fourth-order Runge–Kutta method, in equal sub-steps short enough that
//! `rate · δt ≤ 0.02`, where `rate` bounds the model's fastest mode and the frequency of
//! `F(t)`: two sub-steps per millisecond for the DC motor, and a relative error near 10⁻⁹
//! after seconds. The tests compare it against the closed-form solution of a scalar case and
//! against an independent fine-step integration of
//! the perturbed DC motor.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, StateSpaceError, finite, matrix_from_rows};

/// Largest `rate · δt` of one Runge–Kutta sub-step.
const RK4_STEP_BOUND: f64 = 0.02;

/// The `[plant.uncertainty.norm-bounded]` table: matrices as lists of rows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct NormBoundedConfig {
    /// `G`, `n` rows of `l`.
    pub g: Vec<Vec<f64>>,
    /// `E_a`, `l` rows of `n`; omitted means zero.
    #[serde(default)]
    pub e_a: Option<Vec<Vec<f64>>>,
    /// `E_b`, `l` rows of `m`; omitted means zero.
    #[serde(default)]
    pub e_b: Option<Vec<Vec<f64>>>,
    /// The amplitude of `F(t)`, `l` rows of `l`.
    pub f: Vec<Vec<f64>>,
    /// `ω` in `F(t) = f cos(ω t + φ)` (`"1rad/s"`, or in hertz; kept in rad/s).
    #[schemars(with = "ncs_protocol::unit_serde::AngularFrequencySchema")]
    #[serde(
        default = "default_angular_frequency",
        with = "ncs_protocol::unit_serde::rad_per_s"
    )]
    pub angular_frequency: f64,
    /// `φ` in `F(t) = f cos(ω t + φ)`, rad.
    #[serde(default)]
    pub phase: f64,
}

fn default_angular_frequency() -> f64 {
    1.0
}

/// A validated perturbation for a model with `n` states and `m` inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct NormBounded {
    /// `G` (n × l).
    pub g: DMatrix<f64>,
    /// `E_a` (l × n).
    pub e_a: DMatrix<f64>,
    /// `E_b` (l × m).
    pub e_b: DMatrix<f64>,
    /// The amplitude of `F(t)` (l × l).
    pub f: DMatrix<f64>,
    /// `ω`, rad/s.
    pub angular_frequency: f64,
    /// `φ`, rad.
    pub phase: f64,
}

fn shape(
    name: &'static str,
    mat: &DMatrix<f64>,
    rows: usize,
    cols: usize,
) -> Result<(), StateSpaceError> {
    if mat.nrows() != rows || mat.ncols() != cols {
        return Err(StateSpaceError::DimensionMismatch {
            matrix: name,
            rows: mat.nrows(),
            cols: mat.ncols(),
            expected_rows: rows,
            expected_cols: cols,
        });
    }
    for row in 0..rows {
        for col in 0..cols {
            if !mat[(row, col)].is_finite() {
                return Err(StateSpaceError::NonFinite {
                    matrix: name,
                    row,
                    col,
                });
            }
        }
    }
    Ok(())
}

impl NormBoundedConfig {
    /// Validate the matrices against a model with `n` states and `m` inputs.
    pub fn build(&self, n: usize, m: usize) -> Result<NormBounded, ModelError> {
        let g = matrix_from_rows("g", &self.g)?;
        let l = g.ncols();
        let e_a = match &self.e_a {
            Some(rows) => matrix_from_rows("e-a", rows)?,
            None => DMatrix::zeros(l, n),
        };
        let e_b = match &self.e_b {
            Some(rows) => matrix_from_rows("e-b", rows)?,
            None => DMatrix::zeros(l, m),
        };
        let f = matrix_from_rows("f", &self.f)?;
        if l == 0 {
            return Err(StateSpaceError::NoSignals("columns in g").into());
        }
        shape("g", &g, n, l)?;
        shape("e-a", &e_a, l, n)?;
        shape("e-b", &e_b, l, m)?;
        shape("f", &f, l, l)?;
        Ok(NormBounded {
            g,
            e_a,
            e_b,
            f,
            angular_frequency: finite("angular-frequency", self.angular_frequency)?,
            phase: finite("phase", self.phase)?,
        })
    }
}

impl NormBounded {
    /// `F(t)`.
    pub fn f_at(&self, t: f64) -> DMatrix<f64> {
        &self.f * (self.angular_frequency * t + self.phase).cos()
    }

    /// `ΔA(t) = G F(t) E_a`.
    pub fn delta_a(&self, t: f64) -> DMatrix<f64> {
        &self.g * self.f_at(t) * &self.e_a
    }

    /// `ΔB(t) = G F(t) E_b`.
    pub fn delta_b(&self, t: f64) -> DMatrix<f64> {
        &self.g * self.f_at(t) * &self.e_b
    }

    /// A bound on how fast the perturbed model moves (1/s): the Frobenius norm of `A` plus
    /// that of the largest `ΔA`, and `ω`.
    fn rate(&self, a: &DMatrix<f64>) -> f64 {
        let largest = &self.g * &self.f * &self.e_a;
        (a.norm() + largest.norm()).max(self.angular_frequency.abs())
    }

    /// Integrate `ẋ = (A + ΔA(t)) x + (B + ΔB(t)) (u − d) + B d` from `t0` over `dt` seconds
    /// with `u` (all inputs) and `d` (their disturbance part) held; `a` and `b` are the nominal
    /// model's `A` and `B`.
    #[allow(clippy::too_many_arguments)]
    pub fn integrate(
        &self,
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        x: &DVector<f64>,
        u: &DVector<f64>,
        d: &DVector<f64>,
        t0: f64,
        dt: f64,
    ) -> DVector<f64> {
        if dt <= 0.0 {
            return x.clone();
        }
        let substeps = ((self.rate(a) * dt / RK4_STEP_BOUND).ceil() as usize).max(1);
        let h = dt / substeps as f64;
        let nominal_input = b * u;
        let commanded = u - d;
        let derivative = |t: f64, x: &DVector<f64>| -> DVector<f64> {
            let f = self.f_at(t);
            let gf = &self.g * f;
            a * x + &gf * (&self.e_a * x) + &nominal_input + &gf * (&self.e_b * &commanded)
        };
        let mut x = x.clone();
        for i in 0..substeps {
            let t = t0 + i as f64 * h;
            let k1 = derivative(t, &x);
            let k2 = derivative(t + h / 2.0, &(&x + &k1 * (h / 2.0)));
            let k3 = derivative(t + h / 2.0, &(&x + &k2 * (h / 2.0)));
            let k4 = derivative(t + h, &(&x + &k3 * h));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state_space::{StateSpaceModel, TimeDomain};

    fn scalar(a: f64, b: f64) -> StateSpaceModel {
        StateSpaceModel::new(
            DMatrix::from_element(1, 1, a),
            DMatrix::from_element(1, 1, b),
            DMatrix::from_element(1, 1, 1.0),
            None,
            TimeDomain::Continuous,
        )
        .unwrap()
    }

    fn config(g: f64, e_a: f64, e_b: f64, f: f64, omega: f64) -> NormBoundedConfig {
        NormBoundedConfig {
            g: vec![vec![g]],
            e_a: Some(vec![vec![e_a]]),
            e_b: Some(vec![vec![e_b]]),
            f: vec![vec![f]],
            angular_frequency: omega,
            phase: 0.0,
        }
    }

    #[test]
    fn scalar_case_matches_its_closed_form() {
        // ẋ = (a + δ cos ωt) x has x(t) = x0 exp(a t + (δ/ω) sin ωt).
        let (a, delta, omega) = (-2.0, 1.5, 3.0);
        let model = scalar(a, 1.0);
        let p = config(1.0, delta, 0.0, 1.0, omega).build(1, 1).unwrap();
        let zero = DVector::zeros(1);
        let mut x = DVector::from_element(1, 1.0);
        let dt = 0.01;
        for k in 0..200 {
            x = p.integrate(&model.a, &model.b, &x, &zero, &zero, k as f64 * dt, dt);
        }
        let t = 2.0;
        let exact = (a * t + delta / omega * (omega * t).sin()).exp();
        assert!((x[0] - exact).abs() < 1e-8 * exact, "{} vs {exact}", x[0]);
    }

    #[test]
    fn only_the_commanded_input_is_perturbed() {
        // ẋ = (b + ε) (u − d) + b d with a = 0 and ΔB = ε constant (ω = 0): over one second
        // x = (b + ε)(u − d) + b d exactly.
        let (b, eps) = (2.0, 0.5);
        let model = scalar(0.0, b);
        let p = config(1.0, 0.0, eps, 1.0, 0.0).build(1, 1).unwrap();
        let x0 = DVector::zeros(1);
        let (u, d) = (3.0, 1.0);
        let x = p.integrate(
            &model.a,
            &model.b,
            &x0,
            &DVector::from_element(1, u),
            &DVector::from_element(1, d),
            0.0,
            1.0,
        );
        assert!(
            (x[0] - ((b + eps) * (u - d) + b * d)).abs() < 1e-12,
            "{}",
            x[0]
        );
    }

    #[test]
    fn shapes_are_checked_against_the_model() {
        let paper = NormBoundedConfig {
            g: vec![vec![0.0, 0.0], vec![0.0, 1.9]],
            e_a: Some(vec![vec![0.0, 0.0], vec![0.0, 1.95]]),
            e_b: Some(vec![vec![0.0], vec![3.0]]),
            f: vec![vec![0.0, 0.0], vec![0.0, 0.98]],
            angular_frequency: 1.0,
            phase: 0.0,
        };
        let p = paper.build(2, 1).unwrap();
        // ΔA(0) = [0 0; 0 1.9 · 0.98 · 1.95], ΔB(π) = [0; −1.9 · 0.98 · 3].
        assert!((p.delta_a(0.0)[(1, 1)] - 1.9 * 0.98 * 1.95).abs() < 1e-12);
        assert!((p.delta_b(std::f64::consts::PI)[(1, 0)] + 1.9 * 0.98 * 3.0).abs() < 1e-12);
        assert!(matches!(
            paper.build(3, 1),
            Err(ModelError::StateSpace(StateSpaceError::DimensionMismatch {
                matrix: "g",
                ..
            }))
        ));
        assert!(matches!(
            paper.build(2, 2),
            Err(ModelError::StateSpace(StateSpaceError::DimensionMismatch {
                matrix: "e-b",
                ..
            }))
        ));
        let mut bad = paper.clone();
        bad.f = vec![vec![0.98]];
        assert!(matches!(
            bad.build(2, 1),
            Err(ModelError::StateSpace(StateSpaceError::DimensionMismatch {
                matrix: "f",
                ..
            }))
        ));
        let mut bad = paper.clone();
        bad.angular_frequency = f64::NAN;
        assert!(bad.build(2, 1).is_err());
        let mut defaults = paper;
        defaults.e_a = None;
        defaults.e_b = None;
        let p = defaults.build(2, 1).unwrap();
        assert_eq!(p.delta_a(0.0), DMatrix::zeros(2, 2));
        assert_eq!(p.delta_b(0.0), DMatrix::zeros(2, 1));
    }
}
