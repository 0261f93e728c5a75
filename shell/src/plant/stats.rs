//! The daemon's final JSON summary (`plant-stats.json`): a serde snapshot of everything it
//! counted, so that evaluation never has to parse logs.

use ncs_daq::ServerCounters;
use ncs_protocol::DropCounters;
use ncs_runtime::process::RealtimeReport;
use ncs_runtime::ticker::LatenessSummary;
use serde::Serialize;

use crate::run::RunEnd;

use plant_sim::fault::{Fault, StrokeEnd};
use plant_sim::plant::Signal;
use plant_sim::simulated::PlantCounters;

/// Most stroke-limit contacts listed one by one; the rest are only counted.
pub const MAX_LISTED_FAULTS: usize = 1000;

/// Name and unit of one plant signal.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SignalInfo {
    /// E.g. `"x-position"`.
    pub name: String,
    /// E.g. `"mm"`.
    pub unit: String,
}

impl From<&Signal> for SignalInfo {
    fn from(s: &Signal) -> Self {
        SignalInfo {
            name: s.name.clone(),
            unit: s.unit.clone(),
        }
    }
}

/// One end-stop contact, in reference time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct StrokeLimitRecord {
    /// When the contact happened (reference time, ns).
    pub t_ns: i64,
    /// Output index of the axis.
    pub axis: usize,
    /// Which end.
    pub end: StrokeEnd,
}

impl StrokeLimitRecord {
    /// The record of `fault` if it is a stroke-limit contact; `epoch_ns` converts its time.
    pub fn from_fault(fault: &Fault, epoch_ns: i64) -> Option<Self> {
        match *fault {
            Fault::StrokeLimit { axis, end, at } => Some(StrokeLimitRecord {
                t_ns: epoch_ns.saturating_add(at.as_nanos()),
                axis,
                end,
            }),
            Fault::NonFiniteInput { .. } => None,
        }
    }
}

/// Run-control packets received on the DAQ socket.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct RunControlCounters {
    /// Decoding outcomes by cause (accepted, unauthenticated, replayed, malformed, ...).
    pub decode: DropCounters,
    /// `Start`s that started the run or repeated its epoch.
    pub starts: u64,
    /// `Start`s refused: another period, or another epoch once started.
    pub starts_refused: u64,
    /// `Stop`s.
    pub stops: u64,
    /// Commands that do not apply to the plant (`Hold`, `EmergencyStop`, `Resume`).
    pub commands_ignored: u64,
    /// Valid packets of a kind the plant does not take.
    pub unexpected_kind: u64,
}

/// Socket outcomes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct SocketCounters {
    /// Datagrams received.
    pub datagrams: u64,
    /// Datagrams longer than the receive buffer (dropped).
    pub truncated: u64,
    /// Replies that could not be sent.
    pub send_errors: u64,
    /// Receive errors other than timeouts.
    pub recv_errors: u64,
}

/// The final JSON stats of a run.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct PlantStats {
    /// Node id.
    pub node_id: u16,
    /// Run id.
    pub run_id: u32,
    /// The run's epoch (reference time, ns), if it started.
    pub epoch_ns: Option<i64>,
    /// The physics step (and trace row spacing), ns.
    pub physics_step_ns: i64,
    /// How the run ended.
    pub ended_by: RunEnd,
    /// The plant's final time since the epoch, ns.
    pub plant_time_ns: i64,
    /// Rows written to the ground-truth trace (one per physics step).
    pub trace_rows: u64,
    /// The outputs, in trace order.
    pub outputs: Vec<SignalInfo>,
    /// The inputs, in trace order.
    pub inputs: Vec<SignalInfo>,
    /// True outputs at the end.
    pub final_true_outputs: Vec<f64>,
    /// The plant's counters (steps, stroke-limit faults, saturated inputs, ...).
    pub plant: PlantCounters,
    /// Steps the model refused (see `GridPlant::advance`).
    pub step_errors: u64,
    /// Every stroke-limit contact, up to [`MAX_LISTED_FAULTS`].
    pub stroke_limits: Vec<StrokeLimitRecord>,
    /// Contacts beyond [`MAX_LISTED_FAULTS`], counted only.
    pub stroke_limits_not_listed: u64,
    /// The DAQ server's counters (reads, writes, refused, malformed, ...).
    pub daq: ServerCounters,
    /// DAQ requests answered: from the datagram's arrival (kernel stamp) to the reply sent.
    pub service_time: LatenessSummary,
    /// The same requests from the moment `recv` returned to the reply sent: the daemon's own
    /// work (decode, plant steps, trace rows, encode, `send`), without the thread's wake-up.
    pub handling_time: LatenessSummary,
    /// Physics steps: reference time when the step was computed minus the step's end. Small
    /// when the daemon keeps up; large after a stall (the steps are then caught up, with the
    /// same results).
    pub physics_lag: LatenessSummary,
    /// Run-control packets.
    pub run_control: RunControlCounters,
    /// Socket outcomes.
    pub socket: SocketCounters,
    /// Whether receive stamps come from the kernel or from user space.
    pub rx_timestamps: String,
    /// What real-time scheduling the serving thread got.
    pub realtime: RealtimeReport,
}
