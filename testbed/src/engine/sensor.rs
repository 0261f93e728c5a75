//! The sensor in the testbed: [`SensorNode`], the daemon's sensor core, at its fast rate,
//! reading the plant through a simulated DAQ round trip and sending the encoded `SensorSample`
//! it returns once per period; its stats are built as the daemon builds them
//! ([`SensorStats::new`]).

use std::path::Path;

use ncs_daq::DaqReading;
use ncs_experiment::{Experiment, Role};
use ncs_protocol::CodecConfig;
use ncs_protocol::time::RefTime;
use ncs_runtime::process::RealtimeReport;
use ncs_runtime::ticker::LatenessHistogram;
use ncs_shell::sensor::{RunEnd as SensorEnd, SensorShellStats, SensorStats};
use ncs_shell::trace_file::{TraceFile, TraceSignals};
use sensor_node::SensorNode;
use sensor_node::node::{DaqFrame, ReadingOutcome};
use sensor_node::record::{SampleRow, ShellTiming};

use super::network::PacketKind;
use super::{DAQ_ROUND_TRIP, Dir, Engine, EngineError, Event, config_error, io, ticker_stats};

/// The sensor node's shell state.
pub(super) struct SensorShell {
    node: SensorNode,
    pub(super) fast_period_ns: i64,
    pub(super) samples_per_period: u64,
    pub(super) end_k_fast: u64,
    trace: TraceFile,
    /// The row being written, its buffer reused sample after sample.
    row: SampleRow,
    ticker: LatenessHistogram,
    ticks: u64,
    daq_read: LatenessHistogram,
    read_to_send: LatenessHistogram,
}

impl SensorShell {
    /// The sensor for a plant with `outputs` outputs, started at `epoch`.
    pub(super) fn new(
        exp: &Experiment,
        out_dir: &Path,
        codec: CodecConfig,
        outputs: usize,
        epoch: i64,
    ) -> Result<Self, EngineError> {
        let error = |e: sensor_node::NodeError| config_error("sensor")(e.to_string());
        let mut node = SensorNode::new(&exp.sensor, codec, exp.run.period).map_err(error)?;
        node.check_daq_outputs(outputs).map_err(error)?;
        node.start(RefTime::from_nanos(epoch))
            .map_err(|e| config_error("sensor")(e.to_string()))?;
        let samples_per_period = node.samples_per_period();
        let name = ncs_shell::sensor::TRACE_FILE;
        let mut trace = TraceFile::create(
            &out_dir.join(name),
            &TraceSignals::of_experiment(exp)
                .label(&sensor_node::record::header(node.output_count())),
        )
        .map_err(io(format!("creating {name}")))?;
        trace.set_epoch(epoch);
        Ok(SensorShell {
            fast_period_ns: node.sample_period().as_nanos(),
            samples_per_period,
            end_k_fast: exp.run.steps() * samples_per_period,
            node,
            trace,
            row: SampleRow::default(),
            ticker: LatenessHistogram::new(),
            ticks: 0,
            daq_read: LatenessHistogram::new(),
            read_to_send: LatenessHistogram::new(),
        })
    }

    /// Flushes the trace; `sensor-stats.json` without the clock section, as the daemon writes
    /// it.
    pub(super) fn finish(self, realtime: RealtimeReport) -> SensorStats {
        let traces_incomplete = self.trace.finish().err().into_iter().collect();
        SensorStats::new(
            self.node.snapshot(),
            SensorShellStats {
                ended_by: SensorEnd::Duration,
                ticker: ticker_stats(&self.ticker, self.ticks),
                daq_read: self.daq_read.summary(),
                read_to_send: self.read_to_send.summary(),
                // The plant is simulated in-process: no DAQ device to describe.
                daq_device: None,
                socket_errors: 0,
                realtime,
                traces_incomplete,
            },
        )
    }
}

impl Engine {
    pub(super) fn sensor_tick(&mut self, t: i64, k_fast: u64) {
        let deadline = self.deadline(k_fast, self.sensor.fast_period_ns, 0);
        let lateness = self.clocks.to_ref(Role::Sensor, t) - deadline;
        self.sensor.ticker.record(lateness);
        self.sensor.ticks += 1;
        if k_fast.is_multiple_of(self.sensor.samples_per_period) {
            self.clocks.record_error(Role::Sensor, t);
        }
        let half = DAQ_ROUND_TRIP.as_nanos() / 2;
        self.queue
            .push(t + half, Event::SensorRead { k_fast, started: t });
        self.schedule_sensor(k_fast + 1);
    }

    pub(super) fn sensor_read(&mut self, t: i64, k_fast: u64, started: i64) {
        let raw = self.plant_read(t);
        self.sensor.daq_read.record(DAQ_ROUND_TRIP);
        let frame = DaqFrame {
            k_fast,
            sampled_at: self.clocks.to_ref(Role::Sensor, t),
            values: &raw,
            reading: DaqReading {
                plant_time: self.plant.last_read_time,
                attempts: 1,
            },
        };
        let sent = started + DAQ_ROUND_TRIP.as_nanos();
        let send_at = self.clocks.to_ref(Role::Sensor, sent);
        let read_to_send = match self
            .sensor
            .node
            .handle_reading(frame, send_at, &mut self.buf)
        {
            ReadingOutcome::Send { len, .. } => {
                let payload = self.buf[..len].to_vec();
                self.queue.push(
                    sent,
                    Event::Send {
                        dir: Dir::Up,
                        kind: PacketKind::SensorSample,
                        payload,
                    },
                );
                self.sensor.node.handle_sent();
                self.sensor.read_to_send.record(DAQ_ROUND_TRIP);
                Some(DAQ_ROUND_TRIP)
            }
            ReadingOutcome::Unsent { .. } => None,
            ReadingOutcome::Quiet | ReadingOutcome::Refused(_) => return,
        };
        let deadline = self.deadline(k_fast, self.sensor.fast_period_ns, 0);
        let lateness = self.clocks.to_ref(Role::Sensor, started) - deadline;
        let sensor = &mut self.sensor;
        sensor.row.set(
            sensor.node.record(),
            &ShellTiming {
                lateness,
                daq_read: DAQ_ROUND_TRIP,
                read_to_send,
            },
        );
        sensor.trace.write(&sensor.row);
    }
}

impl Engine {
    /// An actuator report reaching the co-located sensor at true time `t` (`[actuator]
    /// report-to = "sensor"`), handed to the node (which counts every refusal) on the sensor's
    /// reference clock; it goes with the next sample after its step.
    pub(super) fn sensor_receive(&mut self, t: i64, payload: &[u8]) {
        let now = self.clocks.to_ref(Role::Sensor, t);
        if let Err(error) = self.sensor.node.handle_datagram(now, payload) {
            tracing::debug!(%error, "Sensor dropped a report");
        }
    }
}
