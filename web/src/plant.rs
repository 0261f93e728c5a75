//! The plant side of the web tier: the controller's law (to validate a parameter change
//! against the law's own ranges when no controller is attached), the run-control link to the
//! nodes and the supervisory-command link to the controller ([`CommandClient`]).
//!
//! Main-state commands travel as the supervisor's run-control packets
//! ([`ncs_shell::run_control::RunControlSender`]: from node id
//! [`ncs_protocol::node_id::SUPERVISOR`], one codec per node, tagged with the run's key),
//! the same packets `ncs start` and `ncs send` give. Each node answers every copy with a
//! run-control acknowledgement carrying its state; a node gets a copy, then another every
//! `spacing` until it answers, `repeat` at most (every run-control command is idempotent at its
//! receiver), then is asked again further apart ([`Retransmit`]). Supervisory commands (parameters, control mode,
//! law, set-points, re-arm) are acknowledged: [`CommandClient`] retransmits each until the
//! controller's answer arrives.
//!
//! The header timestamp is this host's `CLOCK_MONOTONIC`: like `ncs send`, the service must
//! run on the reference node's host.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Mutex;

use controller_node::ControllerNode;
use ncs_control::law::{ParameterError, ParameterInfo, checked};
use ncs_experiment::{Experiment, Role, Target};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{
    BUFFER_LEN, Codec, CodecConfig, Command, CommandAck, CommandAction, Key, Message, RunControl,
    SeqNum,
};
use ncs_runtime::clock::{now_local, now_realtime_ns};
use ncs_shell::run_control::{AcknowledgedDelivery, Retransmit, RunControlSender};

/// The running law, as the experiment file configures it.
#[derive(Debug, Clone)]
pub struct LawInfo {
    /// Its name (`pid`, `gpc-ncs`, ...).
    pub name: &'static str,
    /// Its run-time parameters with their ranges.
    pub parameters: Vec<ParameterInfo>,
    /// The strategies `set-law` can switch to: every one whose section of the experiment's
    /// `[controller]` builds and drives as many outputs and inputs as this law, this law
    /// first.
    pub strategies: Vec<&'static str>,
    /// Its outputs, one set-point each for `set-reference`.
    pub outputs: usize,
    /// Every strategy the experiment's `[controller]` builds (a `set-law` may switch to
    /// it), with its parameters' ranges: for the page to show the active law's after a
    /// switch.
    pub laws: Vec<(&'static str, Vec<ParameterInfo>)>,
}

impl LawInfo {
    /// The first law of `exp`'s controller, built as the controller node builds it.
    pub fn from_experiment(exp: &Experiment) -> Result<LawInfo, String> {
        let id = exp.nodes.node(Role::Controller).id;
        let codec = CodecConfig::new(id, exp.run.effective_run_id());
        let node = ControllerNode::new(&exp.controller, codec.clone(), exp.run.period)
            .map_err(|e| format!("[controller]: {e}"))?;
        let mut strategies = vec![node.strategy().as_str()];
        for strategy in controller_node::command::STRATEGIES {
            let mut scratch = ControllerNode::new(&exp.controller, codec.clone(), exp.run.period)
                .map_err(|e| format!("[controller]: {e}"))?;
            if scratch.switch_law(strategy).is_ok() {
                strategies.push(strategy.as_str());
            }
        }
        let laws = controller_node::command::STRATEGIES
            .iter()
            .filter_map(|&strategy| {
                let mut config = exp.controller.clone();
                config.strategy = strategy;
                config.switch.clear();
                config.control_mode = None;
                let node = ControllerNode::new(&config, codec.clone(), exp.run.period).ok()?;
                Some((node.law().name(), node.law().parameters()))
            })
            .collect();
        Ok(LawInfo {
            name: node.law().name(),
            parameters: node.law().parameters(),
            strategies,
            outputs: node.law().outputs(),
            laws,
        })
    }

    /// Checks a new value for `name` against the law's range (the check
    /// [`ncs_control::law::ControlLaw::set_parameter`] makes first).
    pub fn check(&self, name: &str, value: f64) -> Result<(), ParameterError> {
        checked(self.name, &self.parameters, name, value).map(|_| ())
    }
}

/// A main-state command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MainState {
    /// Start the run: step 0 at now plus the lead.
    Start,
    /// End the run, outputs to the safe state.
    Stop,
    /// Keep ticking, hold the reference.
    Hold,
    /// Leave Hold or a latched safe state.
    Resume,
    /// Safe state at once, latched until Resume.
    EmergencyStop,
}

impl MainState {
    /// The command named `name` in the API.
    pub fn parse(name: &str) -> Option<MainState> {
        Some(match name {
            "start" => MainState::Start,
            "stop" => MainState::Stop,
            "hold" => MainState::Hold,
            "resume" => MainState::Resume,
            "emergency-stop" => MainState::EmergencyStop,
            _ => return None,
        })
    }
}

/// The run-control link to the nodes.
#[derive(Debug)]
pub struct CommandLink {
    sender: Mutex<RunControlSender>,
    targets: Vec<Target>,
    period: TimeDelta,
    /// How far ahead of now a Start puts step 0.
    pub lead: TimeDelta,
    /// Copies of each command.
    pub repeat: u32,
    /// Time between copies.
    pub spacing: TimeDelta,
    /// How nodes that have not answered after the copies are asked again.
    pub retransmit: Retransmit,
    names: Vec<String>,
}

impl CommandLink {
    /// A link for run `run_id` (tagged with `key`) with control period `period` to `targets`.
    pub fn new(
        run_id: u32,
        key: Option<Key>,
        period: TimeDelta,
        targets: Vec<Target>,
    ) -> std::io::Result<CommandLink> {
        // Numbered from the wall clock in milliseconds times 16, as `ncs send` does, so that a
        // restarted service is not refused as a replay of its earlier numbers.
        let millis = (now_realtime_ns() / 1_000_000).max(0) as u64;
        let initial_seq = SeqNum((millis << 4) as u32);
        let sender = RunControlSender::new(run_id, key, initial_seq, &targets)?;
        let names = targets
            .iter()
            .map(|t| format!("node {} at {}", t.node, t.address))
            .collect();
        Ok(CommandLink {
            sender: Mutex::new(sender),
            names,
            targets,
            period,
            lead: TimeDelta::from_millis(1000),
            repeat: 3,
            spacing: TimeDelta::from_millis(20),
            retransmit: Retransmit {
                every: std::time::Duration::from_millis(100),
                tries: 5,
            },
        })
    }

    /// Names the targets, in their order, for the answers (`controller`, ...).
    #[must_use]
    pub fn with_names(mut self, names: impl IntoIterator<Item = String>) -> CommandLink {
        for (slot, name) in self.names.iter_mut().zip(names) {
            *slot = name;
        }
        self
    }

    /// The name of target `i` (its role, or its node id and address).
    pub fn name(&self, i: usize) -> &str {
        self.names.get(i).map_or("?", String::as_str)
    }

    /// Where commands go.
    pub fn targets(&self) -> &[Target] {
        &self.targets
    }

    /// Sends `command` to every node and collects their acknowledgements (blocks for the
    /// copies' spacing, and for the retransmissions while a node has not answered).
    pub fn send(&self, command: MainState) -> Result<AcknowledgedDelivery, String> {
        let message = match command {
            MainState::Start => RunControl::Start {
                epoch: RefTime::from_nanos(now_local().as_nanos() + self.lead.as_nanos()),
                period: self.period,
            },
            MainState::Stop => RunControl::Stop,
            MainState::Hold => RunControl::Hold,
            MainState::Resume => RunControl::Resume,
            MainState::EmergencyStop => RunControl::EmergencyStop,
        };
        let mut sender = self
            .sender
            .lock()
            .map_err(|_| "the run-control sender is unusable after a panic".to_string())?;
        sender
            .send_acknowledged(message, self.repeat, self.spacing, self.retransmit)
            .map_err(|e| format!("encoding the command: {e}"))
    }
}

/// What became of a supervisory command sent by [`CommandClient::send`].
#[derive(Debug, Clone, PartialEq)]
pub struct CommandReply {
    /// The id the command was sent with.
    pub id: u32,
    /// Copies handed to the kernel.
    pub copies: u32,
    /// The controller's acknowledgement, if one arrived before the last copy's wait ended.
    pub ack: Option<CommandAck>,
}

/// The supervisory-command link to the controller: [`Command`]s from the supervisor's node
/// id, tagged with the run's key, on a socket of their own, where the controller's
/// [`CommandAck`]s come back.
///
/// A command goes out, then again with the same id every `retry` until its acknowledgement
/// arrives or `tries` copies have gone; the controller applies the first copy that reaches it
/// and answers every copy ([`controller_node::command`]). Command ids start from the wall
/// clock in milliseconds, so that a restarted service does not reuse the ids the controller
/// still remembers.
#[derive(Debug)]
pub struct CommandClient {
    state: Mutex<ClientState>,
    controller: SocketAddr,
    /// Time between copies.
    pub retry: std::time::Duration,
    /// Most copies of one command.
    pub tries: u32,
}

#[derive(Debug)]
struct ClientState {
    socket: UdpSocket,
    codec: Codec,
    next_id: u32,
}

impl CommandClient {
    /// A link to `exp`'s controller at `controller`, tagged with `key`.
    pub fn new(
        exp: &Experiment,
        key: Option<&Key>,
        controller: SocketAddr,
    ) -> std::io::Result<CommandClient> {
        let bind: SocketAddr = if controller.is_ipv4() {
            (std::net::Ipv4Addr::UNSPECIFIED, 0).into()
        } else {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        };
        let socket = UdpSocket::bind(bind)?;
        let millis = (now_realtime_ns() / 1_000_000).max(0) as u64;
        let codec = exp
            .supervisor_codec_config(key)
            .with_initial_seq(SeqNum((millis << 4) as u32));
        Ok(CommandClient {
            state: Mutex::new(ClientState {
                socket,
                codec: Codec::new(codec),
                next_id: millis as u32,
            }),
            controller,
            retry: std::time::Duration::from_millis(100),
            tries: 5,
        })
    }

    /// Where commands go.
    pub fn controller(&self) -> SocketAddr {
        self.controller
    }

    /// Sends `action` as a new command and waits for its acknowledgement (blocks for up to
    /// `tries * retry`).
    pub fn send(&self, action: CommandAction) -> Result<CommandReply, String> {
        let mut state = self
            .state
            .lock()
            .map_err(|_| "the command link is unusable after a panic".to_string())?;
        let id = state.next_id;
        state.next_id = state.next_id.wrapping_add(1);
        let message = Message::Command(Command { id, action });
        let mut out = [0u8; BUFFER_LEN];
        let mut copies = 0;
        let mut errors = Vec::new();
        for _ in 0..self.tries {
            let now = RefTime::from_nanos(now_local().as_nanos());
            let len = state
                .codec
                .encode(&message, now, &mut out)
                .map_err(|e| format!("encoding the command: {e}"))?
                .len();
            match state.socket.send_to(&out[..len], self.controller) {
                Ok(_) => copies += 1,
                Err(e) => errors.push(e.to_string()),
            }
            let wait_until = std::time::Instant::now() + self.retry;
            if let Some(ack) = state.wait_for(id, wait_until) {
                return Ok(CommandReply {
                    id,
                    copies,
                    ack: Some(ack),
                });
            }
        }
        if copies == 0 {
            return Err(format!("nothing could be sent: {}", errors.join("; ")));
        }
        Ok(CommandReply {
            id,
            copies,
            ack: None,
        })
    }
}

impl ClientState {
    /// The acknowledgement of command `id`, if it arrives before `until`; anything else that
    /// arrives (late acknowledgements of earlier commands, packets the codec refuses) is
    /// dropped.
    fn wait_for(&mut self, id: u32, until: std::time::Instant) -> Option<CommandAck> {
        let mut buf = [0u8; BUFFER_LEN];
        loop {
            let left = until.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() || self.socket.set_read_timeout(Some(left)).is_err() {
                return None;
            }
            let Ok((len, from)) = self.socket.recv_from(&mut buf) else {
                return None;
            };
            let now = RefTime::from_nanos(now_local().as_nanos());
            match self.codec.decode(&buf[..len], now) {
                Ok(received) => match received.message {
                    Message::CommandAck(ack) if ack.id == id => return Some(ack),
                    other => {
                        tracing::debug!(kind = %other.kind(), %from, "Not the awaited acknowledgement")
                    }
                },
                Err(error) => tracing::debug!(%error, %from, "Dropped packet on the command link"),
            }
        }
    }
}
