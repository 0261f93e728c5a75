//! `[nodes]`: where the daemons run. Only the real-time engine reads it; the virtual-time
//! testbed ignores addresses.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;

use actuator_node::ReportTo;
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{CodecConfig, node_id};
use serde::{Deserialize, Serialize};

use crate::error::Problem;

/// The roles of the loop. Each role is one daemon, one node id, one clock.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Role {
    /// plant-sim, behind the virtual DAQ.
    Plant,
    /// sensor-node.
    Sensor,
    /// controller-node.
    Controller,
    /// actuator-node.
    Actuator,
}

impl Role {
    /// Every role, in loop order.
    pub const ALL: [Role; 4] = [Role::Plant, Role::Sensor, Role::Controller, Role::Actuator];

    /// The node id a role gets when `[nodes]` does not name one: 1 to 4 in loop order.
    pub fn default_id(self) -> u16 {
        match self {
            Role::Plant => 1,
            Role::Sensor => 2,
            Role::Controller => 3,
            Role::Actuator => 4,
        }
    }

    /// The role's name as written in the file.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Plant => "plant",
            Role::Sensor => "sensor",
            Role::Controller => "controller",
            Role::Actuator => "actuator",
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One node of the loop.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct NodeConfig {
    /// Node id carried as the sender of every packet; unique within a run.
    pub id: u16,
    /// UDP address the node listens on, `IP:port`; port 0 lets the launcher pick a free port.
    #[serde(default = "default_address")]
    pub address: String,
    /// Host to start the node on over ssh (`scripts/run-hosts.sh`); `None` means this host.
    #[serde(default)]
    pub host: Option<String>,
}

fn default_address() -> String {
    "127.0.0.1:0".to_owned()
}

/// `[nodes.supervisor]`: where the supervisor node runs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SupervisorNodeConfig {
    /// UDP address the supervisor node listens on, `IP:port` (the controller sends its servo
    /// state there); port 0 lets the launcher pick a free port.
    #[serde(default = "default_address")]
    pub address: String,
    /// Host to start it on over ssh; `None` means this host.
    #[serde(default)]
    pub host: Option<String>,
}

impl NodesSection {
    /// The supervisor node's address as configured, or the loopback default with port 0.
    pub fn supervisor_address(&self) -> String {
        self.supervisor
            .as_ref()
            .map_or_else(default_address, |s| s.address.clone())
    }
}

/// The `[nodes]` section.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct NodesSection {
    /// Pre-shared key file for packet authentication (32 bytes as 64 hex digits; must not be
    /// readable by group or others). Without it packets are not authenticated.
    #[serde(default)]
    pub key_file: Option<PathBuf>,
    /// `[nodes.plant]`.
    #[serde(default)]
    pub plant: Option<NodeConfig>,
    /// `[nodes.sensor]`.
    #[serde(default)]
    pub sensor: Option<NodeConfig>,
    /// `[nodes.controller]`.
    #[serde(default)]
    pub controller: Option<NodeConfig>,
    /// `[nodes.actuator]`.
    #[serde(default)]
    pub actuator: Option<NodeConfig>,
    /// `[nodes.supervisor]`: the supervisor node (`supervisor-node`), run when
    /// `[controller.servo] supervision = "remote"`. Its node id is fixed
    /// (`ncs_protocol::node_id::SUPERVISION`, 65533).
    #[serde(default)]
    pub supervisor: Option<SupervisorNodeConfig>,
    /// Where the controller and the actuator send their live telemetry: the web service's
    /// telemetry receiver (`ncs-web serve --telemetry`), as `IP:PORT`. None: no telemetry.
    #[serde(default)]
    pub telemetry: Option<String>,
    /// Telemetry windows per second, a frequency with its unit (`telemetry-rate = "50Hz"`,
    /// the default; at most the tick rate is used).
    #[schemars(with = "Option<ncs_protocol::unit_serde::FrequencySchema>")]
    #[serde(default, with = "ncs_protocol::unit_serde::opt_hertz")]
    pub telemetry_rate: Option<f64>,
}

impl NodesSection {
    /// The node for a role: the configured one or the loopback default (ids 1 to 4 in loop
    /// order).
    pub fn node(&self, role: Role) -> NodeConfig {
        let configured = match role {
            Role::Plant => &self.plant,
            Role::Sensor => &self.sensor,
            Role::Controller => &self.controller,
            Role::Actuator => &self.actuator,
        };
        configured.clone().unwrap_or_else(|| NodeConfig {
            id: role.default_id(),
            address: default_address(),
            host: None,
        })
    }

    pub(crate) fn check(&self, problems: &mut Vec<Problem>) {
        if let Some(address) = &self.telemetry
            && address.parse::<SocketAddr>().is_err()
        {
            problems.push(Problem::new(
                "nodes.telemetry",
                "an IP address and port such as \"127.0.0.1:9100\" (the web service's telemetry receiver)",
                format!("{address:?}"),
            ));
        }
        if let Some(rate) = self.telemetry_rate
            && !(rate > 0.0 && rate.is_finite())
        {
            problems.push(Problem::new(
                "nodes.telemetry-rate",
                "a frequency more than 0Hz (at most the tick rate is used)",
                format!("\"{rate}Hz\""),
            ));
        }
        if let Some(supervisor) = &self.supervisor
            && supervisor.address.parse::<SocketAddr>().is_err()
        {
            problems.push(Problem::new(
                "nodes.supervisor.address",
                "an IP address and port such as \"127.0.0.1:9005\" (port 0: pick a free one)",
                format!("{:?}", supervisor.address),
            ));
        }
        let mut ids: BTreeMap<u16, Role> = BTreeMap::new();
        for role in Role::ALL {
            let node = self.node(role);
            if node.address.parse::<SocketAddr>().is_err() {
                problems.push(Problem::new(
                    format!("nodes.{role}.address"),
                    "an IP address and port such as \"127.0.0.1:9000\" (port 0: pick a free one)",
                    format!("{:?}", node.address),
                ));
            }
            if ncs_protocol::node_id::is_reserved(node.id) {
                problems.push(Problem::new(
                    format!("nodes.{role}.id"),
                    format!(
                        "an id other than {}, {}, {} and {} (the clock server, the supervisor \
                         node, the supervisor and probes have them)",
                        ncs_protocol::node_id::CLOCK_SERVER,
                        ncs_protocol::node_id::SUPERVISION,
                        ncs_protocol::node_id::SUPERVISOR,
                        ncs_protocol::node_id::PROBE
                    ),
                    node.id,
                ));
            }
            if let Some(other) = ids.insert(node.id, role) {
                problems.push(Problem::new(
                    format!("nodes.{role}.id"),
                    format!("an id not used by another node ({other} has it)"),
                    node.id,
                ));
            }
        }
    }
}

impl NodesSection {
    /// The routes of `role`'s codec: where each kind it sends goes and whom it takes each kind
    /// from. Run control comes only from the supervisor, and every node's run-control
    /// acknowledgement goes back to it; the loop's packets only from the
    /// neighbour that produces them (sensor to controller, controller to actuator, actuator to
    /// controller). The daemons and the testbed both build their codecs from this.
    ///
    /// `report_to` is `[actuator] report-to`: the actuator's reports go to the controller, or
    /// to the sensor, which relays them inside its samples (and then takes them from the
    /// actuator). The controller takes reports from the actuator either way.
    pub fn routes(&self, role: Role, config: CodecConfig, report_to: ReportTo) -> CodecConfig {
        let id = |role| self.node(role).id;
        let config = config
            .accepting(MessageKind::RunControl, node_id::SUPERVISOR)
            .sending(MessageKind::RunControlAck, node_id::SUPERVISOR);
        let reports_to = match report_to {
            ReportTo::Controller => Role::Controller,
            ReportTo::Sensor => Role::Sensor,
        };
        match role {
            Role::Plant => config,
            Role::Sensor => {
                let config = config.sending(MessageKind::SensorSample, id(Role::Controller));
                match report_to {
                    ReportTo::Sensor => {
                        config.accepting(MessageKind::ActuatorReport, id(Role::Actuator))
                    }
                    ReportTo::Controller => config,
                }
            }
            Role::Controller => config
                .sending(MessageKind::ControlSequence, id(Role::Actuator))
                .sending(MessageKind::CommandAck, node_id::SUPERVISOR)
                .accepting(MessageKind::SensorSample, id(Role::Sensor))
                .accepting(MessageKind::ActuatorReport, id(Role::Actuator))
                .accepting(MessageKind::Command, node_id::SUPERVISOR),
            Role::Actuator => config
                .sending(MessageKind::ActuatorReport, id(reports_to))
                .accepting(MessageKind::ControlSequence, id(Role::Controller)),
        }
    }
}

impl NodesSection {
    /// The routes of the supervisor's codec (the web service): commands go to the controller,
    /// whose acknowledgements and telemetry it takes, and the actuator's telemetry, from them
    /// only.
    pub fn supervisor_routes(&self, config: CodecConfig) -> CodecConfig {
        let controller = self.node(Role::Controller).id;
        config
            .sending(MessageKind::Command, controller)
            .accepting(MessageKind::CommandAck, controller)
            .accepting(MessageKind::Telemetry, controller)
            .accepting(MessageKind::Telemetry, self.node(Role::Actuator).id)
            .accepting(MessageKind::ActuatorTelemetry, self.node(Role::Actuator).id)
    }
}

impl NodesSection {
    /// The controller's routes to the supervisor node, added to [`NodesSection::routes`] when
    /// the run supervises its servo remotely: the servo's state goes to it, its commands are
    /// taken (and acknowledged to it). What it may command is the controller's to check
    /// (`controller_node::command::permitted_from`).
    pub fn controller_supervision_routes(config: CodecConfig) -> CodecConfig {
        config
            .sending(MessageKind::ServoState, node_id::SUPERVISION)
            .accepting(MessageKind::Command, node_id::SUPERVISION)
    }

    /// The routes of the supervisor node's codec: commands go to the controller, whose servo
    /// state and acknowledgements it takes, from it only; run control from the run supervisor.
    pub fn supervision_routes(&self, config: CodecConfig) -> CodecConfig {
        let controller = self.node(Role::Controller).id;
        config
            .sending(MessageKind::Command, controller)
            .accepting(MessageKind::ServoState, controller)
            .accepting(MessageKind::CommandAck, controller)
            .accepting(MessageKind::RunControl, node_id::SUPERVISOR)
    }
}

/// A node named by its role and reached at an address: `ROLE=ADDR` on a command line, e.g.
/// `ncs start --to sensor=127.0.0.1:9001`. The role gives the destination node id that every
/// run-control packet carries (under its tag), the address where to send it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeAddress {
    /// The node's role.
    pub role: Role,
    /// Where it listens (for the plant: its DAQ address).
    pub address: SocketAddr,
}

impl std::str::FromStr for NodeAddress {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let expected = "ROLE=ADDR with ROLE one of plant, sensor, controller, actuator and ADDR \
                        an IP address and port, e.g. sensor=127.0.0.1:9001";
        let Some((role, address)) = text.split_once('=') else {
            return Err(format!("{text:?}: expected {expected}"));
        };
        let role = Role::ALL
            .into_iter()
            .find(|r| r.as_str() == role)
            .ok_or_else(|| format!("{text:?}: unknown role {role:?}; expected {expected}"))?;
        let address = address
            .parse()
            .map_err(|e| format!("{text:?}: address {address:?}: {e}; expected {expected}"))?;
        Ok(NodeAddress { role, address })
    }
}

/// A destination resolved against `[nodes]`: the node id and the address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Target {
    /// The destination node id.
    pub node: u16,
    /// Where to send.
    pub address: SocketAddr,
}

impl NodesSection {
    /// The node id of `to.role`, with its address.
    pub fn target(&self, to: NodeAddress) -> Target {
        Target {
            node: self.node(to.role).id,
            address: to.address,
        }
    }
}
