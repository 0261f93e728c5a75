//! Linear state-space plants, continuous or discrete, given as data.
//!
//! `x' = A x + B u, y = C x + D u` (continuous) or `x[k+1] = A x[k] + B u[k],
//! y[k] = C x[k] + D u[k]` (discrete, period `h`). Continuous models are integrated **exactly**
//! over each step with the input held (zero-order hold, [`crate::discretise`]); the discrete
//! equivalent is cached per step length, so a simulator stepping at a fixed rate computes one
//! matrix exponential. Discrete models advance on their own grid (see the `sample_clock`
//! module), which is how a model identified at 10 ms runs inside a 1 kHz simulator.
//!
//! The feedthrough `D u` uses the most recently supplied input: the output at the end of a step
//! is read before the next input is known.
//!
//! A continuous model may carry the paper's time-varying perturbation
//! `ΔA(t) = G F(t) E_a`, `ΔB(t) = G F(t) E_b` ([`crate::norm_bounded`]); it is then integrated
//! by fourth-order Runge–Kutta instead of the exact hold.
//!
//! The DC motor and the satellite of the paper are built on this type (see [`crate::dc_motor`]
//! and [`crate::satellite`]); the experiment file can give any other model as
//! `kind = "state-space"`.

use nalgebra::{DMatrix, DVector};
use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::discretise::zero_order_hold;
use crate::error::{ModelError, finite, positive};
pub use crate::error::{StateSpaceError, matrix_from_rows};
use crate::fault::Fault;
use crate::norm_bounded::NormBounded;
use crate::plant::{Plant, Signal, StepError, check_inputs};
use crate::sample_clock::SampleClock;
use crate::uncertainty::Uncertainty;

/// Continuous or discrete time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeDomain {
    /// `x' = A x + B u`.
    Continuous,
    /// `x[k+1] = A x[k] + B u[k]` with this sample period.
    Discrete {
        /// The sample period `h`.
        period: TimeDelta,
    },
}

/// A validated linear model.
#[derive(Clone, Debug, PartialEq)]
pub struct StateSpaceModel {
    /// State matrix, `n×n`.
    pub a: DMatrix<f64>,
    /// Input matrix, `n×m`.
    pub b: DMatrix<f64>,
    /// Output matrix, `p×n`.
    pub c: DMatrix<f64>,
    /// Feedthrough, `p×m`.
    pub d: DMatrix<f64>,
    /// Continuous or discrete.
    pub domain: TimeDomain,
}

impl StateSpaceModel {
    /// Validate shapes and entries. `d = None` means zero feedthrough.
    pub fn new(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        d: Option<DMatrix<f64>>,
        domain: TimeDomain,
    ) -> Result<Self, StateSpaceError> {
        let n = a.nrows();
        if n == 0 {
            return Err(StateSpaceError::NoStates);
        }
        let m = b.ncols();
        let p = c.nrows();
        if m == 0 {
            return Err(StateSpaceError::NoSignals("inputs"));
        }
        if p == 0 {
            return Err(StateSpaceError::NoSignals("outputs"));
        }
        let d = d.unwrap_or_else(|| DMatrix::zeros(p, m));
        for (name, mat, rows, cols) in [
            ("a", &a, n, n),
            ("b", &b, n, m),
            ("c", &c, p, n),
            ("d", &d, p, m),
        ] {
            if mat.nrows() != rows || mat.ncols() != cols {
                return Err(StateSpaceError::DimensionMismatch {
                    matrix: name,
                    rows: mat.nrows(),
                    cols: mat.ncols(),
                    expected_rows: rows,
                    expected_cols: cols,
                });
            }
            for row in 0..rows {
                for col in 0..cols {
                    if !mat[(row, col)].is_finite() {
                        return Err(StateSpaceError::NonFinite {
                            matrix: name,
                            row,
                            col,
                        });
                    }
                }
            }
        }
        if let TimeDomain::Discrete { period } = domain
            && period <= TimeDelta::ZERO
        {
            return Err(StateSpaceError::InvalidPeriod(period));
        }
        Ok(StateSpaceModel { a, b, c, d, domain })
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.a.nrows()
    }

    /// Apply uncertainty: `B -> gain_scale · B`; for continuous models `A -> pole_scale · A`.
    /// Pole scaling of a discrete model is refused (it would need a fractional matrix power).
    pub fn with_uncertainty(mut self, u: &Uncertainty) -> Result<Self, ModelError> {
        u.check()?;
        self.b *= u.gain_scale;
        match self.domain {
            TimeDomain::Continuous => self.a *= u.pole_scale,
            TimeDomain::Discrete { .. } if u.pole_scale != 1.0 => {
                return Err(ModelError::InvalidParameter {
                    name: "pole-scale",
                    value: u.pole_scale,
                    expected: "1 for a discrete state-space model",
                });
            }
            TimeDomain::Discrete { .. } => {}
        }
        Ok(self)
    }
}

/// The `[plant.model]` table for `kind = "state-space"`: matrices as lists of rows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct StateSpaceConfig {
    /// `A`, `n` rows of `n`.
    pub a: Vec<Vec<f64>>,
    /// `B`, `n` rows of `m`.
    pub b: Vec<Vec<f64>>,
    /// `C`, `p` rows of `n`.
    pub c: Vec<Vec<f64>>,
    /// `D`, `p` rows of `m`; omitted means zero.
    #[serde(default)]
    pub d: Option<Vec<Vec<f64>>>,
    /// Present: the matrices are discrete with this period (`sample-period = "10ms"`; kept in
    /// s). Absent: continuous.
    #[schemars(with = "Option<ncs_protocol::unit_serde::DurationSchema>")]
    #[serde(
        rename = "sample-period",
        default,
        with = "ncs_protocol::unit_serde::opt_secs_f64",
        skip_serializing_if = "Option::is_none"
    )]
    pub sample_period_s: Option<f64>,
    /// Initial state; omitted means zero.
    #[serde(default)]
    pub initial_state: Option<Vec<f64>>,
}

impl StateSpaceConfig {
    /// Validate and build the model (without uncertainty).
    pub fn model(&self) -> Result<StateSpaceModel, ModelError> {
        let domain = match self.sample_period_s {
            None => TimeDomain::Continuous,
            Some(s) => TimeDomain::Discrete {
                period: TimeDelta::from_secs_f64(positive("sample-period", s)?),
            },
        };
        let d = match &self.d {
            Some(rows) => Some(matrix_from_rows("d", rows)?),
            None => None,
        };
        Ok(StateSpaceModel::new(
            matrix_from_rows("a", &self.a)?,
            matrix_from_rows("b", &self.b)?,
            matrix_from_rows("c", &self.c)?,
            d,
            domain,
        )?)
    }

    /// Build the plant with uncertainty applied.
    pub fn build(&self, u: &Uncertainty) -> Result<LinearPlant, ModelError> {
        let mut plant = LinearPlant::uncertain(self.model()?, u)?;
        if let Some(x0) = &self.initial_state {
            plant.set_state(x0)?;
        }
        Ok(plant)
    }
}

/// Cached discrete equivalent for one step length.
#[derive(Clone, Debug)]
struct Discretised {
    dt_ns: i64,
    ad: DMatrix<f64>,
    bd: DMatrix<f64>,
}

/// How the plant advances.
#[derive(Clone, Debug)]
enum Engine {
    /// Exact ZOH over each step, cached per step length.
    Continuous { cache: Option<Discretised> },
    /// Grid-based recursion with the latched input.
    Discrete {
        clock: SampleClock,
        latched: DVector<f64>,
    },
}

/// A linear plant driven through [`Plant`]. State layout: the model's `x`.
#[derive(Clone, Debug)]
pub struct LinearPlant {
    model: StateSpaceModel,
    /// The time-varying perturbation, if any (continuous models only).
    perturbation: Option<NormBounded>,
    x: DVector<f64>,
    last_input: DVector<f64>,
    engine: Engine,
    elapsed: TimeDelta,
    inputs: Vec<Signal>,
    output_signals: Vec<Signal>,
    outputs: Vec<f64>,
}

impl LinearPlant {
    /// A plant at the zero state, with signals named `u0.., y0..` and no units.
    pub fn new(model: StateSpaceModel) -> Self {
        let m = model.b.ncols();
        let p = model.c.nrows();
        let engine = match model.domain {
            TimeDomain::Continuous => Engine::Continuous { cache: None },
            TimeDomain::Discrete { period } => Engine::Discrete {
                clock: SampleClock::new(period),
                latched: DVector::zeros(m),
            },
        };
        let mut plant = LinearPlant {
            perturbation: None,
            x: DVector::zeros(model.n_states()),
            last_input: DVector::zeros(m),
            engine,
            elapsed: TimeDelta::ZERO,
            inputs: (0..m).map(|i| Signal::new(format!("u{i}"), "")).collect(),
            output_signals: (0..p).map(|i| Signal::new(format!("y{i}"), "")).collect(),
            outputs: vec![0.0; p],
            model,
        };
        plant.refresh();
        plant
    }

    /// A plant of `model` with all of `u` applied: the scale factors
    /// ([`StateSpaceModel::with_uncertainty`]) and the time-varying `[norm-bounded]` part,
    /// which needs a continuous model.
    pub fn uncertain(model: StateSpaceModel, u: &Uncertainty) -> Result<Self, ModelError> {
        let model = model.with_uncertainty(u)?;
        let perturbation = match &u.norm_bounded {
            None => None,
            Some(_) if model.domain != TimeDomain::Continuous => {
                return Err(ModelError::NotSupported {
                    what: "uncertainty.norm-bounded",
                    model: "a discrete state-space model",
                });
            }
            Some(config) => Some(config.build(model.n_states(), model.b.ncols())?),
        };
        let mut plant = LinearPlant::new(model);
        plant.perturbation = perturbation;
        Ok(plant)
    }

    /// The time-varying perturbation in use, if any.
    pub fn perturbation(&self) -> Option<&NormBounded> {
        self.perturbation.as_ref()
    }

    /// Replace the signal descriptions (names, units, input saturation); one per input and
    /// one per output.
    pub fn with_signals(
        mut self,
        inputs: Vec<Signal>,
        outputs: Vec<Signal>,
    ) -> Result<Self, ModelError> {
        for (what, got, expected) in [
            ("input signals", inputs.len(), self.inputs.len()),
            ("output signals", outputs.len(), self.output_signals.len()),
        ] {
            if got != expected {
                return Err(ModelError::LengthMismatch {
                    what,
                    got,
                    expected,
                });
            }
        }
        self.inputs = inputs;
        self.output_signals = outputs;
        Ok(self)
    }

    /// Set the state (e.g. an initial condition).
    pub fn set_state(&mut self, x: &[f64]) -> Result<(), ModelError> {
        if x.len() != self.x.len() {
            return Err(ModelError::LengthMismatch {
                what: "initial-state",
                got: x.len(),
                expected: self.x.len(),
            });
        }
        for &v in x {
            finite("initial-state", v)?;
        }
        self.x.copy_from_slice(x);
        self.refresh();
        Ok(())
    }

    /// The model in use (after uncertainty).
    pub fn model(&self) -> &StateSpaceModel {
        &self.model
    }

    fn refresh(&mut self) {
        let y = &self.model.c * &self.x + &self.model.d * &self.last_input;
        self.outputs.copy_from_slice(y.as_slice());
    }
}

impl Plant for LinearPlant {
    fn input_signals(&self) -> &[Signal] {
        &self.inputs
    }

    fn output_signals(&self) -> &[Signal] {
        &self.output_signals
    }

    fn step(
        &mut self,
        dt: TimeDelta,
        inputs: &[f64],
        faults: &mut Vec<Fault>,
    ) -> Result<(), StepError> {
        let none = vec![0.0; inputs.len()];
        self.step_disturbed(dt, inputs, &none, faults)
    }

    fn step_disturbed(
        &mut self,
        dt: TimeDelta,
        inputs: &[f64],
        disturbance: &[f64],
        _faults: &mut Vec<Fault>,
    ) -> Result<(), StepError> {
        check_inputs(self.inputs.len(), dt, inputs)?;
        let u = DVector::from_iterator(
            inputs.len(),
            inputs.iter().zip(&self.inputs).map(|(v, s)| s.clamp(*v)),
        );
        match &mut self.engine {
            Engine::Continuous { .. } if self.perturbation.is_some() => {
                if let Some(p) = &self.perturbation {
                    // A wrong-length or non-finite split is no disturbance: the whole input is
                    // then treated as commanded.
                    let d = if disturbance.len() == u.len()
                        && disturbance.iter().all(|v| v.is_finite())
                    {
                        DVector::from_column_slice(disturbance)
                    } else {
                        DVector::zeros(u.len())
                    };
                    self.x = p.integrate(
                        &self.model.a,
                        &self.model.b,
                        &self.x,
                        &u,
                        &d,
                        self.elapsed.as_secs_f64(),
                        dt.as_secs_f64(),
                    );
                }
            }
            Engine::Continuous { cache } => {
                if dt > TimeDelta::ZERO {
                    let fresh = match cache {
                        Some(c) if c.dt_ns == dt.as_nanos() => None,
                        _ => {
                            let (ad, bd) =
                                zero_order_hold(&self.model.a, &self.model.b, dt.as_secs_f64())?;
                            Some(Discretised {
                                dt_ns: dt.as_nanos(),
                                ad,
                                bd,
                            })
                        }
                    };
                    if let Some(f) = fresh {
                        *cache = Some(f);
                    }
                    if let Some(c) = cache {
                        self.x = &c.ad * &self.x + &c.bd * &u;
                    }
                }
            }
            Engine::Discrete { clock, latched } => {
                let span = clock.plan(dt);
                if span.latch_at_start {
                    latched.copy_from(&u);
                }
                for i in 0..span.updates {
                    self.x = &self.model.a * &self.x + &self.model.b * &*latched;
                    if span.latch_after(i) {
                        latched.copy_from(&u);
                    }
                }
                clock.advance(dt);
            }
        }
        self.last_input = u;
        self.elapsed = self.elapsed + dt;
        self.refresh();
        Ok(())
    }

    fn outputs(&self) -> &[f64] {
        &self.outputs
    }

    fn state(&self) -> &[f64] {
        self.x.as_slice()
    }

    fn elapsed(&self) -> TimeDelta {
        self.elapsed
    }

    fn sample_period(&self) -> Option<TimeDelta> {
        match self.model.domain {
            TimeDomain::Continuous => None,
            TimeDomain::Discrete { period } => Some(period),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(r: &[&[f64]]) -> Vec<Vec<f64>> {
        r.iter().map(|x| x.to_vec()).collect()
    }

    fn double_integrator() -> StateSpaceConfig {
        StateSpaceConfig {
            a: rows(&[&[0.0, 1.0], &[0.0, 0.0]]),
            b: rows(&[&[0.0], &[1.0]]),
            c: rows(&[&[1.0, 0.0]]),
            d: None,
            sample_period_s: None,
            initial_state: None,
        }
    }

    #[test]
    fn continuous_double_integrator_is_exact_for_any_step() {
        let mut plant = double_integrator().build(&Uncertainty::NOMINAL).unwrap();
        let mut faults = Vec::new();
        // 0.3 s at u = 2 in uneven steps: y = t^2 exactly.
        for ms in [10, 40, 7, 93, 150] {
            plant
                .step(TimeDelta::from_millis(ms), &[2.0], &mut faults)
                .unwrap();
        }
        let t: f64 = 0.3;
        assert!((plant.outputs()[0] - t * t).abs() < 1e-13);
        assert!((plant.state()[1] - 2.0 * t).abs() < 1e-13);
    }

    #[test]
    fn discrete_model_steps_its_recursion_exactly() {
        // x[k+1] = 0.5 x[k] + u[k], y = 2 x + u: hand-computed sequence.
        let config = StateSpaceConfig {
            a: rows(&[&[0.5]]),
            b: rows(&[&[1.0]]),
            c: rows(&[&[2.0]]),
            d: Some(rows(&[&[1.0]])),
            sample_period_s: Some(0.01),
            initial_state: Some(vec![4.0]),
        };
        let mut plant = config.build(&Uncertainty::NOMINAL).unwrap();
        let mut faults = Vec::new();
        let inputs = [1.0, 0.0, 3.0];
        let mut x = 4.0;
        for &u in &inputs {
            plant
                .step(TimeDelta::from_millis(10), &[u], &mut faults)
                .unwrap();
            x = 0.5 * x + u;
            assert_eq!(plant.state()[0], x);
            assert_eq!(plant.outputs()[0], 2.0 * x + u);
        }
        // Half a period: nothing moves on the grid.
        plant
            .step(TimeDelta::from_millis(5), &[100.0], &mut faults)
            .unwrap();
        assert_eq!(plant.state()[0], x);
    }

    #[test]
    fn validation_names_the_problem() {
        let mut c = double_integrator();
        c.b = rows(&[&[0.0], &[1.0], &[2.0]]);
        assert!(matches!(
            c.model(),
            Err(ModelError::StateSpace(StateSpaceError::DimensionMismatch {
                matrix: "b",
                ..
            }))
        ));
        let mut c = double_integrator();
        c.a = rows(&[&[0.0, 1.0], &[0.0]]);
        assert!(matches!(
            c.model(),
            Err(ModelError::StateSpace(StateSpaceError::RaggedRows {
                matrix: "a",
                row: 1,
                ..
            }))
        ));
        let mut c = double_integrator();
        c.c = rows(&[&[f64::INFINITY, 0.0]]);
        assert!(matches!(
            c.model(),
            Err(ModelError::StateSpace(StateSpaceError::NonFinite {
                matrix: "c",
                row: 0,
                col: 0
            }))
        ));
        let mut c = double_integrator();
        c.sample_period_s = Some(0.0);
        assert!(c.model().is_err());
        let mut c = double_integrator();
        c.initial_state = Some(vec![1.0]);
        assert!(matches!(
            c.build(&Uncertainty::NOMINAL),
            Err(ModelError::LengthMismatch { .. })
        ));
        let mut c = double_integrator();
        c.a = Vec::new();
        assert!(c.model().is_err());
    }

    #[test]
    fn uncertainty_scales_a_and_b() {
        let u = Uncertainty {
            gain_scale: 2.0,
            pole_scale: 3.0,
            ..Uncertainty::NOMINAL
        };
        let m = double_integrator()
            .model()
            .unwrap()
            .with_uncertainty(&u)
            .unwrap();
        assert_eq!(m.a[(0, 1)], 3.0);
        assert_eq!(m.b[(1, 0)], 2.0);
        let mut d = double_integrator();
        d.sample_period_s = Some(0.01);
        assert!(d.model().unwrap().with_uncertainty(&u).is_err());
    }

    #[test]
    fn wrong_input_count_is_refused() {
        let mut plant = double_integrator().build(&Uncertainty::NOMINAL).unwrap();
        let mut faults = Vec::new();
        assert!(matches!(
            plant.step(TimeDelta::from_millis(1), &[1.0, 2.0], &mut faults),
            Err(StepError::InputCount { .. })
        ));
        assert_eq!(plant.elapsed(), TimeDelta::ZERO);
    }
}
