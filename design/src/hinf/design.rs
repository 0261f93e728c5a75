//! The whole design run of `ncs design hinf`: analysis of a given gain (Theorem 1), synthesis
//! (Theorem 2 + CCL, certified by Theorem 1), and the delay-free lower bound V5.

use nalgebra::DMatrix;
use serde::Serialize;

use super::HinfError;
use super::analysis::{AnalysisOptions, AnalysisResult, Certificate, guaranteed_gamma};
use super::config::{HinfDesignConfig, expect_shape, matrix};
use super::gains::{GainSource, HinfGains};
use super::model::AugmentedModel;
use super::norms::{Time, hinf_norm};
use super::synthesis::{SynthesisOptions, SynthesisResult, synthesize};
use crate::sdp::SolverOptions;

/// Theorem 1 at the configured gain.
#[derive(Debug, Clone, Serialize)]
pub struct GivenGain {
    /// The gain.
    pub gain: Vec<Vec<f64>>,
    /// Its Theorem-1 result.
    pub analysis: AnalysisResult,
    /// Delay-free H∞ norm of the nominal closed loop (V5: a heuristic lower bound).
    pub delay_free_norm: Option<f64>,
}

/// The best certified gain of the run.
#[derive(Debug, Clone, Serialize)]
pub struct BestGain {
    /// `K = [K1 K2]`.
    pub gain: Vec<Vec<f64>>,
    /// Certified γ.
    pub gamma: f64,
    /// Where it came from.
    pub source: GainSource,
    /// Delay-free H∞ norm of its nominal closed loop (V5).
    pub delay_free_norm: Option<f64>,
}

/// The JSON report of a design run.
#[derive(Debug, Clone, Serialize)]
pub struct DesignReport {
    /// `τ1` in ms.
    pub tau1_ms: f64,
    /// `τ2` in ms.
    pub tau2_ms: f64,
    /// Plant order.
    pub n_plant: usize,
    /// Augmented order `n`.
    pub n: usize,
    /// Exogenous inputs `q`.
    pub q: usize,
    /// Vertices of the polytope (1 without polytopic uncertainty).
    pub vertices: usize,
    /// Whether any uncertainty is present.
    pub robust: bool,
    /// Theorem 1 at the configured gain.
    pub given: Option<GivenGain>,
    /// Theorem 2 + CCL.
    pub synthesis: Option<SynthesisResult>,
    /// The best certified gain (smaller γ of the two).
    pub best: Option<BestGain>,
    #[serde(skip)]
    network: (f64, u32),
}

impl DesignReport {
    /// The gains file for the best certified gain.
    pub fn gains(&self) -> Option<HinfGains> {
        let best = self.best.as_ref()?;
        let (k1, k2) = HinfGains::split(&best.gain, self.n_plant);
        Some(HinfGains {
            k1,
            k2,
            gamma: best.gamma,
            source: best.source,
            tau1_ms: self.tau1_ms,
            tau2_ms: self.tau2_ms,
            period_ms: self.network.0,
            max_consecutive_dropouts: self.network.1,
            robust: self.robust,
        })
    }
}

fn delay_free_norm(model: &AugmentedModel, k: &DMatrix<f64>) -> Option<f64> {
    let v = &model.vertices[0];
    let a = &v.a + &v.b * k;
    let c = &v.c + &v.d * k;
    let d = DMatrix::zeros(c.nrows(), v.b_omega.ncols());
    hinf_norm(&a, &v.b_omega, &c, &d, Time::Continuous)
}

/// Runs the configured analysis and synthesis.
pub fn design(cfg: &HinfDesignConfig) -> Result<DesignReport, HinfError> {
    cfg.check()?;
    let model = AugmentedModel::from_config(cfg)?;
    let analysis = AnalysisOptions {
        solver: SolverOptions {
            margin: cfg.solver.margin,
            max_iterations: cfg.solver.max_iterations,
        },
        gamma_max: cfg.analysis.gamma_max,
        bisection_tolerance: cfg.analysis.bisection_tolerance,
        time_scaling: cfg.solver.time_scaling,
    };
    let given = match &cfg.analysis.gain {
        None => None,
        Some(rows) => {
            let k = matrix("analysis.gain", rows)?;
            expect_shape("analysis.gain", &k, model.m(), model.n())?;
            Some(GivenGain {
                gain: rows.clone(),
                analysis: guaranteed_gamma(&model, &k, &analysis),
                delay_free_norm: delay_free_norm(&model, &k),
            })
        }
    };
    let given_k = match &cfg.analysis.gain {
        Some(rows) => Some(matrix("analysis.gain", rows)?),
        None => None,
    };
    let seed = given_k.as_ref().zip(
        given
            .as_ref()
            .filter(|g| g.analysis.certificate == Certificate::Certified)
            .and_then(|g| g.analysis.gamma),
    );
    let synthesis = cfg.synthesis.enabled.then(|| {
        synthesize(
            &model,
            &SynthesisOptions {
                analysis,
                max_iterations: cfg.synthesis.max_iterations,
                max_targets: cfg.synthesis.max_targets,
                initial_target: cfg.synthesis.initial_target,
                target_tolerance: cfg.synthesis.target_tolerance,
            },
            seed,
        )
    });
    let mut best: Option<BestGain> = None;
    if let Some(s) = synthesis.as_ref().and_then(|s| s.best.as_ref()) {
        best = Some(BestGain {
            gain: s.gain.clone(),
            gamma: s.gamma,
            source: GainSource::Designed,
            delay_free_norm: None,
        });
    }
    if let Some(g) = &given
        && g.analysis.certificate == Certificate::Certified
        && let Some(gamma) = g.analysis.gamma
        && best.as_ref().is_none_or(|b| gamma < b.gamma)
    {
        best = Some(BestGain {
            gain: g.gain.clone(),
            gamma,
            source: GainSource::Given,
            delay_free_norm: None,
        });
    }
    if let Some(b) = &mut best {
        let k = DMatrix::from_fn(b.gain.len(), model.n(), |i, j| b.gain[i][j]);
        b.delay_free_norm = delay_free_norm(&model, &k);
    }
    Ok(DesignReport {
        tau1_ms: model.delay.tau1 * 1e3,
        tau2_ms: model.delay.tau2 * 1e3,
        n_plant: model.n_plant,
        n: model.n(),
        q: model.q(),
        vertices: model.vertices.len(),
        robust: model.is_uncertain(),
        given,
        synthesis,
        best,
        network: (cfg.network.period_ms, cfg.network.max_consecutive_dropouts),
    })
}
