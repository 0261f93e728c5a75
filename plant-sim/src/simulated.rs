//! A model with its realism knobs: what the virtual DAQ and the testbed actually run.
//!
//! [`SimulatedPlant`] wraps any [`Plant`] with the input side (disturbances added to the
//! commanded input, saturation, NaN guard) and the output side (noise, quantisation), counts
//! faults, and returns one [`GroundTruth`] record per step. The record holds what evaluation
//! needs independently of what the nodes believe: the true outputs, the inputs the plant
//! really saw, and the faults. The daemon writes these records as its trace, adding its
//! reference-time epoch to the plant's elapsed time.
//!
//! ```
//! use ncs_protocol::time::TimeDelta;
//! use plant_sim::{PlantConfig, SimulatedPlant};
//!
//! let config: PlantConfig = toml::from_str(r#"
//!     [model]
//!     kind = "hydraulic"
//!     [measurement]
//!     quantisation = [0.025, 0.025]
//! "#).unwrap();
//! let mut plant = SimulatedPlant::new(&config, 7).unwrap();
//! for _ in 0..1000 {
//!     let record = plant.step(TimeDelta::from_millis(1), &[5.0, 0.0]).unwrap();
//!     // record.measured_outputs is what the DAQ returns; record.true_outputs the truth.
//! }
//! assert!(plant.measured()[0] > 0.0);
//! ```

use ncs_protocol::time::TimeDelta;
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};

use crate::config::PlantConfig;
use crate::disturbance::Disturbance;
use crate::error::ModelError;
use crate::fault::Fault;
use crate::measurement::Measurement;
use crate::plant::{Plant, StepError};

/// One step of the plant, as evaluation sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct GroundTruth {
    /// Start of the step, since the plant started.
    pub start: TimeDelta,
    /// End of the step: the time the outputs refer to.
    pub end: TimeDelta,
    /// The inputs as commanded (written to the DAQ).
    pub commanded: Vec<f64>,
    /// The inputs the plant saw over the step: commanded (NaN replaced) plus disturbances,
    /// saturated.
    pub applied: Vec<f64>,
    /// True outputs at `end`.
    pub true_outputs: Vec<f64>,
    /// Measured outputs at `end` (noise and quantisation), what the DAQ returns.
    pub measured_outputs: Vec<f64>,
    /// Faults during the step.
    pub faults: Vec<Fault>,
}

/// Running totals, for the daemon's status snapshot and the run summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct PlantCounters {
    /// Steps taken.
    pub steps: u64,
    /// End-stop contacts.
    pub stroke_limit_faults: u64,
    /// Commanded inputs that were NaN or infinite (held at the previous value).
    pub non_finite_inputs: u64,
    /// Input values clipped by saturation.
    pub saturated_inputs: u64,
    /// Steps refused (wrong input count, discretisation failure).
    pub rejected_steps: u64,
}

/// A model plus disturbances, measurement and a seeded RNG.
#[derive(Debug)]
pub struct SimulatedPlant {
    model: Box<dyn Plant>,
    disturbances: Vec<Disturbance>,
    measurement: Measurement,
    rng: ChaCha20Rng,
    last_commanded: Vec<f64>,
    /// The command held by [`SimulatedPlant::advance_to`].
    held: Vec<f64>,
    measured: Vec<f64>,
    counters: PlantCounters,
}

impl SimulatedPlant {
    /// Build from `[plant]` with the run's seed.
    pub fn new(config: &PlantConfig, seed: u64) -> Result<Self, ModelError> {
        let model = config.model.build(&config.uncertainty)?;
        let measurement = Measurement::new(&config.measurement, model.n_outputs())?;
        Self::from_parts(
            model,
            config.disturbances.clone(),
            measurement,
            ChaCha20Rng::seed_from_u64(seed),
        )
    }

    /// Assemble from a model built elsewhere, with an injected RNG.
    pub fn from_parts(
        model: Box<dyn Plant>,
        disturbances: Vec<Disturbance>,
        measurement: Measurement,
        rng: ChaCha20Rng,
    ) -> Result<Self, ModelError> {
        for d in &disturbances {
            d.check(model.n_inputs())?;
        }
        let mut plant = SimulatedPlant {
            last_commanded: vec![0.0; model.n_inputs()],
            held: vec![0.0; model.n_inputs()],
            measured: vec![0.0; model.n_outputs()],
            model,
            disturbances,
            measurement,
            rng,
            counters: PlantCounters::default(),
        };
        plant
            .measurement
            .measure(plant.model.outputs(), &mut plant.rng, &mut plant.measured);
        Ok(plant)
    }

    /// Advance by `dt` with `commanded` held. A non-finite commanded value is replaced by the
    /// previous one and recorded as a fault; a wrong input count is an error (counted).
    pub fn step(&mut self, dt: TimeDelta, commanded: &[f64]) -> Result<GroundTruth, StepError> {
        let start = self.model.elapsed();
        if commanded.len() != self.model.n_inputs() {
            self.counters.rejected_steps += 1;
            return Err(StepError::InputCount {
                expected: self.model.n_inputs(),
                got: commanded.len(),
            });
        }
        let mut faults = Vec::new();
        let mut held = commanded.to_vec();
        for (input, v) in held.iter_mut().enumerate() {
            if !v.is_finite() {
                *v = self.last_commanded[input];
                self.counters.non_finite_inputs += 1;
                faults.push(Fault::NonFiniteInput { input, at: start });
            }
        }
        let mut disturbance = vec![0.0; held.len()];
        for d in &self.disturbances {
            disturbance[d.input()] += d.value_at(start);
        }
        let mut applied: Vec<f64> = held.iter().zip(&disturbance).map(|(u, d)| u + d).collect();
        for (v, signal) in applied.iter_mut().zip(self.model.input_signals()) {
            let clipped = signal.clamp(*v);
            if clipped != *v {
                self.counters.saturated_inputs += 1;
            }
            *v = clipped;
        }
        if let Err(e) = self
            .model
            .step_disturbed(dt, &applied, &disturbance, &mut faults)
        {
            self.counters.rejected_steps += 1;
            return Err(e);
        }
        self.last_commanded.copy_from_slice(&held);
        self.counters.steps += 1;
        self.counters.stroke_limit_faults += faults
            .iter()
            .filter(|f| matches!(f, Fault::StrokeLimit { .. }))
            .count() as u64;
        self.measurement
            .measure(self.model.outputs(), &mut self.rng, &mut self.measured);
        Ok(GroundTruth {
            start,
            end: self.model.elapsed(),
            commanded: commanded.to_vec(),
            applied,
            true_outputs: self.model.outputs().to_vec(),
            measured_outputs: self.measured.clone(),
            faults,
        })
    }

    /// Hold `commanded` from now on for [`SimulatedPlant::advance_to`] (a DAQ write). Refused
    /// (and counted) if the count is wrong or a value is not finite.
    pub fn write_inputs(&mut self, commanded: &[f64]) -> Result<(), StepError> {
        crate::plant::check_inputs(self.model.n_inputs(), TimeDelta::ZERO, commanded)
            .inspect_err(|_| self.counters.rejected_steps += 1)?;
        self.held.copy_from_slice(commanded);
        Ok(())
    }

    /// Advance to time `t` (since the plant started) with the inputs of the last
    /// [`SimulatedPlant::write_inputs`] held: what a DAQ read or write at `t` does first.
    /// `None` when `t` is not after the plant's time (nothing to do).
    pub fn advance_to(&mut self, t: TimeDelta) -> Result<Option<GroundTruth>, StepError> {
        let now = self.model.elapsed();
        if t <= now {
            return Ok(None);
        }
        let held = self.held.clone();
        self.step(t - now, &held).map(Some)
    }

    /// The latest measured outputs (what a DAQ read returns).
    pub fn measured(&self) -> &[f64] {
        &self.measured
    }

    /// The true outputs.
    pub fn true_outputs(&self) -> &[f64] {
        self.model.outputs()
    }

    /// The model.
    pub fn model(&self) -> &dyn Plant {
        self.model.as_ref()
    }

    /// Running totals.
    pub fn counters(&self) -> PlantCounters {
        self.counters
    }

    /// Time since the plant started.
    pub fn elapsed(&self) -> TimeDelta {
        self.model.elapsed()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelConfig;
    use crate::disturbance::PulseTrain;
    use crate::fault::StrokeEnd;
    use crate::measurement::MeasurementConfig;
    use crate::thesis_arx::{ArxVariant, ThesisArxConfig};
    use crate::uncertainty::Uncertainty;

    fn arx_config(variant: ArxVariant) -> PlantConfig {
        PlantConfig {
            model: ModelConfig::ThesisArx(ThesisArxConfig {
                variant,
                ..ThesisArxConfig::default()
            }),
            uncertainty: Uncertainty::default(),
            measurement: MeasurementConfig::default(),
            disturbances: Vec::new(),
        }
    }

    #[test]
    fn pulses_reach_the_plant_at_the_thesis_times() {
        let mut config = arx_config(ArxVariant::Nominal);
        config.disturbances = vec![Disturbance::PulseTrain(PulseTrain::thesis(0))];
        let mut plant = SimulatedPlant::new(&config, 1).unwrap();
        let ms = TimeDelta::from_millis(1);
        let mut active = Vec::new();
        for k in 0..21_000 {
            let r = plant.step(ms, &[0.0, 0.0]).unwrap();
            if r.applied[0] != 0.0 {
                active.push((k, r.applied[0]));
            }
            assert_eq!(r.applied[1], 0.0);
        }
        let starts: Vec<_> = active
            .windows(2)
            .filter(|w| w[1].0 != w[0].0 + 1)
            .map(|w| w[1])
            .chain(active.first().copied())
            .collect();
        assert_eq!(active.len(), 300, "three pulses of 100 ms");
        assert!(starts.contains(&(8_000, 10.0)));
        assert!(starts.contains(&(14_000, -10.0)));
        assert!(starts.contains(&(20_000, 10.0)));
        assert!(active.iter().all(|&(k, _)| (k - 8_000) % 6_000 < 100));
        // The plant responded: the pulse moved the piston.
        assert_ne!(plant.true_outputs()[0], 0.0);
    }

    #[test]
    fn same_seed_same_run_different_seed_different_noise() {
        let mut config = arx_config(ArxVariant::Integrating);
        config.measurement = MeasurementConfig {
            noise_std: vec![0.05, 0.05],
            quantisation: vec![0.025, 0.025],
        };
        let run = |seed| {
            let mut p = SimulatedPlant::new(&config, seed).unwrap();
            (0..500)
                .map(|k| {
                    p.step(
                        TimeDelta::from_millis(1),
                        &[(k as f64 * 0.01).sin() * 8.0, 1.0],
                    )
                    .unwrap()
                })
                .collect::<Vec<_>>()
        };
        let a = run(9);
        assert_eq!(a, run(9));
        let b = run(10);
        assert_ne!(a, b);
        // The truth does not depend on the seed, only the measurement does.
        assert!(
            a.iter()
                .zip(&b)
                .all(|(x, y)| x.true_outputs == y.true_outputs)
        );
        for r in &a {
            for &m in &r.measured_outputs {
                let steps = m / 0.025;
                assert!(
                    (steps - steps.round()).abs() < 1e-9,
                    "{m} not on the 0.025 grid"
                );
            }
        }
    }

    #[test]
    fn stroke_faults_are_counted_and_reported_in_the_record() {
        let mut plant = SimulatedPlant::new(&arx_config(ArxVariant::Integrating), 0).unwrap();
        let mut seen = Vec::new();
        for _ in 0..3_000 {
            let r = plant
                .step(TimeDelta::from_millis(1), &[30.0, -30.0])
                .unwrap();
            seen.extend(r.faults);
        }
        assert_eq!(plant.counters().stroke_limit_faults, 2);
        assert_eq!(seen.len(), 2);
        assert!(seen.iter().any(|f| matches!(
            f,
            Fault::StrokeLimit {
                axis: 1,
                end: StrokeEnd::Lower,
                ..
            }
        )));
        assert_eq!(plant.true_outputs(), &[25.0, -25.0]);
    }

    #[test]
    fn non_finite_commands_hold_the_previous_value() {
        let mut plant = SimulatedPlant::new(&arx_config(ArxVariant::Nominal), 0).unwrap();
        let ms = TimeDelta::from_millis(1);
        plant.step(ms, &[3.0, 4.0]).unwrap();
        let r = plant.step(ms, &[f64::NAN, 5.0]).unwrap();
        assert_eq!(r.applied, vec![3.0, 5.0]);
        assert_eq!(r.faults, vec![Fault::NonFiniteInput { input: 0, at: ms }]);
        assert_eq!(plant.counters().non_finite_inputs, 1);
        assert!(plant.step(ms, &[1.0]).is_err());
        assert_eq!(plant.counters().rejected_steps, 1);
        assert_eq!(plant.elapsed(), TimeDelta::from_millis(2));
    }

    #[test]
    fn advance_to_holds_the_last_write_like_a_daq() {
        let config = arx_config(ArxVariant::Integrating);
        let mut by_daq = SimulatedPlant::new(&config, 3).unwrap();
        let mut stepped = SimulatedPlant::new(&config, 3).unwrap();
        let ms = TimeDelta::from_millis;
        // Writes at 0 and 37 ms, reads at odd times; against plain 1 ms steps.
        by_daq.write_inputs(&[6.0, -2.0]).unwrap();
        assert_eq!(by_daq.advance_to(ms(0)).unwrap(), None);
        by_daq.advance_to(ms(13)).unwrap();
        by_daq.advance_to(ms(37)).unwrap();
        by_daq.write_inputs(&[-4.0, 1.0]).unwrap();
        let last = by_daq.advance_to(ms(90)).unwrap().unwrap();
        assert_eq!((last.start, last.end), (ms(37), ms(90)));
        for k in 0..90 {
            let u = if k < 37 { [6.0, -2.0] } else { [-4.0, 1.0] };
            stepped.step(ms(1), &u).unwrap();
        }
        assert_eq!(by_daq.true_outputs(), stepped.true_outputs());
        assert!(by_daq.write_inputs(&[f64::NAN, 0.0]).is_err());
        assert!(by_daq.write_inputs(&[0.0]).is_err());
        assert_eq!(by_daq.counters().rejected_steps, 2);
    }

    #[test]
    fn saturation_is_applied_after_the_disturbance() {
        let mut config = arx_config(ArxVariant::Nominal);
        config.disturbances = vec![Disturbance::PulseTrain(PulseTrain {
            start_s: 0.0,
            ..PulseTrain::thesis(1)
        })];
        let mut plant = SimulatedPlant::new(&config, 0).unwrap();
        let r = plant
            .step(TimeDelta::from_millis(1), &[50.0, 40.0])
            .unwrap();
        assert_eq!(r.applied, vec![42.0, 42.0]);
        assert_eq!(r.commanded, vec![50.0, 40.0]);
        assert_eq!(plant.counters().saturated_inputs, 2);
    }
}
