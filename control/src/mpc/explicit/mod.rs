//! Explicit MPC (thesis §4.5 and App. B): the regulator QP of [`super::condensed`] solved
//! offline for every state of the normalised box, stored as a binary search tree, and
//! evaluated online by point location plus an affine law, as an alternative to the online
//! QP of [`super::qp`].
//!
//! Why keep both: the online QP is exact for any state and cheap enough here (reference §3.9
//! item 8); the explicit law has a fixed worst-case cost and no iteration cap, and is what the
//! thesis ran on its 2004 hardware. Both solve the same [`super::condensed::CondensedMpc`]
//! for the same design, so a test can demand the same plan from both.
//!
//! ```no_run
//! use ncs_control::mpc::MpcConfig;
//! use ncs_control::mpc::explicit::{ExplicitMpc, ExplorationSettings, ParametricQp};
//! let (model, design) = MpcConfig::default().design().unwrap();
//! let qp = ParametricQp::new(&model, &design).unwrap();
//! let (ctrl, _stats) = ExplicitMpc::build(&qp, &ExplorationSettings::default(), 100).unwrap();
//! std::fs::write("tree.txt", ctrl.to_text()).unwrap();
//! let mut plan = vec![0.0; ctrl.plan_len];
//! let hit = ctrl.lookup(&[0.01, 0.0, 0.0, 0.0], &mut plan).unwrap(); // normalised state
//! ```
//!
//! | module | thesis / reference | what |
//! |---|---|---|
//! | [`lp`] | App. B.3 (the LPs cddlib solved) | a dense primal active-set LP solver for the small polyhedra |
//! | [`region`] | Thm B.1, (B.9) | a critical region: active set, polyhedron, affine law of the whole plan |
//! | [`exploration`] | App. B.2 | the mpQP exploration of the box by facet crossing, KKT-verified |
//! | [`tree`] | App. B.3, Table B.1 | the binary search tree with at most `N` regions per leaf |
//! | [`lookup`] | App. B.4, Table B.4 | the online point location and law evaluation, allocation free |
//! | [`mod@file`] | Table B.2 | the versioned text file of the tree, typed parse errors |

pub mod exploration;
pub mod file;
pub mod lookup;
pub mod lp;
pub mod region;
pub mod tree;

#[cfg(test)]
mod tests;

pub use exploration::{ExplorationError, ExplorationSettings, ExplorationStats, ParametricQp};
pub use file::FileError;
pub use lookup::{BuildError, BuildStats, ExplicitMpc, Hit, LookupError};
