//! The plant side of the web tier: the controller's law (to validate a parameter change
//! against the law's own ranges before anything is sent) and the run-control link to the
//! nodes.
//!
//! Main-state commands travel as the supervisor's run-control packets
//! ([`ncs_shell::run_control::RunControlSender`]: from node id
//! [`ncs_protocol::node_id::SUPERVISOR`], one codec per node, tagged with the run's key),
//! the same packets `ncs start` and `ncs send` give. Each goes out in `repeat` copies
//! `spacing` apart (every run-control command is idempotent at its receiver). The nodes do not
//! acknowledge run control, so what comes back to the user is what was handed to the kernel.
//! The header timestamp is this host's `CLOCK_MONOTONIC`: like `ncs send`, the service must
//! run on the reference node's host.

use std::sync::Mutex;

use controller_node::ControllerNode;
use ncs_control::law::{ParameterError, ParameterInfo, checked};
use ncs_experiment::{Experiment, Role, Target};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{CodecConfig, Key, Message, RunControl, SeqNum};
use ncs_runtime::clock::{now_local, now_realtime_ns};
use ncs_shell::run_control::{Delivery, RunControlSender};

/// The running law, as the experiment file configures it.
#[derive(Debug, Clone)]
pub struct LawInfo {
    /// Its name (`pid`, `gpc-ncs`, ...).
    pub name: &'static str,
    /// Its run-time parameters with their ranges.
    pub parameters: Vec<ParameterInfo>,
}

impl LawInfo {
    /// The first law of `exp`'s controller, built as the controller node builds it.
    pub fn from_experiment(exp: &Experiment) -> Result<LawInfo, String> {
        let id = exp.nodes.node(Role::Controller).id;
        let codec = CodecConfig::new(id, exp.run.effective_run_id());
        let node = ControllerNode::new(&exp.controller, codec, exp.run.period)
            .map_err(|e| format!("[controller]: {e}"))?;
        Ok(LawInfo {
            name: node.law().name(),
            parameters: node.law().parameters(),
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
        Ok(CommandLink {
            sender: Mutex::new(sender),
            targets,
            period,
            lead: TimeDelta::from_millis(1000),
            repeat: 3,
            spacing: TimeDelta::from_millis(20),
        })
    }

    /// Where commands go.
    pub fn targets(&self) -> &[Target] {
        &self.targets
    }

    /// Sends `command` to every node (blocks for the copies' spacing).
    pub fn send(&self, command: MainState) -> Result<Delivery, String> {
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
            .send(&Message::RunControl(message), self.repeat, self.spacing)
            .map_err(|e| format!("encoding the command: {e}"))
    }
}
