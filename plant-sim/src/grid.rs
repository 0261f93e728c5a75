//! [`GridPlant`]: a [`SimulatedPlant`] behind the virtual DAQ, advanced on a fixed physics grid
//! in reference time.
//!
//! Sans-IO: every method takes the reference time it is called at; nothing here reads a clock
//! or a socket, so the unit tests drive it with made-up times and the engines with theirs. It
//! sits inside [`crate::node::PlantNode`], behind the node's virtual DAQ server, which is what
//! both the plant-sim daemon and the virtual-time testbed drive.
//!
//! ## Time
//!
//! The plant's time is reference time since the run epoch, and it advances *with reference
//! time*, not with requests: [`GridPlant::advance`] runs on every request and, through the
//! node's `handle_timeout`, on every idle wake-up of the daemon, so a stalled or absent sensor does not freeze the physics (the piston
//! keeps moving under a held input, as the real one would). Before the epoch is known (or
//! before it comes) the plant rests at its initial state; writes made then are held and act
//! from the first step.
//!
//! ## Why a fixed grid, and why "floor"
//!
//! The plant is stepped only in whole steps of `step` (1 ms in the daemon) ending at
//! `epoch + n * step`, never to the exact time of a request:
//!
//! * a **read** at `t` returns the outputs at the last grid instant `floor(t)` (a sample-and-
//!   hold ADC at the grid rate). For the grid models (thesis ARX at 10 ms, hydraulic at 1 kHz,
//!   discrete state space) this is *exactly* the state at `t`, since their outputs change only
//!   at their own instants, which lie on the grid ([`GridPlant::new`] checks that);
//! * a **write** at `t` acts over the step that starts at `floor(t)`. Nodes tick on the same
//!   grid (`epoch + k h`, `h` a multiple of the step), so an actuator's write for tick `k`
//!   arrives some tens of microseconds after `k h` and is applied from `k h`, which is what
//!   the ARX models mean by `u[k]`. Rounding *up* instead would add a whole step of delay
//!   (and a whole 10 ms sample for the ARX models, which latch only at their own instants).
//!   No read can tell the difference: the step over `[floor(t), floor(t) + step)` is computed
//!   only once reference time has passed its end, so no output that depends on it was ever
//!   returned before the write. Several writes within one step: the last one wins, as on a
//!   DAC updated at the grid rate.
//!
//! The alternative, a plant thread integrating on its own 1 kHz ticker, would give the same
//! steps but couple the physics to that thread's wake-ups (a 100 ms VM stall would freeze the
//! plant and then lurch), add locking between the ticker and the DAQ server, and make writes
//! race with steps. Here the steps are a pure function of the write times: every step is
//! exactly `step` long, draws measurement noise once, samples disturbances at its start, and
//! the ground-truth trace equals an offline `SimulatedPlant` stepped at `step` with the same
//! held inputs, bit for bit (the integration test checks this). When the daemon is late it
//! computes the missed steps at once, with the same results. The virtual-time testbed sends
//! the same DAQ requests to the same node at its own instants, so with the same write
//! instants it runs the very same physics as the daemon (the two engines agree, for the
//! plant).

use std::vec::Drain;

use ncs_daq::DaqPlant;
use ncs_protocol::time::{RefTime, TimeDelta};

use crate::plant::StepError;
use crate::simulated::{GroundTruth, SimulatedPlant};

/// Why a [`GridPlant`] cannot be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum GridError {
    /// The physics step is zero or negative.
    #[error("physics step {0:?} is not positive")]
    NonPositiveStep(TimeDelta),
    /// The model has its own sample grid and the physics step does not divide it: its input
    /// instants would fall between steps.
    #[error("the model's sample period {model:?} is not a multiple of the physics step {step:?}")]
    ModelPeriod {
        /// The model's own period.
        model: TimeDelta,
        /// The physics step.
        step: TimeDelta,
    },
}

/// Why the run's epoch was not (re)set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum StartError {
    /// The plant already runs from another epoch.
    #[error("already started at epoch {current:?}, refused {requested:?}")]
    AlreadyStarted {
        /// The epoch in force.
        current: RefTime,
        /// The epoch asked for.
        requested: RefTime,
    },
}

/// A simulated plant as a [`DaqPlant`], stepped on `epoch + n * step` (see the module docs).
#[derive(Debug)]
pub struct GridPlant {
    plant: SimulatedPlant,
    step: TimeDelta,
    epoch: Option<RefTime>,
    /// Last step index allowed (the run's duration), if any.
    last_step: Option<i64>,
    /// Steps taken since the epoch (the plant's time is `steps * step`).
    steps: i64,
    /// Records of the steps taken since the last [`GridPlant::drain_records`].
    records: Vec<GroundTruth>,
    step_errors: u64,
    last_error: Option<StepError>,
}

impl GridPlant {
    /// Wraps `plant` (at its start) with physics step `step`.
    pub fn new(plant: SimulatedPlant, step: TimeDelta) -> Result<Self, GridError> {
        if step <= TimeDelta::ZERO {
            return Err(GridError::NonPositiveStep(step));
        }
        if let Some(model) = plant.model().sample_period()
            && model.as_nanos() % step.as_nanos() != 0
        {
            return Err(GridError::ModelPeriod { model, step });
        }
        Ok(GridPlant {
            plant,
            step,
            epoch: None,
            last_step: None,
            steps: 0,
            records: Vec::new(),
            step_errors: 0,
            last_error: None,
        })
    }

    /// Sets the run's epoch: step `n` ends at `epoch + n * step`. Setting the same epoch again
    /// is harmless (a supervisor repeating `Start`); another one is refused.
    pub fn start(&mut self, epoch: RefTime) -> Result<(), StartError> {
        match self.epoch {
            None => {
                self.epoch = Some(epoch);
                Ok(())
            }
            Some(current) if current == epoch => Ok(()),
            Some(current) => Err(StartError::AlreadyStarted {
                current,
                requested: epoch,
            }),
        }
    }

    /// Stops the physics at `duration` after the epoch: no step ends later.
    pub fn end_after(&mut self, duration: TimeDelta) {
        self.last_step = Some(duration.as_nanos().max(0) / self.step.as_nanos());
    }

    /// The run's epoch, once started.
    pub fn epoch(&self) -> Option<RefTime> {
        self.epoch
    }

    /// The physics step.
    pub fn step(&self) -> TimeDelta {
        self.step
    }

    /// The reference time the plant's state refers to (`None` before the start).
    pub fn plant_time(&self) -> Option<RefTime> {
        self.epoch
            .map(|epoch| epoch + self.step.saturating_mul(self.steps))
    }

    /// When the next step ends and [`GridPlant::advance`] has work to do: the shell's wake-up
    /// deadline. `None` before the start and after the end.
    pub fn poll_timeout(&self) -> Option<RefTime> {
        let epoch = self.epoch?;
        if self.last_step.is_some_and(|last| self.steps >= last) {
            return None;
        }
        Some(epoch + self.step.saturating_mul(self.steps + 1))
    }

    /// Whether the physics has reached the end set by [`GridPlant::end_after`].
    pub fn finished(&self) -> bool {
        self.epoch.is_some() && self.poll_timeout().is_none()
    }

    /// Takes every step that ends at or before `now` (and not after the end), with the held
    /// inputs. Returns the number of steps taken. A step the plant refuses (it cannot happen
    /// with inputs checked by the DAQ server, but a model may fail to discretise) is counted
    /// and stops this advance; the next call tries again.
    pub fn advance(&mut self, now: RefTime) -> usize {
        let Some(epoch) = self.epoch else {
            return 0;
        };
        let since = now - epoch;
        if since < self.step {
            return 0;
        }
        let mut target = since.as_nanos() / self.step.as_nanos();
        if let Some(last) = self.last_step {
            target = target.min(last);
        }
        let before = self.steps;
        while self.steps < target {
            let end = self.step.saturating_mul(self.steps + 1);
            match self.plant.advance_to(end) {
                Ok(Some(record)) => {
                    self.steps += 1;
                    self.records.push(record);
                }
                // The plant is already there: cannot happen while only this type steps it.
                Ok(None) => self.steps += 1,
                Err(error) => {
                    self.step_errors += 1;
                    self.last_error = Some(error);
                    break;
                }
            }
        }
        (self.steps - before) as usize
    }

    /// The records of the steps taken since the last call, oldest first (for the trace).
    pub fn drain_records(&mut self) -> Drain<'_, GroundTruth> {
        self.records.drain(..)
    }

    /// The plant.
    pub fn plant(&self) -> &SimulatedPlant {
        &self.plant
    }

    /// Steps refused by the plant, and the last reason.
    pub fn step_errors(&self) -> (u64, Option<&StepError>) {
        (self.step_errors, self.last_error.as_ref())
    }
}

impl DaqPlant for GridPlant {
    fn output_count(&self) -> usize {
        self.plant.model().n_outputs()
    }

    fn input_count(&self) -> usize {
        self.plant.model().n_inputs()
    }

    fn read_outputs(&mut self, now: RefTime, out: &mut [f64]) {
        self.advance(now);
        for (o, m) in out.iter_mut().zip(self.plant.measured()) {
            *o = *m;
        }
    }

    fn write_inputs(&mut self, now: RefTime, inputs: &[f64]) {
        self.advance(now);
        // The server has checked count and finiteness; a refusal is counted by the plant.
        let _ = self.plant.write_inputs(inputs);
    }

    /// A read returns the outputs at the last grid instant (see the module docs): that
    /// instant, once started; `now` before the start, when the plant rests at its initial state.
    fn sample_time(&self, now: RefTime) -> RefTime {
        self.plant_time().unwrap_or(now)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ModelConfig, PlantConfig};
    use crate::dc_motor::DcMotorConfig;
    use crate::fault::{Fault, StrokeEnd};
    use crate::hydraulic::HydraulicConfig;
    use crate::measurement::MeasurementConfig;
    use crate::state_space::StateSpaceConfig;
    use crate::thesis_arx::{ArxVariant, CURRENT_SCALE_MA, POSITION_SCALE_MM, ThesisArxConfig};
    use crate::uncertainty::Uncertainty;

    const MS: TimeDelta = TimeDelta::from_millis(1);
    const EPOCH: RefTime = RefTime::from_nanos(5_000_000_000);

    fn config(model: ModelConfig) -> PlantConfig {
        PlantConfig {
            model,
            uncertainty: Uncertainty::default(),
            measurement: MeasurementConfig::default(),
            disturbances: Vec::new(),
        }
    }

    fn arx(variant: ArxVariant) -> PlantConfig {
        config(ModelConfig::ThesisArx(ThesisArxConfig {
            variant,
            ..ThesisArxConfig::default()
        }))
    }

    fn grid(config: &PlantConfig) -> GridPlant {
        GridPlant::new(SimulatedPlant::new(config, 3).unwrap(), MS).unwrap()
    }

    fn at_us(us: i64) -> RefTime {
        EPOCH + TimeDelta::from_micros(us)
    }

    fn read(plant: &mut GridPlant, now: RefTime) -> Vec<f64> {
        let mut out = vec![0.0; plant.output_count()];
        plant.read_outputs(now, &mut out);
        out
    }

    #[test]
    fn time_advances_with_reference_time_in_whole_steps() {
        let mut plant = grid(&arx(ArxVariant::Nominal));
        // Before the start nothing moves, whatever the time.
        assert_eq!(plant.advance(at_us(50_000)), 0);
        assert_eq!(plant.plant_time(), None);
        assert_eq!(plant.poll_timeout(), None);
        plant.start(EPOCH).unwrap();
        assert_eq!(plant.poll_timeout(), Some(at_us(1_000)));
        // Before the epoch and within the first step: nothing.
        assert_eq!(plant.advance(EPOCH - MS), 0);
        assert_eq!(plant.advance(at_us(999)), 0);
        // 2.5 ms: two steps, the plant at 2 ms.
        assert_eq!(plant.advance(at_us(2_500)), 2);
        assert_eq!(plant.plant_time(), Some(at_us(2_000)));
        assert_eq!(plant.plant().elapsed(), MS.saturating_mul(2));
        // Time going backwards (a stepped clock) changes nothing.
        assert_eq!(plant.advance(at_us(1_200)), 0);
        // A long silence is caught up step by step: one record per step.
        assert_eq!(plant.advance(at_us(100_000)), 98);
        let records: Vec<_> = plant.drain_records().collect();
        assert_eq!(records.len(), 100);
        for (n, r) in records.iter().enumerate() {
            assert_eq!(r.start, MS.saturating_mul(n as i64));
            assert_eq!(r.end - r.start, MS);
        }
        assert_eq!(plant.drain_records().count(), 0);
    }

    #[test]
    fn inputs_are_held_between_writes_and_act_from_the_writes_grid_instant() {
        let mut plant = grid(&arx(ArxVariant::Nominal));
        plant.start(EPOCH).unwrap();
        // Written 40 us after the 10 ms instant: acts over the step from 10 ms on.
        plant.write_inputs(at_us(10_040), &[5.0, -2.0]);
        // Nothing else is written; a read at 3 s sees the held input's effect.
        let y = read(&mut plant, at_us(3_000_000));
        let records: Vec<_> = plant.drain_records().collect();
        assert_eq!(records.len(), 3000);
        for r in &records[..10] {
            assert_eq!(r.commanded, vec![0.0, 0.0], "before the write");
        }
        for r in &records[10..] {
            assert_eq!(r.commanded, vec![5.0, -2.0], "held after the write");
            assert_eq!(r.applied, vec![5.0, -2.0]);
        }
        // The nominal ARX models' DC gains, sum b / sum a in normalised units times 25 mm /
        // 42 mA: X 0.4336 mm/mA, Y 0.5564 mm/mA.
        let units = POSITION_SCALE_MM / CURRENT_SCALE_MA;
        let gain_x =
            units * (0.007691 + 0.01608 + 0.004824 - 0.006505 - 0.002786) / (1.0 - 1.5620 + 0.5885);
        let gain_y =
            units * (0.01153 + 0.02643 + 0.003392 - 0.01742 - 0.005612) / (1.0 - 1.66 + 0.6796);
        assert!((y[0] - 5.0 * gain_x).abs() < 1e-3, "{y:?}");
        assert!((y[1] + 2.0 * gain_y).abs() < 1e-3, "{y:?}");
    }

    #[test]
    fn the_grid_gives_the_same_plant_as_fixed_offline_steps() {
        // Writes at odd times, reads in between: the trace must be the plant stepped at 1 ms
        // with each write applied from the step it falls into.
        let cfg = {
            let mut c = config(ModelConfig::Hydraulic(HydraulicConfig::default()));
            c.measurement = MeasurementConfig {
                noise_std: vec![0.01, 0.01],
                quantisation: vec![0.025, 0.025],
            };
            c
        };
        let mut plant = GridPlant::new(SimulatedPlant::new(&cfg, 11).unwrap(), MS).unwrap();
        plant.start(EPOCH).unwrap();
        let writes = [
            (3_700, [4.0, 1.0]),
            (27_010, [-6.0, 2.5]),
            (27_900, [1.5, 0.0]),
        ];
        for (us, u) in writes {
            // A burst of reads, as a fast sensor would.
            for k in 0..7 {
                read(&mut plant, at_us(us - 3_000 + k * 333));
            }
            plant.write_inputs(at_us(us), &u);
        }
        read(&mut plant, at_us(60_000));
        let records: Vec<_> = plant.drain_records().collect();

        let mut offline = SimulatedPlant::new(&cfg, 11).unwrap();
        let mut u = [0.0, 0.0];
        for (n, r) in records.iter().enumerate() {
            // The last write made before the end of step n (1 ms steps) acts over it.
            let step_end_us = (n as i64 + 1) * 1_000;
            for (us, w) in writes {
                if us < step_end_us {
                    u = w;
                }
            }
            let expected = offline.step(MS, &u).unwrap();
            assert_eq!(r, &expected, "step {n}");
        }
        assert_eq!(records.len(), 60);
    }

    #[test]
    fn writes_before_the_start_are_held_from_the_first_step() {
        let mut plant = grid(&arx(ArxVariant::Integrating));
        plant.write_inputs(at_us(-500_000), &[3.0, 0.0]);
        assert_eq!(read(&mut plant, at_us(-1)), vec![0.0, 0.0]);
        plant.start(EPOCH).unwrap();
        plant.advance(at_us(2_000));
        let first: Vec<_> = plant.drain_records().collect();
        assert_eq!(first[0].commanded, vec![3.0, 0.0]);
    }

    #[test]
    fn stroke_limit_faults_are_recorded_at_their_time() {
        // The integrating model under a large constant current runs into the +25 mm stop.
        let mut plant = grid(&arx(ArxVariant::Integrating));
        plant.start(EPOCH).unwrap();
        plant.write_inputs(EPOCH, &[40.0, 0.0]);
        plant.advance(at_us(20_000_000));
        let records: Vec<_> = plant.drain_records().collect();
        let faults: Vec<(TimeDelta, Fault)> = records
            .iter()
            .flat_map(|r| r.faults.iter().map(move |f| (r.end, *f)))
            .collect();
        assert_eq!(faults.len(), 1, "one contact, then resting: {faults:?}");
        let (end, fault) = faults[0];
        match fault {
            Fault::StrokeLimit {
                axis,
                end: side,
                at,
            } => {
                assert_eq!((axis, side), (0, StrokeEnd::Upper));
                assert!(
                    at <= end && at > end - MS,
                    "{at:?} within the step ending {end:?}"
                );
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(plant.plant().counters().stroke_limit_faults, 1);
        assert_eq!(plant.plant().true_outputs()[0], 25.0);
    }

    #[test]
    fn the_end_caps_the_physics() {
        let mut plant = grid(&arx(ArxVariant::Nominal));
        plant.start(EPOCH).unwrap();
        plant.end_after(TimeDelta::from_millis(20));
        assert!(!plant.finished());
        assert_eq!(plant.advance(at_us(1_000_000)), 20);
        assert!(plant.finished());
        assert_eq!(plant.poll_timeout(), None);
        assert_eq!(plant.plant_time(), Some(at_us(20_000)));
    }

    #[test]
    fn a_repeated_start_is_harmless_and_another_epoch_refused() {
        let mut plant = grid(&arx(ArxVariant::Nominal));
        plant.start(EPOCH).unwrap();
        plant.start(EPOCH).unwrap();
        assert_eq!(
            plant.start(EPOCH + MS),
            Err(StartError::AlreadyStarted {
                current: EPOCH,
                requested: EPOCH + MS
            })
        );
        assert_eq!(plant.epoch(), Some(EPOCH));
    }

    #[test]
    fn continuous_models_take_any_step_grid_models_need_a_divisor() {
        let motor = config(ModelConfig::DcMotor(DcMotorConfig::default()));
        let step = TimeDelta::from_micros(700);
        assert!(GridPlant::new(SimulatedPlant::new(&motor, 1).unwrap(), step).is_ok());
        // The ARX models latch every 10 ms: 700 us does not divide that.
        let err = GridPlant::new(
            SimulatedPlant::new(&arx(ArxVariant::Nominal), 1).unwrap(),
            step,
        )
        .unwrap_err();
        assert!(matches!(err, GridError::ModelPeriod { .. }), "{err}");
        assert_eq!(
            GridPlant::new(SimulatedPlant::new(&motor, 1).unwrap(), TimeDelta::ZERO).unwrap_err(),
            GridError::NonPositiveStep(TimeDelta::ZERO)
        );
        // A discrete model at 15 ms on a 1 ms grid is fine.
        let discrete = config(ModelConfig::StateSpace(StateSpaceConfig {
            a: vec![vec![0.5]],
            b: vec![vec![1.0]],
            c: vec![vec![1.0]],
            d: None,
            sample_period_s: Some(0.015),
            initial_state: None,
        }));
        assert!(GridPlant::new(SimulatedPlant::new(&discrete, 1).unwrap(), MS).is_ok());
    }
}
