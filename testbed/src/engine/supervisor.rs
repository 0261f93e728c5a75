//! The supervisor node in the testbed: the remote supervision core
//! ([`RemoteSupervisor`]) as a fifth node with its own two network paths, run when
//! `[controller.servo] supervision = "remote"`.
//!
//! After every controller tick at which the servo ran, the controller's tick record (tick,
//! reference, measured output, the reference model's output, the gains in force and whether
//! MRFC is engaged) goes to the supervisor over the path `to-supervisor`; the parameter changes
//! the supervisor returns come back over `to-controller` and are handed to the running law's
//! `set_parameter` on arrival, which checks them (range, safety layer) as it checks an
//! operator's. Both paths are `[network.supervisor]`, each with its own random stream, so the
//! run stays deterministic. The supervisor computes in no time, like the other nodes here.
//!
//! What crosses the paths is the report's and the change's postcard encoding: the wire
//! message that carries the servo's gains and MRFC state from the controller node to a
//! supervisor node is not in the protocol (docs/supervisor.md).

use controller_node::record::TickRecord;
use ncs_experiment::Experiment;
use ncs_supervisor::law::SupervisionSite;
use ncs_supervisor::remote::{
    ChannelReport, ParameterChange, RemoteConfig, RemoteCounters, RemoteSupervisor, ServoReport,
};
use serde::Serialize;

use super::network::{Delivery, PacketKind, Path as NetPath, PathReport};
use super::{Dir, Engine, EngineError, Event, config_error};

/// What the supervisor node and its link did, in `testbed-stats.json`.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SupervisorReport {
    /// Controller to supervisor (the servo's ticks).
    pub to_supervisor: PathReport,
    /// Supervisor to controller (parameter changes).
    pub to_controller: PathReport,
    /// The supervisor core's counters.
    pub core: RemoteCounters,
    /// Parameter changes the controller's law put in force.
    pub applied: u64,
    /// Parameter changes it refused (range, safety layer).
    pub refused: u64,
    /// Gain changes (`kp`, `ki` or `kd`) put in force.
    pub gains_applied: u64,
    /// MRFC switches (`mrfc`) put in force.
    pub mrfc_applied: u64,
    /// Packets on either path that did not decode.
    pub undecodable: u64,
}

/// The supervisor node's state.
pub(super) struct SupervisorShell {
    core: RemoteSupervisor,
    pub(super) to_supervisor: NetPath,
    pub(super) to_controller: NetPath,
    applied: u64,
    refused: u64,
    gains_applied: u64,
    mrfc_applied: u64,
    undecodable: u64,
}

impl SupervisorShell {
    /// The supervisor of `exp`, or none when its servo supervises itself.
    pub(super) fn new(exp: &Experiment, epoch: i64) -> Result<Option<Self>, EngineError> {
        let servo = &exp.controller.servo;
        if servo.supervision != SupervisionSite::Remote {
            return Ok(None);
        }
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
            to_supervisor: NetPath::new("to-supervisor", link, seed, epoch)?,
            to_controller: NetPath::new("to-controller", link, seed, epoch)?,
            applied: 0,
            refused: 0,
            gains_applied: 0,
            mrfc_applied: 0,
            undecodable: 0,
        }))
    }

    /// The run is over: the held ticks are fed (their changes would come too late to send).
    pub(super) fn finish(mut self) -> SupervisorReport {
        self.core.handle_end();
        SupervisorReport {
            to_supervisor: self.to_supervisor.report(),
            to_controller: self.to_controller.report(),
            core: self.core.counters(),
            applied: self.applied,
            refused: self.refused,
            gains_applied: self.gains_applied,
            mrfc_applied: self.mrfc_applied,
            undecodable: self.undecodable,
        }
    }
}

/// The servo tick of `record`, when the servo ran at it.
fn servo_report(record: &TickRecord) -> Option<ServoReport> {
    if !record.supervised {
        return None;
    }
    let y = record.measured_output()?;
    record.sent_input()?;
    let s = &record.supervision;
    let channels = (0..s.gains.len())
        .map(|c| ChannelReport {
            r: record.reference.get(c).copied().unwrap_or(f64::NAN),
            y: y.get(c).copied().unwrap_or(f64::NAN),
            y_m: s.model.get(c).copied(),
            gains: s.gains[c],
            mrfc: s.mode.get(c).is_some_and(|&m| m == 1.0),
        })
        .collect();
    Some(ServoReport {
        k: record.k,
        channels,
    })
}

impl Engine {
    /// After the controller's tick at `t`: its servo tick to the supervisor.
    pub(super) fn supervisor_after_tick(&mut self, t: i64) {
        if self.supervisor.is_none() {
            return;
        }
        let Some(report) = servo_report(self.controller.node.record()) else {
            return;
        };
        let Ok(payload) = postcard::to_stdvec(&report) else {
            return;
        };
        self.queue.push(
            t,
            Event::Send {
                dir: Dir::ToSupervisor,
                kind: PacketKind::ServoReport,
                payload,
            },
        );
    }

    /// A servo tick delivered to the supervisor: its parameter changes leave at once.
    pub(super) fn supervisor_receive(&mut self, delivery: &Delivery) {
        let Some(sup) = &mut self.supervisor else {
            return;
        };
        match postcard::from_bytes::<ServoReport>(&delivery.payload) {
            Ok(report) => sup.core.handle_report(report),
            Err(_) => sup.undecodable += 1,
        }
        while let Some(change) = sup.core.poll_command() {
            let Ok(payload) = postcard::to_stdvec(&change) else {
                continue;
            };
            self.queue.push(
                delivery.at,
                Event::Send {
                    dir: Dir::FromSupervisor,
                    kind: PacketKind::ParameterChange,
                    payload,
                },
            );
        }
    }

    /// A parameter change delivered to the controller: the running law checks and applies it.
    pub(super) fn supervisor_change_arrives(&mut self, delivery: &Delivery) {
        let Some(sup) = &mut self.supervisor else {
            return;
        };
        let Ok(change) = postcard::from_bytes::<ParameterChange>(&delivery.payload) else {
            sup.undecodable += 1;
            return;
        };
        match self
            .controller
            .node
            .law_mut()
            .set_parameter(&change.name, change.value)
        {
            Ok(()) => {
                sup.applied += 1;
                if change.name.starts_with("mrfc") {
                    sup.mrfc_applied += 1;
                } else {
                    sup.gains_applied += 1;
                }
            }
            Err(e) => {
                sup.refused += 1;
                tracing::debug!(%e, "Supervisor's parameter change refused");
            }
        }
    }
}
