//! The supervisor node in the testbed: the remote supervision core
//! ([`RemoteSupervisor`]) as a fifth node with its own two network paths, run when
//! `[controller.servo] supervision = "remote"`.
//!
//! The datagrams are the protocol's, made by the same cores as in the daemons: after every
//! controller tick the controller core's servo-state datagram, when one is due
//! ([`ControllerNode::poll_servo_state`](controller_node::ControllerNode::poll_servo_state)),
//! goes to the supervisor over the path `to-supervisor`; the supervisor's codec (node id
//! `SUPERVISION`, the run's key) takes it and the core's commands leave at once over
//! `to-controller`, where the controller core's `handle_datagram` checks, applies and
//! acknowledges them as the daemon does, and the acknowledgement goes back over
//! `to-supervisor`. Both paths are `[network.supervisor]`, each with its own random stream, so
//! the run stays deterministic. The supervisor computes in no time and keeps the reference
//! node's clock, like the other nodes here.

use controller_node::Handled;
use ncs_experiment::{Experiment, Role};
use ncs_protocol::{BUFFER_LEN, Codec, CommandAction, Key, Message};
use ncs_supervisor::remote::{RemoteConfig, RemoteCounters, RemoteSupervisor};
use serde::Serialize;

use super::network::{Delivery, PacketKind, Path as NetPath, PathReport};
use super::{Dir, Engine, EngineError, Event, config_error};

/// What the supervisor node and its link did, in `testbed-stats.json`.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SupervisorReport {
    /// Controller to supervisor (the servo's state, the acknowledgements).
    pub to_supervisor: PathReport,
    /// Supervisor to controller (commands).
    pub to_controller: PathReport,
    /// The supervisor core's counters.
    pub core: RemoteCounters,
    /// Commands the controller applied (first copies).
    pub applied: u64,
    /// Commands it refused (range, safety layer, not permitted from the supervisor node).
    pub refused: u64,
    /// Copies of commands already handled, acknowledged again.
    pub repeated: u64,
    /// Gain sets (`SetGains`) put in force.
    pub gains_applied: u64,
    /// MRFC switches (`mrfc`) put in force.
    pub mrfc_applied: u64,
    /// Datagrams the supervisor's codec refused.
    pub undecodable: u64,
}

/// The supervisor node's state.
pub(super) struct SupervisorShell {
    core: RemoteSupervisor,
    codec: Codec,
    key: Option<Key>,
    reference: Role,
    pub(super) to_supervisor: NetPath,
    pub(super) to_controller: NetPath,
    applied: u64,
    refused: u64,
    repeated: u64,
    gains_applied: u64,
    mrfc_applied: u64,
    undecodable: u64,
}

impl SupervisorShell {
    /// The supervisor of `exp`, or none when its servo supervises itself.
    pub(super) fn new(
        exp: &Experiment,
        key: Option<&Key>,
        epoch: i64,
    ) -> Result<Option<Self>, EngineError> {
        if !exp.remote_supervision() {
            return Ok(None);
        }
        let servo = &exp.controller.servo;
        let control = exp
            .controller
            .servo_control_mode()
            .map_err(|e| config_error("supervisor")(e.to_string()))?;
        let s = &exp.supervisor;
        let config = RemoteConfig {
            reorder: s.reorder,
            max_gap: s.max_gap,
            resend: s.resend,
            retries: s.retries,
            ..RemoteConfig::from_servo(servo, control, exp.run.period)
        };
        let core =
            RemoteSupervisor::new(config).map_err(|e| config_error("supervisor")(e.to_string()))?;
        let seed = exp.run.seed;
        let link = &exp.network.supervisor;
        Ok(Some(SupervisorShell {
            core,
            codec: Codec::new(exp.supervision_codec_config(key)),
            key: key.cloned(),
            reference: exp.clock.reference,
            to_supervisor: NetPath::new("to-supervisor", link, seed, epoch)?,
            to_controller: NetPath::new("to-controller", link, seed, epoch)?,
            applied: 0,
            refused: 0,
            repeated: 0,
            gains_applied: 0,
            mrfc_applied: 0,
            undecodable: 0,
        }))
    }

    /// The run is over: the held ticks are fed (their commands would come too late to send).
    pub(super) fn finish(mut self) -> SupervisorReport {
        self.core.handle_end();
        SupervisorReport {
            to_supervisor: self.to_supervisor.report(),
            to_controller: self.to_controller.report(),
            core: self.core.counters(),
            applied: self.applied,
            refused: self.refused,
            repeated: self.repeated,
            gains_applied: self.gains_applied,
            mrfc_applied: self.mrfc_applied,
            undecodable: self.undecodable,
        }
    }
}

impl Engine {
    /// After the controller's tick at `t`: its servo-state datagram, when one is due, to the
    /// supervisor.
    pub(super) fn supervisor_after_tick(&mut self, t: i64) {
        if self.supervisor.is_none() {
            return;
        }
        let now = self.clocks.to_ref(Role::Controller, t);
        let mut buf = [0u8; BUFFER_LEN];
        let Some(Ok(len)) = self.controller.node.poll_servo_state(now, &mut buf) else {
            return;
        };
        self.queue.push(
            t,
            Event::Send {
                dir: Dir::ToSupervisor,
                kind: PacketKind::ServoState,
                payload: buf[..len].to_vec(),
            },
        );
    }

    /// A datagram delivered to the supervisor (servo state or an acknowledgement): its
    /// commands leave at once.
    pub(super) fn supervisor_receive(&mut self, delivery: &Delivery) {
        let Some(sup) = &mut self.supervisor else {
            return;
        };
        let now = self.clocks.to_ref(sup.reference, delivery.at);
        match sup.codec.decode(&delivery.payload, now) {
            Ok(received) => match received.message {
                Message::ServoState(state) => sup.core.handle_state(&state),
                Message::CommandAck(ack) => sup.core.handle_ack(&ack),
                _ => sup.undecodable += 1,
            },
            Err(_) => sup.undecodable += 1,
        }
        let mut buf = [0u8; BUFFER_LEN];
        while let Some(command) = sup.core.poll_command() {
            let Ok(bytes) = sup.codec.encode(&Message::Command(command), now, &mut buf) else {
                continue;
            };
            let payload = bytes.to_vec();
            self.queue.push(
                delivery.at,
                Event::Send {
                    dir: Dir::FromSupervisor,
                    kind: PacketKind::Command,
                    payload,
                },
            );
        }
    }

    /// A command delivered to the controller: the controller core checks, applies and
    /// acknowledges it; the acknowledgement leaves at once.
    pub(super) fn supervisor_command_arrives(&mut self, delivery: &Delivery) {
        let Some(sup) = &mut self.supervisor else {
            return;
        };
        let now = self.clocks.to_ref(Role::Controller, delivery.at);
        // What the command asks, for the counts only (the controller decodes it itself).
        let action = ncs_protocol::decode_packet(&delivery.payload, sup.key.as_ref())
            .ok()
            .and_then(|(_, message)| match message {
                Message::Command(command) => Some(command.action),
                _ => None,
            });
        // Refusals by the codec are counted by the node.
        if let Ok(Handled::Supervisory {
            applied, repeated, ..
        }) = self.controller.node.handle_datagram(now, &delivery.payload)
        {
            if repeated {
                sup.repeated += 1;
            } else if applied {
                sup.applied += 1;
                match action {
                    Some(CommandAction::SetGains { .. }) => sup.gains_applied += 1,
                    Some(CommandAction::SetParameter { .. }) => sup.mrfc_applied += 1,
                    _ => {}
                }
            } else {
                sup.refused += 1;
            }
        }
        let mut buf = [0u8; BUFFER_LEN];
        while let Some(encoded) = self.controller.node.poll_command_ack(now, &mut buf) {
            let Ok(len) = encoded else { continue };
            self.queue.push(
                delivery.at,
                Event::Send {
                    dir: Dir::ToSupervisor,
                    kind: PacketKind::CommandAck,
                    payload: buf[..len].to_vec(),
                },
            );
        }
    }
}
