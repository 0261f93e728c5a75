//! Multivariable generalised predictive control (thesis §3.1.3–3.1.4, (3.8)–(3.18)).
//!
//! The predictor is split the classical way: `Y = G ΔU + f`. The free response `f` (3.14) is the
//! model run forward from the (measured or estimated) history with all future input *changes*
//! zero; it is recomputed every tick. The dynamic matrix `G` (3.15) is built from the
//! step-response matrices `G_q` of recursion (3.18), and the gain
//! `K = (GᵀQG + R)⁻¹GᵀQ` of the closed form (3.17) depends only on the model, the horizons and
//! the weights. The horizons change with the network delay (§3.1.4), so gains are **cached by
//! horizon and weights**: a change of horizon costs one rebuild the first time and a lookup
//! afterwards; a model change (RLS) clears the cache. Per tick the hot path is the free
//! response plus one matrix-vector product, in preallocated buffers.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::carima::Carima;
use crate::ring::IndexedRing;

/// Prediction and control horizons of the cost (3.8).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Horizons {
    /// Minimum prediction horizon `H1 ≥ 1` (the plant's dead time).
    pub h1: usize,
    /// Maximum prediction horizon `H2 ≥ H1`.
    pub h2: usize,
    /// Control horizon `1 ≤ Hu ≤ H2`: the number of free moves `Δu(k) … Δu(k+Hu−1)`.
    pub hu: usize,
}

impl Horizons {
    /// Checked constructor.
    pub fn new(h1: usize, h2: usize, hu: usize) -> Result<Self, GpcError> {
        if h1 == 0 || h2 < h1 || hu == 0 || hu > h2 {
            return Err(GpcError::BadHorizons { h1, h2, hu });
        }
        Ok(Self { h1, h2, hu })
    }

    /// Number of predicted output vectors, `H2 − H1 + 1`.
    pub fn rows(&self) -> usize {
        self.h2 - self.h1 + 1
    }
}

/// Diagonal weights of the cost: `Q` on the tracking errors, `R` on the input moves, the same
/// at every step of the horizon (this project's reading of (3.16)).
#[derive(Clone, Debug, PartialEq)]
pub struct Weights {
    /// Diagonal of `Q`, one per output.
    pub q: Vec<f64>,
    /// Diagonal of `R`, one per input.
    pub r: Vec<f64>,
}

impl Weights {
    /// `Q = q·I_p`, `R = r·I_m`.
    pub fn uniform(p: usize, m: usize, q: f64, r: f64) -> Self {
        Self {
            q: vec![q; p],
            r: vec![r; m],
        }
    }
}

/// Why a GPC computation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GpcError {
    /// Horizons violate `1 ≤ H1 ≤ H2`, `1 ≤ Hu ≤ H2`.
    #[error("bad horizons H1={h1} H2={h2} Hu={hu}")]
    BadHorizons {
        /// `H1`.
        h1: usize,
        /// `H2`.
        h2: usize,
        /// `Hu`.
        hu: usize,
    },
    /// `H2` beyond the largest horizon this solver was sized for.
    #[error("H2={h2} exceeds the configured maximum {max}")]
    HorizonTooLong {
        /// Requested `H2`.
        h2: usize,
        /// Maximum.
        max: usize,
    },
    /// Weights of the wrong length, negative `Q`, non-positive `R` or non-finite.
    #[error("weights must be finite, Q >= 0 (len p) and R > 0 (len m)")]
    BadWeights,
    /// `GᵀQG + R` is not positive definite.
    #[error("GPC normal matrix is not positive definite")]
    NotPositiveDefinite,
    /// A new model has a different number of outputs or inputs.
    #[error("model is {got_p}x{got_m}, the controller is {p}x{m}")]
    ModelShape {
        /// Outputs expected.
        p: usize,
        /// Inputs expected.
        m: usize,
        /// Outputs given.
        got_p: usize,
        /// Inputs given.
        got_m: usize,
    },
    /// A reference vector of the wrong length.
    #[error("reference has {got} values, expected {want}")]
    ReferenceLength {
        /// Values given.
        got: usize,
        /// Values expected.
        want: usize,
    },
}

#[derive(Clone, Debug)]
struct GainEntry {
    horizons: Horizons,
    q: Vec<f64>,
    r: Vec<f64>,
    gain: DMatrix<f64>,
    last_used: u64,
}

/// Counters of the gain cache.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct GainCacheStats {
    /// Gains computed (cache misses, including after model changes).
    pub rebuilds: u64,
    /// Gains found in the cache.
    pub hits: u64,
}

/// A multivariable GPC for one model, sized for horizons up to `h2_max`.
#[derive(Clone, Debug)]
pub struct Gpc {
    model: Carima,
    h2_max: usize,
    step: Vec<DMatrix<f64>>,
    cache: Vec<GainEntry>,
    cache_capacity: usize,
    clock: u64,
    stats: GainCacheStats,
    y_window: Vec<f64>,
    du_window: Vec<f64>,
    free: Vec<f64>,
    free_len: usize,
    error: Vec<f64>,
    delta_u: Vec<f64>,
}

impl Gpc {
    /// A GPC for `model` (already carrying any dead-time zeroing, see
    /// [`Carima::with_dead_time`]) with horizons up to `h2_max` and a gain cache of
    /// `cache_capacity` entries (at least 1).
    pub fn new(model: Carima, h2_max: usize, cache_capacity: usize) -> Self {
        let (p, m) = (model.outputs(), model.inputs());
        let h2_max = h2_max.max(1);
        let mut gpc = Self {
            step: Vec::new(),
            h2_max,
            cache: Vec::with_capacity(cache_capacity.max(1)),
            cache_capacity: cache_capacity.max(1),
            clock: 0,
            stats: GainCacheStats::default(),
            y_window: Vec::new(),
            du_window: Vec::new(),
            free: vec![0.0; h2_max * p],
            free_len: 0,
            error: vec![0.0; h2_max * p],
            delta_u: vec![0.0; h2_max * m],
            model,
        };
        gpc.refresh_model();
        gpc
    }

    fn refresh_model(&mut self) {
        let (p, m) = (self.model.outputs(), self.model.inputs());
        self.step = step_matrices(&self.model, self.h2_max);
        self.y_window = vec![0.0; (self.model.na() + 1 + self.h2_max) * p];
        self.du_window = vec![0.0; (self.model.nb() + self.h2_max) * m];
        self.cache.clear();
    }

    /// The model.
    pub fn model(&self) -> &Carima {
        &self.model
    }

    /// Largest `H2` supported.
    pub fn h2_max(&self) -> usize {
        self.h2_max
    }

    /// Replaces the model (same `p` and `m`); clears the gain cache.
    pub fn set_model(&mut self, model: Carima) -> Result<(), GpcError> {
        let (p, m) = (self.model.outputs(), self.model.inputs());
        if model.outputs() != p || model.inputs() != m {
            return Err(GpcError::ModelShape {
                p,
                m,
                got_p: model.outputs(),
                got_m: model.inputs(),
            });
        }
        self.model = model;
        self.refresh_model();
        Ok(())
    }

    /// Step-response matrices `G_0 … G_{h2_max−1}` from recursion (3.18).
    pub fn step_matrices(&self) -> &[DMatrix<f64>] {
        &self.step
    }

    /// Cache counters.
    pub fn cache_stats(&self) -> GainCacheStats {
        self.stats
    }

    /// Number of gains currently cached.
    pub fn cached_gains(&self) -> usize {
        self.cache.len()
    }

    fn check(&self, h: Horizons) -> Result<(), GpcError> {
        Horizons::new(h.h1, h.h2, h.hu)?;
        if h.h2 > self.h2_max {
            return Err(GpcError::HorizonTooLong {
                h2: h.h2,
                max: self.h2_max,
            });
        }
        Ok(())
    }

    /// The dynamic matrix `G` of (3.15): block row `j = H1..H2`, block column `c = 0..Hu−1`
    /// holds `G_{j−1−c}` (zero when `j−1−c < 0`). Size `(H2−H1+1)p × Hu·m`.
    pub fn dynamic_matrix(&self, h: Horizons) -> Result<DMatrix<f64>, GpcError> {
        self.check(h)?;
        let (p, m) = (self.model.outputs(), self.model.inputs());
        let mut g = DMatrix::zeros(h.rows() * p, h.hu * m);
        for (row, j) in (h.h1..=h.h2).enumerate() {
            for c in 0..h.hu.min(j) {
                let block = &self.step[j - 1 - c];
                g.view_mut((row * p, c * m), (p, m)).copy_from(block);
            }
        }
        Ok(g)
    }

    /// The gain `K = (GᵀQG + R)⁻¹GᵀQ` (`Hu·m × (H2−H1+1)p`), from the cache or rebuilt.
    pub fn gain(&mut self, h: Horizons, w: &Weights) -> Result<&DMatrix<f64>, GpcError> {
        let index = self.gain_index(h, w)?;
        Ok(&self.cache[index].gain)
    }

    fn gain_index(&mut self, h: Horizons, w: &Weights) -> Result<usize, GpcError> {
        self.check(h)?;
        self.clock += 1;
        if let Some(i) = self
            .cache
            .iter()
            .position(|e| e.horizons == h && e.q == w.q && e.r == w.r)
        {
            self.cache[i].last_used = self.clock;
            self.stats.hits += 1;
            return Ok(i);
        }
        let gain = self.compute_gain(h, w)?;
        self.stats.rebuilds += 1;
        let entry = GainEntry {
            horizons: h,
            q: w.q.clone(),
            r: w.r.clone(),
            gain,
            last_used: self.clock,
        };
        if self.cache.len() < self.cache_capacity {
            self.cache.push(entry);
            Ok(self.cache.len() - 1)
        } else {
            let (oldest, _) = self
                .cache
                .iter()
                .enumerate()
                .min_by_key(|(_, e)| e.last_used)
                .ok_or(GpcError::NotPositiveDefinite)?;
            self.cache[oldest] = entry;
            Ok(oldest)
        }
    }

    fn compute_gain(&self, h: Horizons, w: &Weights) -> Result<DMatrix<f64>, GpcError> {
        let (p, m) = (self.model.outputs(), self.model.inputs());
        let ok_q = w.q.len() == p && w.q.iter().all(|v| v.is_finite() && *v >= 0.0);
        let ok_r = w.r.len() == m && w.r.iter().all(|v| v.is_finite() && *v > 0.0);
        if !ok_q || !ok_r {
            return Err(GpcError::BadWeights);
        }
        let g = self.dynamic_matrix(h)?;
        // GᵀQ: scale column (row·p + r) of Gᵀ by q[r].
        let mut gtq = g.transpose();
        for (col, mut column) in gtq.column_iter_mut().enumerate() {
            column *= w.q[col % p];
        }
        let mut normal = &gtq * &g;
        for i in 0..h.hu * m {
            normal[(i, i)] += w.r[i % m];
        }
        // Symmetric positive definite: Cholesky, never an explicit inverse.
        let chol = normal.cholesky().ok_or(GpcError::NotPositiveDefinite)?;
        Ok(chol.solve(&gtq))
    }

    /// Computes the free response `f_1 … f_{h2}` (3.14) at tick `k` from `y(k−na … k)` in `y`
    /// (measured or estimated) and the inputs `u(≤ k−1)` in `u`. Returns `f` (`h2·p` values,
    /// `f_j` at `(j−1)p`).
    pub fn free_response(
        &mut self,
        y: &IndexedRing,
        u: &IndexedRing,
        k: i64,
        h2: usize,
    ) -> Result<&[f64], GpcError> {
        if h2 > self.h2_max {
            return Err(GpcError::HorizonTooLong {
                h2,
                max: self.h2_max,
            });
        }
        let (p, m, na, nb) = (
            self.model.outputs(),
            self.model.inputs(),
            self.model.na(),
            self.model.nb(),
        );
        // y window: index i <-> y(k − na + i); f_j lands at index na + j.
        for i in 0..=na {
            y.copy_to(
                k - na as i64 + i as i64,
                &mut self.y_window[i * p..(i + 1) * p],
            );
        }
        // Δu window: index i <-> Δu(k − nb + i); past moves up to Δu(k−1), future moves zero.
        for i in 0..nb + h2 {
            let t = k - nb as i64 + i as i64;
            for c in 0..m {
                self.du_window[i * m + c] = if t < k {
                    u.get(t)[c] - u.get(t - 1)[c]
                } else {
                    0.0
                };
            }
        }
        for j in 1..=h2 {
            let y_end = (na + j) * p;
            let du_end = (nb + j) * m;
            let (past, rest) = self.y_window.split_at_mut(y_end);
            self.model
                .incremental_step(past, &self.du_window[..du_end], &mut rest[..p]);
            self.free[(j - 1) * p..j * p].copy_from_slice(&rest[..p]);
        }
        self.free_len = h2 * p;
        Ok(&self.free[..self.free_len])
    }

    /// The last free response computed.
    pub fn last_free_response(&self) -> &[f64] {
        &self.free[..self.free_len]
    }

    /// Solves (3.17) with the last free response: `ΔU = K (r − f)`, where `reference` holds
    /// `r(k+H1) … r(k+H2)` (`(H2−H1+1)p` values). Returns `ΔU` (`Hu·m` values).
    pub fn solve(
        &mut self,
        h: Horizons,
        w: &Weights,
        reference: &[f64],
    ) -> Result<&[f64], GpcError> {
        let p = self.model.outputs();
        let m = self.model.inputs();
        let rows = h.rows() * p;
        if reference.len() != rows {
            return Err(GpcError::ReferenceLength {
                got: reference.len(),
                want: rows,
            });
        }
        if self.free_len < h.h2 * p {
            return Err(GpcError::HorizonTooLong {
                h2: h.h2,
                max: self.free_len / p.max(1),
            });
        }
        let index = self.gain_index(h, w)?;
        for (i, e) in self.error[..rows].iter_mut().enumerate() {
            *e = reference[i] - self.free[(h.h1 - 1) * p + i];
        }
        let gain = &self.cache[index].gain;
        let du = &mut self.delta_u[..h.hu * m];
        du.fill(0.0);
        // Column-major product: K is Hu·m × rows.
        for (col, e) in self.error[..rows].iter().enumerate() {
            let column = gain.column(col);
            for (d, kv) in du.iter_mut().zip(column.iter()) {
                *d += kv * e;
            }
        }
        Ok(du)
    }

    /// The prediction `ŷ(k+j|k) = f_j + Σ_c G_{j−1−c} Δu(k+c)` for `1 ≤ j ≤` the last free
    /// response's length, with the moves `delta_u` (`hu·m` values).
    pub fn predicted_output(&self, j: usize, delta_u: &[f64], out: &mut [f64]) {
        let (p, m) = (self.model.outputs(), self.model.inputs());
        out[..p].copy_from_slice(&self.free[(j - 1) * p..j * p]);
        let hu = delta_u.len() / m;
        for c in 0..hu.min(j) {
            let g = &self.step[j - 1 - c];
            for r in 0..p {
                for i in 0..m {
                    out[r] += g[(r, i)] * delta_u[c * m + i];
                }
            }
        }
    }
}

/// Step-response matrices by recursion (3.18): `g_q = −Σ Ã_i g_{q−i} + B_q e_i`, column `i`
/// per input (the output of the incremental model for a unit pulse in `Δu`).
pub fn step_matrices(model: &Carima, n: usize) -> Vec<DMatrix<f64>> {
    let (p, m) = (model.outputs(), model.inputs());
    let mut g: Vec<DMatrix<f64>> = Vec::with_capacity(n);
    for q in 0..n {
        let mut gq = model
            .b()
            .get(q)
            .cloned()
            .unwrap_or_else(|| DMatrix::zeros(p, m));
        for (i, at) in model.a_tilde().iter().enumerate() {
            if q > i {
                gq -= at * &g[q - 1 - i];
            }
        }
        g.push(gq);
    }
    g
}

/// The Diophantine polynomials of (3.9) and (3.12) for step `j ≥ 1`: `E_j` (`j` coefficients),
/// `F_j` (`na + 1`) and `H_j` (`nb` coefficients) with `I = E_j Ã + z⁻ʲ F_j` and
/// `E_j B = G_j + z⁻ʲ H_j`, `E_j` multiplying from the left.
///
/// The controller never needs them (the recursions (3.14) and (3.18) give the same numbers);
/// they are the textbook route and serve as an independent check of the free response.
#[derive(Clone, Debug, PartialEq)]
pub struct Diophantine {
    /// `E_j`, coefficients of `z⁰ … z^{−(j−1)}`.
    pub e: Vec<DMatrix<f64>>,
    /// `F_j`, coefficients of `z⁰ … z^{−na}`.
    pub f: Vec<DMatrix<f64>>,
    /// `H_j`, coefficients of `z⁰ … z^{−(nb−1)}`.
    pub h: Vec<DMatrix<f64>>,
}

/// Solves the Diophantine equations for step `j ≥ 1` by the standard recursion on (3.9).
pub fn diophantine(model: &Carima, j: usize) -> Diophantine {
    let (p, m) = (model.outputs(), model.inputs());
    let at = model.a_tilde();
    let na1 = at.len();
    let mut e = vec![DMatrix::identity(p, p)];
    let mut f: Vec<DMatrix<f64>> = at.iter().map(|a| -a).collect();
    for _ in 1..j.max(1) {
        let f0 = f[0].clone();
        e.push(f0.clone());
        f = (0..na1)
            .map(|i| {
                let next = if i + 1 < na1 {
                    f[i + 1].clone()
                } else {
                    DMatrix::zeros(p, p)
                };
                next - &f0 * &at[i]
            })
            .collect();
    }
    // E_j B, a polynomial of degree (j − 1) + nb; H_j is everything from z^{−j} on.
    let b = model.b();
    let len = e.len() + b.len() - 1;
    let mut eb = vec![DMatrix::zeros(p, m); len];
    for (i, ei) in e.iter().enumerate() {
        for (l, bl) in b.iter().enumerate() {
            eb[i + l] += ei * bl;
        }
    }
    let h = eb.split_off(e.len().min(eb.len()));
    Diophantine { e, f, h }
}

/// Turns the moves `ΔU` into the transmitted plan (thesis §3.1.3 sends them all; sending
/// absolute inputs rather than moves is this project's choice):
/// `u(k+j|k) = u(k−1) + Σ_{i≤j} Δu(k+i)` for `j = 0 … Hu−1`, each clipped to `±u_limit[i]`,
/// plus a repeated last element: `(Hu+1)·m` values written to `out`.
pub fn plan_from_moves(u_prev: &[f64], delta_u: &[f64], u_limit: &[f64], out: &mut [f64]) {
    let m = u_prev.len();
    let hu = delta_u.len() / m;
    for c in 0..m {
        let mut acc = u_prev[c];
        for j in 0..hu {
            acc += delta_u[j * m + c];
            out[j * m + c] = acc.clamp(-u_limit[c], u_limit[c]);
        }
        out[hu * m + c] = out[(hu.max(1) - 1) * m + c];
    }
}

/// GPC settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct GpcConfig {
    /// Minimum control horizon for the tracking performance (the `α` of `Hu = α + τ_ca + β`).
    #[serde(default = "default_alpha")]
    pub alpha: usize,
    /// Safety margin in steps against vacant sampling and loss (`β`).
    #[serde(default = "default_beta")]
    pub beta: usize,
    /// Minimum prediction horizon `H1` (the plant's dead time).
    #[serde(default = "default_h1")]
    pub h1: usize,
    /// Largest control horizon; the actuator buffer must hold `hu-max + 1` slots.
    #[serde(default = "default_hu_max")]
    pub hu_max: usize,
    /// Diagonal of `Q`, one per output (or one value for all).
    #[serde(default = "default_q")]
    pub q: Vec<f64>,
    /// Diagonal of `R`, one per input (or one value for all).
    #[serde(default = "default_r")]
    pub r: Vec<f64>,
    /// Input limit in normalised units, one per input (or one for all): `|u| ≤ u-limit`.
    #[serde(default = "default_u_limit")]
    pub u_limit: Vec<f64>,
    /// Number of gain matrices kept (by horizon and weights). When it holds every horizon
    /// `α + β … hu-max`, all of them are built at start-up.
    #[serde(default = "default_gain_cache")]
    pub gain_cache: usize,
}

fn default_alpha() -> usize {
    1
}
fn default_beta() -> usize {
    3
}
fn default_h1() -> usize {
    2
}
fn default_hu_max() -> usize {
    20
}
fn default_q() -> Vec<f64> {
    vec![0.1]
}
fn default_r() -> Vec<f64> {
    vec![0.2]
}
fn default_u_limit() -> Vec<f64> {
    vec![1.0]
}
fn default_gain_cache() -> usize {
    // Room for every horizon up to the default hu-max (Hu = α + β … 20: 17 entries), so the
    // controller can build them all at start-up and never rebuild on a horizon change.
    24
}

impl Default for GpcConfig {
    fn default() -> Self {
        Self {
            alpha: default_alpha(),
            beta: default_beta(),
            h1: default_h1(),
            hu_max: default_hu_max(),
            q: default_q(),
            r: default_r(),
            u_limit: default_u_limit(),
            gain_cache: default_gain_cache(),
        }
    }
}

/// Expands a per-channel list that may be given as one value for all channels.
pub fn per_channel(values: &[f64], n: usize) -> Option<Vec<f64>> {
    match values.len() {
        1 => Some(vec![values[0]; n]),
        len if len == n => Some(values.to_vec()),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::carima::Simulator;
    use crate::ring::SlotState;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn nominal_gpc() -> Gpc {
        Gpc::new(Carima::manipulator_nominal().with_dead_time(2), 21, 4)
    }

    fn assert_close(got: f64, want: f64, tol: f64, what: &str) {
        assert!((got - want).abs() <= tol, "{what}: got {got}, want {want}");
    }

    #[test]
    fn recursion_step_matrices_equal_simulated_step_response() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..5 {
            let rnd = |rng: &mut ChaCha8Rng, r, c, s: f64| {
                DMatrix::from_fn(r, c, |_, _| s * rng.random_range(-1.0..1.0))
            };
            let model = Carima::new(
                vec![rnd(&mut rng, 2, 2, 0.4), rnd(&mut rng, 2, 2, 0.1)],
                vec![
                    rnd(&mut rng, 2, 3, 1.0),
                    rnd(&mut rng, 2, 3, 1.0),
                    rnd(&mut rng, 2, 3, 0.5),
                ],
            )
            .unwrap();
            let gpc = Gpc::new(model.clone(), 15, 2);
            let h = Horizons::new(1, 15, 15).unwrap();
            let g = gpc.dynamic_matrix(h).unwrap();
            // Simulate a unit step on each input from rest: y(q+1) is G_q's column.
            for i in 0..3 {
                let mut sim = Simulator::new(model.clone());
                let mut u = [0.0; 3];
                u[i] = 1.0;
                for q in 0..15 {
                    let y = sim.advance(&u).to_vec();
                    for r in 0..2 {
                        // Block row j = q + 1 (H1 = 1 → row index q), block column 0.
                        assert_close(g[(q * 2 + r, i)], y[r], 1e-12, "G vs simulation");
                    }
                }
            }
            // Toeplitz structure: block (j, c) = G_{j-1-c}.
            for row in 0..15 {
                for c in 0..15 {
                    let block = g.view((row * 2, c * 3), (2, 3));
                    if row < c {
                        assert!(block.iter().all(|v| *v == 0.0));
                    } else {
                        assert_eq!(block, gpc.step_matrices()[row - c].as_view::<nalgebra::Dyn, nalgebra::Dyn, nalgebra::U1, nalgebra::Dyn>());
                    }
                }
            }
        }
    }

    #[test]
    fn g1_gain_rows() {
        let mut gpc = nominal_gpc();
        let w = Weights::uniform(2, 2, 0.1, 0.2);
        type GainRowCase<'a> = (usize, usize, &'a [f64], &'a [f64], f64);
        let cases: [GainRowCase<'_>; 3] = [
            (
                5,
                4,
                &[0.0038009, 0.0176595, 0.0393919, 0.0619296],
                &[0.0056013, 0.0276465, 0.0618355, 0.0950299],
                1e-7,
            ),
            (
                7,
                6,
                &[
                    0.003675959,
                    0.016980051,
                    0.037566367,
                    0.058498809,
                    0.077700457,
                    0.095425116,
                ],
                &[
                    0.005225725,
                    0.025482823,
                    0.055930047,
                    0.083969814,
                    0.107444076,
                    0.127775278,
                ],
                1e-9,
            ),
            (
                4,
                3,
                &[0.0038307, 0.0178173, 0.039799],
                &[0.0057084, 0.028247, 0.0634045],
                1e-7,
            ),
        ];
        for (h2, hu, x, y, tol) in cases {
            let k = gpc
                .gain(Horizons::new(2, h2, hu).unwrap(), &w)
                .unwrap()
                .clone();
            assert_eq!(k.shape(), (hu * 2, (h2 - 1) * 2));
            for (c, (xv, yv)) in x.iter().zip(y).enumerate() {
                assert_close(k[(0, 2 * c)], *xv, tol, "row du_x X column");
                assert_close(k[(1, 2 * c + 1)], *yv, tol, "row du_y Y column");
                assert_eq!(k[(0, 2 * c + 1)], 0.0);
            }
            // H1 = 1: same rows with the G_0 = B0 = 0 columns in front.
            let k1 = gpc
                .gain(Horizons::new(1, h2, hu).unwrap(), &w)
                .unwrap()
                .clone();
            assert!(k1.view((0, 0), (hu * 2, 2)).iter().all(|v| v.abs() < 1e-15));
            assert!((k1.view((0, 2), (hu * 2, (h2 - 1) * 2)) - &k).abs().max() < 1e-12);
        }
        let sum_x: f64 = (0..6)
            .map(|c| gpc.gain(Horizons::new(2, 7, 6).unwrap(), &w).unwrap()[(0, 2 * c)])
            .sum();
        assert_close(sum_x, 0.289847, 1e-6, "sum");
    }

    /// G2 history: u(t) for t = 0..18 applied to the nominal model from rest.
    fn g2_histories() -> (IndexedRing, IndexedRing) {
        let mut sim = Simulator::new(Carima::manipulator_nominal());
        let mut y = IndexedRing::new(2, 64);
        let mut u = IndexedRing::new(2, 64);
        y.set(0, sim.output(), SlotState::Measured);
        for t in 0..19 {
            let ut = [0.1 * (0.3 * t as f64).sin(), 0.1 * (0.2 * t as f64).cos()];
            u.set(t, &ut, SlotState::Measured);
            let yt = sim.advance(&ut).to_vec();
            y.set(t + 1, &yt, SlotState::Measured);
        }
        (y, u)
    }

    #[test]
    fn g2_full_controller_step() {
        let (y, u) = g2_histories();
        for (t, want) in [
            (17, [0.0102091558, -0.0083909525]),
            (18, [0.0047297644, -0.0151233006]),
            (19, [-0.0006470618, -0.0213689672]),
        ] {
            assert_close(y.get(t)[0], want[0], 1e-9, "y x");
            assert_close(y.get(t)[1], want[1], 1e-9, "y y");
        }
        let mut gpc = nominal_gpc();
        let h = Horizons::new(2, 5, 4).unwrap();
        let f = gpc.free_response(&y, &u, 19, 5).unwrap().to_vec();
        let want_f = [
            [-0.005479066, -0.02686918],
            [-0.009540711, -0.031517908],
            [-0.013008107, -0.035523303],
            [-0.016153059, -0.039152668],
            [-0.019067552, -0.042494653],
        ];
        for (j, w) in want_f.iter().enumerate() {
            assert_close(f[2 * j], w[0], 1e-9, "f x");
            assert_close(f[2 * j + 1], w[1], 1e-9, "f y");
        }
        let reference = vec![0.2; 8];
        let du = gpc
            .solve(h, &Weights::uniform(2, 2, 0.1, 0.2), &reference)
            .unwrap()
            .to_vec();
        let want_du = [
            0.026639472,
            0.045640553,
            0.01321077,
            0.022721488,
            0.004658641,
            0.007905455,
            0.000824795,
            0.001326359,
        ];
        for (g, w) in du.iter().zip(want_du) {
            assert_close(*g, w, 1e-9, "du");
        }
        let u_prev = u.get(18).to_vec();
        assert_close(u_prev[0], -0.077276449, 1e-9, "u(18)");
        let mut plan = vec![0.0; 10];
        plan_from_moves(&u_prev, &du, &[1.0, 1.0], &mut plan);
        let want_plan = [
            -0.0506369770,
            -0.0440352885,
            -0.0374262072,
            -0.0213138004,
            -0.0327675665,
            -0.0134083451,
            -0.0319427710,
            -0.0120819858,
            -0.0319427710,
            -0.0120819858,
        ];
        for (g, w) in plan.iter().zip(want_plan) {
            assert_close(*g, w, 1e-9, "plan");
        }
    }

    #[test]
    fn g3_prediction_equals_simulation_for_coupled_models() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for trial in 0..6 {
            let rnd = |rng: &mut ChaCha8Rng, r, c, s: f64| {
                DMatrix::from_fn(r, c, |_, _| s * rng.random_range(-1.0..1.0))
            };
            let model = if trial == 0 {
                Carima::manipulator_nominal()
            } else {
                Carima::new(
                    vec![rnd(&mut rng, 2, 2, 0.5), rnd(&mut rng, 2, 2, 0.2)],
                    vec![
                        rnd(&mut rng, 2, 2, 0.3),
                        rnd(&mut rng, 2, 2, 1.0),
                        rnd(&mut rng, 2, 2, 0.5),
                        rnd(&mut rng, 2, 2, 0.2),
                    ],
                )
                .unwrap()
            };
            let mut sim = Simulator::new(model.clone());
            let mut y = IndexedRing::new(2, 64);
            let mut u = IndexedRing::new(2, 64);
            let k = 25i64;
            y.set(0, sim.output(), SlotState::Measured);
            for t in 0..k {
                let ut = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
                u.set(t, &ut, SlotState::Measured);
                let yt = sim.advance(&ut).to_vec();
                y.set(t + 1, &yt, SlotState::Measured);
            }
            let h = Horizons::new(1, 10, 6).unwrap();
            let mut gpc = Gpc::new(model, 10, 1);
            let f = gpc.free_response(&y, &u, k, 10).unwrap().to_vec();
            let du: Vec<f64> = (0..12).map(|_| rng.random_range(-0.5..0.5)).collect();
            let g = gpc.dynamic_matrix(h).unwrap();
            let pred = &g * nalgebra::DVector::from_column_slice(&du)
                + nalgebra::DVector::from_column_slice(&f);
            // Apply the plan: u(k+c) = u(k−1) + cumulative moves, held after Hu.
            let mut uc = u.get(k - 1).to_vec();
            for j in 1..=10usize {
                if j <= 6 {
                    uc[0] += du[(j - 1) * 2];
                    uc[1] += du[(j - 1) * 2 + 1];
                }
                let yj = sim.advance(&uc).to_vec();
                let mut via = [0.0; 2];
                gpc.predicted_output(j, &du, &mut via);
                for r in 0..2 {
                    assert_close(
                        pred[(j - 1) * 2 + r],
                        yj[r],
                        1e-12,
                        "G dU + f vs simulation",
                    );
                    assert_close(via[r], yj[r], 1e-12, "predicted_output");
                }
            }
        }
    }

    /// First-order plant `y(k) = a y(k−1) + b u(k−1)`: `A = 1 − a z⁻¹`, `B = b` (B0 = b, no dead
    /// time beyond the one sample of the model structure, so H1 = 1).
    ///
    /// Hand derivation. Step response: `g_0 = b` (y(k+1) after a unit step at k),
    /// `g_1 = b + a b = b(1 + a)`.
    /// * `H1 = H2 = Hu = 1`: `G = [b]`, so `K = (b q b + r)⁻¹ b q = b q / (b² q + r)`.
    /// * `H1 = 1, H2 = 2, Hu = 1`: `G = [g_0; g_1]`, `GᵀQG + R = q(g_0² + g_1²) + r`, so
    ///   `K = q [g_0, g_1] / (q (g_0² + g_1²) + r)`.
    /// * `H1 = 1, H2 = Hu = 2`: `G = [[g_0, 0], [g_1, g_0]]`,
    ///   `M = qGᵀG + rI = [[q(g_0²+g_1²) + r, q g_0 g_1], [q g_0 g_1, q g_0² + r]]`,
    ///   `K = M⁻¹ q Gᵀ` with `M⁻¹ = adj(M)/det(M)`; the first row is
    ///   `q [ (q g_0² + r) g_0 − q g_0 g_1 · 0 , (q g_0² + r) g_1 − q g_0 g_1 · g_0 ] / det(M)`
    ///   `= q [ (q g_0² + r) g_0, r g_1 ] / det(M)`.
    /// * Free response with the input held: `Ã = 1 − (1+a) z⁻¹ + a z⁻²`, so
    ///   `f_1 = (1 + a) y(k) − a y(k−1)`, which is `a y(k) + b u(k−1)`.
    #[test]
    fn first_order_gain_matches_hand_derivation() {
        let (a, b, q, r) = (0.8, 0.5, 1.3, 0.1);
        let model = Carima::diagonal(&[vec![-a]], &[vec![b]]).unwrap();
        let mut gpc = Gpc::new(model.clone(), 4, 4);
        let w = Weights::uniform(1, 1, q, r);
        let (g0, g1) = (b, b * (1.0 + a));
        let k = gpc
            .gain(Horizons::new(1, 1, 1).unwrap(), &w)
            .unwrap()
            .clone();
        assert_close(k[(0, 0)], b * q / (b * b * q + r), 1e-14, "K 1x1");
        let k = gpc
            .gain(Horizons::new(1, 2, 1).unwrap(), &w)
            .unwrap()
            .clone();
        let den = q * (g0 * g0 + g1 * g1) + r;
        assert_close(k[(0, 0)], q * g0 / den, 1e-14, "K[0]");
        assert_close(k[(0, 1)], q * g1 / den, 1e-14, "K[1]");
        let k = gpc
            .gain(Horizons::new(1, 2, 2).unwrap(), &w)
            .unwrap()
            .clone();
        let det = (q * (g0 * g0 + g1 * g1) + r) * (q * g0 * g0 + r) - (q * g0 * g1).powi(2);
        assert_close(
            k[(0, 0)],
            q * (q * g0 * g0 + r) * g0 / det,
            1e-13,
            "K2[0,0]",
        );
        assert_close(k[(0, 1)], q * r * g1 / det, 1e-13, "K2[0,1]");
        // Free response and one move.
        let mut y = IndexedRing::new(1, 8);
        let mut u = IndexedRing::new(1, 8);
        u.set(0, &[0.4], SlotState::Measured);
        y.set(0, &[0.0], SlotState::Measured);
        y.set(1, &[b * 0.4], SlotState::Measured);
        let f = gpc.free_response(&y, &u, 1, 1).unwrap().to_vec();
        assert_close(f[0], a * b * 0.4 + b * 0.4, 1e-15, "f_1");
        let du = gpc
            .solve(Horizons::new(1, 1, 1).unwrap(), &w, &[1.0])
            .unwrap()[0];
        assert_close(du, b * q / (b * b * q + r) * (1.0 - f[0]), 1e-14, "du");
    }

    #[test]
    fn gain_cache_rebuilds_once_per_horizon_and_is_bounded() {
        let mut gpc = nominal_gpc();
        let w = Weights::uniform(2, 2, 0.1, 0.2);
        for round in 0..3 {
            for hu in 3..=6 {
                gpc.gain(Horizons::new(2, hu + 1, hu).unwrap(), &w).unwrap();
            }
            assert_eq!(gpc.cache_stats().rebuilds, 4, "round {round}");
        }
        assert_eq!(gpc.cache_stats().hits, 8);
        gpc.gain(Horizons::new(2, 9, 8).unwrap(), &w).unwrap();
        assert_eq!(gpc.cached_gains(), 4);
        // Other weights are another entry; a model change clears everything.
        gpc.gain(
            Horizons::new(2, 9, 8).unwrap(),
            &Weights::uniform(2, 2, 0.2, 0.2),
        )
        .unwrap();
        assert_eq!(gpc.cache_stats().rebuilds, 6);
        gpc.set_model(Carima::manipulator_integrating()).unwrap();
        assert_eq!(gpc.cached_gains(), 0);
        assert!(gpc.gain(Horizons::new(2, 30, 8).unwrap(), &w).is_err());
        assert_eq!(
            gpc.gain(
                Horizons::new(2, 5, 4).unwrap(),
                &Weights::uniform(2, 2, 0.1, 0.0)
            )
            .unwrap_err(),
            GpcError::BadWeights
        );
        assert!(Horizons::new(3, 2, 1).is_err());
    }

    #[test]
    fn diophantine_vectors_and_identities() {
        let model = Carima::manipulator_nominal();
        let x = |d: &Diophantine, which: &str| -> Vec<f64> {
            let v = match which {
                "e" => &d.e,
                "f" => &d.f,
                _ => &d.h,
            };
            v.iter().map(|c| c[(0, 0)]).collect()
        };
        let yv = |d: &Diophantine| -> Vec<f64> { d.f.iter().map(|c| c[(1, 1)]).collect() };
        let close_all = |got: Vec<f64>, want: &[f64], what: &str| {
            assert_eq!(got.len(), want.len(), "{what}");
            for (g, w) in got.iter().zip(want) {
                assert_close(*g, *w, 1e-9, what);
            }
        };
        let d1 = diophantine(&model, 1);
        let d2 = diophantine(&model, 2);
        let d3 = diophantine(&model, 3);
        close_all(x(&d1, "f"), &[2.562, -2.1505, 0.5885], "F_1 X");
        close_all(yv(&d1), &[2.66, -2.3396, 0.6796], "F_1 Y");
        close_all(x(&d2, "f"), &[4.413344, -4.921081, 1.507737], "F_2 X");
        close_all(yv(&d2), &[4.736, -5.543736, 1.807736], "F_2 Y");
        close_all(
            x(&d3, "f"),
            &[6.385906328, -7.983159272, 2.597252944],
            "F_3 X",
        );
        close_all(yv(&d3), &[7.054024, -9.2726096, 3.2185856], "F_3 Y");
        close_all(x(&d3, "e"), &[1.0, 2.562, 4.413344], "E_3 X");
        close_all(
            x(&d1, "h"),
            &[0.007691, 0.01608, 0.004824, -0.006505, -0.002786],
            "H_1 X",
        );
        close_all(
            x(&d2, "h"),
            &[
                0.035784342,
                0.04602096,
                0.005854088,
                -0.01945181,
                -0.007137732,
            ],
            "H_2 X",
        );
        // G3.2: the first j coefficients of E_j B are g_0 … g_{j−1}; G3.3: F_j y + H_j Δu = f_j.
        let (y, u) = g2_histories();
        let mut gpc = nominal_gpc();
        let f = gpc.free_response(&y, &u, 19, 8).unwrap().to_vec();
        let g = step_matrices(&model, 8);
        for j in 1..=8usize {
            let d = diophantine(&model, j);
            let mut eb = vec![DMatrix::<f64>::zeros(2, 2); j];
            for (i, ei) in d.e.iter().enumerate() {
                for (l, bl) in model.b().iter().enumerate() {
                    if i + l < j {
                        eb[i + l] += ei * bl;
                    }
                }
            }
            for q in 0..j {
                assert!((&eb[q] - &g[q]).abs().max() < 1e-15, "E_{j} B vs g_{q}");
            }
            let mut fj = [0.0; 2];
            for (i, fi) in d.f.iter().enumerate() {
                let yk = y.get(19 - i as i64);
                for r in 0..2 {
                    fj[r] += fi[(r, 0)] * yk[0] + fi[(r, 1)] * yk[1];
                }
            }
            for (i, hi) in d.h.iter().enumerate() {
                let t = 18 - i as i64;
                let du = [u.get(t)[0] - u.get(t - 1)[0], u.get(t)[1] - u.get(t - 1)[1]];
                for r in 0..2 {
                    fj[r] += hi[(r, 0)] * du[0] + hi[(r, 1)] * du[1];
                }
            }
            assert_close(fj[0], f[2 * (j - 1)], 1e-14, "Diophantine f_j X");
            assert_close(fj[1], f[2 * (j - 1) + 1], 1e-14, "Diophantine f_j Y");
        }
    }

    #[test]
    fn plan_clips_each_element() {
        let mut out = vec![0.0; 8];
        // Each cumulative sum is clipped on its own (not the running sum of clipped values).
        plan_from_moves(
            &[0.75, -0.5],
            &[0.5, -0.125, 0.25, 0.0, -0.5, 0.0],
            &[1.0, 0.5625],
            &mut out,
        );
        assert_eq!(
            out,
            vec![1.0, -0.5625, 1.0, -0.5625, 1.0, -0.5625, 1.0, -0.5625]
        );
    }
}
