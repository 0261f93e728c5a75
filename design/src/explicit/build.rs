//! An explicit MPC from its design: the exploration of the box, then the tree (thesis App. B).

use ncs_control::mpc::explicit::{ExplicitMpc, ParametricQp};

use super::exploration::{
    ExplorationError, ExplorationSettings, ExplorationStats, Partition, explore,
};
use super::tree_build::{TreeError, TreeStats, build_tree};

/// Why an explicit controller could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum BuildError {
    /// The exploration.
    #[error("exploration: {0}")]
    Exploration(#[from] ExplorationError),
    /// The tree.
    #[error("tree: {0}")]
    Tree(#[from] TreeError),
}

/// What a build took, for reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BuildStats {
    /// The exploration's counters.
    pub exploration: ExplorationStats,
    /// The tree's counters.
    pub tree: TreeStats,
    /// Unique facet hyperplanes over all regions (box faces excluded).
    pub facet_hyperplanes: usize,
}

/// Explores `qp` over the box and builds the tree with at most `leaf_regions` per leaf.
pub fn build(
    qp: &ParametricQp,
    settings: &ExplorationSettings,
    leaf_regions: usize,
) -> Result<(ExplicitMpc, BuildStats), BuildError> {
    let partition = explore(qp, settings)?;
    from_partition(partition, qp.problem().horizon(), leaf_regions)
}

/// The tree for an explored partition.
pub fn from_partition(
    partition: Partition,
    horizon: usize,
    leaf_regions: usize,
) -> Result<(ExplicitMpc, BuildStats), BuildError> {
    let (tree, tree_stats) = build_tree(&partition, leaf_regions)?;
    let stats = BuildStats {
        exploration: partition.stats,
        tree: tree_stats,
        facet_hyperplanes: tree_stats.facet_hyperplanes,
    };
    Ok((
        ExplicitMpc {
            fingerprint: partition.fingerprint,
            states: partition.box_half_width.len(),
            variables: partition.variables,
            plan_len: partition.plan_len,
            horizon,
            box_half_width: partition.box_half_width,
            leaf_regions,
            regions: partition.regions,
            tree,
        },
        stats,
    ))
}
