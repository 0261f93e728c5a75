//! The actuator in the testbed: [`ActuatorNode`], datagrams in, plant writes and encoded
//! `ActuatorReport`s out, ticking at `epoch + k h` (plus `[actuator] tick-offset`); with
//! `[actuator] apply = "on-arrival"` it also writes the plant when the node applies a plan at
//! once on its delivery (the daemon's write on arrival, at the same DAQ round-trip midpoint as
//! a tick's write), and writes `actuator-arrivals.csv` as the daemon does. What this engine
//! measures (its DAQ round trips, lateness, the latencies) goes with the node's snapshot into
//! the daemon's [`ActuatorStats::new`].

use std::path::Path;

use actuator_node::record::{
    ArrivalRecord, ArrivalRow, ArrivalTiming, EventRecord, EventRow, EventTiming, TickRow,
    TickTiming,
};
use actuator_node::telemetry::ActuatorSample;
use actuator_node::{ActuatorNode, ApplyMode, Command, Handled, ReportOutcome, ReportTo};
use ncs_experiment::Experiment;
use ncs_experiment::Role;
use ncs_protocol::CodecConfig;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_runtime::process::RealtimeReport;
use ncs_runtime::ticker::{LatenessHistogram, LatenessSummary};
use ncs_shell::actuator::{
    ActuatorStats, DaqCounters as ActuatorDaq, EngineMeasurements, RunEnd as ActuatorEnd,
};
use ncs_shell::trace_file::{TraceFile, TraceSignals};

use super::network::{Delivery, PacketKind};
use super::telemetry::ActuatorTelemetryQueue;
use super::{
    DAQ_ROUND_TRIP, Dir, Engine, EngineError, Event, LOCAL_HOP, config_error, io, ticker_stats,
};

/// The actuator node's shell state.
pub(super) struct ActuatorShell {
    pub(super) node: ActuatorNode,
    ticks_csv: TraceFile,
    /// The tick row being written, its buffer reused tick after tick.
    tick_row: TickRow,
    events_csv: TraceFile,
    /// `actuator-arrivals.csv`, with `apply = "on-arrival"` only (as the daemon).
    arrivals_csv: Option<TraceFile>,
    daq: ActuatorDaq,
    ticker: LatenessHistogram,
    tick_to_write: LatenessHistogram,
    rx_to_write: LatenessHistogram,
    daq_write: LatenessHistogram,
    on_arrival_write: LatenessHistogram,
    /// Its tick offset after `epoch + k h` (`[actuator] tick-offset`: the plan computed
    /// from sample k is applied from tick k when it arrives before the offset, the thesis's
    /// Ch. 4 timing; zero keeps the actuator on the sample grid, like the daemon's default).
    pub(super) offset_ns: i64,
    /// The plant's inputs: the width of the traces' `u` columns.
    pub(super) inputs: usize,
    /// `[actuator] report-to`: the uplink to the controller, or the hop to the sensor.
    report_to: ReportTo,
    /// The live telemetry's windows, when the caller asked for them.
    pub(super) telemetry: Option<ActuatorTelemetryQueue>,
}

impl ActuatorShell {
    /// The actuator for a plant with `inputs` inputs, in a run of epoch `epoch` (ns); with
    /// `telemetry_rate_hz`, its telemetry windows at that rate.
    pub(super) fn new(
        exp: &Experiment,
        out_dir: &Path,
        codec: CodecConfig,
        inputs: usize,
        epoch: i64,
        telemetry_rate_hz: Option<f64>,
    ) -> Result<Self, EngineError> {
        let offset = exp.actuator.tick_offset();
        if offset < TimeDelta::ZERO || offset >= exp.run.period {
            return Err(EngineError::Config(format!(
                "actuator tick offset {offset:?}: must be in [0, the period)"
            )));
        }
        let node = ActuatorNode::new(exp.actuator.clone(), codec, exp.run.period)
            .map_err(|e| config_error("actuator")(e.to_string()))?;
        if exp.actuator.inputs != inputs {
            return Err(EngineError::Config(format!(
                "actuator: [actuator] inputs = {}, the plant has {inputs} inputs",
                exp.actuator.inputs
            )));
        }
        let labels = TraceSignals::of_experiment(exp);
        let create = |name: &str, header: &str| {
            let mut trace = TraceFile::create(&out_dir.join(name), &labels.label(header))
                .map_err(io(format!("creating {name}")))?;
            trace.set_epoch(epoch);
            Ok::<_, EngineError>(trace)
        };
        let arrivals_csv = match exp.actuator.apply {
            ApplyMode::OnTick => None,
            ApplyMode::OnArrival => Some(create(
                ncs_shell::actuator::ARRIVALS_FILE,
                &actuator_node::record::arrival_header(inputs),
            )?),
        };
        let telemetry = telemetry_rate_hz
            .map(|rate| {
                ActuatorTelemetryQueue::new(RefTime::from_nanos(epoch), exp.run.period, rate)
                    .map_err(|e| config_error("actuator telemetry")(e.to_string()))
            })
            .transpose()?;
        Ok(ActuatorShell {
            telemetry,
            node,
            ticks_csv: create(
                ncs_shell::actuator::TRACE_FILE,
                &actuator_node::record::tick_header(inputs),
            )?,
            events_csv: create(
                ncs_shell::actuator::EVENTS_FILE,
                &actuator_node::record::event_header(inputs),
            )?,
            arrivals_csv,
            tick_row: TickRow::default(),
            daq: ActuatorDaq::default(),
            ticker: LatenessHistogram::new(),
            tick_to_write: LatenessHistogram::new(),
            rx_to_write: LatenessHistogram::new(),
            daq_write: LatenessHistogram::new(),
            on_arrival_write: LatenessHistogram::new(),
            offset_ns: offset.as_nanos(),
            inputs,
            report_to: exp.actuator.report_to,
        })
    }

    /// Flushes the traces; `actuator-stats.json` without the clock section, as the daemon
    /// writes it: the node's snapshot and what this engine measured (no receive queue, sockets
    /// or real-time scheduling in virtual time).
    pub(super) fn finish(self, realtime: RealtimeReport) -> ActuatorStats {
        let traces = [
            Some(self.ticks_csv),
            Some(self.events_csv),
            self.arrivals_csv,
        ];
        let traces_incomplete = traces
            .into_iter()
            .flatten()
            .filter_map(|trace| trace.finish().err())
            .collect();
        let snapshot = self.node.snapshot();
        ActuatorStats::new(
            &snapshot,
            EngineMeasurements {
                ended_by: ActuatorEnd::Duration,
                ticker: ticker_stats(&self.ticker, snapshot.core.ticks),
                daq_write: self.daq_write.summary(),
                tick_to_write: self.tick_to_write.summary(),
                rx_to_core: LatenessSummary::default(),
                rx_to_write: self.rx_to_write.summary(),
                immediate_write: LatenessSummary::default(),
                on_arrival_write: self.on_arrival_write.summary(),
                daq: self.daq,
                daq_device: None,
                queue_full: 0,
                socket_errors: 0,
                send_errors: 0,
                realtime,
                traces_incomplete,
                telemetry: None,
            },
        )
    }
}

impl Engine {
    /// The supervisor's `Start` reaches the actuator when the clocks are in.
    pub(super) fn start_actuator(
        &mut self,
        now: i64,
        period: TimeDelta,
    ) -> Result<(), EngineError> {
        let at = self.clocks.to_ref(Role::Actuator, now);
        let command = Command::Start {
            epoch: RefTime::from_nanos(self.epoch),
            period,
        };
        self.actuator_command(command, now, at)
            .map(|_| ())
            .map_err(|e| EngineError::Config(format!("actuator refused Start: {e}")))
    }

    /// A command the engine gives the actuator at true time `t` (`at` on the actuator's
    /// reference clock); whether the node accepted it.
    pub(super) fn actuator_command(
        &mut self,
        command: Command,
        t: i64,
        at: RefTime,
    ) -> Result<bool, String> {
        let event = self
            .actuator
            .node
            .handle_command(at, command)
            .map_err(|e| e.to_string())?;
        self.actuator_event(t, &event);
        Ok(event.accepted)
    }

    /// A command's safe input written at once (`t`, no DAQ round trip), and its trace row.
    fn actuator_event(&mut self, t: i64, event: &EventRecord) {
        if let Some(inputs) = &event.apply_now {
            self.plant_write(t, inputs);
        }
        self.actuator.events_csv.write(&EventRow::new(
            event,
            &EventTiming::default(),
            self.actuator.inputs,
        ));
    }

    /// A tick's DAQ write, at the midpoint of its round trip.
    pub(super) fn actuator_write(&mut self, t: i64, inputs: &[f64]) {
        self.plant_write(t, inputs);
        self.actuator.daq.writes += 1;
        self.actuator.daq_write.record(DAQ_ROUND_TRIP);
    }

    pub(super) fn actuator_tick(&mut self, t: i64, k: u64) {
        let deadline = self.deadline(k, self.period_ns, self.actuator.offset_ns);
        let now = self.clocks.to_ref(Role::Actuator, t);
        self.clocks.record_error(Role::Actuator, t);
        let lateness = now - deadline;
        self.actuator.ticker.record(lateness);
        let record = self.actuator.node.handle_tick(k, now);
        let half = DAQ_ROUND_TRIP.as_nanos() / 2;
        let inputs = record.applied.clone();
        self.queue.push(t + half, Event::ActuatorWrite { inputs });
        let write_done = t + DAQ_ROUND_TRIP.as_nanos();
        let tick_to_write = TimeDelta::from_nanos(write_done - t) + lateness;
        self.actuator.tick_to_write.record(tick_to_write);
        // The report, as the daemon sends it after the write, stamped then.
        let written = self.clocks.to_ref(Role::Actuator, write_done);
        let rx_to_write = self.actuator.node.record().rx_to_write(written);
        if let Some(rx) = rx_to_write {
            self.actuator.rx_to_write.record(rx);
        }
        // An encode failure is counted and logged by the node.
        if let ReportOutcome::Send { len } = self.actuator.node.poll_report(written, &mut self.buf)
        {
            let payload = self.buf[..len].to_vec();
            match self.actuator.report_to {
                ReportTo::Controller => self.queue.push(
                    write_done,
                    Event::Send {
                        dir: Dir::Up,
                        kind: PacketKind::ActuatorReport,
                        payload,
                    },
                ),
                ReportTo::Sensor => self.queue.push(
                    write_done + LOCAL_HOP.as_nanos(),
                    Event::SensorReceive { payload },
                ),
            }
        }
        let actuator = &mut self.actuator;
        actuator.tick_row.set(
            actuator.node.record(),
            &TickTiming {
                deadline,
                lateness,
                daq_write: Some(DAQ_ROUND_TRIP),
                tick_to_write: Some(tick_to_write),
                rx_to_write,
            },
        );
        actuator.ticks_csv.write(&actuator.tick_row);
        if let Some(telemetry) = &mut actuator.telemetry {
            // The sample the daemon's tick thread hands its telemetry thread.
            let mut sample = ActuatorSample::new(&actuator.node, actuator.node.record(), deadline);
            sample.lateness = lateness;
            telemetry.push(sample);
        }
        self.schedule_actuator(k + 1);
    }

    /// The actuator's receive path: a datagram delivered by the downlink, handed to the node
    /// (which counts every refusal) at its arrival on the actuator's clock.
    pub(super) fn actuator_receive(&mut self, delivery: Delivery) {
        let now = self.clocks.to_ref(Role::Actuator, delivery.at);
        match self.actuator.node.handle_datagram(now, &delivery.payload) {
            Ok(Handled::Plan {
                applied_now: Some(arrival),
                ..
            }) => self.actuator_write_on_arrival(&arrival, delivery.at),
            Ok(Handled::Plan { .. }) => {}
            Ok(Handled::Command(event)) => self.actuator_event(delivery.at, &event),
            Err(error) => tracing::debug!(%error, id = delivery.id, "Dropped packet"),
        }
    }

    /// The daemon's write of an input applied on arrival (`apply = "on-arrival"`): at the
    /// midpoint of a DAQ round trip after the delivery, as a tick's write, and a row of
    /// `actuator-arrivals.csv`.
    fn actuator_write_on_arrival(&mut self, arrival: &ArrivalRecord, t: i64) {
        self.queue.push(
            t + DAQ_ROUND_TRIP.as_nanos() / 2,
            Event::ActuatorWrite {
                inputs: arrival.applied.clone(),
            },
        );
        self.actuator.on_arrival_write.record(DAQ_ROUND_TRIP);
        if let Some(csv) = &mut self.actuator.arrivals_csv {
            csv.write(&ArrivalRow::new(
                arrival,
                &ArrivalTiming {
                    daq_write: Some(DAQ_ROUND_TRIP),
                    rx_to_write: Some(DAQ_ROUND_TRIP),
                },
            ));
        }
    }
}
