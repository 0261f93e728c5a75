//! The `ncs analyze estimation-bound` settings and the grid run over horizons and terminal
//! fractions (thesis §5.5, Figs. 5.1–5.4), with its CSV outputs. The model, `Q` and `R` come
//! from the experiment's `[controller.mpc]`; the defaults below are the thesis's §5.5 study.

use std::fmt::Write;

use nalgebra::{DMatrix, DVector};

use super::EstimationBoundError;
use super::bound::{
    Bound, BoundSettings, Surfaces, TerminalBasis, estimation_bound, terminal_basis,
};
use super::gains::{KbMode, PairSearch, StateGrid};
use super::problem::HessianKind;
use super::sensitivity::NormKind;
use ncs_control::mpc::MpcConfig;
use ncs_control::mpc::model::StateSpace;

/// Settings of the estimation-error bound study (kebab-case, unknown keys rejected).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct EstimationBoundConfig {
    /// Horizons `H` (each ≥ 1). Thesis §5.5: 1..10.
    #[serde(default = "default_horizons")]
    pub horizons: Vec<usize>,
    /// Terminal fractions `P0 = c·basis` (each > 0).
    #[serde(default = "default_fractions")]
    pub fractions: Vec<f64>,
    /// Matrix norm (`frobenius` reproduces the thesis's `Z_x`).
    #[serde(default)]
    pub norm: NormKind,
    /// Weights in `∇_z∇_z V_H`: `full` or the thesis's `diagonal`.
    #[serde(default)]
    pub hessian: HessianKind,
    /// Step 17's reading: `uniform` (reproduces `K_B ≈ 1`) or `per-pair`.
    #[serde(default)]
    pub kb_mode: KbMode,
    /// Only pairs with `‖x̂ − x‖ ≤ pair-ratio·‖x‖` (absent: all pairs).
    #[serde(default)]
    pub pair_ratio: Option<f64>,
    /// `c_H = H` in (5.24) instead of the printed `2H`.
    #[serde(default)]
    pub tight: bool,
    /// `P0`'s basis: `auto`, `open-loop` (`U∞`) or `riccati`.
    #[serde(default)]
    pub terminal_basis: TerminalBasis,
    /// States spanned by the grid (0-based; the others are zero). Thesis: x1, x2.
    #[serde(default = "default_grid_states")]
    pub grid_states: Vec<usize>,
    /// Grid points per axis.
    #[serde(default = "default_grid_points")]
    pub grid_points: usize,
    /// The grid covers `[−extent, extent]` per axis (normalised units).
    #[serde(default = "default_grid_extent")]
    pub grid_extent: f64,
    /// Horizon of the surface output (Figs. 5.1/5.2: 5).
    #[serde(default = "default_surface_horizon")]
    pub surface_horizon: usize,
    /// Terminal fraction of the surface output (Figs. 5.1/5.2: 0.5).
    #[serde(default = "default_surface_fraction")]
    pub surface_fraction: f64,
}

fn default_horizons() -> Vec<usize> {
    (1..=10).collect()
}
fn default_fractions() -> Vec<f64> {
    vec![0.01, 0.1, 0.25, 0.5, 1.0]
}
fn default_grid_states() -> Vec<usize> {
    vec![0, 1]
}
fn default_grid_points() -> usize {
    41
}
fn default_grid_extent() -> f64 {
    1.0
}
fn default_surface_horizon() -> usize {
    5
}
fn default_surface_fraction() -> f64 {
    0.5
}

impl Default for EstimationBoundConfig {
    fn default() -> Self {
        Self {
            horizons: default_horizons(),
            fractions: default_fractions(),
            norm: NormKind::default(),
            hessian: HessianKind::default(),
            kb_mode: KbMode::default(),
            pair_ratio: None,
            tight: false,
            terminal_basis: TerminalBasis::default(),
            grid_states: default_grid_states(),
            grid_points: default_grid_points(),
            grid_extent: default_grid_extent(),
            surface_horizon: default_surface_horizon(),
            surface_fraction: default_surface_fraction(),
        }
    }
}

/// One row of the study.
#[derive(Clone, Debug, PartialEq)]
pub struct BoundRow {
    /// `P0 = fraction·basis`.
    pub fraction: f64,
    /// Table 5.1's outputs.
    pub bound: Bound,
}

/// The study's results.
#[derive(Clone, Debug, PartialEq)]
pub struct EstimationBoundReport {
    /// The basis `P0` is a fraction of (resolved from `auto`).
    pub basis: TerminalBasis,
    /// The settings the rows were computed with.
    pub config: EstimationBoundConfig,
    /// One row per `(H, fraction)`, horizons outermost.
    pub rows: Vec<BoundRow>,
    /// The grid points of the surfaces.
    pub grid: StateGrid,
    /// The surfaces at `(surface-horizon, surface-fraction)`.
    pub surfaces: Surfaces,
}

fn per_channel(
    values: &[f64],
    n: usize,
    name: &'static str,
) -> Result<DMatrix<f64>, EstimationBoundError> {
    let v = match values.len() {
        1 => vec![values[0]; n],
        l if l == n => values.to_vec(),
        got => {
            return Err(EstimationBoundError::Dimension {
                what: name,
                got,
                want: n,
            });
        }
    };
    if v.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
        return Err(EstimationBoundError::Range("q and r must be positive"));
    }
    Ok(DMatrix::from_diagonal(&DVector::from_vec(v)))
}

impl EstimationBoundConfig {
    fn check(&self) -> Result<(), EstimationBoundError> {
        if self.horizons.is_empty() || self.horizons.contains(&0) {
            return Err(EstimationBoundError::Range(
                "horizons must be a non-empty list of values >= 1",
            ));
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if self.fractions.is_empty() || !self.fractions.iter().all(|f| positive(*f)) {
            return Err(EstimationBoundError::Range(
                "fractions must be a non-empty list of values > 0",
            ));
        }
        if self.surface_horizon == 0 || !positive(self.surface_fraction) {
            return Err(EstimationBoundError::Range(
                "surface-horizon must be >= 1 and surface-fraction > 0",
            ));
        }
        if self.pair_ratio.is_some_and(|r| !positive(r)) {
            return Err(EstimationBoundError::Range("pair-ratio must be > 0"));
        }
        Ok(())
    }

    fn settings(&self) -> BoundSettings {
        BoundSettings {
            norm: self.norm,
            hessian: self.hessian,
            pairs: PairSearch {
                mode: self.kb_mode,
                ratio: self.pair_ratio,
            },
            tight: self.tight,
        }
    }

    /// Runs Table 5.1 for every `(H, fraction)` on the model and weights of `mpc` (its
    /// horizon, bounds and terminal fraction are not used: the study sets its own).
    pub fn run(&self, mpc: &MpcConfig) -> Result<EstimationBoundReport, EstimationBoundError> {
        self.check()?;
        let model = StateSpace::from_rows(&mpc.model.a, &mpc.model.b)?;
        let q = per_channel(&mpc.q, model.states(), "q")?;
        let r = per_channel(&mpc.r, model.inputs(), "r")?;
        let (basis_matrix, basis) = terminal_basis(&model, &q, &r, self.terminal_basis)?;
        let grid = StateGrid::new(
            model.states(),
            &self.grid_states,
            self.grid_points,
            self.grid_extent,
        )?;
        let settings = self.settings();
        let mut rows = Vec::with_capacity(self.horizons.len() * self.fractions.len());
        for &h in &self.horizons {
            for &fraction in &self.fractions {
                let p0 = &basis_matrix * fraction;
                let (bound, _) = estimation_bound(&model, &q, &r, &p0, h, &grid, settings)?;
                rows.push(BoundRow { fraction, bound });
            }
        }
        let p0 = &basis_matrix * self.surface_fraction;
        let (_, surfaces) =
            estimation_bound(&model, &q, &r, &p0, self.surface_horizon, &grid, settings)?;
        Ok(EstimationBoundReport {
            basis,
            config: self.clone(),
            rows,
            grid,
            surfaces,
        })
    }
}

impl EstimationBoundReport {
    /// The study as CSV: one row per `(H, fraction)`.
    pub fn csv(&self) -> String {
        let mut out = String::from(
            "horizon,fraction,basis,norm,hessian,kb_mode,tight,z_x,z_z,kz_max,kz_sup,kb_max,weight_factor,ke_max\n",
        );
        let c = &self.config;
        let hessian = match c.hessian {
            HessianKind::Full => "full",
            HessianKind::Diagonal => "diagonal",
        };
        for row in &self.rows {
            let b = &row.bound;
            // Writing into a String cannot fail.
            let _ = writeln!(
                out,
                "{},{},{},{},{},{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6e}",
                b.horizon,
                row.fraction,
                self.basis.name(),
                c.norm.name(),
                hessian,
                c.kb_mode.name(),
                c.tight,
                b.z_x,
                b.z_z,
                b.kz_max,
                b.kz_sup,
                b.kb_max,
                b.weight_factor,
                b.ke_max
            );
        }
        out
    }

    /// The surfaces of Figs. 5.1/5.2 as CSV: the grid states' values, then `K_z(x̂)` and the
    /// largest stable `K_B(x)` at that point.
    pub fn surfaces_csv(&self) -> String {
        let mut out = String::new();
        for s in &self.config.grid_states {
            let _ = write!(out, "x{},", s + 1);
        }
        out.push_str("kz,kb\n");
        let surfaces = &self.surfaces;
        for ((x, kz), kb) in self
            .grid
            .points()
            .iter()
            .zip(&surfaces.kz)
            .zip(&surfaces.kb)
        {
            for s in &self.config.grid_states {
                // Rounded so that grid values print as 0.05, not 0.050000000000000044.
                let _ = write!(out, "{},", (x[*s] * 1e9).round() / 1e9);
            }
            let _ = writeln!(out, "{kz:.6},{kb:.6}");
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> EstimationBoundConfig {
        EstimationBoundConfig {
            horizons: vec![1, 3],
            fractions: vec![0.1, 1.0],
            grid_points: 11,
            surface_horizon: 2,
            ..EstimationBoundConfig::default()
        }
    }

    #[test]
    fn config_parses_kebab_case_and_rejects_unknown_keys() {
        let cfg: EstimationBoundConfig = toml::from_str(
            "horizons = [1, 2]\nnorm = \"spectral\"\nkb-mode = \"per-pair\"\nhessian = \"diagonal\"\n\
             terminal-basis = \"riccati\"\npair-ratio = 0.5\ntight = true\n",
        )
        .unwrap();
        assert_eq!(cfg.norm, NormKind::Spectral);
        assert_eq!(cfg.kb_mode, KbMode::PerPair);
        assert_eq!(cfg.hessian, HessianKind::Diagonal);
        assert_eq!(cfg.terminal_basis, TerminalBasis::Riccati);
        assert_eq!(cfg.grid_points, 41);
        assert!(toml::from_str::<EstimationBoundConfig>("horizon = [1]\n").is_err());
    }

    #[test]
    fn run_writes_one_row_per_point_and_the_surfaces() {
        let report = small().run(&MpcConfig::default()).unwrap();
        assert_eq!(report.basis, TerminalBasis::OpenLoop);
        let csv = report.csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 1 + 4);
        assert!(lines[1].starts_with("1,0.1,open-loop,frobenius,full,uniform,false,3.341"));
        let surf = report.surfaces_csv();
        assert_eq!(surf.lines().count(), 1 + 11 * 11 - 1);
        assert!(surf.starts_with("x1,x2,kz,kb\n"));
    }

    #[test]
    fn bad_settings_are_errors() {
        let mpc = MpcConfig::default();
        for bad in [
            EstimationBoundConfig {
                horizons: vec![0],
                ..small()
            },
            EstimationBoundConfig {
                fractions: vec![-1.0],
                ..small()
            },
            EstimationBoundConfig {
                pair_ratio: Some(0.0),
                ..small()
            },
            EstimationBoundConfig {
                grid_states: vec![4],
                ..small()
            },
            EstimationBoundConfig {
                terminal_basis: TerminalBasis::OpenLoop,
                ..small()
            },
        ] {
            let mut mpc = mpc.clone();
            if bad.terminal_basis == TerminalBasis::OpenLoop {
                // An unstable model has no U∞.
                mpc.model.a = vec![vec![1.1]];
                mpc.model.b = vec![vec![1.0]];
                mpc.q = vec![1.0];
            }
            assert!(bad.run(&mpc).is_err(), "{bad:?}");
        }
        let mut mpc = mpc;
        mpc.q = vec![1.0, 2.0];
        assert!(small().run(&mpc).is_err());
    }
}
