//! The sensor in the testbed: [`SensorCore`] at its fast rate, reading the plant through a
//! simulated DAQ round trip and sending an encoded `SensorSample` once per period.

use std::path::Path;

use ncs_experiment::{Experiment, Role};
use ncs_protocol::time::RefTime;
use ncs_protocol::{Codec, CodecConfig, Message, SensorSample};
use ncs_runtime::process::RealtimeReport;
use ncs_runtime::ticker::LatenessHistogram;
use ncs_shell::sensor::{
    DaqCounters as SensorDaq, ReceiveCounters as SensorReceive, RunEnd as SensorEnd,
    SendCounters as SensorSend, SensorStats,
};
use ncs_shell::trace_file::TraceFile;
use sensor_node::SensorCore;
use sensor_node::record::SampleRow;

use super::network::PacketKind;
use super::{DAQ_ROUND_TRIP, Dir, Engine, EngineError, Event, config_error, io, ticker_stats};

/// The sensor node's shell state.
pub(super) struct SensorShell {
    core: SensorCore,
    codec: Codec,
    pub(super) fast_period_ns: i64,
    pub(super) samples_per_period: u64,
    pub(super) end_k_fast: u64,
    trace: TraceFile,
    daq: SensorDaq,
    send: SensorSend,
    ticker: LatenessHistogram,
    ticks: u64,
    daq_read: LatenessHistogram,
    read_to_send: LatenessHistogram,
}

impl SensorShell {
    /// The sensor for a plant with `outputs` outputs.
    pub(super) fn new(
        exp: &Experiment,
        out_dir: &Path,
        codec: CodecConfig,
        outputs: usize,
    ) -> Result<Self, EngineError> {
        let period_ns = exp.run.period.as_nanos();
        let core =
            SensorCore::new(&exp.sensor).map_err(|e| config_error("sensor")(e.to_string()))?;
        if core.output_count() < exp.sensor.channels || exp.sensor.channels != outputs {
            return Err(EngineError::Config(format!(
                "sensor: [sensor] channels = {}, the plant has {outputs} outputs",
                exp.sensor.channels
            )));
        }
        let samples_per_period = core.samples_per_period();
        if samples_per_period == 0 || period_ns % samples_per_period as i64 != 0 {
            return Err(EngineError::Config(format!(
                "sensor: the period is not divisible into {samples_per_period} fast samples"
            )));
        }
        let name = ncs_shell::sensor::TRACE_FILE;
        let trace = TraceFile::create(
            &out_dir.join(name),
            &sensor_node::record::header(core.output_count()),
        )
        .map_err(io(format!("creating {name}")))?;
        Ok(SensorShell {
            codec: Codec::new(codec),
            fast_period_ns: period_ns / samples_per_period as i64,
            samples_per_period,
            end_k_fast: exp.run.steps() * samples_per_period,
            core,
            trace,
            daq: SensorDaq::default(),
            send: SensorSend::default(),
            ticker: LatenessHistogram::new(),
            ticks: 0,
            daq_read: LatenessHistogram::new(),
            read_to_send: LatenessHistogram::new(),
        })
    }

    /// `sensor-stats.json` without the clock section, as the daemon writes it.
    pub(super) fn stats(
        &self,
        exp: &Experiment,
        epoch: i64,
        realtime: RealtimeReport,
    ) -> SensorStats {
        SensorStats {
            node_id: exp.nodes.node(Role::Sensor).id,
            run_id: exp.run.effective_run_id(),
            epoch_ns: Some(epoch),
            sample_period_ns: self.fast_period_ns,
            ended_by: SensorEnd::Duration,
            ticker: ticker_stats(&self.ticker, self.ticks),
            daq_read: self.daq_read.summary(),
            read_to_send: self.read_to_send.summary(),
            daq: self.daq,
            // The plant is simulated in-process: no DAQ device to describe.
            daq_device: None,
            core: self.core.counters(),
            send: self.send,
            receive: SensorReceive::default(),
            starts_refused: 0,
            commands_ignored: 0,
            realtime,
        }
    }

    /// Flushes the trace.
    pub(super) fn finish(self) -> Result<(), EngineError> {
        self.trace
            .finish()
            .map_err(io("writing sensor-trace.csv"))?;
        Ok(())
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

    pub(super) fn sensor_read(
        &mut self,
        t: i64,
        k_fast: u64,
        started: i64,
    ) -> Result<(), EngineError> {
        let raw = self.plant_read(t);
        self.sensor.daq.reads += 1;
        self.sensor.daq_read.record(DAQ_ROUND_TRIP);
        let plant_time = self.plant.grid.plant_time().map(RefTime::as_nanos);
        let sampled_at = self.clocks.to_ref(Role::Sensor, t);
        let sample = match self.sensor.core.handle_sample(sampled_at, k_fast, &raw) {
            Ok(Some(sample)) => sample,
            Ok(None) => return Ok(()),
            Err(error) => {
                tracing::warn!(%error, "Frame refused by the core");
                return Ok(());
            }
        };
        let sent = started + DAQ_ROUND_TRIP.as_nanos();
        let send_at = self.clocks.to_ref(Role::Sensor, sent);
        let deadline = self.deadline(k_fast, self.sensor.fast_period_ns, 0);
        let message = Message::SensorSample(SensorSample {
            k: sample.k,
            sampled_at: sample.sampled_at,
            outputs: sample.outputs.clone(),
        });
        let (sent_at_ns, read_to_send_ns) =
            match self.sensor.codec.encode(&message, send_at, &mut self.buf) {
                Ok(bytes) => {
                    let payload = bytes.to_vec();
                    self.queue.push(
                        sent,
                        Event::Send {
                            dir: Dir::Up,
                            kind: PacketKind::SensorSample,
                            payload,
                        },
                    );
                    self.sensor.send.sent += 1;
                    self.sensor.read_to_send.record(DAQ_ROUND_TRIP);
                    (Some(send_at.as_nanos()), Some(DAQ_ROUND_TRIP.as_nanos()))
                }
                Err(error) => {
                    self.sensor.send.encode_errors += 1;
                    tracing::warn!(%error, k = sample.k, "Could not encode sample");
                    (None, None)
                }
            };
        let lateness = self.clocks.to_ref(Role::Sensor, started) - deadline;
        self.sensor
            .trace
            .write(&SampleRow {
                k: sample.k,
                k_fast,
                sampled_at_ns: sample.sampled_at.as_nanos(),
                plant_time_ns: plant_time,
                lateness_ns: lateness.as_nanos(),
                daq_read_ns: DAQ_ROUND_TRIP.as_nanos(),
                sent_at_ns,
                read_to_send_ns,
                outputs: &sample.outputs,
            })
            .map_err(io("writing sensor-trace.csv"))
    }
}
