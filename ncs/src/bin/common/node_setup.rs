//! What the node daemons' binaries share: loading the experiment file, resolving addresses
//! (file, then command-line overrides), the key, the time base, and the exit-code policy.
//!
//! Everything that can be wrong with the configuration is found here, before any socket is
//! opened or thread started, and reported as a [`ConfigProblem`] (exit 78).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use ncs_experiment::{Experiment, Role};
use ncs_protocol::Key;
use ncs_protocol::time::ClockMapping;
use ncs_runtime::ticker::MappingHandle;

/// A configuration problem: printed, then exit 78 (`EX_CONFIG`).
#[derive(Debug)]
pub struct ConfigProblem(pub String);

impl std::fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The exit code for a configuration problem.
pub const EXIT_CONFIG: u8 = ncs_experiment::EXIT_CONFIG as u8;

/// Loads and checks the experiment file.
pub fn load_experiment(path: &Path) -> Result<Experiment, ConfigProblem> {
    Experiment::load(path).map_err(|e| ConfigProblem(e.to_string()))
}

/// The address of `role`: the override if given, else `[nodes.ROLE] address`. A destination
/// (`listen = false`) must have a real port: port 0 only makes sense for binding.
pub fn address(
    exp: &Experiment,
    role: Role,
    override_: Option<SocketAddr>,
    flag: &str,
    listen: bool,
) -> Result<SocketAddr, ConfigProblem> {
    let addr = match override_ {
        Some(addr) => addr,
        None => {
            let text = exp.nodes.node(role).address;
            text.parse().map_err(|_| {
                ConfigProblem(format!(
                    "nodes.{role}.address: expected IP:port, found {text:?}"
                ))
            })?
        }
    };
    if !listen && addr.port() == 0 {
        return Err(ConfigProblem(format!(
            "nodes.{role}.address has port 0 (pick a free port), but this node must send to \
             it: give the address with {flag}"
        )));
    }
    Ok(addr)
}

/// The pre-shared key of `[nodes] key-file`, a path relative to the experiment file's
/// directory unless absolute.
pub fn load_key(exp: &Experiment, experiment_path: &Path) -> Result<Option<Key>, ConfigProblem> {
    let Some(file) = &exp.nodes.key_file else {
        return Ok(None);
    };
    let path: PathBuf = if file.is_absolute() {
        file.clone()
    } else {
        experiment_path
            .parent()
            .unwrap_or(Path::new("."))
            .join(file)
    };
    Key::load(&path)
        .map(Some)
        .map_err(|e| ConfigProblem(format!("nodes.key-file: {e}")))
}

/// The node's time base. The reference node's clock is reference time: the identity, for
/// ever. Any other node needs the clocksync service, which is not wired in yet; until it is,
/// the identity is used, which is exact only when every node runs on this host (they then
/// share `CLOCK_MONOTONIC`), and a warning says so.
pub fn time_base(exp: &Experiment, role: Role) -> anyhow::Result<MappingHandle> {
    if exp.clock.reference != role {
        tracing::warn!(
            reference = %exp.clock.reference,
            this = %role,
            "No clocksync service yet: using this host's monotonic clock as reference time \
             (exact only if the reference node runs on this host)"
        );
    }
    Ok(MappingHandle::new(ClockMapping::IDENTITY)?)
}

/// Prints the bound address as one JSON line on stdout, for launchers that let the kernel
/// pick the port.
pub fn announce(role: Role, listen: SocketAddr) {
    use std::io::Write as _;
    let mut stdout = std::io::stdout().lock();
    let _ = writeln!(stdout, "{{\"node\":\"{role}\",\"listen\":\"{listen}\"}}");
    let _ = stdout.flush();
}
