//! The run root: the directory that holds a host's run directories (`NCS_RUN_ROOT`, else
//! `runs/`), and the web service's store in it.
//!
//! One rule for every program that needs the store (`ncs-web serve`, `ncs-web user`,
//! `ncs sim --serve`, `scripts/run-local.sh --web`), so that the users added once are the
//! ones every run's service knows. `--db PATH` always overrides it.

use std::path::PathBuf;

/// The environment variable naming the run root.
pub const RUN_ROOT_VAR: &str = "NCS_RUN_ROOT";

/// The environment variable naming the web service's store.
pub const WEB_DB_VAR: &str = "NCS_WEB_DB";

/// The store's file name in the run root.
pub const WEB_STORE: &str = "web.sqlite";

/// The run root: `NCS_RUN_ROOT` when set and not empty, else `runs` (relative to the working
/// directory).
pub fn run_root() -> PathBuf {
    non_empty_var(RUN_ROOT_VAR).unwrap_or_else(|| PathBuf::from("runs"))
}

/// The web service's store when no `--db` is given: `NCS_WEB_DB` when set and not empty,
/// else `<run root>/web.sqlite`.
pub fn default_web_store() -> PathBuf {
    non_empty_var(WEB_DB_VAR).unwrap_or_else(|| run_root().join(WEB_STORE))
}

fn non_empty_var(name: &str) -> Option<PathBuf> {
    std::env::var_os(name)
        .filter(|value| !value.is_empty())
        .map(PathBuf::from)
}
