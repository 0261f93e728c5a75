//! Robust H∞ output tracking over a network: the LMI design tool of the paper
//! (`seeds/001`, specification in `reference/paper-hinf-tracking.md`).
//!
//! Why LMIs: the controller `u = K1 x_p(i_k h) + K2 x_r(i_k h)` sees the plant through a
//! sawtooth input delay `τ(t) ∈ [τ1, τ2]` that lumps network delay and up to `d` consecutive
//! dropouts. A Lyapunov–Krasovskii functional turns "stable with L2 gain below γ from
//! `ω = [w; r]` to the tracking error `e = y_p − y_r` for *every* such delay" into linear matrix
//! inequalities, which an SDP solver decides. The answer is a certificate, not a simulation.
//!
//! | module | paper / reference | what |
//! |---|---|---|
//! | [`config`] | — | the `[hinf]` table |
//! | [`model`] | (1)–(4), §1 | augmented model, `[τ1, τ2]`, uncertainty, time scaling |
//! | [`sdp`] | §5 | LMIs as affine builders over clarabel's PSD cones, eigenvalue verification |
//! | [`analysis`] | Theorem 1, §3 | the minimum certified γ of a given gain |
//! | [`synthesis`] | Theorem 2, CCL, §4 | a gain and its γ, certified by Theorem 1 |
//! | [`norms`] | — | delay-free Lyapunov and bounded-real checks (tests, lower bound V5) |
//! | [`gains`] | — | the design's TOML (read by the `hinf` strategy) and JSON report |
//! | [`feedback`] | (3), §1.5 | the `hinf` strategy's sans-IO law on the newest sample |
//!
//! ```no_run
//! use ncs_control::hinf::{HinfDesignConfig, design};
//! let cfg: HinfDesignConfig = toml::from_str(&std::fs::read_to_string("hinf.toml")?)?;
//! let report = design(&cfg)?;
//! if let Some(best) = &report.best {
//!     println!("K = {:?}, gamma = {}", best.gain, best.gamma);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! Everything here is deterministic and free of I/O; the `ncs design hinf` command reads the
//! file and writes the outputs.

pub mod analysis;
mod blocks;
pub mod config;
pub mod design;
pub mod feedback;
pub mod gains;
pub mod model;
pub mod norms;
pub mod sdp;
pub mod synthesis;

pub use config::HinfDesignConfig;
pub use design::{DesignReport, design};
pub use feedback::{FeedbackModel, HinfCounters, HinfFeedback};
pub use gains::HinfGains;

/// Errors of the design tool.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HinfError {
    /// A key of the `[hinf]` table has a value of the wrong shape or range.
    #[error("hinf.{key}: expected {expected}")]
    Config {
        /// The key, relative to `[hinf]`.
        key: String,
        /// What was expected.
        expected: String,
    },
}

impl HinfError {
    pub(crate) fn config(key: &str, expected: impl Into<String>) -> Self {
        Self::Config {
            key: key.to_string(),
            expected: expected.into(),
        }
    }
}
