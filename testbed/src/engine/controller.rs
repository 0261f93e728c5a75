//! The controller in the testbed: [`ControllerNode`], datagrams in, encoded
//! `ControlSequence` out, ticking at `epoch + k h + tick-offset`.

use std::path::Path;

use controller_node::record::{ShellTiming, TickRow};
use controller_node::telemetry::TickSample;
use controller_node::{ControllerNode, TickOutcome};
use ncs_experiment::{Experiment, Role};
use ncs_protocol::CodecConfig;
use ncs_protocol::time::RefTime;
use ncs_runtime::process::RealtimeReport;
use ncs_runtime::ticker::{LatenessHistogram, LatenessSummary};
use ncs_shell::controller::{
    ControllerStats, ReceiveCounters as ControllerReceive, RunEnd as ControllerEnd,
    SendCounters as ControllerSend,
};
use ncs_shell::trace_file::{TraceFile, TraceSignals};

use super::network::{Delivery, PacketKind};
use super::telemetry::ControllerTelemetry;
use super::{Dir, Engine, EngineError, Event, config_error, io, ticker_stats};

/// The controller node's shell state.
pub(super) struct ControllerShell {
    pub(super) node: ControllerNode,
    pub(super) offset_ns: i64,
    trace: TraceFile,
    /// The row being written, its buffers reused tick after tick.
    row: TickRow,
    ticker: LatenessHistogram,
    tick_to_send: LatenessHistogram,
    send: ControllerSend,
    datagrams: u64,
    pub(super) silent_running: u64,
    /// `r(k)` of each tick, for the tracking summary.
    pub(super) references: Vec<Vec<f64>>,
    /// The live telemetry's windows, when the caller asked for them.
    pub(super) telemetry: Option<ControllerTelemetry>,
}

impl ControllerShell {
    /// The controller, started at `epoch`; with `telemetry_rate_hz`, its telemetry windows
    /// at that rate.
    pub(super) fn new(
        exp: &Experiment,
        out_dir: &Path,
        codec: CodecConfig,
        epoch: i64,
        telemetry_rate_hz: Option<f64>,
    ) -> Result<Self, EngineError> {
        let mut node = ControllerNode::new(&exp.controller, codec, exp.run.period)
            .map_err(|e| config_error("controller")(e.to_string()))?;
        node.start(RefTime::from_nanos(epoch))
            .map_err(|e| config_error("controller")(e.to_string()))?;
        let mut trace = TraceFile::create(
            &out_dir.join(ncs_shell::controller::TRACE_FILE),
            &TraceSignals::of_experiment(exp).label(&controller_node::record::trace_header(
                node.outputs(),
                node.inputs(),
            )),
        )
        .map_err(io("creating controller-trace.csv"))?;
        trace.set_epoch(epoch);
        let telemetry = telemetry_rate_hz
            .map(|rate| {
                ControllerTelemetry::new(RefTime::from_nanos(epoch), exp.run.period, rate)
                    .map_err(|e| config_error("controller telemetry")(e.to_string()))
            })
            .transpose()?;
        Ok(ControllerShell {
            offset_ns: exp.controller.tick_offset().as_nanos(),
            node,
            trace,
            row: TickRow::default(),
            ticker: LatenessHistogram::new(),
            tick_to_send: LatenessHistogram::new(),
            send: ControllerSend::default(),
            datagrams: 0,
            silent_running: 0,
            references: Vec::with_capacity(exp.run.steps() as usize),
            telemetry,
        })
    }

    /// Flushes the trace; `controller-stats.json` without the clock section, as the daemon
    /// writes it.
    pub(super) fn finish(
        self,
        exp: &Experiment,
        epoch: i64,
        realtime: RealtimeReport,
    ) -> ControllerStats {
        let traces_incomplete = self.trace.finish().err().into_iter().collect();
        ControllerStats {
            node_id: exp.nodes.node(Role::Controller).id,
            run_id: exp.run.effective_run_id(),
            strategy: self.node.strategy(),
            epoch_ns: Some(epoch),
            period_ns: exp.run.period.as_nanos(),
            tick_offset_ns: self.offset_ns,
            ended_by: ControllerEnd::Duration,
            ticker: ticker_stats(&self.ticker, self.node.counters().ticks),
            compute: LatenessSummary::default(),
            tick_to_send: self.tick_to_send.summary(),
            send: self.send,
            telemetry: None,
            node: self.node.snapshot(),
            receive: ControllerReceive {
                datagrams: self.datagrams,
                ..ControllerReceive::default()
            },
            realtime,
            traces_incomplete,
        }
    }
}

impl Engine {
    pub(super) fn controller_tick(&mut self, t: i64, k: u64) {
        let deadline = self.deadline(k, self.period_ns, self.controller.offset_ns);
        let now = self.clocks.to_ref(Role::Controller, t);
        self.clocks.record_error(Role::Controller, t);
        let lateness = now - deadline;
        self.controller.ticker.record(lateness);
        let outcome = self.controller.node.handle_tick(k, now, &mut self.buf);
        let tick_to_send = match outcome {
            TickOutcome::Send { len, .. } => {
                let payload = self.buf[..len].to_vec();
                self.queue.push(
                    t,
                    Event::Send {
                        dir: Dir::Down,
                        kind: PacketKind::ControlSequence,
                        payload,
                    },
                );
                self.controller.send.sent += 1;
                self.controller.tick_to_send.record(lateness);
                Some(lateness)
            }
            TickOutcome::Silent(_) => {
                self.controller.silent_running += 1;
                None
            }
        };
        let controller = &mut self.controller;
        let record = controller.node.record();
        controller.references.push(record.reference.clone());
        controller.row.set(
            record,
            &ShellTiming {
                deadline_ns: deadline.as_nanos(),
                lateness,
                tick_to_send,
            },
        );
        controller.trace.write(&controller.row);
        if let Some(telemetry) = &mut controller.telemetry {
            // The sample the daemon's tick thread hands its telemetry thread.
            let counters = controller.node.counters();
            let mut sample = TickSample::from_record(record, deadline);
            sample.samples_arrived = counters.samples + counters.samples_stale;
            sample.plans_sent = controller.send.sent;
            sample.actuator = controller.node.actuator_view();
            sample.lateness = lateness;
            sample.parameters = telemetry.watch.poll(&controller.node);
            telemetry.push(sample);
        }
        self.supervisor_after_tick(t);
        self.schedule_controller(k + 1);
    }

    /// A datagram delivered by the uplink.
    pub(super) fn controller_receive(&mut self, delivery: &Delivery) {
        let now = self.clocks.to_ref(Role::Controller, delivery.at);
        self.controller.datagrams += 1;
        // Refusals are counted by the node.
        let _ = self.controller.node.handle_datagram(now, &delivery.payload);
    }
}
