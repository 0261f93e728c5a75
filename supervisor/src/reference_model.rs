//! The reference model of thesis (7.2), discretised at the servo period.
//!
//! `Y_m(s)/R(s) = ω_n² / (s² + 2ζω_n s + ω_n²)`, the desired closed-loop response that MRFC
//! tracks and the attribute extractor measures (the experiments of thesis Ch. 7
//! use `ω_n = 5 rad/s, ζ = 0.91`). The model is discretised with a zero-order hold on
//! `r`, which is exact for the piecewise-constant reference the servo sees: with the state
//! `x = [y_m, ẏ_m]`, `x(k+1) = Φ x(k) + Γ r(k)`, `Φ = e^{AT}`, `Γ = A⁻¹(Φ − I)B`, computed in
//! closed form for the under-damped, critically damped and over-damped cases. Its difference
//! form is
//!
//! ```text
//! y_m(k) = −a₁ y_m(k−1) − a₂ y_m(k−2) + b₁ r(k−1) + b₂ r(k−2)
//! ```
//!
//! with `a₁ = −tr Φ`, `a₂ = det Φ`, `b₁ = Γ₁`, `b₂ = Φ₁₂Γ₂ − Φ₂₂Γ₁`.

use ncs_protocol::time::TimeDelta;

/// Why a reference model cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ReferenceModelError {
    /// `ω_n` is not positive and finite.
    #[error("reference model omega-n = {0} rad/s: expected a positive finite value")]
    OmegaN(f64),
    /// `ζ` is not positive and finite.
    #[error("reference model zeta = {0}: expected a positive finite value")]
    Zeta(f64),
    /// The period is not positive.
    #[error("reference model period = {0:?}: expected a positive period")]
    Period(TimeDelta),
}

/// The discretised second-order reference model, stepped once per servo period.
#[derive(Clone, Debug)]
pub struct ReferenceModel {
    omega_n: f64,
    zeta: f64,
    period: TimeDelta,
    phi: [[f64; 2]; 2],
    gamma: [f64; 2],
    /// `[y_m(k), ẏ_m(k)]`.
    x: [f64; 2],
}

impl ReferenceModel {
    /// The model at rest at 0.
    pub fn new(omega_n: f64, zeta: f64, period: TimeDelta) -> Result<Self, ReferenceModelError> {
        if !(omega_n.is_finite() && omega_n > 0.0) {
            return Err(ReferenceModelError::OmegaN(omega_n));
        }
        if !(zeta.is_finite() && zeta > 0.0) {
            return Err(ReferenceModelError::Zeta(zeta));
        }
        if period.as_nanos() <= 0 {
            return Err(ReferenceModelError::Period(period));
        }
        let t = period.as_secs_f64();
        let w2 = omega_n * omega_n;
        // A = [[0, 1], [−ω², −2ζω]]; its eigenvalues are σ ± j·ω_d (or σ ± μ), σ = −ζω.
        let sigma = -zeta * omega_n;
        let disc = zeta * zeta - 1.0;
        // e^{AT} = e^{σT} [f(T) I + g(T) (A − σI)] with f, g from the eigenvalues.
        let (f, g) = if disc < -1e-12 {
            let wd = omega_n * (-disc).sqrt();
            ((wd * t).cos(), (wd * t).sin() / wd)
        } else if disc > 1e-12 {
            let mu = omega_n * disc.sqrt();
            ((mu * t).cosh(), (mu * t).sinh() / mu)
        } else {
            (1.0, t)
        };
        let e = (sigma * t).exp();
        let a_minus = [[-sigma, 1.0], [-w2, -2.0 * zeta * omega_n - sigma]];
        let mut phi = [[0.0; 2]; 2];
        for (r, row) in phi.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                let identity = if r == c { f } else { 0.0 };
                *v = e * (identity + g * a_minus[r][c]);
            }
        }
        // Γ = A⁻¹ (Φ − I) B with B = [0, ω²] and A⁻¹ = [[−2ζ/ω, −1/ω²], [1, 0]].
        let v = [phi[0][1] * w2, (phi[1][1] - 1.0) * w2];
        let gamma = [-2.0 * zeta / omega_n * v[0] - v[1] / w2, v[0]];
        Ok(ReferenceModel {
            omega_n,
            zeta,
            period,
            phi,
            gamma,
            x: [0.0, 0.0],
        })
    }

    /// `ω_n` (rad/s).
    pub fn omega_n(&self) -> f64 {
        self.omega_n
    }

    /// `ζ`.
    pub fn zeta(&self) -> f64 {
        self.zeta
    }

    /// The servo period it is discretised at.
    pub fn period(&self) -> TimeDelta {
        self.period
    }

    /// `[a₁, a₂, b₁, b₂]` of the difference form.
    pub fn coefficients(&self) -> [f64; 4] {
        let p = &self.phi;
        [
            -(p[0][0] + p[1][1]),
            p[0][0] * p[1][1] - p[0][1] * p[1][0],
            self.gamma[0],
            p[0][1] * self.gamma[1] - p[1][1] * self.gamma[0],
        ]
    }

    /// Puts the model at rest at `y` (the output and the reference equal, no velocity).
    pub fn reset(&mut self, y: f64) {
        self.x = [y, 0.0];
    }

    /// The model's output `y_m(k)`, which depends on the references before `k` only.
    pub fn output(&self) -> f64 {
        self.x[0]
    }

    /// One servo period: the reference `r(k)` in; `y_m(k)` out, and the state moved to `k + 1`.
    pub fn handle_reference(&mut self, r: f64) -> f64 {
        let y = self.x[0];
        let x = self.x;
        self.x = [
            self.phi[0][0] * x[0] + self.phi[0][1] * x[1] + self.gamma[0] * r,
            self.phi[1][0] * x[0] + self.phi[1][1] * x[1] + self.gamma[1] * r,
        ];
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: TimeDelta = TimeDelta::from_millis(5);

    /// The continuous unit-step response of the under-damped model, in closed form.
    fn step(omega_n: f64, zeta: f64, t: f64) -> f64 {
        let wd = omega_n * (1.0 - zeta * zeta).sqrt();
        1.0 - (-zeta * omega_n * t).exp() / (1.0 - zeta * zeta).sqrt()
            * (wd * t + zeta.acos()).sin()
    }

    #[test]
    fn thesis_model_coefficients_at_5_ms() {
        // ZOH of ω_n = 5, ζ = 0.91 at T = 5 ms, worked out by hand from Φ = e^{AT} and
        // Γ = A⁻¹(Φ − I)B: a₁ = −1.95490864, a₂ = 0.95551960, b₁ = 3.0780e−4, b₂ = 3.0316e−4.
        let m = ReferenceModel::new(5.0, 0.91, T).unwrap();
        let [a1, a2, b1, b2] = m.coefficients();
        assert!((a1 + 1.954_908_64).abs() < 1e-8, "{a1}");
        assert!((a2 - 0.955_519_60).abs() < 1e-8, "{a2}");
        assert!((b1 - 3.078_0e-4).abs() < 1e-8, "{b1}");
        assert!((b2 - 3.031_6e-4).abs() < 1e-8, "{b2}");
        // Unit DC gain: (b₁ + b₂)/(1 + a₁ + a₂) = 1.
        assert!(((b1 + b2) / (1.0 + a1 + a2) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn samples_the_continuous_step_response_exactly() {
        for zeta in [0.91, 0.3] {
            let mut m = ReferenceModel::new(5.0, zeta, T).unwrap();
            for k in 0..1000 {
                let y = m.handle_reference(1.0);
                let want = step(5.0, zeta, k as f64 * 0.005);
                assert!((y - want).abs() < 1e-9, "zeta {zeta} k {k}: {y} vs {want}");
            }
        }
    }

    #[test]
    fn difference_form_agrees_with_the_state_form() {
        for zeta in [0.5, 1.0, 2.0] {
            let mut m = ReferenceModel::new(3.0, zeta, T).unwrap();
            let [a1, a2, b1, b2] = m.coefficients();
            let (mut y1, mut y2, mut r1, mut r2) = (0.0, 0.0, 0.0, 0.0);
            for k in 0..2000 {
                let r = if (k / 400) % 2 == 0 { 5.0 } else { -5.0 };
                let y = m.handle_reference(r);
                let want = -a1 * y1 - a2 * y2 + b1 * r1 + b2 * r2;
                assert!((y - want).abs() < 1e-9, "zeta {zeta} k {k}");
                (y2, y1, r2, r1) = (y1, y, r1, r);
            }
        }
    }

    #[test]
    fn bad_parameters_are_refused() {
        assert!(ReferenceModel::new(0.0, 0.9, T).is_err());
        assert!(ReferenceModel::new(5.0, f64::NAN, T).is_err());
        assert!(ReferenceModel::new(5.0, 0.9, TimeDelta::ZERO).is_err());
    }
}
