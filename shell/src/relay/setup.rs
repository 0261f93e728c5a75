//! The relay daemon's set-up: its flags, the flows from the experiment file or from ad hoc
//! impairment flags (every value checked under its flag's or key's name before anything is
//! bound), the `tc` translation, and the serving loop with reload and the stats file.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Duration;

use clap::{Args, ValueEnum};
use ncs_experiment::{Experiment, PathConfig, Role};
use ncs_protocol::time::TimeDelta;
use netem_relay::units::{Probability, Rate, Span, parse_for_key};
use netem_relay::{HeldLimit, Profile, ScheduleConfig};

use super::config::{FlowConfig, Hop, JuggleConfig, PathImpairment, RelayConfig};
use super::control_access::{ControlAccess, ControlToken};
use super::running::Relay;
use crate::exit::Failure;
use crate::io_error::{IoError, create_error, io_error};
use crate::{realtime, signal};

/// Name of the stats file in `--out`.
pub const STATS_FILE: &str = "relay-stats.json";

/// `netem-relay tc`: the file's `[network]` as kernel netem commands.
#[derive(Args, Debug)]
pub struct TcArgs {
    /// Experiment file.
    #[arg(long)]
    pub config: PathBuf,
    /// Network device the commands name.
    #[arg(long, default_value = "eth0")]
    pub dev: String,
    /// Which direction(s).
    #[arg(long, value_enum, default_value_t = FlowChoice::Both)]
    pub flow: FlowChoice,
    /// UDP port the uplink's packets go to (default: the controller's port in `[nodes]`).
    #[arg(long, value_name = "PORT")]
    pub uplink_port: Option<u16>,
    /// UDP port the downlink's packets go to (default: the actuator's port in `[nodes]`).
    #[arg(long, value_name = "PORT")]
    pub downlink_port: Option<u16>,
    /// Shape every packet the device sends (one root netem) instead of only the loop's.
    #[arg(long)]
    pub unfiltered: bool,
}

/// Which `[network]` direction(s) a relay carries.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum FlowChoice {
    /// Sensor to controller.
    Uplink,
    /// Controller to actuator.
    Downlink,
    /// Both, one flow each.
    Both,
    /// Controller to the supervisor node (the servo's state), over `[network.supervisor]`
    /// both ways.
    SupervisorState,
    /// Supervisor node to controller (the supervisory commands; their acknowledgements come
    /// back on the reverse path), over `[network.supervisor]` both ways.
    SupervisorCommands,
}

impl FlowChoice {
    /// One of the supervisor link's two flows.
    fn is_supervisor(self) -> bool {
        matches!(self, Self::SupervisorState | Self::SupervisorCommands)
    }
}

/// Which of the two juggling hops this relay is.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum HopChoice {
    /// The first hop.
    A,
    /// The second hop.
    B,
}

/// The relay's flags: where its flows come from and how it runs.
#[derive(Args, Debug)]
pub struct RunArgs {
    /// Experiment file: flows from its `[network]` section.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Which `[network]` direction(s) to relay (with --config).
    #[arg(long, value_enum, default_value_t = FlowChoice::Both)]
    pub flow: FlowChoice,
    /// Directory for `relay-stats.json`, written on exit (created, with the file, at start:
    /// exit 73 when it cannot be).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Listen address (one flow).
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Forward address (one flow).
    #[arg(long)]
    pub forward: Option<SocketAddr>,
    /// Uplink listen address (--flow both).
    #[arg(long)]
    pub uplink_listen: Option<SocketAddr>,
    /// Uplink forward address (--flow both; default: the controller's).
    #[arg(long)]
    pub uplink_forward: Option<SocketAddr>,
    /// Downlink listen address (--flow both).
    #[arg(long)]
    pub downlink_listen: Option<SocketAddr>,
    /// Downlink forward address (--flow both; default: the actuator's).
    #[arg(long)]
    pub downlink_forward: Option<SocketAddr>,
    /// Seed (default: `[run] seed`, or 1 ad hoc).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Which juggling hop this is.
    #[arg(long, value_enum, default_value_t = HopChoice::A)]
    pub hop: HopChoice,
    /// This hop's juggling socket.
    #[arg(long)]
    pub juggle_bind: Option<SocketAddr>,
    /// The other hop's juggling socket; hop packets from any other address are dropped.
    #[arg(long)]
    pub peer: Option<SocketAddr>,
    /// HTTP control endpoint (port 0: any free port): loopback, or any address with
    /// --control-token-file (then reads need the token too).
    #[arg(long)]
    pub control: Option<SocketAddr>,
    /// File holding the control token (mode 0600, at least 16 characters of
    /// `A-Za-z0-9-._~+/=`): every change (PUT, POST, DELETE) must send `Authorization: Bearer
    /// TOKEN`. Without it (and without --control-insecure) changes are refused.
    #[arg(long, requires = "control", conflicts_with = "control_insecure")]
    pub control_token_file: Option<PathBuf>,
    /// Allow changes through the control socket without a token, to anyone who reaches it
    /// (warned about at start; loopback only).
    #[arg(long, requires = "control")]
    pub control_insecure: bool,
    /// Packet copies each flow direction's engine holds at most; arrivals beyond are dropped
    /// and counted as `held-limit` (default: `[network.relay] max-held-packets`, 1000000).
    #[arg(long)]
    pub max_held_packets: Option<u64>,
    /// Payload bytes each flow direction's engine holds at most, likewise (default:
    /// `[network.relay] max-held-bytes`, 268435456 = 256 MiB).
    #[arg(long)]
    pub max_held_bytes: Option<u64>,
    /// SO_RCVBUF/SO_SNDBUF of every data socket, bytes.
    #[arg(long, default_value_t = 4 << 20)]
    pub socket_buffer: usize,
    /// Busy-wait before each release, a duration with its unit (e.g. `50us`).
    #[arg(long, default_value = "50us", value_parser = ncs_protocol::duration_text::parse_duration)]
    pub spin: TimeDelta,
    /// Run every thread with SCHED_FIFO at this priority (1-99) and lock memory; reported,
    /// not fatal, when refused.
    #[arg(long)]
    pub realtime_priority: Option<u8>,
    /// Pin every thread to these CPUs (comma-separated), e.g. `0`.
    #[arg(long, value_delimiter = ',')]
    pub cpu: Vec<usize>,
    /// Longer datagrams are counted (`oversize`) and dropped.
    #[arg(long, default_value_t = super::config::MAX_UDP_PAYLOAD)]
    pub max_datagram: usize,
    #[command(flatten)]
    pub adhoc: AdHoc,
}

/// Ad hoc impairment flags (without --config).
#[derive(Args, Debug, Default)]
pub struct AdHoc {
    /// A profile file (TOML, as `[network.uplink.profile]`), instead of the flags below.
    #[arg(long)]
    pub profile: Option<PathBuf>,
    /// Constant delay, e.g. `10ms`.
    #[arg(long)]
    pub delay: Option<String>,
    /// Jitter, e.g. `1ms`.
    #[arg(long)]
    pub jitter: Option<String>,
    /// uniform | normal | pareto | paretonormal | laplace.
    #[arg(long)]
    pub distribution: Option<String>,
    /// AR(1) delay correlation, e.g. `25%`.
    #[arg(long)]
    pub correlation: Option<String>,
    /// Keep packets in order under jitter.
    #[arg(long)]
    pub preserve_order: bool,
    /// Bernoulli loss, e.g. `5%`.
    #[arg(long)]
    pub loss: Option<String>,
    /// Duplication probability.
    #[arg(long)]
    pub duplicate: Option<String>,
    /// Corruption probability.
    #[arg(long)]
    pub corrupt: Option<String>,
    /// Reorder probability (needs --delay).
    #[arg(long)]
    pub reorder: Option<String>,
    /// Reorder gap.
    #[arg(long)]
    pub gap: Option<u32>,
    /// Link rate, tc units (e.g. `10mbit`).
    #[arg(long)]
    pub rate: Option<String>,
    /// Link queue limit in packets.
    #[arg(long)]
    pub limit: Option<u32>,
    /// FIFO step channel of this depth.
    #[arg(long)]
    pub step_fifo: Option<u32>,
    /// Bounces between the two hops (needs --juggle-bind and --peer).
    #[arg(long, default_value_t = 0)]
    pub juggle: u32,
    /// Apply the profile to replies too (default: replies are not impaired).
    #[arg(long)]
    pub symmetric: bool,
}

impl AdHoc {
    /// Whether any ad hoc impairment flag is given.
    pub fn any(&self) -> bool {
        self.profile.is_some()
            || self.delay.is_some()
            || self.jitter.is_some()
            || self.distribution.is_some()
            || self.correlation.is_some()
            || self.preserve_order
            || self.loss.is_some()
            || self.duplicate.is_some()
            || self.corrupt.is_some()
            || self.reorder.is_some()
            || self.gap.is_some()
            || self.rate.is_some()
            || self.limit.is_some()
            || self.step_fifo.is_some()
            || self.juggle > 0
            || self.symmetric
    }

    /// The profile the flags describe, with every value checked under its flag's name.
    pub fn profile(&self) -> Result<Profile, String> {
        if let Some(path) = &self.profile {
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("--profile {}: {e}", path.display()))?;
            let mut profile = Profile::from_toml_str(&text)
                .map_err(|e| format!("--profile {}: {e}", path.display()))?;
            load_traces(&mut profile, path.parent().unwrap_or(Path::new(".")))
                .map_err(|e| format!("--profile {}: {e}", path.display()))?;
            return Ok(profile);
        }
        let mut delay = toml::Table::new();
        let span = |flag: &str, v: &Option<String>| -> Result<Option<String>, String> {
            v.as_ref()
                .map(|t| parse_for_key::<Span>(flag, t).map(|_| t.clone()))
                .transpose()
                .map_err(|e| e.to_string())
        };
        let prob = |flag: &str, v: &Option<String>| -> Result<Option<String>, String> {
            v.as_ref()
                .map(|t| parse_for_key::<Probability>(flag, t).map(|_| t.clone()))
                .transpose()
                .map_err(|e| e.to_string())
        };
        if let Some(v) = span("--delay", &self.delay)? {
            delay.insert("base".into(), v.into());
        }
        if let Some(v) = span("--jitter", &self.jitter)? {
            delay.insert("jitter".into(), v.into());
        }
        if let Some(v) = &self.distribution {
            delay.insert("distribution".into(), v.clone().into());
        }
        if let Some(v) = prob("--correlation", &self.correlation)? {
            delay.insert("correlation".into(), v.into());
        }
        if self.preserve_order {
            delay.insert("preserve-order".into(), true.into());
        }
        let mut doc = toml::Table::new();
        if !delay.is_empty() {
            doc.insert("delay".into(), delay.into());
        }
        if let Some(v) = prob("--loss", &self.loss)? {
            let mut t = toml::Table::new();
            t.insert("model".into(), "bernoulli".into());
            t.insert("probability".into(), v.into());
            doc.insert("loss".into(), t.into());
        }
        for (flag, key, value) in [
            ("--duplicate", "duplicate", &self.duplicate),
            ("--corrupt", "corrupt", &self.corrupt),
            ("--reorder", "reorder", &self.reorder),
        ] {
            if let Some(v) = prob(flag, value)? {
                let mut t = toml::Table::new();
                t.insert("probability".into(), v.into());
                if key == "reorder"
                    && let Some(gap) = self.gap
                {
                    t.insert("gap".into(), i64::from(gap).into());
                }
                doc.insert(key.into(), t.into());
            }
        }
        if self.rate.is_some() || self.limit.is_some() {
            let mut t = toml::Table::new();
            if let Some(rate) = &self.rate {
                parse_for_key::<Rate>("--rate", rate).map_err(|e| e.to_string())?;
                t.insert("rate".into(), rate.clone().into());
            }
            if let Some(limit) = self.limit {
                t.insert("limit-packets".into(), i64::from(limit).into());
            }
            doc.insert("link".into(), t.into());
        }
        if let Some(depth) = self.step_fifo {
            let mut t = toml::Table::new();
            t.insert("depth".into(), i64::from(depth).into());
            doc.insert("step-fifo".into(), t.into());
        }
        let text = toml::to_string(&doc).map_err(|e| e.to_string())?;
        let profile = Profile::from_toml_str(&text).map_err(|e| format!("flags: {e}"))?;
        profile.check().map_err(|e| format!("flags: {e}"))?;
        Ok(profile)
    }
}

/// Loads trace files named by a profile, relative to `dir`.
fn load_traces(profile: &mut Profile, dir: &Path) -> Result<(), String> {
    profile
        .load_traces(|file| {
            let path = Path::new(file);
            let path = if path.is_absolute() {
                path.to_owned()
            } else {
                dir.join(path)
            };
            std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))
        })
        .map_err(|e| e.to_string())
}

fn path_impairment(path: &PathConfig, dir: &Path, key: &str) -> Result<PathImpairment, String> {
    let mut profile = path.profile.clone();
    load_traces(&mut profile, dir).map_err(|e| format!("{key}.profile: {e}"))?;
    let schedule = match &path.schedule {
        Some(s) => {
            let mut s: ScheduleConfig = s.clone();
            for (name, p) in s.profiles.iter_mut() {
                load_traces(p, dir).map_err(|e| format!("{key}.schedule.profiles.{name}: {e}"))?;
            }
            Some(s)
        }
        None => None,
    };
    Ok(PathImpairment {
        profile,
        schedule,
        juggle: path.juggle,
    })
}

/// The flows of the experiment file.
pub fn flows_from_file(
    run: &RunArgs,
    exp: &Experiment,
    config_path: &Path,
) -> Result<Vec<FlowConfig>, String> {
    let dir = config_path.parent().unwrap_or(Path::new("."));
    let uplink = path_impairment(&exp.network.uplink, dir, "network.uplink")?;
    let downlink = path_impairment(&exp.network.downlink, dir, "network.downlink")?;
    let default_listen: SocketAddr = SocketAddr::from(([127, 0, 0, 1], 0));
    let node_addr = |role: Role| -> Result<SocketAddr, String> {
        let text = exp.nodes.node(role).address;
        text.parse()
            .map_err(|_| format!("nodes.{role}.address: expected IP:port, found {text:?}"))
    };
    let one = run.flow != FlowChoice::Both;
    if !one && (run.listen.is_some() || run.forward.is_some()) {
        return Err(
            "--listen/--forward name one flow: use them with --flow uplink or \
                    downlink, or use --uplink-listen ... with --flow both"
                .into(),
        );
    }
    if run.flow.is_supervisor() {
        return supervisor_flow(run, exp, dir);
    }
    let mut flows = Vec::new();
    for (name, role, wanted, fwd, rev, listen, forward) in [
        (
            "uplink",
            Role::Controller,
            matches!(run.flow, FlowChoice::Uplink | FlowChoice::Both),
            &uplink,
            &downlink,
            run.listen.filter(|_| one).or(run.uplink_listen),
            run.forward.filter(|_| one).or(run.uplink_forward),
        ),
        (
            "downlink",
            Role::Actuator,
            matches!(run.flow, FlowChoice::Downlink | FlowChoice::Both),
            &downlink,
            &uplink,
            run.listen.filter(|_| one).or(run.downlink_listen),
            run.forward.filter(|_| one).or(run.downlink_forward),
        ),
    ] {
        if !wanted {
            continue;
        }
        let forward = match forward {
            Some(a) => a,
            None => node_addr(role)?,
        };
        if forward.port() == 0 {
            return Err(format!(
                "{name}: the forward address ([nodes.{role}] address) has port 0: give it with \
                 --forward or --{name}-forward"
            ));
        }
        flows.push(FlowConfig {
            name: name.into(),
            listen: listen.unwrap_or(default_listen),
            forward,
            forward_path: fwd.clone(),
            reverse_path: rev.clone(),
        });
    }
    Ok(flows)
}

/// One flow of the link between the controller and the supervisor node (thesis Fig. 7.3):
/// `[network.supervisor]` both ways, as the testbed crosses it in each direction.
fn supervisor_flow(run: &RunArgs, exp: &Experiment, dir: &Path) -> Result<Vec<FlowConfig>, String> {
    let path = path_impairment(&exp.network.supervisor, dir, "network.supervisor")?;
    let (name, key, text) = match run.flow {
        FlowChoice::SupervisorCommands => (
            "supervisor-commands",
            "nodes.controller.address",
            exp.nodes.node(Role::Controller).address,
        ),
        _ => (
            "supervisor-state",
            "nodes.supervisor.address",
            exp.nodes.supervisor_address(),
        ),
    };
    let forward = match run.forward {
        Some(a) => a,
        None => text
            .parse::<SocketAddr>()
            .map_err(|_| format!("{key}: expected IP:port, found {text:?}"))?,
    };
    if forward.port() == 0 {
        return Err(format!(
            "{name}: the forward address ({key}) has port 0: give it with --forward"
        ));
    }
    Ok(vec![FlowConfig {
        name: name.into(),
        listen: run.listen.unwrap_or(SocketAddr::from(([127, 0, 0, 1], 0))),
        forward,
        forward_path: path.clone(),
        reverse_path: path,
    }])
}

/// Everything from the command line and the file, checked, before anything is bound.
pub fn configure(run: &RunArgs) -> Result<(RelayConfig, Option<Experiment>), String> {
    let (flows, seed, exp) = match &run.config {
        Some(path) => {
            if run.adhoc.any() {
                return Err(
                    "impairment flags are for ad hoc use: with --config the profiles come from \
                     [network] (use the control socket to change them live)"
                        .into(),
                );
            }
            let exp = Experiment::load(path).map_err(|e| e.to_string())?;
            let flows = flows_from_file(run, &exp, path)?;
            let seed = run.seed.unwrap_or(exp.run.seed);
            (flows, seed, Some(exp))
        }
        None => {
            let listen = run.listen.ok_or("--listen is required without --config")?;
            let forward = run
                .forward
                .ok_or("--forward is required without --config")?;
            let profile = run.adhoc.profile()?;
            let reverse = if run.adhoc.symmetric {
                profile.clone()
            } else {
                Profile::default()
            };
            let juggle = run.adhoc.juggle;
            let flow = FlowConfig {
                name: "adhoc".into(),
                listen,
                forward,
                forward_path: PathImpairment {
                    profile,
                    schedule: None,
                    juggle,
                },
                reverse_path: PathImpairment {
                    profile: reverse,
                    schedule: None,
                    juggle: if run.adhoc.symmetric { juggle } else { 0 },
                },
            };
            (vec![flow], run.seed.unwrap_or(1), None)
        }
    };
    let juggle = match (run.juggle_bind, run.peer) {
        (Some(bind), Some(peer)) => Some(JuggleConfig { bind, peer }),
        (None, None) => None,
        _ => return Err("juggling needs both --juggle-bind and --peer".into()),
    };
    let mut config = RelayConfig::new(flows);
    config.seed = seed;
    config.hop = match run.hop {
        HopChoice::A => Hop::A,
        HopChoice::B => Hop::B,
    };
    config.juggle = juggle;
    config.control = run.control;
    config.control_access = match (&run.control_token_file, run.control_insecure) {
        (Some(path), _) => ControlAccess::Token(
            ControlToken::from_file(path)
                .map_err(|e| format!("--control-token-file {}: {e}", path.display()))?,
        ),
        (None, true) => ControlAccess::Insecure,
        (None, false) => ControlAccess::ReadOnly,
    };
    if let Some(control) = run.control
        && !control.ip().to_canonical().is_loopback()
        && !matches!(config.control_access, ControlAccess::Token(_))
    {
        return Err(format!(
            "--control {control}: not a loopback address; off loopback every request needs a \
             token (--control-token-file FILE)"
        ));
    }
    let bounds = exp.as_ref().map(|e| e.network.relay).unwrap_or_default();
    let default = bounds.held_limit();
    config.held_limit = HeldLimit {
        packets: run.max_held_packets.map_or(default.packets, |n| {
            usize::try_from(n).unwrap_or(usize::MAX)
        }),
        bytes: run.max_held_bytes.unwrap_or(default.bytes),
    };
    config.socket_buffer_bytes = Some(run.socket_buffer);
    config.spin = run.spin;
    config.max_datagram = run.max_datagram;
    config.check().map_err(|e| e.to_string())?;
    Ok((config, exp))
}

/// The nearest kernel netem commands for the file's `[network]`, and what netem cannot express.
pub fn tc(args: &TcArgs) -> Result<String, String> {
    use netem_relay::tc::{Attach, DOWNLINK_BAND, UPLINK_BAND};
    if args.flow.is_supervisor() {
        return Err(format!(
            "--flow {}: the supervisor's link is emulated by the relay only; the kernel netem \
             commands cover uplink and downlink",
            args.flow
                .to_possible_value()
                .map_or_else(String::new, |v| v.get_name().to_owned())
        ));
    }
    let exp = Experiment::load(&args.config).map_err(|e| e.to_string())?;
    let mut out = String::new();
    out.push_str(
        "# Kernel netem equivalent of the [network] section. Each command goes on the egress\n\
         # device of the host that sends that direction's packets.\n",
    );
    struct Direction<'a> {
        name: &'static str,
        path: &'a PathConfig,
        band: u8,
        port: Option<u16>,
        ipv6: bool,
        receiver: Role,
        flag: &'static str,
    }
    let destination = |role: Role, given: Option<u16>| {
        let address = exp.nodes.node(role).address.parse::<SocketAddr>().ok();
        let port = given.or(address.map(|a| a.port())).filter(|p| *p != 0);
        (port, address.is_some_and(|a| a.is_ipv6()))
    };
    let mut directions = Vec::new();
    if args.flow != FlowChoice::Downlink {
        let (port, ipv6) = destination(Role::Controller, args.uplink_port);
        directions.push(Direction {
            name: "uplink",
            path: &exp.network.uplink,
            band: UPLINK_BAND,
            port,
            ipv6,
            receiver: Role::Controller,
            flag: "--uplink-port",
        });
    }
    if args.flow != FlowChoice::Uplink {
        let (port, ipv6) = destination(Role::Actuator, args.downlink_port);
        directions.push(Direction {
            name: "downlink",
            path: &exp.network.downlink,
            band: DOWNLINK_BAND,
            port,
            ipv6,
            receiver: Role::Actuator,
            flag: "--downlink-port",
        });
    }
    let unknown: Vec<&Direction<'_>> = directions.iter().filter(|d| d.port.is_none()).collect();
    let filtered = !args.unfiltered && unknown.is_empty();
    if filtered {
        out.push_str(
            "# Only the loop's UDP packets are shaped (a prio root, one netem band per direction, a \
             port filter);\n# clock sync, ssh and the host's other traffic pass unshaped.\n",
        );
        out.push_str(&format!("{}\n", netem_relay::tc::prio_root(&args.dev)));
    } else if !args.unfiltered {
        for d in &unknown {
            out.push_str(&format!(
                "# the {} port is not known ([nodes.{}] address {:?}; port 0 is chosen at launch): \
                 the commands shape EVERY packet of {}; pass {} PORT to shape only the loop's\n",
                d.receiver,
                d.receiver,
                exp.nodes.node(d.receiver).address,
                args.dev,
                d.flag
            ));
        }
    }
    for d in &directions {
        let path = d.path;
        out.push_str(&format!("# {}\n", d.name));
        let attach = if filtered {
            Attach::Band(d.band)
        } else {
            Attach::Root
        };
        let profile = match &path.schedule {
            Some(s) => {
                let first = s
                    .sequence
                    .first()
                    .or_else(|| s.at.first().map(|step| &step.profile))
                    .and_then(|n| s.profiles.get(n).map(|p| (n, p)));
                out.push_str(
                    "# not expressible: schedule: netem holds one profile at a time; the command \
                     is the schedule's first profile (switch with `tc qdisc change` yourself)\n",
                );
                for (pname, p) in &s.profiles {
                    let command = netem_relay::tc::netem_command_at(p, &args.dev, attach);
                    let missing: Vec<&str> =
                        command.unsupported.iter().map(|u| u.feature).collect();
                    let note = if missing.is_empty() {
                        String::new()
                    } else {
                        format!(" (not expressible: {})", missing.join(", "))
                    };
                    out.push_str(&format!("# schedule profile {pname}: {command}{note}\n"));
                }
                first.map(|(_, p)| p.clone()).unwrap_or_default()
            }
            None => path.profile.clone(),
        };
        // A juggled direction: the crossings summed into one profile when netem can sum them,
        // so the command gives a packet the delay and loss the run gives it end to end.
        let aggregate = (path.juggle > 0 && path.schedule.is_none())
            .then(|| aggregate_profile(path))
            .flatten();
        let command = match &aggregate {
            Some(aggregate) => {
                let one = netem_relay::tc::netem_command_at(&profile, &args.dev, attach);
                out.push_str(&format!(
                    "# juggle: the crossings summed into one netem ({}; the jitter of their sum as a \
                     normal of the same spread); one crossing is:\n# {one}\n",
                    path.effective()
                ));
                netem_relay::tc::netem_command_at(aggregate, &args.dev, attach)
            }
            None => netem_relay::tc::netem_command_at(&profile, &args.dev, attach),
        };
        out.push_str(&format!("{command}\n"));
        for u in &command.unsupported {
            out.push_str(&format!("# not expressible: {}: {}\n", u.feature, u.reason));
        }
        if path.juggle > 0 && aggregate.is_none() {
            out.push_str(&format!(
                "# not expressible: juggle: netem applies a profile once; {} bounces between \
                 two relay hops need the relay (or {} chained netem hops)\n",
                path.juggle,
                path.juggle + 1
            ));
        }
        if filtered && let Some(port) = d.port {
            out.push_str(&format!(
                "{}\n",
                netem_relay::tc::port_filter(&args.dev, d.band, port, d.ipv6)
            ));
        }
    }
    Ok(out)
}

/// One netem profile that does to a packet what `1 + juggle` crossings of the direction's
/// profile do on average: the summed base, the spread of the summed jitter (independent
/// draws: sqrt(crossings) times one draw's standard deviation, drawn as a normal), the
/// end-to-end independent loss. `None` when the direction's loss or delay is not one netem
/// could sum (see [`ncs_experiment::PathConfig::effective`]).
fn aggregate_profile(path: &ncs_experiment::PathConfig) -> Option<netem_relay::Profile> {
    use netem_relay::profile::{BernoulliConfig, Distribution, LossConfig};
    let effective = path.effective();
    let mean = effective.mean_delay?;
    let loss = effective.loss?;
    let crossings = f64::from(effective.crossings);
    let d = &path.profile.delay;
    // One draw's standard deviation in units of `jitter`.
    let sd = match d.distribution {
        Distribution::Uniform => 1.0 / 3f64.sqrt(),
        Distribution::Normal | Distribution::Laplace => 1.0,
        _ => return None,
    };
    let jitter_ns = d.jitter.as_nanos_f64() * sd * crossings.sqrt();
    let mut profile = path.profile.clone();
    profile.delay.base = netem_relay::Span::from_nanos(u64::try_from(mean.as_nanos()).ok()?);
    // Microseconds and a millionth of loss: finer than netem resolves, and readable.
    profile.delay.jitter = netem_relay::Span::from_nanos((jitter_ns / 1e3).round() as u64 * 1000);
    profile.delay.distribution = Distribution::Normal;
    profile.loss = match netem_relay::Probability::new((loss * 1e6).round() / 1e6) {
        Some(p) if !p.is_zero() => LossConfig::Bernoulli(BernoulliConfig {
            probability: p,
            correlation: netem_relay::Probability::ZERO,
        }),
        _ => LossConfig::None,
    };
    Some(profile)
}

/// Prints the bound addresses as one JSON line on stdout, for launchers that let the kernel
/// pick the ports.
fn announce(relay: &Relay) {
    use std::io::Write as _;
    let flows: Vec<serde_json::Value> = relay
        .flow_addresses()
        .into_iter()
        .map(|(name, listen)| serde_json::json!({"name": name, "listen": listen.to_string()}))
        .collect();
    let line = serde_json::json!({
        "node": "netem-relay",
        "flows": flows,
        "control": relay.control_addr().map(|a| a.to_string()),
        "juggle": relay.juggle_addr().map(|a| a.to_string()),
    });
    let mut stdout = std::io::stdout().lock();
    let _ = writeln!(stdout, "{line}");
    let _ = stdout.flush();
}

/// Runs the relay until SIGINT or SIGTERM, re-reading the file on SIGHUP or `POST /reload`,
/// and writes `relay-stats.json` into `--out` at the end.
pub fn serve(args: &RunArgs, config: RelayConfig) -> Result<(), Failure> {
    // `--out` first: a relay that cannot write its stats says so before anything is bound, not
    // at the end of the run.
    let stats_file = match &args.out {
        Some(dir) => Some(open_stats(dir).map_err(Failure::from_error)?),
        None => None,
    };
    let shutdown = signal::shutdown_flag().map_err(Failure::from_error)?;
    let hangup = signal::hangup_flag().map_err(Failure::from_error)?;
    realtime::apply_requested(args.realtime_priority, &args.cpu);
    let relay = Relay::start(config).map_err(Failure::context("starting the relay"))?;
    announce(&relay);
    let handle = relay.handle();
    while !shutdown.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(50));
        let requested = hangup.swap(false, Ordering::SeqCst) | handle.take_reload_request();
        if !requested {
            continue;
        }
        let Some(path) = &args.config else {
            tracing::warn!("Reload requested, but the flows come from flags: nothing to reload");
            continue;
        };
        let reloaded = Experiment::load(path)
            .map_err(|e| e.to_string())
            .and_then(|exp| flows_from_file(args, &exp, path));
        match reloaded {
            Ok(flows) => {
                for warning in handle.reconfigure(&flows) {
                    tracing::warn!(%warning, "Reload: not applied");
                }
                tracing::info!(file = %path.display(), "Reloaded");
            }
            Err(problem) => {
                tracing::error!(%problem, "Reload failed; keeping the running configuration");
            }
        }
    }
    let snapshot = relay.shutdown();
    if let Some((path, file)) = stats_file {
        write_stats_line(&path, file, &snapshot).map_err(Failure::from_error)?;
    }
    Ok(())
}

/// Creates `--out` and `relay-stats.json` in it (empty until the relay stops): an out
/// directory that cannot be made or written is `EX_CANTCREAT` at start.
fn open_stats(dir: &Path) -> Result<(PathBuf, std::fs::File), IoError> {
    std::fs::create_dir_all(dir).map_err(create_error(format!(
        "--out {}: creating the directory",
        dir.display()
    )))?;
    let path = dir.join(STATS_FILE);
    let file = std::fs::File::create(&path).map_err(create_error(format!(
        "--out {}: creating {STATS_FILE}",
        dir.display()
    )))?;
    Ok((path, file))
}

/// The relay's snapshot as pretty JSON with a final newline, into the stats file opened at
/// start.
fn write_stats_line(
    path: &Path,
    mut file: std::fs::File,
    snapshot: &impl serde::Serialize,
) -> Result<(), IoError> {
    use std::io::Write as _;
    let json = serde_json::to_string_pretty(snapshot).map_err(|e| IoError {
        what: "serialising the stats".into(),
        source: e.into(),
        step: crate::io_error::IoStep::Write,
    })?;
    file.write_all((json + "\n").as_bytes())
        .map_err(io_error(format!("writing {}", path.display())))
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        run: RunArgs,
    }

    const FILE: &str = r#"
[nodes.controller]
id = 3
address = "127.0.0.1:9100"

[nodes.supervisor]
address = "127.0.0.1:9400"

[network.uplink]
juggle = 0

[network.supervisor]
juggle = 15
delay = "17ms"
loss = "20%"
"#;

    fn flows(args: &[&str]) -> Result<Vec<FlowConfig>, String> {
        let path = Path::new("experiment.toml");
        let exp = Experiment::from_toml_str(FILE, path).map_err(|e| e.to_string())?;
        let mut argv = vec!["netem-relay", "--config", "experiment.toml"];
        argv.extend_from_slice(args);
        let cli = Cli::try_parse_from(argv).map_err(|e| e.to_string())?;
        flows_from_file(&cli.run, &exp, path)
    }

    #[test]
    fn the_supervisor_link_crosses_its_own_profile_both_ways() {
        let exp = Experiment::from_toml_str(FILE, "experiment.toml").unwrap();
        let supervisor = format!("{:?}", exp.network.supervisor.profile);
        assert_ne!(supervisor, format!("{:?}", exp.network.uplink.profile));
        for (flow, forward) in [
            ("supervisor-state", "127.0.0.1:9400"),
            ("supervisor-commands", "127.0.0.1:9100"),
        ] {
            let flows = flows(&["--flow", flow]).unwrap();
            assert_eq!(flows.len(), 1);
            let f = &flows[0];
            assert_eq!(f.name, flow);
            assert_eq!(f.forward, forward.parse::<SocketAddr>().unwrap());
            for path in [&f.forward_path, &f.reverse_path] {
                assert_eq!(path.juggle, 15, "{flow}");
                assert_eq!(format!("{:?}", path.profile), supervisor, "{flow}");
            }
        }
        let flows = flows(&[
            "--flow",
            "supervisor-commands",
            "--listen",
            "127.0.0.1:7000",
            "--forward",
            "127.0.0.1:7001",
        ])
        .unwrap();
        assert_eq!(flows[0].listen, "127.0.0.1:7000".parse().unwrap());
        assert_eq!(flows[0].forward, "127.0.0.1:7001".parse().unwrap());
    }

    #[test]
    fn a_supervisor_flow_without_a_forward_port_names_the_key() {
        let path = Path::new("experiment.toml");
        let exp = Experiment::from_toml_str("", path).unwrap();
        let cli =
            Cli::try_parse_from(["netem-relay", "--config", "x", "--flow", "supervisor-state"])
                .unwrap();
        let e = flows_from_file(&cli.run, &exp, path).unwrap_err();
        assert!(e.contains("nodes.supervisor.address"), "{e}");
        assert!(e.contains("--forward"), "{e}");
    }

    #[test]
    fn tc_says_the_supervisor_link_is_the_relays_alone() {
        let e = tc(&TcArgs {
            config: PathBuf::from("unused.toml"),
            dev: "eth0".into(),
            flow: FlowChoice::SupervisorCommands,
            uplink_port: None,
            downlink_port: None,
            unfiltered: false,
        })
        .unwrap_err();
        assert!(e.contains("--flow supervisor-commands"), "{e}");
    }
}
