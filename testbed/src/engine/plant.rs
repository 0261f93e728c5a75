//! The plant in the testbed: plant-sim's [`GridPlant`], read and written at the DAQ round
//! trip's midpoint, its ground-truth rows in `plant-trace.csv` and its stats as the daemon's.

use std::path::Path;

use ncs_daq::{DaqPlant, ServerCounters};
use ncs_experiment::{Experiment, Role};
use ncs_protocol::time::RefTime;
use ncs_runtime::process::RealtimeReport;
use ncs_runtime::ticker::LatenessSummary;
use ncs_shell::plant::{GridPlant, PlantStats, RunEnd as PlantEnd, SignalInfo, StrokeLimitRecord};
use ncs_shell::trace_file::TraceFile;
use plant_sim::SimulatedPlant;
use plant_sim::record::GroundTruthRow;

use super::{Engine, EngineError, PHYSICS_STEP, config_error, io};

/// The plant daemon's state, in virtual time.
pub(super) struct PlantShell {
    pub(super) grid: GridPlant,
    csv: TraceFile,
    rows: u64,
    reads: u64,
    writes: u64,
    stroke_limits: Vec<StrokeLimitRecord>,
    stroke_limits_not_listed: u64,
}

impl PlantShell {
    /// The plant, as plant-sim's daemon builds it, started at `epoch`.
    pub(super) fn new(exp: &Experiment, out_dir: &Path, epoch: i64) -> Result<Self, EngineError> {
        let simulated = SimulatedPlant::new(&exp.plant, exp.run.seed)
            .map_err(|e| config_error("plant")(e.to_string()))?;
        let mut grid = GridPlant::new(simulated, PHYSICS_STEP)
            .map_err(|e| config_error("plant")(e.to_string()))?;
        let (outputs, inputs) = (grid.output_count(), grid.input_count());
        let _ = grid.start(RefTime::from_nanos(epoch));
        grid.end_after(exp.run.duration);
        let name = ncs_shell::plant::TRACE_FILE;
        let csv = TraceFile::create(
            &out_dir.join(name),
            &plant_sim::record::header(outputs, inputs),
        )
        .map_err(io(format!("creating {name}")))?;
        Ok(PlantShell {
            grid,
            csv,
            rows: 0,
            reads: 0,
            writes: 0,
            stroke_limits: Vec::new(),
            stroke_limits_not_listed: 0,
        })
    }

    /// `plant-stats.json`, as the daemon writes it.
    pub(super) fn stats(
        &self,
        exp: &Experiment,
        epoch: i64,
        realtime: RealtimeReport,
    ) -> PlantStats {
        let plant = self.grid.plant();
        let model = plant.model();
        PlantStats {
            node_id: exp.nodes.node(Role::Plant).id,
            run_id: exp.run.effective_run_id(),
            epoch_ns: Some(epoch),
            physics_step_ns: PHYSICS_STEP.as_nanos(),
            ended_by: PlantEnd::Duration,
            plant_time_ns: plant.elapsed().as_nanos(),
            trace_rows: self.rows,
            outputs: model
                .output_signals()
                .iter()
                .map(SignalInfo::from)
                .collect(),
            inputs: model.input_signals().iter().map(SignalInfo::from).collect(),
            final_true_outputs: plant.true_outputs().to_vec(),
            plant: plant.counters(),
            step_errors: self.grid.step_errors().0,
            stroke_limits: self.stroke_limits.clone(),
            stroke_limits_not_listed: self.stroke_limits_not_listed,
            daq: ServerCounters {
                reads: self.reads,
                writes: self.writes,
                ..ServerCounters::default()
            },
            service_time: LatenessSummary::default(),
            handling_time: LatenessSummary::default(),
            physics_lag: LatenessSummary::default(),
            run_control: Default::default(),
            socket: Default::default(),
            rx_timestamps: "virtual".to_owned(),
            realtime,
        }
    }

    /// Flushes the trace.
    pub(super) fn finish(self) -> Result<(), EngineError> {
        self.csv.finish().map_err(io("writing plant-trace.csv"))?;
        Ok(())
    }
}

impl Engine {
    pub(super) fn plant_write(&mut self, t: i64, inputs: &[f64]) {
        self.plant.grid.write_inputs(RefTime::from_nanos(t), inputs);
        self.plant.writes += 1;
        self.drain_plant();
    }

    /// Reads the plant's outputs at `t` (a DAQ read's midpoint).
    pub(super) fn plant_read(&mut self, t: i64) -> Vec<f64> {
        let mut raw = vec![0.0; self.plant.grid.output_count()];
        self.plant
            .grid
            .read_outputs(RefTime::from_nanos(t), &mut raw);
        self.plant.reads += 1;
        self.drain_plant();
        raw
    }

    /// The physics runs to exactly `t` (the end of the run).
    pub(super) fn plant_advance(&mut self, t: i64) {
        self.plant.grid.advance(RefTime::from_nanos(t));
        self.drain_plant();
    }

    fn drain_plant(&mut self) {
        let epoch = RefTime::from_nanos(self.epoch);
        let step_ns = PHYSICS_STEP.as_nanos();
        let epoch_ns = self.epoch;
        let plant = &mut self.plant;
        for record in plant.grid.drain_records() {
            // An I/O error here would lose rows silently; the trace is checked at the end
            // (`finish` flushes and reports).
            if plant
                .csv
                .write(&GroundTruthRow {
                    record: &record,
                    epoch,
                    step_ns,
                })
                .is_ok()
            {
                plant.rows += 1;
            }
            let end = record.end.as_nanos();
            if end % self.period_ns == 0
                && let Some(slot) = self.truth.get_mut((end / self.period_ns) as usize)
            {
                *slot = Some(record.true_outputs.clone());
            }
            for fault in &record.faults {
                if let Some(limit) = StrokeLimitRecord::from_fault(fault, epoch_ns) {
                    if plant.stroke_limits.len() < ncs_shell::plant::MAX_LISTED_FAULTS {
                        plant.stroke_limits.push(limit);
                    } else {
                        plant.stroke_limits_not_listed += 1;
                    }
                }
            }
        }
    }
}
