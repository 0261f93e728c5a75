//! The plant in the testbed: plant-sim's [`PlantNode`], the daemon's plant core, driven through
//! DAQ request and reply bytes at the round trip's midpoint; its ground-truth rows go to
//! `plant-trace.csv` and its stats are built as the daemon builds them ([`PlantStats::new`]).
//!
//! The sensor's reads and the actuator's writes are encoded as the daemons' DAQ client encodes
//! them (a `ReadOutputs`, an acknowledged `WriteInputs`) and handed to
//! [`PlantNode::handle_datagram`], so the requests are decoded, checked, served and counted by
//! the same code as on the plant-sim socket, and the replies decoded as the client decodes
//! them: from the sensor's node id (reads) and the actuator's (writes, the only writer), tagged
//! with the link key when the run has a key.

use std::path::Path;

use ncs_daq::wire::{LinkKey, MAX_PACKET_LEN, Reply, Request, decode_reply, encode_request};
use ncs_experiment::{Experiment, Role};
use ncs_protocol::CodecConfig;
use ncs_protocol::time::RefTime;
use ncs_runtime::process::RealtimeReport;
use ncs_runtime::ticker::LatenessSummary;
use ncs_shell::plant::{PlantShellStats, PlantStats, RunEnd as PlantEnd, SocketCounters};
use ncs_shell::trace_file::{TraceFile, TraceSignals};
use plant_sim::SimulatedPlant;
use plant_sim::node::{Handled, PlantNode, PlantNodeConfig};
use plant_sim::record::GroundTruthRow;

use super::{Engine, EngineError, PHYSICS_STEP, config_error, io};

/// The plant daemon's state, in virtual time.
pub(super) struct PlantShell {
    pub(super) node: PlantNode,
    csv: TraceFile,
    /// The row being written, its buffers reused step after step.
    row: GroundTruthRow,
    next_request_id: u32,
    /// The DAQ link key, when the run has a key.
    link_key: Option<LinkKey>,
    /// The node ids the reads and the writes come from.
    sensor: u16,
    actuator: u16,
    request: Vec<u8>,
    reply: Vec<u8>,
    /// The plant time the last read's reply carried.
    pub(super) last_read_time: Option<RefTime>,
}

impl PlantShell {
    /// The plant, as plant-sim's daemon builds it, started at `epoch`.
    pub(super) fn new(
        exp: &Experiment,
        out_dir: &Path,
        codec: CodecConfig,
        epoch: i64,
    ) -> Result<Self, EngineError> {
        let simulated = SimulatedPlant::new(&exp.plant, exp.run.seed)
            .map_err(|e| config_error("plant")(e.to_string()))?;
        let config = PlantNodeConfig {
            physics_step: PHYSICS_STEP,
            period: exp.run.period,
            duration: Some(exp.run.duration),
            daq_writer: Some(exp.nodes.node(Role::Actuator).id),
        };
        let link_key = codec.key.as_ref().map(LinkKey::derive);
        let mut node = PlantNode::new(simulated, codec, config)
            .map_err(|e| config_error("plant")(e.to_string()))?;
        node.start(RefTime::from_nanos(epoch))
            .map_err(|e| config_error("plant")(e.to_string()))?;
        let name = ncs_shell::plant::TRACE_FILE;
        let mut csv = TraceFile::create(
            &out_dir.join(name),
            &TraceSignals::of_experiment(exp).label(&plant_sim::record::header(
                node.output_count(),
                node.input_count(),
            )),
        )
        .map_err(io(format!("creating {name}")))?;
        csv.set_epoch(epoch);
        Ok(PlantShell {
            node,
            csv,
            row: GroundTruthRow::default(),
            next_request_id: 0,
            link_key,
            sensor: exp.nodes.node(Role::Sensor).id,
            actuator: exp.nodes.node(Role::Actuator).id,
            request: vec![0; MAX_PACKET_LEN],
            reply: vec![0; MAX_PACKET_LEN],
            last_read_time: None,
        })
    }

    /// Flushes the trace; `plant-stats.json`, as the daemon writes it.
    pub(super) fn finish(self, realtime: RealtimeReport) -> PlantStats {
        let traces_incomplete = self.csv.finish().err().into_iter().collect();
        PlantStats::new(
            self.node.snapshot(),
            PlantShellStats {
                ended_by: PlantEnd::Duration,
                // No socket and no wall clock: nothing to time.
                service_time: LatenessSummary::default(),
                handling_time: LatenessSummary::default(),
                physics_lag: LatenessSummary::default(),
                socket: SocketCounters::default(),
                rx_timestamps: "virtual".to_owned(),
                realtime,
                traces_incomplete,
            },
        )
    }

    /// Sends `request` of node `client` to the plant at `t`, as the DAQ client sends it; the
    /// decoded reply.
    fn exchange(&mut self, t: i64, client: u16, request: &Request) -> Option<Reply> {
        let len = match encode_request(request, client, self.link_key.as_ref(), &mut self.request) {
            Ok(len) => len,
            Err(error) => {
                tracing::error!(%error, "DAQ request not encoded");
                return None;
            }
        };
        let now = RefTime::from_nanos(t);
        match self
            .node
            .handle_datagram(now, &self.request[..len], &mut self.reply)
        {
            Ok(Handled::Daq(served)) => {
                let reply = self.reply.get(..served.reply_len()?)?;
                decode_reply(reply, self.link_key.as_ref())
                    .inspect_err(|error| tracing::error!(%error, "DAQ reply not decoded"))
                    .ok()
                    .map(|reply| reply.message)
            }
            Ok(other) => {
                tracing::error!(?other, "DAQ request taken for run control");
                None
            }
            Err(error) => {
                tracing::error!(%error, "DAQ request refused");
                None
            }
        }
    }

    fn request_id(&mut self) -> u32 {
        self.next_request_id = self.next_request_id.wrapping_add(1);
        self.next_request_id
    }
}

impl Engine {
    /// Writes `inputs` to the plant at `t` (a DAQ write's midpoint).
    pub(super) fn plant_write(&mut self, t: i64, inputs: &[f64]) {
        let request = Request::WriteInputs {
            id: self.plant.request_id(),
            ack: true,
            inputs: inputs.to_vec(),
        };
        let actuator = self.plant.actuator;
        match self.plant.exchange(t, actuator, &request) {
            Some(Reply::Written { .. }) => {}
            Some(Reply::Refused { reason, .. }) => {
                tracing::warn!(%reason, "Plant refused the write");
            }
            other => tracing::error!(?other, "Unexpected reply to a DAQ write"),
        }
        self.drain_plant();
    }

    /// Reads the plant's outputs at `t` (a DAQ read's midpoint). The reply's plant time is in
    /// `self.plant.last_read_time`; a read that fails (it cannot, with requests encoded here)
    /// returns NaN, which the sensor treats as a failed channel.
    pub(super) fn plant_read(&mut self, t: i64) -> Vec<f64> {
        let request = Request::ReadOutputs {
            id: self.plant.request_id(),
        };
        let sensor = self.plant.sensor;
        let values = match self.plant.exchange(t, sensor, &request) {
            Some(Reply::Outputs {
                plant_time_ns,
                values,
                ..
            }) => {
                self.plant.last_read_time = Some(RefTime::from_nanos(plant_time_ns));
                values
            }
            other => {
                tracing::error!(?other, "Unexpected reply to a DAQ read");
                self.plant.last_read_time = None;
                vec![f64::NAN; self.plant.node.output_count()]
            }
        };
        self.drain_plant();
        values
    }

    /// The physics runs to exactly `t` (the end of the run).
    pub(super) fn plant_advance(&mut self, t: i64) {
        self.plant.node.handle_timeout(RefTime::from_nanos(t));
        self.drain_plant();
    }

    fn drain_plant(&mut self) {
        let plant = &mut self.plant;
        for step in plant.node.drain_trace() {
            plant.row.set(&step);
            plant.csv.write(&plant.row);
            let end = step.record.end.as_nanos();
            if end % self.period_ns == 0
                && let Some(slot) = self.truth.get_mut((end / self.period_ns) as usize)
            {
                *slot = Some(step.record.true_outputs);
            }
        }
    }
}
