//! A daemon's run: what every node is told about it, when it starts and how it ended. One
//! vocabulary for every node, so that the stats files (`ended-by`) and the launchers read the
//! same words from each.

use std::net::SocketAddr;
use std::path::PathBuf;

use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{CodecConfig, Key, Routes};
use ncs_runtime::process::RealtimeRequest;
use serde::Serialize;

/// When the run starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartMode {
    /// Wait for a `Start { epoch, period }` run-control packet (the normal case).
    WaitForStart,
    /// Start at this epoch without waiting (tests, or a node that joins a running loop).
    At(RefTime),
}

impl StartMode {
    /// The epoch the run starts from: the configured one if the node's `start` takes it (a
    /// refusal is logged and ends the run before it starts), or the one `wait` receives in a
    /// `Start`; `None` when there is none (a `Stop` or a signal came first).
    pub fn epoch<T, E: std::fmt::Display>(
        self,
        start: impl FnOnce(RefTime) -> Result<T, E>,
        wait: impl FnOnce() -> Option<RefTime>,
    ) -> Option<RefTime> {
        match self {
            StartMode::At(epoch) => match start(epoch) {
                Ok(_) => Some(epoch),
                Err(error) => {
                    tracing::warn!(%error, "Configured start refused");
                    None
                }
            },
            StartMode::WaitForStart => wait(),
        }
    }
}

/// How the run ended (`ended-by` in every node's stats file).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunEnd {
    /// A `Stop` command.
    Stop,
    /// The configured duration elapsed.
    Duration,
    /// SIGINT or SIGTERM (`ncs_shell::signal`).
    Signal,
    /// `Stop` arrived before `Start`.
    StoppedBeforeStart,
}

/// What every node daemon is told about its run, as plain values (a binary builds it from the
/// experiment file with [`crate::node_setup::run_config`]); each daemon's own config adds its
/// peers and its section of the file.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// This node's id (sender of every packet).
    pub node_id: u16,
    /// The run id; packets and run control of other runs are refused.
    pub run_id: u32,
    /// Pre-shared key; without it packets are neither tagged nor checked.
    pub key: Option<Key>,
    /// Where the node's packets go and whom it takes each kind from
    /// (`ncs_experiment::NodesSection::routes`).
    pub routes: Routes,
    /// Address to listen on (run control, and the node's own traffic).
    pub listen: SocketAddr,
    /// The run's control period h (`[run] period`); a `Start` with another period is refused.
    pub period: TimeDelta,
    /// End the run this long after the epoch (`None`: only on `Stop`).
    pub duration: Option<TimeDelta>,
    /// When to start.
    pub start: StartMode,
    /// Directory for the traces and the stats file (created if missing).
    pub out_dir: PathBuf,
    /// Real-time scheduling for the tick (or serving) thread.
    pub realtime: RealtimeRequest,
    /// The plant's signals, labelling the traces' numbered columns (none: plain names).
    pub signals: crate::trace_file::TraceSignals,
}

impl RunConfig {
    /// The node's codec configuration: its id, the run, its routes, and the key when there is
    /// one.
    pub fn codec_config(&self) -> CodecConfig {
        let config = CodecConfig::new(self.node_id, self.run_id).with_routes(self.routes.clone());
        match &self.key {
            Some(key) => config.with_key(key.clone()),
            None => config,
        }
    }
}
