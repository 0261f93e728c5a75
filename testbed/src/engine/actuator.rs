//! The actuator in the testbed: [`ActuatorCore`] behind its own [`Codec`], ticking at
//! `epoch + k h` (plus `[actuator] tick-offset-us`), writing the plant and sending an encoded
//! `ActuatorReport`; with `[actuator] apply = "on-arrival"` it also writes the plant when a plan
//! it applies at once is delivered (the daemon's write on arrival, at the same DAQ round-trip
//! midpoint as a tick's write), and writes `actuator-arrivals.csv` as the daemon does.

use std::collections::VecDeque;
use std::path::Path;

use actuator_node::record::{ArrivalRow, EventRow, TickRow};
use actuator_node::{ActuatorCore, AppliedOnArrival, ApplyMode, Command, Plan};
use ncs_experiment::{Experiment, Role};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{Codec, CodecConfig, Message};
use ncs_runtime::process::RealtimeReport;
use ncs_runtime::ticker::{LatenessHistogram, LatenessSummary};
use ncs_shell::actuator::{
    ActuatorStats, DaqCounters as ActuatorDaq, ReceiveCounters as ActuatorReceive,
    RunEnd as ActuatorEnd, SendCounters as ActuatorSend,
};
use ncs_shell::trace_file::TraceFile;

use super::network::{Delivery, PacketKind};
use super::{DAQ_ROUND_TRIP, Dir, Engine, EngineError, Event, config_error, io, ticker_stats};

/// The actuator node's shell state.
pub(super) struct ActuatorShell {
    pub(super) core: ActuatorCore,
    codec: Codec,
    ticks_csv: TraceFile,
    events_csv: TraceFile,
    /// `actuator-arrivals.csv`, with `apply = "on-arrival"` only (as the daemon).
    arrivals_csv: Option<TraceFile>,
    receive: ActuatorReceive,
    send: ActuatorSend,
    daq: ActuatorDaq,
    ticker: LatenessHistogram,
    tick_to_write: LatenessHistogram,
    rx_to_write: LatenessHistogram,
    daq_write: LatenessHistogram,
    on_arrival_write: LatenessHistogram,
    arrivals: VecDeque<(u64, i64)>,
    /// Its tick offset after `epoch + k h` (`[actuator] tick-offset-us`: the plan computed
    /// from sample k is applied from tick k when it arrives before the offset, the thesis's
    /// Ch. 4 timing; zero keeps the actuator on the sample grid, like the daemon's default).
    pub(super) offset_ns: i64,
}

impl ActuatorShell {
    /// The actuator for a plant with `inputs` inputs.
    pub(super) fn new(
        exp: &Experiment,
        out_dir: &Path,
        codec: CodecConfig,
        inputs: usize,
    ) -> Result<Self, EngineError> {
        let offset = exp.actuator.tick_offset();
        if offset < TimeDelta::ZERO || offset >= exp.run.period {
            return Err(EngineError::Config(format!(
                "actuator tick offset {offset:?}: must be in [0, the period)"
            )));
        }
        let core = ActuatorCore::new(exp.actuator.clone(), exp.run.effective_run_id())
            .map_err(|e| config_error("actuator")(e.to_string()))?;
        if exp.actuator.inputs != inputs {
            return Err(EngineError::Config(format!(
                "actuator: [actuator] inputs = {}, the plant has {inputs} inputs",
                exp.actuator.inputs
            )));
        }
        let create = |name: &str, header: &str| {
            TraceFile::create(&out_dir.join(name), header).map_err(io(format!("creating {name}")))
        };
        let arrivals_csv = match exp.actuator.apply {
            ApplyMode::OnTick => None,
            ApplyMode::OnArrival => Some(create(
                ncs_shell::actuator::ARRIVALS_FILE,
                &actuator_node::record::arrival_header(inputs),
            )?),
        };
        Ok(ActuatorShell {
            core,
            codec: Codec::new(codec),
            ticks_csv: create(
                ncs_shell::actuator::TRACE_FILE,
                &actuator_node::record::tick_header(inputs),
            )?,
            events_csv: create(
                ncs_shell::actuator::EVENTS_FILE,
                &actuator_node::record::event_header(inputs),
            )?,
            arrivals_csv,
            receive: ActuatorReceive::default(),
            send: ActuatorSend::default(),
            daq: ActuatorDaq::default(),
            ticker: LatenessHistogram::new(),
            tick_to_write: LatenessHistogram::new(),
            rx_to_write: LatenessHistogram::new(),
            daq_write: LatenessHistogram::new(),
            on_arrival_write: LatenessHistogram::new(),
            arrivals: VecDeque::new(),
            offset_ns: offset.as_nanos(),
        })
    }

    /// `actuator-stats.json` without the clock section, as the daemon writes it.
    pub(super) fn stats(
        &mut self,
        exp: &Experiment,
        epoch: i64,
        realtime: RealtimeReport,
    ) -> ActuatorStats {
        self.receive.decode = *self.codec.counters();
        let counters = self.core.counters();
        ActuatorStats {
            node_id: exp.nodes.node(Role::Actuator).id,
            run_id: exp.run.effective_run_id(),
            epoch_ns: Some(epoch),
            period_ns: exp.run.period.as_nanos(),
            ended_by: ActuatorEnd::Duration,
            final_state: actuator_node::record::state_name(self.core.state()),
            ticker: ticker_stats(&self.ticker, counters.ticks),
            daq_write: self.daq_write.summary(),
            tick_to_write: self.tick_to_write.summary(),
            rx_to_core: LatenessSummary::default(),
            rx_to_write: self.rx_to_write.summary(),
            immediate_write: LatenessSummary::default(),
            on_arrival_write: self.on_arrival_write.summary(),
            daq: self.daq,
            daq_device: None,
            core: counters,
            send: self.send,
            receive: self.receive,
            starts_refused: 0,
            realtime,
        }
    }

    /// Flushes the traces.
    pub(super) fn finish(self) -> Result<(), EngineError> {
        self.ticks_csv
            .finish()
            .map_err(io("writing actuator-trace.csv"))?;
        self.events_csv
            .finish()
            .map_err(io("writing actuator-events.csv"))?;
        if let Some(csv) = self.arrivals_csv {
            csv.finish().map_err(io("writing actuator-arrivals.csv"))?;
        }
        Ok(())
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

    pub(super) fn actuator_command(
        &mut self,
        command: Command,
        t: i64,
        at: RefTime,
    ) -> Result<bool, String> {
        let outcome = self.actuator.core.handle_command(command, at);
        let (accepted, state, apply_now) = match outcome {
            Ok(outcome) => (true, outcome.state, outcome.apply_now),
            Err(error) => {
                tracing::warn!(%error, command = command.name(), "Command refused");
                (false, self.actuator.core.state(), None)
            }
        };
        if let Some(inputs) = &apply_now {
            self.plant_write(t, inputs);
        }
        self.actuator
            .events_csv
            .write(&EventRow {
                received_at_ns: at.as_nanos(),
                command: command.name(),
                accepted,
                state,
                rx_to_write_ns: None,
                applied_now: apply_now.as_deref(),
            })
            .map_err(|e| format!("writing actuator-events.csv: {e}"))?;
        Ok(accepted)
    }

    /// A tick's DAQ write, at the midpoint of its round trip.
    pub(super) fn actuator_write(&mut self, t: i64, inputs: &[f64]) {
        self.plant_write(t, inputs);
        self.actuator.daq.writes += 1;
        self.actuator.daq_write.record(DAQ_ROUND_TRIP);
    }

    pub(super) fn actuator_tick(&mut self, t: i64, k: u64) -> Result<(), EngineError> {
        let deadline = self.deadline(k, self.period_ns, self.actuator.offset_ns);
        let now = self.clocks.to_ref(Role::Actuator, t);
        self.clocks.record_error(Role::Actuator, t);
        let lateness = now - deadline;
        self.actuator.ticker.record(lateness);
        let out = self.actuator.core.handle_tick(k, now);
        let half = DAQ_ROUND_TRIP.as_nanos() / 2;
        self.queue.push(
            t + half,
            Event::ActuatorWrite {
                inputs: out.applied.clone(),
            },
        );
        let write_done = t + DAQ_ROUND_TRIP.as_nanos();
        let tick_to_write = TimeDelta::from_nanos(write_done - t) + lateness;
        self.actuator.tick_to_write.record(tick_to_write);
        let rx_to_write = out.plan_computed_at.and_then(|c| {
            self.actuator
                .arrivals
                .iter()
                .rev()
                .find(|(computed_at, _)| *computed_at == c)
                .map(|(_, at)| TimeDelta::from_nanos(write_done - at))
        });
        if let Some(rx) = rx_to_write {
            self.actuator.rx_to_write.record(rx);
        }
        // The report, as the daemon sends it after the write.
        let report = self.actuator.core.report(&out);
        let stamp = self.clocks.to_ref(Role::Actuator, write_done);
        match self
            .actuator
            .codec
            .encode(&Message::ActuatorReport(report), stamp, &mut self.buf)
        {
            Ok(bytes) => {
                let payload = bytes.to_vec();
                self.queue.push(
                    write_done,
                    Event::Send {
                        dir: Dir::Up,
                        kind: PacketKind::ActuatorReport,
                        payload,
                    },
                );
                self.actuator.send.sent += 1;
            }
            Err(error) => {
                self.actuator.send.encode_errors += 1;
                tracing::warn!(%error, k = out.k, "Could not encode report");
            }
        }
        self.actuator
            .ticks_csv
            .write(&TickRow {
                k: out.k,
                deadline_ns: deadline.as_nanos(),
                lateness_ns: lateness.as_nanos(),
                source: out.source,
                state: out.state,
                plan_computed_at: out.plan_computed_at,
                tau_ca_ns: out.tau_ca.map(TimeDelta::as_nanos),
                buffer_depth: out.buffer_depth,
                steps_covered: out.steps_covered,
                daq_write_ns: Some(DAQ_ROUND_TRIP.as_nanos()),
                tick_to_write_ns: Some(tick_to_write.as_nanos()),
                rx_to_write_ns: rx_to_write.map(TimeDelta::as_nanos),
                applied: &out.applied,
            })
            .map_err(io("writing actuator-trace.csv"))?;
        self.schedule_actuator(k + 1);
        Ok(())
    }

    /// The actuator's receive path (actuator-node's `daemon::receive` and `on_event`).
    pub(super) fn actuator_receive(&mut self, delivery: Delivery) -> Result<(), EngineError> {
        let now = self.clocks.to_ref(Role::Actuator, delivery.at);
        let received = match self.actuator.codec.decode(&delivery.payload, now) {
            Ok(received) => received,
            Err(error) => {
                tracing::debug!(%error, id = delivery.id, "Dropped packet");
                return Ok(());
            }
        };
        let Message::ControlSequence(sequence) = received.message else {
            self.actuator.receive.unexpected_kind += 1;
            return Ok(());
        };
        let plan = Plan {
            computed_at: sequence.computed_at,
            first_step: sequence.first_step,
            m: usize::from(sequence.inputs_per_step),
            inputs: sequence.inputs,
        };
        match self.actuator.core.handle_plan(
            &plan,
            received.header.run_id,
            received.header.timestamp,
            now,
        ) {
            Ok(outcome) => {
                let arrivals = &mut self.actuator.arrivals;
                if arrivals.len() == 256 {
                    arrivals.pop_front();
                }
                arrivals.push_back((plan.computed_at, delivery.at));
                if let Some(applied) = outcome.applied_now {
                    self.actuator_write_on_arrival(&plan, applied, delivery.at, now)?;
                }
            }
            Err(error) => tracing::debug!(%error, "Plan refused"),
        }
        Ok(())
    }

    /// The daemon's write of an input applied on arrival (`apply = "on-arrival"`): at the
    /// midpoint of a DAQ round trip after the delivery, as a tick's write, and a row of
    /// `actuator-arrivals.csv`.
    pub(super) fn actuator_write_on_arrival(
        &mut self,
        plan: &Plan,
        applied: AppliedOnArrival,
        t: i64,
        arrived_at: RefTime,
    ) -> Result<(), EngineError> {
        self.queue.push(
            t + DAQ_ROUND_TRIP.as_nanos() / 2,
            Event::ActuatorWrite {
                inputs: self.actuator.core.last_applied().to_vec(),
            },
        );
        self.actuator.on_arrival_write.record(DAQ_ROUND_TRIP);
        if let Some(csv) = &mut self.actuator.arrivals_csv {
            csv.write(&ArrivalRow {
                arrived_at_ns: arrived_at.as_nanos(),
                current_k: applied.current_step,
                computed_at: plan.computed_at,
                plan_step: applied.plan_step,
                tau_ca_ns: self.actuator.core.tau_ca().map(TimeDelta::as_nanos),
                daq_write_ns: Some(DAQ_ROUND_TRIP.as_nanos()),
                rx_to_write_ns: Some(DAQ_ROUND_TRIP.as_nanos()),
                applied: self.actuator.core.last_applied(),
            })
            .map_err(io("writing actuator-arrivals.csv"))?;
        }
        Ok(())
    }
}
