//! Explicit MPC offline (thesis App. B): the multi-parametric exploration of the normalised
//! state box and the binary search tree over the regions found, for the online lookup of
//! [`ncs_control::mpc::explicit`].
//!
//! ```no_run
//! use ncs_control::mpc::MpcConfig;
//! use ncs_control::mpc::explicit::ParametricQp;
//! use ncs_design::explicit::{ExplorationSettings, build};
//! let (model, design) = MpcConfig::default().design().unwrap();
//! let qp = ParametricQp::new(&model, &design).unwrap();
//! let (ctrl, _stats) = build(&qp, &ExplorationSettings::default(), 100).unwrap();
//! std::fs::write("tree.txt", ctrl.to_text()).unwrap();
//! ```
//!
//! | module | thesis / reference | what |
//! |---|---|---|
//! | [`lp`] | App. B.3 (the LPs cddlib solved) | a dense primal active-set LP solver for the small polyhedra |
//! | [`exploration`] | App. B.2 | the mpQP exploration of the box by facet crossing, KKT-verified |
//! | [`tree_build`] | App. B.3, Table B.1 | the tree with at most `N` regions per leaf |
//! | [`mod@build`] | — | exploration then tree: an [`ncs_control::mpc::explicit::ExplicitMpc`] |

pub mod build;
pub mod exploration;
pub mod lp;
pub mod tree_build;

#[cfg(test)]
mod tests;

pub use build::{BuildError, BuildStats, build, from_partition};
pub use exploration::{
    ExplorationError, ExplorationSettings, ExplorationStats, Partition, explore,
};
pub use tree_build::{TreeError, TreeStats, build_tree};
