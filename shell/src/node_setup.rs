//! From the experiment file to a node daemon's configuration: loading the file, resolving
//! addresses (file, then command-line overrides), the key, and the node's time base.
//!
//! Everything that can be wrong with the configuration is found here, before any socket is
//! opened or thread started, and reported as a [`Failure::config`] (exit 78).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use ncs_experiment::{Experiment, Role};
use ncs_protocol::Key;
use ncs_runtime::ticker::TickerError;

use crate::clock_service::{ClockService, MonotonicClock, ServiceConfig, ServiceError};
use crate::exit::{ExitStatus, Failure};
use crate::run::{RunConfig, StartMode};
use crate::time_base::TimeBase;

/// The flags every node binary takes: the experiment file, the out directory and the clock
/// server.
#[derive(clap::Args, Debug, Clone)]
pub struct NodeArgs {
    /// Experiment file (TOML); everything but the flags below comes from it.
    #[arg(long)]
    pub config: PathBuf,
    /// Directory for this node's traces (`<node>-trace.csv`, ...) and `<node>-stats.json`.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub clock: ClockArgs,
}

/// The addresses the sensor and the actuator binaries take: both listen, both talk to the
/// controller, both read or write the plant through its virtual DAQ.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct PlantSideArgs {
    /// Address to listen on (default: this node's `[nodes.ROLE] address`).
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// The controller's address (default: `[nodes.controller] address`).
    #[arg(long)]
    pub controller: Option<SocketAddr>,
    /// The plant's virtual DAQ (default: `[nodes.plant] address`).
    #[arg(long)]
    pub daq: Option<SocketAddr>,
}

/// A node binary's experiment file and key, loaded and checked, with its flags.
#[derive(Debug)]
pub struct NodeSetup {
    /// The experiment.
    pub exp: Experiment,
    /// The pre-shared key of `[nodes] key-file`, if any.
    pub key: Option<Key>,
    role: Role,
    args: NodeArgs,
}

impl NodeSetup {
    /// Where this node sends live telemetry: `to` (a `--telemetry` flag), else `[nodes]
    /// telemetry`, else nowhere (`None`); at `rate_hz` (`--telemetry-rate`), else `[nodes]
    /// telemetry-rate`, else [`crate::telemetry::DEFAULT_RATE_HZ`]. A bad address or rate is
    /// a configuration failure naming the key and the value.
    pub fn telemetry(
        &self,
        to: Option<SocketAddr>,
        rate_hz: Option<f64>,
    ) -> Result<Option<crate::telemetry::TelemetryTarget>, Failure> {
        let to = match (to, &self.exp.nodes.telemetry) {
            (Some(to), _) => to,
            (None, Some(text)) => text.parse::<SocketAddr>().map_err(|e| {
                Failure::config(format!(
                    "{}: [nodes] telemetry = {text:?}: expected IP:PORT ({e})",
                    self.args.config.display()
                ))
            })?,
            (None, None) => return Ok(None),
        };
        let rate_hz = rate_hz
            .or(self.exp.nodes.telemetry_rate)
            .unwrap_or(crate::telemetry::DEFAULT_RATE_HZ);
        if !(rate_hz > 0.0 && rate_hz.is_finite()) {
            return Err(Failure::config(format!(
                "--telemetry-rate {rate_hz}Hz: expected a frequency more than 0Hz"
            )));
        }
        Ok(Some(crate::telemetry::TelemetryTarget { to, rate_hz }))
    }

    /// Loads the experiment file and the key for the node `role`.
    pub fn load(role: Role, args: &NodeArgs) -> Result<Self, Failure> {
        let exp = load_experiment(&args.config)?;
        let key = load_key(&exp, &args.config)?;
        Ok(NodeSetup {
            exp,
            key,
            role,
            args: args.clone(),
        })
    }

    /// The address this node listens on: `flag`'s value, else its `[nodes.ROLE] address`.
    pub fn listen(
        &self,
        flag_value: Option<SocketAddr>,
        flag: &str,
    ) -> Result<SocketAddr, Failure> {
        address(&self.exp, self.role, flag_value, flag, true)
    }

    /// The address of the peer `role`: `flag`'s value, else `[nodes.ROLE] address`.
    pub fn peer(
        &self,
        role: Role,
        flag_value: Option<SocketAddr>,
        flag: &str,
    ) -> Result<SocketAddr, Failure> {
        address(&self.exp, role, flag_value, flag, false)
    }

    /// The run as the file describes it for this node, listening on `listen`.
    pub fn run_config(&self, listen: SocketAddr) -> RunConfig {
        run_config(
            &self.exp,
            self.role,
            listen,
            self.key.clone(),
            &self.args.out,
        )
    }

    /// The node's time base (see [`time_base`]).
    pub fn time_base(&self) -> Result<TimeBase, Failure> {
        time_base(
            &self.exp,
            self.role,
            &self.args.clock,
            self.key.clone(),
            &self.args.out,
        )
        .map_err(Failure::from_error)
    }

    /// Prints the bound address (see [`announce`]).
    pub fn announce(&self, listen: SocketAddr) {
        announce(self.role, listen);
    }
}

/// Loads and checks the experiment file.
pub fn load_experiment(path: &Path) -> Result<Experiment, Failure> {
    Experiment::load(path).map_err(Failure::config)
}

/// The address of `role`: the override if given, else `[nodes.ROLE] address`. A destination
/// (`listen = false`) must have a real port: port 0 only makes sense for binding.
pub fn address(
    exp: &Experiment,
    role: Role,
    override_: Option<SocketAddr>,
    flag: &str,
    listen: bool,
) -> Result<SocketAddr, Failure> {
    let addr = match override_ {
        Some(addr) => addr,
        None => {
            let text = exp.nodes.node(role).address;
            text.parse().map_err(|_| {
                Failure::config(format!(
                    "nodes.{role}.address: expected IP:port, found {text:?}"
                ))
            })?
        }
    };
    if !listen && addr.port() == 0 {
        return Err(Failure::config(format!(
            "nodes.{role}.address has port 0 (pick a free port), but this node must send to \
             it: give the address with {flag}"
        )));
    }
    Ok(addr)
}

/// The pre-shared key of `[nodes] key-file`, a path relative to the experiment file's
/// directory unless absolute.
pub fn load_key(exp: &Experiment, experiment_path: &Path) -> Result<Option<Key>, Failure> {
    exp.load_key(experiment_path).map_err(Failure::config)
}

/// The run as the experiment file describes it for `role`, listening on `listen` and writing
/// into `out_dir`: the node's id, the run id, the key, `[run] period` and `duration`; the node
/// waits for `Start` and asks for no real-time scheduling.
pub fn run_config(
    exp: &Experiment,
    role: Role,
    listen: SocketAddr,
    key: Option<Key>,
    out_dir: &Path,
) -> RunConfig {
    RunConfig {
        node_id: exp.nodes.node(role).id,
        run_id: exp.run.effective_run_id(),
        routes: exp.codec_config(role, None).routes,
        key,
        listen,
        period: exp.run.period,
        duration: Some(exp.run.duration),
        start: StartMode::WaitForStart,
        out_dir: out_dir.to_owned(),
        realtime: Default::default(),
        signals: crate::trace_file::TraceSignals::of_experiment(exp),
    }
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

/// Why the node has no time base.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TimeBaseError {
    /// The clock-sync service did not start or reach a first estimate.
    #[error("synchronising to the reference clock at {server}")]
    Sync {
        /// The reference node's clocksync server.
        server: SocketAddr,
        /// Why.
        #[source]
        source: ServiceError,
    },
    /// The identity mapping was refused (cannot happen with a valid ticker).
    #[error("setting up the identity time base")]
    Mapping(#[from] TickerError),
}

/// A clock server that does not answer, or answers nothing usable, is not available (69); a
/// `[clock]` the client cannot work with is configuration (78).
impl ExitStatus for TimeBaseError {
    fn exit_code(&self) -> u8 {
        match self {
            TimeBaseError::Sync { source, .. } => match source {
                ServiceError::Config(_) | ServiceError::UpdateEvery => crate::exit::EXIT_CONFIG,
                ServiceError::Bind(e) => e.exit_code(),
                ServiceError::Spawn(_) => crate::exit::EXIT_OSERR,
                _ => crate::exit::EXIT_UNAVAILABLE,
            },
            TimeBaseError::Mapping(_) => crate::exit::EXIT_SOFTWARE,
        }
    }
}

/// The node's time base, held by its daemon for the whole run (see [`TimeBase`]).
///
/// The reference node's clock is reference time: the identity, for ever. Any other node runs
/// the clocksync service against `clock.clock_server`, configured by `[clock]` exactly as the
/// virtual-time testbed configures its clients ([`ncs_experiment::ClockSection::client_config`]),
/// and returns only once the first estimate is in the handle: the node must know reference time
/// before a `Start` can reach it (its epoch and the packets' freshness are in reference time).
/// Without a server such a node falls back to the identity with a warning.
pub fn time_base(
    exp: &Experiment,
    role: Role,
    clock: &ClockArgs,
    key: Option<Key>,
    out_dir: &Path,
) -> Result<TimeBase, TimeBaseError> {
    let node = ClockClient {
        name: role.to_string(),
        node_id: exp.nodes.node(role).id,
        is_reference: exp.clock.reference == role,
    };
    client_time_base(exp, &node, clock, key, out_dir)
}

/// Who asks for a time base: the name of its `<name>-clock.json`, the node id its clock
/// requests carry, and whether its clock is the reference.
#[derive(Debug, Clone)]
pub struct ClockClient {
    /// `controller`, `supervisor`, ...
    pub name: String,
    /// The node id of its clock requests.
    pub node_id: u16,
    /// Its clock is reference time (`[clock] reference`).
    pub is_reference: bool,
}

/// [`time_base`] for any node, also one that is not one of the loop's four roles (the
/// supervisor node).
pub fn client_time_base(
    exp: &Experiment,
    node: &ClockClient,
    clock: &ClockArgs,
    key: Option<Key>,
    out_dir: &Path,
) -> Result<TimeBase, TimeBaseError> {
    if node.is_reference {
        let fixed = serde_json::json!({"source": "reference", "uncertainty-ns": 0.0});
        return Ok(TimeBase::fixed(&node.name, out_dir.to_owned(), fixed)?);
    }
    let Some(server) = clock.clock_server else {
        tracing::warn!(
            reference = %exp.clock.reference,
            this = %node.name,
            "No --clock-server: using this host's monotonic clock as reference time \
             (exact only if the reference node runs on this host)"
        );
        let fixed = serde_json::json!({"source": "assumed-identity"});
        return Ok(TimeBase::fixed(&node.name, out_dir.to_owned(), fixed)?);
    };
    let mut config = ServiceConfig::new(server, exp.clock.client_config());
    config.key = key;
    config.node_id = node.node_id;
    let service = ClockService::start(config, MonotonicClock)
        .map_err(|source| TimeBaseError::Sync { server, source })?;
    let snapshot = service.snapshot();
    tracing::info!(
        %server,
        uncertainty_ns = snapshot.uncertainty_ns,
        offset_ns = snapshot.offset_ns,
        rate_error_ppm = snapshot.rate_error_ppm,
        "Synchronised to the reference clock"
    );
    Ok(TimeBase::synchronised(
        &node.name,
        out_dir.to_owned(),
        service,
    ))
}

/// Prints the bound address as one JSON line on stdout, for launchers that let the kernel
/// pick the port.
pub fn announce(role: Role, listen: SocketAddr) {
    use std::io::Write as _;
    let mut stdout = std::io::stdout().lock();
    let _ = writeln!(stdout, "{{\"node\":\"{role}\",\"listen\":\"{listen}\"}}");
    let _ = stdout.flush();
}
