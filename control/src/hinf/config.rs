//! The `[hinf]` table: plant, reference model, network bounds, uncertainty, and what to compute.
//!
//! Self-contained so that it can sit in an experiment file or in a file of its own. Matrices are
//! written as arrays of rows (`a = [[0.0, 1.0], [0.0, -24.15]]`); times are milliseconds, as the
//! paper states them. Parse errors (unknown keys, wrong types) come from serde; dimension and
//! range problems from [`HinfDesignConfig::check`], naming the key and what was expected.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::HinfError;

/// A matrix as an array of rows.
pub type Rows = Vec<Vec<f64>>;

/// The whole design problem (the `[hinf]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct HinfDesignConfig {
    /// The plant (1) without uncertainty.
    pub plant: PlantConfig,
    /// The reference model (2).
    pub reference_model: ReferenceModelConfig,
    /// Sampling period, delay bounds and dropouts, which give `[τ1, τ2]`.
    pub network: NetworkBoundsConfig,
    /// Parameter uncertainty (none when absent).
    #[serde(default)]
    pub uncertainty: UncertaintyConfig,
    /// Theorem 1 for a given gain.
    #[serde(default)]
    pub analysis: AnalysisConfig,
    /// Theorem 2 with the CCL iteration.
    #[serde(default)]
    pub synthesis: SynthesisConfig,
    /// SDP solver settings.
    #[serde(default)]
    pub solver: SolverConfig,
}

/// `ẋ_p = A x_p + B u + B_w w`, `y_p = C x_p + D u`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PlantConfig {
    /// `A_p` (n_p × n_p).
    pub a: Rows,
    /// `B_p` (n_p × m).
    pub b: Rows,
    /// `C_p` (p × n_p).
    pub c: Rows,
    /// `D_p` (p × m); zero when absent.
    #[serde(default)]
    pub d: Option<Rows>,
    /// `B_w` (n_p × n_w); no disturbance channel when absent.
    #[serde(default)]
    pub b_w: Option<Rows>,
}

/// `ẋ_r = A_r x_r + B_r r`, `y_r = C_r x_r` (A_r Hurwitz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ReferenceModelConfig {
    /// `A_r` (n_r × n_r).
    pub a: Rows,
    /// `B_r` (n_r × n_ρ).
    pub b: Rows,
    /// `C_r` (p × n_r).
    pub c: Rows,
}

/// The network bounds of assumptions A1–A3: `τ1 = τ_min`, `τ2 = (d+1)h + τ_max`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct NetworkBoundsConfig {
    /// Sampling period `h` (`period = "15ms"`; kept in ms).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "period", with = "ncs_protocol::unit_serde::millis_f64")]
    pub period_ms: f64,
    /// Smallest end-to-end delay `τ_min` (`delay-min = "5ms"`; kept in ms).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "delay-min", with = "ncs_protocol::unit_serde::millis_f64")]
    pub delay_min_ms: f64,
    /// Largest end-to-end delay `τ_max` (`delay-max = "15ms"`; kept in ms).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(rename = "delay-max", with = "ncs_protocol::unit_serde::millis_f64")]
    pub delay_max_ms: f64,
    /// Largest number of consecutive dropouts `d`.
    #[serde(default)]
    pub max_consecutive_dropouts: u32,
}

impl NetworkBoundsConfig {
    /// `τ1` in seconds.
    pub fn tau1(&self) -> f64 {
        self.delay_min_ms * 1e-3
    }

    /// `τ2 = (d+1)h + τ_max` in seconds.
    pub fn tau2(&self) -> f64 {
        (f64::from(self.max_consecutive_dropouts) + 1.0) * self.period_ms * 1e-3
            + self.delay_max_ms * 1e-3
    }
}

/// Parameter uncertainty: norm-bounded, polytopic, or both.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct UncertaintyConfig {
    /// `[ΔA_p ΔB_p] = G F(t) [E_a E_b]`, `‖F‖ ≤ 1`; `[ΔC_p ΔD_p] = N Λ(t) [E_c E_d]`.
    #[serde(default)]
    pub norm_bounded: Option<NormBoundedConfig>,
    /// `(A_p, B_p)` ranges over the convex hull of these vertices (replacing the nominal pair).
    #[serde(default)]
    pub polytopic: Option<PolytopicConfig>,
}

/// Norm-bounded uncertainty factors (paper eq. (1)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct NormBoundedConfig {
    /// `G_p` (n_p × g).
    pub g: Rows,
    /// `E_ap` (r × n_p).
    pub e_a: Rows,
    /// `E_bp` (r × m); zero when absent.
    #[serde(default)]
    pub e_b: Option<Rows>,
    /// `N_p` (p × l) of the output uncertainty; none when absent.
    #[serde(default)]
    pub n: Option<Rows>,
    /// `E_cp` (l × n_p).
    #[serde(default)]
    pub e_c: Option<Rows>,
    /// `E_dp` (l × m).
    #[serde(default)]
    pub e_d: Option<Rows>,
}

/// Vertices of a polytope of plants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PolytopicConfig {
    /// At least one vertex.
    pub vertices: Vec<VertexConfig>,
}

/// One vertex `(A_p, B_p)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct VertexConfig {
    /// `A_p` at this vertex.
    pub a: Rows,
    /// `B_p` at this vertex.
    pub b: Rows,
}

/// Theorem 1 for a given `K = [K1 K2]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct AnalysisConfig {
    /// The gain to analyse (m × (n_p + n_r)), e.g. a paper's printed gain; none: no analysis
    /// of a given gain.
    #[serde(default)]
    pub gain: Option<Rows>,
    /// Largest γ tried by the bisection before "infeasible" is reported.
    #[serde(default = "default_gamma_max")]
    pub gamma_max: f64,
    /// Relative width at which the bisection stops.
    #[serde(default = "default_bisection_tolerance")]
    pub bisection_tolerance: f64,
}

fn default_gamma_max() -> f64 {
    100.0
}
fn default_bisection_tolerance() -> f64 {
    1e-3
}

impl Default for AnalysisConfig {
    fn default() -> Self {
        Self {
            gain: None,
            gamma_max: default_gamma_max(),
            bisection_tolerance: default_bisection_tolerance(),
        }
    }
}

/// Theorem 2 with the cone complementarity linearization.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SynthesisConfig {
    /// Run the synthesis.
    #[serde(default = "default_true")]
    pub enabled: bool,
    /// CCL iterations per target γ (`k_max`).
    #[serde(default = "default_ccl_iterations")]
    pub max_iterations: u32,
    /// Targets tried by the outer bisection.
    #[serde(default = "default_max_targets")]
    pub max_targets: u32,
    /// First target γ; default: the γ of the first certified iterate.
    #[serde(default)]
    pub initial_target: Option<f64>,
    /// The outer loop stops when `(hi − lo)/hi` is below this.
    #[serde(default = "default_target_tolerance")]
    pub target_tolerance: f64,
}

fn default_true() -> bool {
    true
}
fn default_ccl_iterations() -> u32 {
    30
}
fn default_max_targets() -> u32 {
    6
}
fn default_target_tolerance() -> f64 {
    0.02
}

impl Default for SynthesisConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_iterations: default_ccl_iterations(),
            max_targets: default_max_targets(),
            initial_target: None,
            target_tolerance: default_target_tolerance(),
        }
    }
}

/// SDP solver settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SolverConfig {
    /// Strictness margin `δ` (after time scaling).
    #[serde(default = "default_margin")]
    pub margin: f64,
    /// Interior-point iteration limit per SDP.
    #[serde(default = "default_solver_iterations")]
    pub max_iterations: u32,
    /// Rescale time so that `τ2 = 1` (γ is invariant; conditioning improves).
    #[serde(default = "default_true")]
    pub time_scaling: bool,
}

fn default_margin() -> f64 {
    1e-7
}
fn default_solver_iterations() -> u32 {
    200
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            margin: default_margin(),
            max_iterations: default_solver_iterations(),
            time_scaling: true,
        }
    }
}

/// Converts rows to a matrix, checking that they are rectangular, non-empty and finite.
pub fn matrix(key: &str, rows: &Rows) -> Result<DMatrix<f64>, HinfError> {
    let r = rows.len();
    let c = rows.first().map_or(0, Vec::len);
    if r == 0 || c == 0 {
        return Err(HinfError::config(key, "a non-empty array of rows"));
    }
    if rows.iter().any(|row| row.len() != c) {
        return Err(HinfError::config(
            key,
            format!("rows of equal length (first row has {c})"),
        ));
    }
    if rows.iter().flatten().any(|v| !v.is_finite()) {
        return Err(HinfError::config(key, "finite numbers"));
    }
    Ok(DMatrix::from_fn(r, c, |i, j| rows[i][j]))
}

/// Checks a matrix's shape.
pub fn expect_shape(
    key: &str,
    m: &DMatrix<f64>,
    rows: usize,
    cols: usize,
) -> Result<(), HinfError> {
    if m.shape() != (rows, cols) {
        return Err(HinfError::config(
            key,
            format!("a {rows}×{cols} matrix (got {}×{})", m.nrows(), m.ncols()),
        ));
    }
    Ok(())
}

impl HinfDesignConfig {
    /// Checks the ranges of the scalar settings. The matrices' dimensions are checked when the
    /// design tool (`ncs-design`) builds the augmented model from this configuration.
    pub fn check(&self) -> Result<(), HinfError> {
        let n = &self.network;
        if !(n.period_ms.is_finite() && n.period_ms > 0.0) {
            return Err(HinfError::config("network.period", "a positive duration"));
        }
        if !(n.delay_min_ms.is_finite() && n.delay_min_ms >= 0.0) {
            return Err(HinfError::config(
                "network.delay-min",
                "a non-negative number",
            ));
        }
        if !(n.delay_max_ms.is_finite() && n.delay_max_ms >= n.delay_min_ms) {
            return Err(HinfError::config(
                "network.delay-max",
                "a duration not below delay-min",
            ));
        }
        let s = &self.solver;
        if !(s.margin.is_finite() && s.margin > 0.0 && s.margin < 1e-2) {
            return Err(HinfError::config("solver.margin", "a number in (0, 0.01)"));
        }
        let a = &self.analysis;
        if !(a.gamma_max.is_finite() && a.gamma_max > 0.0) {
            return Err(HinfError::config("analysis.gamma-max", "a positive number"));
        }
        if !(a.bisection_tolerance > 0.0 && a.bisection_tolerance < 1.0) {
            return Err(HinfError::config(
                "analysis.bisection-tolerance",
                "a number in (0, 1)",
            ));
        }
        let y = &self.synthesis;
        if y.max_iterations == 0 || y.max_targets == 0 {
            return Err(HinfError::config(
                "synthesis.max-iterations",
                "max-iterations and max-targets of at least 1",
            ));
        }
        if let Some(t) = y.initial_target
            && !(t.is_finite() && t > 0.0)
        {
            return Err(HinfError::config(
                "synthesis.initial-target",
                "a positive number",
            ));
        }
        if !(y.target_tolerance > 0.0 && y.target_tolerance < 1.0) {
            return Err(HinfError::config(
                "synthesis.target-tolerance",
                "a number in (0, 1)",
            ));
        }
        Ok(())
    }

    /// Example 1 of the paper (the DC motor of Table 1, disturbance gain `b_w`): a known-good
    /// design problem for examples and tests.
    pub fn paper_dc_motor(b_w: f64) -> Self {
        Self {
            plant: PlantConfig {
                a: vec![vec![0.0, 1.0], vec![0.0, -24.15]],
                b: vec![vec![0.0], vec![36.96]],
                c: vec![vec![1.0, 0.0]],
                d: None,
                b_w: Some(vec![vec![0.0], vec![b_w]]),
            },
            reference_model: ReferenceModelConfig {
                a: vec![vec![-1.0]],
                b: vec![vec![1.0]],
                c: vec![vec![0.5]],
            },
            network: NetworkBoundsConfig {
                period_ms: 15.0,
                delay_min_ms: 5.0,
                delay_max_ms: 15.0,
                max_consecutive_dropouts: 2,
            },
            uncertainty: UncertaintyConfig::default(),
            analysis: AnalysisConfig::default(),
            synthesis: SynthesisConfig::default(),
            solver: SolverConfig::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The TOML form of [`HinfDesignConfig::paper_dc_motor`]; both must agree.
    const DC_MOTOR_TOML: &str = r#"
        [plant]
        a = [[0.0, 1.0], [0.0, -24.15]]
        b = [[0.0], [36.96]]
        c = [[1.0, 0.0]]
        b-w = [[0.0], [0.5]]
        [reference-model]
        a = [[-1.0]]
        b = [[1.0]]
        c = [[0.5]]
        [network]
        period = "15ms"
        delay-min = "5ms"
        delay-max = "15ms"
        max-consecutive-dropouts = 2
    "#;

    fn dc_motor(b_w: f64) -> HinfDesignConfig {
        HinfDesignConfig::paper_dc_motor(b_w)
    }

    #[test]
    fn paper_example_matches_its_toml() {
        let parsed: HinfDesignConfig = toml::from_str(DC_MOTOR_TOML).unwrap();
        assert_eq!(parsed, dc_motor(0.5));
    }

    #[test]
    fn tau2_follows_dropouts() {
        let c = dc_motor(0.0);
        assert!((c.network.tau1() - 0.005).abs() < 1e-15);
        assert!((c.network.tau2() - 0.060).abs() < 1e-15);
        c.check().unwrap();
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let err = toml::from_str::<HinfDesignConfig>(
            "[plant]\na=[[1.0]]\nb=[[1.0]]\nc=[[1.0]]\nbogus=1\n",
        )
        .unwrap_err();
        assert!(err.to_string().contains("bogus"), "{err}");
    }

    #[test]
    fn bad_ranges_name_the_key() {
        let mut c = dc_motor(0.0);
        c.network.delay_max_ms = 1.0;
        let err = c.check().unwrap_err().to_string();
        assert!(err.contains("delay-max"), "{err}");
    }
}
