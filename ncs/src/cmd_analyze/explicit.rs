//! `ncs analyze explicit FILE [--out TREE] [--leaf-regions N] [--feasible-only]`: the explicit
//! MPC of the file's `[controller.mpc]` (thesis App. B): explores the multi-parametric QP over
//! the normalised box, builds the binary search tree with at most `N` regions per leaf, prints
//! its complexity (regions, hyperplanes, nodes, depth, build times) and, with `--out`, writes
//! the tree file. `--feasible-only` explores only where the soft state bounds hold without
//! slack, the hard-constrained problem the thesis partitioned. See `docs/mpc-explicit.md`.

use std::path::Path;
use std::process::ExitCode;

use ncs_control::mpc::explicit::ParametricQp;
use ncs_design::explicit::{ExplorationSettings, explore, from_partition};
use ncs_experiment::{EXIT_CONFIG, Experiment};

/// sysexits `CANTCREAT`: the output file could not be written.
const EXIT_CANTCREAT: u8 = 73;
/// sysexits `SOFTWARE`: the exploration or the tree build failed.
const EXIT_SOFTWARE: u8 = 70;

/// Runs the command.
pub fn run(file: &Path, out: Option<&Path>, leaf_regions: usize, feasible_only: bool) -> ExitCode {
    let exp = match Experiment::load(file) {
        Ok(exp) => exp,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    let qp = match exp
        .controller
        .mpc
        .design()
        .map_err(|e| e.to_string())
        .and_then(|(model, design)| ParametricQp::new(&model, &design).map_err(|e| e.to_string()))
    {
        Ok(qp) => qp,
        Err(e) => {
            eprintln!("{}: [controller.mpc]: {e}", file.display());
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    if leaf_regions == 0 {
        eprintln!("ncs analyze explicit: --leaf-regions must be at least 1");
        return ExitCode::from(ncs_shell::exit::EXIT_USAGE);
    }
    let settings = ExplorationSettings {
        feasible_only,
        ..ExplorationSettings::default()
    };
    // The shell owns the clock; the library never reads it.
    let start = std::time::Instant::now();
    let partition = match explore(&qp, &settings) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("ncs analyze explicit: exploration failed: {e}");
            return ExitCode::from(EXIT_SOFTWARE);
        }
    };
    let explored = start.elapsed();
    let horizon = qp.problem().horizon();
    let (ctrl, stats) = match from_partition(partition, horizon, leaf_regions) {
        Ok(v) => v,
        Err(e) => {
            eprintln!("ncs analyze explicit: {e}");
            return ExitCode::from(EXIT_SOFTWARE);
        }
    };
    let built = start.elapsed() - explored;
    let e = stats.exploration;
    ncs_shell::outln!(
        "horizon {horizon}, states {}, plan {}",
        ctrl.states,
        ctrl.plan_len
    );
    ncs_shell::outln!("regions {}", ctrl.regions.len());
    ncs_shell::outln!("facet hyperplanes {}", stats.facet_hyperplanes);
    ncs_shell::outln!(
        "tree: nodes {}, hyperplanes {}, depth {}, largest leaf {} (N = {leaf_regions})",
        ctrl.nodes(),
        ctrl.tree_hyperplanes(),
        ctrl.depth(),
        ctrl.tree.largest_leaf()
    );
    ncs_shell::outln!(
        "time: exploration {:.3} s, tree {:.3} s",
        explored.as_secs_f64(),
        built.as_secs_f64()
    );
    ncs_shell::outln!(
        "exploration: qp solves {}, lps {}, facets crossed {}, outside feasible {}, dropped (thin {}, kkt {}, lp {}, qp {}), found by sampling {}, uncovered samples {}",
        e.qp_solves,
        e.lps,
        e.facets_crossed,
        e.outside_feasible,
        e.thin_regions,
        e.kkt_rejected,
        e.lp_failures,
        e.qp_failures,
        e.found_by_sampling,
        e.uncovered_samples
    );
    if let Some(path) = out {
        if let Err(err) = std::fs::write(path, ctrl.to_text()) {
            eprintln!(
                "ncs analyze explicit: cannot write {}: {err}",
                path.display()
            );
            return ExitCode::from(EXIT_CANTCREAT);
        }
        ncs_shell::outln!("wrote {}", path.display());
    }
    ExitCode::SUCCESS
}
