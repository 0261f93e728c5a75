//! What the node daemons' binaries share: loading the experiment file, resolving addresses
//! (file, then command-line overrides), the key, the time base, and the exit-code policy.
//!
//! Everything that can be wrong with the configuration is found here, before any socket is
//! opened or thread started, and reported as a [`ConfigProblem`] (exit 78).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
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
    exp.load_key(experiment_path).map_err(ConfigProblem)
}

/// The `--clock-server` flag every node binary takes.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct ClockArgs {
    /// The reference node's clocksync server (`clocksync serve` on the reference node's host,
    /// e.g. 10.0.0.4:7010). A node that is not `[clock] reference` synchronises to it before
    /// it listens; without it such a node uses this host's monotonic clock as reference time
    /// (exact only when the reference node runs on this host). Ignored on the reference node.
    #[arg(long, value_name = "ADDR")]
    pub clock_server: Option<SocketAddr>,
}

/// Keeps the node's clock-sync service running; when dropped (at the end of the daemon's
/// `run`), stops it and records its quality: `clock-sync` in `<role>-stats.json` (the
/// report reads `clock-sync.uncertainty-ns` there) and the whole snapshot in
/// `<role>-clock.json`, both in the node's out directory.
#[derive(Debug)]
pub struct ClockSync {
    role: Role,
    out_dir: PathBuf,
    service: Option<clocksync::ClockService>,
    /// What to record when there is no service.
    fixed: Option<serde_json::Value>,
    /// The first estimate's snapshot, recorded as `initial` beside the final one so that a
    /// report can show how the periodic re-fit moved the bound.
    initial: Option<serde_json::Value>,
}

impl ClockSync {
    fn record(&self, snapshot: serde_json::Value) {
        let clock_file = self.out_dir.join(format!("{}-clock.json", self.role));
        let text = match serde_json::to_string_pretty(&snapshot) {
            Ok(text) => text + "\n",
            Err(error) => {
                tracing::warn!(%error, "Could not serialise the clock-sync snapshot");
                return;
            }
        };
        // The daemon owns its out directory: a node that failed before creating it leaves
        // nothing behind.
        if !self.out_dir.is_dir() {
            return;
        }
        if let Err(error) = std::fs::write(&clock_file, text) {
            tracing::warn!(%error, file = %clock_file.display(), "Could not write the clock-sync snapshot");
        }
        // The daemon has written its stats by now; add the snapshot to them.
        let stats_file = self.out_dir.join(format!("{}-stats.json", self.role));
        let Ok(text) = std::fs::read_to_string(&stats_file) else {
            return;
        };
        let mut stats: serde_json::Value = match serde_json::from_str(&text) {
            Ok(stats) => stats,
            Err(error) => {
                tracing::warn!(%error, file = %stats_file.display(), "Stats are not JSON; clock-sync not added");
                return;
            }
        };
        let Some(object) = stats.as_object_mut() else {
            return;
        };
        object.insert("clock-sync".into(), snapshot);
        let temporary = stats_file.with_extension("json.tmp");
        let written = serde_json::to_string_pretty(&stats)
            .map_err(std::io::Error::other)
            .and_then(|text| std::fs::write(&temporary, text + "\n"))
            .and_then(|()| std::fs::rename(&temporary, &stats_file));
        if let Err(error) = written {
            tracing::warn!(%error, file = %stats_file.display(), "Could not add clock-sync to the stats");
        }
    }
}

impl Drop for ClockSync {
    fn drop(&mut self) {
        let snapshot = match self.service.take() {
            Some(service) => serde_json::to_value(service.stop()),
            None => Ok(self.fixed.take().unwrap_or(serde_json::Value::Null)),
        };
        match snapshot {
            Ok(mut snapshot) => {
                if let (Some(initial), Some(object)) =
                    (self.initial.take(), snapshot.as_object_mut())
                {
                    object.insert("initial".into(), initial);
                }
                self.record(snapshot)
            }
            Err(error) => tracing::warn!(%error, "Could not serialise the clock-sync snapshot"),
        }
    }
}

/// The node's time base, and the guard that keeps it synchronised (hold it until the daemon
/// has finished; see [`ClockSync`]).
///
/// The reference node's clock is reference time: the identity, for ever. Any other node runs
/// the clocksync service against `clock.clock_server`, configured by `[clock]` exactly as the
/// virtual-time testbed configures its clients (`ncs_testbed::engine::client_config`), and
/// returns only once the first estimate is in the handle: the node must know reference time
/// before a `Start` can reach it (its epoch and the packets' freshness are in reference time).
/// Without a server such a node falls back to the identity with a warning.
pub fn time_base(
    exp: &Experiment,
    role: Role,
    clock: &ClockArgs,
    key: Option<Key>,
    out_dir: &Path,
) -> anyhow::Result<(MappingHandle, ClockSync)> {
    let mut guard = ClockSync {
        role,
        out_dir: out_dir.to_owned(),
        service: None,
        fixed: None,
        initial: None,
    };
    if exp.clock.reference == role {
        guard.fixed = Some(serde_json::json!({"source": "reference", "uncertainty-ns": 0.0}));
        return Ok((MappingHandle::new(ClockMapping::IDENTITY)?, guard));
    }
    let Some(server) = clock.clock_server else {
        tracing::warn!(
            reference = %exp.clock.reference,
            this = %role,
            "No --clock-server: using this host's monotonic clock as reference time \
             (exact only if the reference node runs on this host)"
        );
        guard.fixed = Some(serde_json::json!({"source": "assumed-identity"}));
        return Ok((MappingHandle::new(ClockMapping::IDENTITY)?, guard));
    };
    let mut config =
        clocksync::ServiceConfig::new(server, ncs_testbed::engine::client_config(&exp.clock));
    config.key = key;
    config.node_id = exp.nodes.node(role).id;
    let service = clocksync::ClockService::start(config, clocksync::service::MonotonicClock)
        .with_context(|| format!("synchronising to the reference clock at {server}"))?;
    let snapshot = service.snapshot();
    guard.initial = serde_json::to_value(&snapshot).ok();
    tracing::info!(
        %server,
        uncertainty_ns = snapshot.uncertainty_ns,
        offset_ns = snapshot.offset_ns,
        rate_error_ppm = snapshot.rate_error_ppm,
        "Synchronised to the reference clock"
    );
    let handle = service.handle();
    guard.service = Some(service);
    Ok((handle, guard))
}

/// Prints the bound address as one JSON line on stdout, for launchers that let the kernel
/// pick the port.
pub fn announce(role: Role, listen: SocketAddr) {
    use std::io::Write as _;
    let mut stdout = std::io::stdout().lock();
    let _ = writeln!(stdout, "{{\"node\":\"{role}\",\"listen\":\"{listen}\"}}");
    let _ = stdout.flush();
}
