//! Online identification: normalized-gain recursive least squares with forgetting
//! (thesis §3.1.5, (3.19)–(3.22)).
//!
//! The plant is nonlinear and drifts, so the model the estimator and the predictor share is
//! re-identified online from delayed but *actual* data: measured outputs and the inputs the
//! actuator applied, never estimates. The form is Ljung's normalized-gain RLS, computed in the
//! order η, S, θ (the thesis lists θ first, but θ(k) needs S(k)):
//!
//! ```text
//! η = y(t) − Ψᵀθ,   S ← S + γ(Ψ Λ⁻¹ Ψᵀ − S),   θ ← θ + γ S⁻¹ Ψ Λ⁻¹ η,   γ = 1 − λ
//! ```
//!
//! with `Ψ = φ ⊗ I_p` and `θ = vec([A1 … A_na B0 … B_nb])`, so `Ψᵀθ = Θφ` is the ARX prediction.
//! `S` is kept in full (`p·n_φ` square, 28 or 32 for the manipulator) and factored with an
//! allocation-free Cholesky each update.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::carima::{Carima, ModelError};
use crate::linalg::{cholesky_into, cholesky_solve};
use crate::ring::{IndexedRing, SlotState};

/// RLS settings. The thesis gives no value for `λ`, `S(0)` or `θ(0)`: the defaults are this
/// project's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct RlsConfig {
    /// Whether the controller runs the identifier.
    #[serde(default)]
    pub enabled: bool,
    /// Forgetting factor `λ` in (0, 1).
    #[serde(default = "default_lambda")]
    pub lambda: f64,
    /// Initial `S(0) = s0·I`.
    #[serde(default = "default_s0")]
    pub s0: f64,
    /// Estimate `B0` too (the thesis's 32-parameter layout). Off by default: `H1 = 2` forces
    /// `B0 = 0` anyway (thesis (3.18)).
    #[serde(default)]
    pub estimate_b0: bool,
    /// Floor against covariance wind-up: add this times `I` to `S` when a Cholesky pivot falls
    /// below it (0 = off, the default; 1e-12 stays below the weakest direction of
    /// well-excited data, about 1e-9).
    #[serde(default)]
    pub covariance_floor: f64,
    /// Start-up excitation before control starts.
    #[serde(default)]
    pub excitation: ExcitationConfig,
}

fn default_lambda() -> f64 {
    0.995
}
fn default_s0() -> f64 {
    1e-6
}

impl Default for RlsConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            lambda: default_lambda(),
            s0: default_s0(),
            estimate_b0: false,
            covariance_floor: 0.0,
            excitation: ExcitationConfig::default(),
        }
    }
}

/// Start-up excitation (thesis §3.1.5 asks for a small one until the model converges; the
/// PRBS is this project's choice): a PRBS on every input until θ settles.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ExcitationConfig {
    /// Whether to excite before control (needs `rls.enabled`).
    #[serde(default)]
    pub enabled: bool,
    /// PRBS amplitude, normalised (±7 mA / 42 mA by default).
    #[serde(default = "default_amplitude")]
    pub amplitude: f64,
    /// Converged when θ moves less than `tolerance` (max norm) over `window` updates.
    #[serde(default = "default_window")]
    pub window: u64,
    /// See `window`.
    #[serde(default = "default_tolerance")]
    pub tolerance: f64,
    /// Stop exciting after this many steps regardless.
    #[serde(default = "default_max_steps")]
    pub max_steps: u64,
}

fn default_amplitude() -> f64 {
    7.0 / 42.0
}
fn default_window() -> u64 {
    200
}
fn default_tolerance() -> f64 {
    1e-3
}
fn default_max_steps() -> u64 {
    2048
}

impl Default for ExcitationConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            amplitude: default_amplitude(),
            window: default_window(),
            tolerance: default_tolerance(),
            max_steps: default_max_steps(),
        }
    }
}

/// Why an RLS update was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum RlsError {
    /// `λ` outside (0, 1) or `s0 ≤ 0`.
    #[error("RLS needs 0 < lambda < 1 and s0 > 0")]
    BadConfig,
    /// The data contain NaN or infinity.
    #[error("non-finite data in RLS update")]
    NonFinite,
    /// `S` lost positive definiteness; the update was rolled back.
    #[error("RLS information matrix is not positive definite")]
    NotPositiveDefinite,
    /// `y(t)`, or one of the outputs in the regressor, is not a measurement.
    #[error("sample {0} lacks measured data")]
    NotMeasured(i64),
}

/// Normalized-gain RLS for a CARIMA/ARX model layout.
#[derive(Clone, Debug)]
pub struct Rls {
    p: usize,
    m: usize,
    na: usize,
    nb: usize,
    estimate_b0: bool,
    gamma: f64,
    lambda_inv: Vec<f64>,
    floor: f64,
    theta: Vec<f64>,
    s: DMatrix<f64>,
    s_prev: DMatrix<f64>,
    factor: DMatrix<f64>,
    phi: Vec<f64>,
    v: Vec<f64>,
    eta: Vec<f64>,
    updates: u64,
}

impl Rls {
    /// An identifier for the layout of `model` (`p`, `m`, `na`, `nb`), started from its
    /// parameters (`B0` dropped unless `estimate_b0`). `Λ = diag(λ^{p−1}, …, λ, 1)`.
    pub fn new(model: &Carima, config: &RlsConfig) -> Result<Self, RlsError> {
        let lambda_ok = config.lambda > 0.0 && config.lambda < 1.0;
        let s0_ok = config.s0 > 0.0 && config.s0.is_finite();
        if !lambda_ok || !s0_ok {
            return Err(RlsError::BadConfig);
        }
        let (p, m, na, nb) = (model.outputs(), model.inputs(), model.na(), model.nb());
        let j0 = usize::from(!config.estimate_b0);
        let n_phi = p * na + m * (nb + 1 - j0);
        let n_theta = p * n_phi;
        let lambda_inv = (0..p)
            .map(|r| config.lambda.powi(-((p - 1 - r) as i32)))
            .collect();
        let mut rls = Self {
            p,
            m,
            na,
            nb,
            estimate_b0: config.estimate_b0,
            gamma: 1.0 - config.lambda,
            lambda_inv,
            floor: config.covariance_floor.max(0.0),
            theta: vec![0.0; n_theta],
            s: DMatrix::identity(n_theta, n_theta) * config.s0,
            s_prev: DMatrix::zeros(n_theta, n_theta),
            factor: DMatrix::zeros(n_theta, n_theta),
            phi: vec![0.0; n_phi],
            v: vec![0.0; n_theta],
            eta: vec![0.0; p],
            updates: 0,
        };
        for (i, ai) in model.a().iter().enumerate() {
            for col in 0..p {
                for r in 0..p {
                    rls.theta[p * (i * p + col) + r] = ai[(r, col)];
                }
            }
        }
        for (j, bj) in model.b().iter().enumerate().skip(j0) {
            for col in 0..m {
                let c = p * na + (j - j0) * m + col;
                for r in 0..p {
                    rls.theta[p * c + r] = bj[(r, col)];
                }
            }
        }
        Ok(rls)
    }

    /// Starts from `θ = 0` instead of the model's parameters.
    pub fn zero_theta(&mut self) {
        self.theta.fill(0.0);
    }

    /// Replaces `S` (for tests of the `S(0) = R₀ ⊗ Λ⁻¹` start).
    pub fn set_information(&mut self, s: DMatrix<f64>) {
        if s.shape() == self.s.shape() {
            self.s = s;
        }
    }

    /// `θ = vec(Θ)`, `θ[p·c + r] = Θ[r, c]`.
    pub fn theta(&self) -> &[f64] {
        &self.theta
    }

    /// Number of regressors `n_φ`.
    pub fn regressors(&self) -> usize {
        self.phi.len()
    }

    /// Updates performed.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The last prediction error `η`.
    pub fn prediction_error(&self) -> &[f64] {
        &self.eta
    }

    /// Builds `φ(t) = [−y(t−1) … −y(t−na); u(t−1−j0) … u(t−1−nb)]` from the histories and runs
    /// one update with `y(t)`. Refuses (no state change) unless `y(t) … y(t−na)` are measured
    /// (negative indices count as measured rest).
    pub fn update_from_history(
        &mut self,
        y: &IndexedRing,
        u: &IndexedRing,
        t: i64,
    ) -> Result<(), RlsError> {
        for l in 0..=self.na as i64 {
            if y.state(t - l) != SlotState::Measured {
                return Err(RlsError::NotMeasured(t - l));
            }
        }
        let (p, m) = (self.p, self.m);
        for i in 0..self.na {
            let yv = y.get(t - 1 - i as i64);
            for r in 0..p {
                self.phi[i * p + r] = -yv[r];
            }
        }
        let j0 = usize::from(!self.estimate_b0);
        for j in j0..=self.nb {
            let uv = u.get(t - 1 - j as i64);
            for c in 0..m {
                self.phi[self.na * p + (j - j0) * m + c] = uv[c];
            }
        }
        let mut yt = [0.0; 16];
        if p > yt.len() {
            // Very wide models: fall back to an owned copy (not on the manipulator's path).
            let owned = y.get(t).to_vec();
            return self.update_with_phi(&owned);
        }
        yt[..p].copy_from_slice(y.get(t));
        self.update_with_phi(&yt[..p])
    }

    /// One update with output `y_t` and a regressor `phi` of length `n_φ`.
    pub fn update(&mut self, y_t: &[f64], phi: &[f64]) -> Result<(), RlsError> {
        if phi.len() != self.phi.len() || y_t.len() != self.p {
            return Err(RlsError::NonFinite);
        }
        self.phi.copy_from_slice(phi);
        self.update_with_phi(y_t)
    }

    fn update_with_phi(&mut self, y_t: &[f64]) -> Result<(), RlsError> {
        let p = self.p;
        let n_phi = self.phi.len();
        if y_t.iter().chain(self.phi.iter()).any(|v| !v.is_finite()) {
            return Err(RlsError::NonFinite);
        }
        // η = y − Θφ.
        for r in 0..p {
            let mut pred = 0.0;
            for c in 0..n_phi {
                pred += self.theta[p * c + r] * self.phi[c];
            }
            self.eta[r] = y_t[r] - pred;
        }
        // S ← S + γ(φφᵀ ⊗ Λ⁻¹ − S); Λ is diagonal, so only equal output rows couple.
        self.s_prev.copy_from(&self.s);
        let g = self.gamma;
        self.s *= 1.0 - g;
        for c in 0..n_phi {
            for c2 in 0..n_phi {
                let pp = g * self.phi[c] * self.phi[c2];
                for r in 0..p {
                    self.s[(p * c + r, p * c2 + r)] += pp * self.lambda_inv[r];
                }
            }
        }
        let mut pivot = cholesky_into(&self.s, &mut self.factor);
        if self.floor > 0.0 && pivot.is_none_or(|d| d < self.floor) {
            for i in 0..self.s.nrows() {
                self.s[(i, i)] += self.floor;
            }
            pivot = cholesky_into(&self.s, &mut self.factor);
        }
        if pivot.is_none() {
            self.s.copy_from(&self.s_prev);
            return Err(RlsError::NotPositiveDefinite);
        }
        // θ ← θ + γ S⁻¹ Ψ Λ⁻¹ η, with (Ψ Λ⁻¹ η)[p·c + r] = φ_c η_r / Λ_r.
        for c in 0..n_phi {
            for r in 0..p {
                self.v[p * c + r] = self.phi[c] * self.eta[r] * self.lambda_inv[r];
            }
        }
        cholesky_solve(&self.factor, &mut self.v);
        if self.v.iter().any(|x| !x.is_finite()) {
            self.s.copy_from(&self.s_prev);
            return Err(RlsError::NonFinite);
        }
        for (th, dv) in self.theta.iter_mut().zip(&self.v) {
            *th += g * dv;
        }
        self.updates += 1;
        Ok(())
    }

    /// The current parameters as a model (`B0 = 0` unless estimated).
    pub fn model(&self) -> Result<Carima, ModelError> {
        let (p, m) = (self.p, self.m);
        let j0 = usize::from(!self.estimate_b0);
        let a = (0..self.na)
            .map(|i| DMatrix::from_fn(p, p, |r, col| self.theta[p * (i * p + col) + r]))
            .collect();
        let b = (0..=self.nb)
            .map(|j| {
                if j < j0 {
                    DMatrix::zeros(p, m)
                } else {
                    let base = p * self.na + (j - j0) * m;
                    DMatrix::from_fn(p, m, |r, col| self.theta[p * (base + col) + r])
                }
            })
            .collect();
        Carima::new(a, b)
    }
}

/// A 7-bit maximal-length PRBS (`s₀ = 0x7F`, taps 7 and 6).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Prbs7 {
    state: u8,
}

impl Default for Prbs7 {
    fn default() -> Self {
        Self { state: 0x7F }
    }
}

impl Prbs7 {
    /// The next bit: `bit = (s>>6 ^ s>>5) & 1; s = ((s<<1) | bit) & 0x7F`.
    pub fn next_bit(&mut self) -> bool {
        let bit = ((self.state >> 6) ^ (self.state >> 5)) & 1;
        self.state = ((self.state << 1) | bit) & 0x7F;
        bit == 1
    }

    /// One full period (127 bits).
    pub fn period() -> [bool; 127] {
        let mut g = Self::default();
        let mut bits = [false; 127];
        for b in &mut bits {
            *b = g.next_bit();
        }
        bits
    }
}

/// Start-up excitation: input `i` at step `t` is `±amplitude` from the PRBS bit `t + 40·i`
/// (so the inputs are decorrelated), until θ settles or `max_steps` pass.
#[derive(Clone, Debug)]
pub struct Excitation {
    config: ExcitationConfig,
    bits: [bool; 127],
    start: Option<i64>,
    done: bool,
    checkpoint: Vec<f64>,
    checkpoint_updates: u64,
}

impl Excitation {
    /// A new, not yet started excitation phase.
    pub fn new(config: ExcitationConfig) -> Self {
        let done = !config.enabled;
        Self {
            config,
            bits: Prbs7::period(),
            start: None,
            done,
            checkpoint: Vec::new(),
            checkpoint_updates: 0,
        }
    }

    /// Whether the excitation phase is over (or was never enabled).
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// The excitation on input `input` at step `t` (PRBS bit `(t + 40·input) mod 127`).
    pub fn value(&self, input: usize, t: i64) -> f64 {
        let idx = (t + 40 * input as i64).rem_euclid(127) as usize;
        if self.bits[idx] {
            self.config.amplitude
        } else {
            -self.config.amplitude
        }
    }

    /// Called once per tick with the identifier's state; ends the phase on convergence.
    pub fn observe(&mut self, t: i64, rls: &Rls) {
        if self.done {
            return;
        }
        let start = *self.start.get_or_insert(t);
        if self.checkpoint.is_empty() {
            self.checkpoint = rls.theta().to_vec();
            self.checkpoint_updates = rls.updates();
        }
        if rls.updates() >= self.checkpoint_updates + self.config.window {
            let moved = rls
                .theta()
                .iter()
                .zip(&self.checkpoint)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            if moved < self.config.tolerance {
                self.done = true;
            }
            self.checkpoint.copy_from_slice(rls.theta());
            self.checkpoint_updates = rls.updates();
        }
        if (t - start) as u64 >= self.config.max_steps {
            self.done = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::carima::Simulator;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn prbs_first_bits() {
        let want = "000000100000110000101000111100100010110011101010011111010000";
        let mut g = Prbs7::default();
        let got: String = (0..want.len())
            .map(|_| if g.next_bit() { '1' } else { '0' })
            .collect();
        assert_eq!(got, want);
        // Maximal length: 64 ones and 63 zeros per period.
        assert_eq!(Prbs7::period().iter().filter(|b| **b).count(), 64);
    }

    /// Regression data: PRBS inputs into the nominal model, histories up to `n`.
    fn prbs_data(n: i64) -> (IndexedRing, IndexedRing) {
        let bits = Prbs7::period();
        let bit = |t: i64| if bits[(t % 127) as usize] { 1.0 } else { -1.0 };
        let mut sim = Simulator::new(Carima::manipulator_nominal());
        let cap = (n + 16) as usize;
        let mut y = IndexedRing::new(2, cap);
        let mut u = IndexedRing::new(2, cap);
        y.set(0, sim.output(), SlotState::Measured);
        for t in 0..n {
            let ut = [0.1667 * bit(t), 0.1667 * bit(t + 40)];
            u.set(t, &ut, SlotState::Measured);
            let yt = sim.advance(&ut).to_vec();
            y.set(t + 1, &yt, SlotState::Measured);
        }
        (y, u)
    }

    fn thesis_rls() -> Rls {
        let cfg = RlsConfig {
            lambda: 0.99,
            s0: 1e-6,
            estimate_b0: true,
            ..Default::default()
        };
        let mut rls = Rls::new(&Carima::manipulator_nominal(), &cfg).unwrap();
        rls.zero_theta();
        rls
    }

    #[test]
    fn rls_vector_after_30_updates() {
        let (y, u) = prbs_data(40);
        for (t, want) in [
            (5, [-0.0209933087, 0.0291805177]),
            (29, [-0.0239509762, -0.0094094476]),
        ] {
            assert!((y.get(t)[0] - want[0]).abs() < 1e-9 && (y.get(t)[1] - want[1]).abs() < 1e-9);
        }
        let mut rls = thesis_rls();
        assert_eq!(rls.theta().len(), 32);
        for t in 0..30 {
            rls.update_from_history(&y, &u, t).unwrap();
        }
        let want_a = [
            -0.4297253975,
            0.0103374581,
            0.0058216842,
            -0.3831104175,
            -0.4605750649,
            0.0115938829,
            0.0005395748,
            -0.4264278266,
        ];
        for (g, w) in rls.theta()[..8].iter().zip(want_a) {
            assert!(
                (g - w).abs() < 1e-8,
                "vec(A1,A2): got {:?}",
                &rls.theta()[..8]
            );
        }
        // vec(B1): B1 is regressor block 2 + 1 = columns 6, 7.
        let want_b1 = [0.0076457434, -0.0007878229, -0.0001418833, 0.0109599871];
        for (g, w) in rls.theta()[12..16].iter().zip(want_b1) {
            assert!(
                (g - w).abs() < 1e-9,
                "vec(B1): got {:?}",
                &rls.theta()[12..16]
            );
        }
    }

    /// Regressor φ(t) of the 32-parameter layout from the histories.
    fn phi32(y: &IndexedRing, u: &IndexedRing, t: i64) -> Vec<f64> {
        let mut phi = Vec::with_capacity(16);
        for l in 1..=2 {
            phi.extend(y.get(t - l).iter().map(|v| -v));
        }
        for j in 0..=5 {
            phi.extend_from_slice(u.get(t - 1 - j));
        }
        phi
    }

    #[test]
    fn classical_p_form_gives_the_same_estimates() {
        // K = PΨ(λΛ + ΨᵀPΨ)⁻¹; θ ← θ + Kη; P ← (P − KΨᵀP)/λ; P(0) = (1−λ)S(0)⁻¹
        // (the classical form; equal to (3.19)–(3.21) with S = (1−λ)P⁻¹).
        let (y, u) = prbs_data(40);
        let mut rls = thesis_rls();
        let lambda = 0.99;
        let big_lambda = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![lambda, 1.0]));
        let mut p = DMatrix::<f64>::identity(32, 32) * ((1.0 - lambda) / 1e-6);
        let mut theta = nalgebra::DVector::<f64>::zeros(32);
        for t in 0..30 {
            rls.update_from_history(&y, &u, t).unwrap();
            let phi = nalgebra::DVector::from_vec(phi32(&y, &u, t));
            let psi = phi.kronecker(&DMatrix::<f64>::identity(2, 2));
            let eta = nalgebra::DVector::from_column_slice(y.get(t)) - psi.transpose() * &theta;
            let inner = &big_lambda * lambda + psi.transpose() * &p * &psi;
            let k = &p * &psi * inner.try_inverse().unwrap();
            theta += &k * eta;
            p = (&p - &k * psi.transpose() * &p) / lambda;
        }
        let err = rls
            .theta()
            .iter()
            .zip(theta.iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-13, "S-form vs P-form: {err}");
    }

    #[test]
    fn efficient_kronecker_form_matches_when_started_from_r0_kron_lambda_inv() {
        // R ← R + (1−λ)(φφᵀ − R); Θ ← Θ + (1−λ) η (R⁻¹φ)ᵀ, with R(0) = 1e−6·I₁₆.
        let (y, u) = prbs_data(40);
        let lambda = 0.99;
        let lambda_inv =
            DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1.0 / lambda, 1.0]));
        let r0 = DMatrix::<f64>::identity(16, 16) * 1e-6;
        let mut matched = thesis_rls();
        matched.set_information(r0.kronecker(&lambda_inv));
        let mut plain = thesis_rls();
        let mut r = r0.clone();
        let mut big_theta = DMatrix::<f64>::zeros(2, 16);
        for t in 0..30 {
            matched.update_from_history(&y, &u, t).unwrap();
            plain.update_from_history(&y, &u, t).unwrap();
            let phi = nalgebra::DVector::from_vec(phi32(&y, &u, t));
            let eta = nalgebra::DVector::from_column_slice(y.get(t)) - &big_theta * &phi;
            r += (&phi * phi.transpose() - &r) * (1.0 - lambda);
            let rphi = r.clone().cholesky().unwrap().solve(&phi);
            big_theta += eta * rphi.transpose() * (1.0 - lambda);
        }
        // vec(Θ) in the θ layout: θ[2c + r] = Θ[r, c].
        let efficient: Vec<f64> = (0..32).map(|i| big_theta[(i % 2, i / 2)]).collect();
        let diff = |a: &[f64]| {
            a.iter()
                .zip(&efficient)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
        };
        assert!(
            diff(matched.theta()) < 1e-12,
            "matched start: {}",
            diff(matched.theta())
        );
        // From S(0) = s0·I the Λ transient remains: about 3e−5 after 30 updates.
        let transient = diff(plain.theta());
        assert!(
            transient > 1e-6 && transient < 1e-4,
            "Λ transient {transient}"
        );
    }

    #[test]
    fn rls_converges_after_3000_updates_on_prbs() {
        let (y, u) = prbs_data(3001);
        let mut rls = thesis_rls();
        for t in 0..3000 {
            rls.update_from_history(&y, &u, t).unwrap();
        }
        let truth = Rls::new(
            &Carima::manipulator_nominal(),
            &RlsConfig {
                estimate_b0: true,
                ..Default::default()
            },
        )
        .unwrap();
        let err = rls
            .theta()
            .iter()
            .zip(truth.theta())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-9, "max error {err}");
    }

    #[test]
    fn rls_converges_to_true_arx_with_random_excitation() {
        // A coupled 2x2 ARX with dead time; 28-parameter layout (B0 fixed at 0).
        let truth = Carima::new(
            vec![
                DMatrix::from_row_slice(2, 2, &[-1.1, 0.1, 0.05, -0.7]),
                DMatrix::from_row_slice(2, 2, &[0.3, 0.0, -0.02, 0.12]),
            ],
            vec![
                DMatrix::zeros(2, 2),
                DMatrix::from_row_slice(2, 2, &[0.2, 0.05, 0.0, 0.3]),
                DMatrix::from_row_slice(2, 2, &[0.1, 0.0, 0.04, -0.1]),
            ],
        )
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // 1500 updates: the start-up transient of S(0) = s0·I decays like λ^k.
        let n = 1500;
        let mut sim = Simulator::new(truth.clone());
        let mut y = IndexedRing::new(2, n + 8);
        let mut u = IndexedRing::new(2, n + 8);
        y.set(0, sim.output(), SlotState::Measured);
        for t in 0..n as i64 {
            let ut = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            u.set(t, &ut, SlotState::Measured);
            let yt = sim.advance(&ut).to_vec();
            y.set(t + 1, &yt, SlotState::Measured);
        }
        // Start from a wrong model of the same structure.
        let wrong = Carima::diagonal(
            &[vec![-0.5, 0.0], vec![-0.5, 0.0]],
            &[vec![0.0, 0.1, 0.0], vec![0.0, 0.1, 0.0]],
        )
        .unwrap();
        let mut rls = Rls::new(
            &wrong,
            &RlsConfig {
                lambda: 0.99,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(rls.regressors(), 2 * 2 + 2 * 2);
        for t in 0..n as i64 {
            rls.update_from_history(&y, &u, t).unwrap();
        }
        let got = rls.model().unwrap();
        for (ga, ta) in got.a().iter().zip(truth.a()) {
            assert!((ga - ta).abs().max() < 1e-6, "A: {ga} vs {ta}");
        }
        for (gb, tb) in got.b().iter().zip(truth.b()) {
            assert!((gb - tb).abs().max() < 1e-6, "B: {gb} vs {tb}");
        }
    }

    #[test]
    fn refuses_estimates_and_bad_data() {
        let (mut y, u) = prbs_data(20);
        y.set(10, &[0.0, 0.0], SlotState::Estimated);
        let mut rls = thesis_rls();
        assert_eq!(
            rls.update_from_history(&y, &u, 12),
            Err(RlsError::NotMeasured(10))
        );
        assert_eq!(
            rls.update(&[f64::NAN, 0.0], &[0.0; 16]),
            Err(RlsError::NonFinite)
        );
        assert_eq!(rls.updates(), 0);
        assert!(
            Rls::new(
                &Carima::manipulator_nominal(),
                &RlsConfig {
                    lambda: 1.0,
                    ..Default::default()
                }
            )
            .is_err()
        );
    }

    #[test]
    fn excitation_ends_on_convergence() {
        // Started at the true parameters, θ does not move: done after the first window.
        let cfg = ExcitationConfig {
            enabled: true,
            window: 50,
            max_steps: 10_000,
            ..Default::default()
        };
        let mut ex = Excitation::new(cfg);
        let (y, u) = prbs_data(300);
        let cfg = RlsConfig {
            lambda: 0.99,
            estimate_b0: true,
            ..Default::default()
        };
        let mut rls = Rls::new(&Carima::manipulator_nominal(), &cfg).unwrap();
        let mut ended = None;
        for t in 0..300 {
            rls.update_from_history(&y, &u, t).unwrap();
            ex.observe(t, &rls);
            if ex.is_done() {
                ended = Some(t);
                break;
            }
        }
        assert_eq!(ended, Some(50));
        // From θ = 0 the parameters keep moving; the step limit ends the phase.
        let mut ex = Excitation::new(ExcitationConfig {
            enabled: true,
            window: 50,
            max_steps: 120,
            ..Default::default()
        });
        let mut rls = thesis_rls();
        let mut ended = None;
        for t in 0..300 {
            rls.update_from_history(&y, &u, t).unwrap();
            ex.observe(t, &rls);
            if ex.is_done() {
                ended = Some(t);
                break;
            }
        }
        assert_eq!(ended, Some(120));
        assert!(Excitation::new(ExcitationConfig::default()).is_done());
        let ex = Excitation::new(ExcitationConfig {
            enabled: true,
            ..Default::default()
        });
        assert_eq!(ex.value(0, 0), -7.0 / 42.0);
        assert_eq!(ex.value(0, 6), 7.0 / 42.0);
    }
}
