//! The `[plant]` section of the experiment file.
//!
//! ```toml
//! [plant.model]
//! kind = "thesis-arx"          # or "thesis-ss", "hydraulic", "dc-motor", "satellite", "state-space"
//! variant = "integrating"
//! initial-position-mm = [5.0, 0.0]
//!
//! [plant.measurement]
//! quantisation = [0.025, 0.025]
//! noise-std = [0.01, 0.01]
//!
//! [plant.uncertainty]
//! gain-scale = 1.1
//!
//! # [plant.uncertainty.norm-bounded]   # time-varying G F(t) [E_a E_b], continuous linear
//! # g = [[0.0, 0.0], [0.0, 1.9]]        # models only (see plant_sim::norm_bounded)
//! # e-a = [[0.0, 0.0], [0.0, 1.95]]
//! # e-b = [[0.0], [3.0]]
//! # f = [[0.0, 0.0], [0.0, 0.98]]       # F(t) = f cos(angular-frequency t + phase)
//!
//! [[plant.disturbances]]
//! kind = "pulse-train"
//! input = 0
//! amplitude = 10.0
//! width = "100ms"
//! period = "6s"
//! start = "8s"
//! alternate = true
//! ```
//!
//! Every table is `deny_unknown_fields`: a misspelt key is an error naming the key, never a
//! silently ignored knob. Semantic checks (lengths against the model's outputs, positive
//! parameters) happen when the plant is built, in [`crate::SimulatedPlant::new`].

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::dc_motor::DcMotorConfig;
use crate::disturbance::Disturbance;
use crate::error::ModelError;
use crate::hydraulic::{Hydraulic, HydraulicConfig};
use crate::measurement::MeasurementConfig;
use crate::plant::{Plant, Signal};
use crate::satellite::SatelliteConfig;
use crate::state_space::{LinearPlant, StateSpaceConfig, StateSpaceModel};
use crate::thesis_arx::{ThesisArx, ThesisArxConfig};
use crate::thesis_state_space::x_axis_model;
use crate::uncertainty::Uncertainty;

/// The whole `[plant]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PlantConfig {
    /// Which model, and its parameters.
    pub model: ModelConfig,
    /// Parameter uncertainty (defaults: none).
    #[serde(default)]
    pub uncertainty: Uncertainty,
    /// Sensor noise and quantisation (defaults: none).
    #[serde(default)]
    pub measurement: MeasurementConfig,
    /// Input disturbances (default: none).
    #[serde(default)]
    pub disturbances: Vec<Disturbance>,
}

/// The `[plant.model]` table, selected by `kind`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum ModelConfig {
    /// The thesis's identified ARX models of both axes.
    ThesisArx(ThesisArxConfig),
    /// The thesis's Ch. 4 four-state X-axis model, every state an output (physical units).
    ThesisSs(ThesisSsConfig),
    /// The physical hydraulic model of both axes.
    Hydraulic(HydraulicConfig),
    /// The paper's Quanser DC motor.
    DcMotor(DcMotorConfig),
    /// The paper's two-body flexible satellite.
    Satellite(SatelliteConfig),
    /// Any linear model given as matrices.
    StateSpace(StateSpaceConfig),
}

impl ModelConfig {
    /// Build the model with `uncertainty` applied.
    pub fn build(&self, uncertainty: &Uncertainty) -> Result<Box<dyn Plant>, ModelError> {
        if uncertainty.norm_bounded.is_some() {
            let refused = match self {
                ModelConfig::ThesisArx(_) => Some("the thesis-arx model"),
                ModelConfig::Hydraulic(_) => Some("the hydraulic model"),
                _ => None,
            };
            if let Some(model) = refused {
                return Err(ModelError::NotSupported {
                    what: "uncertainty.norm-bounded",
                    model,
                });
            }
        }
        Ok(match self {
            ModelConfig::ThesisArx(c) => Box::new(ThesisArx::from_config(c, uncertainty)?),
            ModelConfig::ThesisSs(c) => Box::new(c.build(uncertainty)?),
            ModelConfig::Hydraulic(c) => Box::new(Hydraulic::from_config(c, uncertainty)?),
            ModelConfig::DcMotor(c) => Box::new(c.build(uncertainty)?),
            ModelConfig::Satellite(c) => Box::new(c.build(uncertainty)?),
            ModelConfig::StateSpace(c) => Box::new(c.build(uncertainty)?),
        })
    }
}

/// The thesis's normalisation of the Ch. 4 states (mm, mm/s, psi, psi per unit state).
pub const THESIS_SS_STATE_SCALE: [f64; 4] = [25.0, 200.0, 500.0, 500.0];
/// The thesis's normalisation of the valve current (mA per unit input).
pub const THESIS_SS_INPUT_SCALE: f64 = 42.0;

/// `kind = "thesis-ss"`: [`crate::thesis_state_space::x_axis_model`] with its units put back,
/// so the sensor publishes the full state the Ch. 4 MPC expects (`C = I`, `channels = 4`).
///
/// The states evolve in the thesis's normalised units; the input is the valve current in mA
/// (divided by 42) and the outputs are `[y mm, ẏ mm/s, P_h psi, P_r psi]`, the pressures as
/// deviations from the operating point (265.8 and 474.2 psi), as the model has them. Why a
/// kind rather than `state-space` with pasted matrices: one copy of the printed numbers and of
/// the scales, shared with the tests.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ThesisSsConfig {
    /// Initial state in physical units `[mm, mm/s, psi, psi]`; omitted means zero. The
    /// Ch. 4 experiments start from `[5, 0, 0, 0]`.
    #[serde(default)]
    pub initial_state: Option<[f64; 4]>,
}

impl ThesisSsConfig {
    /// The model: `x⁺ = A x + (B/42) i`, `y = diag(25, 200, 500, 500) x`.
    pub fn model(&self) -> Result<StateSpaceModel, ModelError> {
        let normalised = x_axis_model()?;
        let c = DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&THESIS_SS_STATE_SCALE));
        Ok(StateSpaceModel::new(
            normalised.a,
            normalised.b / THESIS_SS_INPUT_SCALE,
            c,
            None,
            normalised.domain,
        )?)
    }

    /// Build the plant with `uncertainty` applied and the initial state set.
    pub fn build(&self, uncertainty: &Uncertainty) -> Result<LinearPlant, ModelError> {
        let signals = [
            ("position", "mm"),
            ("velocity", "mm/s"),
            ("head-pressure", "psi"),
            ("rod-pressure", "psi"),
        ]
        .into_iter()
        .map(|(name, unit)| Signal::new(name, unit))
        .collect();
        let mut plant = LinearPlant::uncertain(self.model()?, uncertainty)?.with_signals(
            vec![Signal::symmetric("x-current", "mA", THESIS_SS_INPUT_SCALE)],
            signals,
        )?;
        if let Some(x0) = self.initial_state {
            let mut x = [0.0; 4];
            for (i, v) in x.iter_mut().enumerate() {
                *v = x0[i] / THESIS_SS_STATE_SCALE[i];
            }
            plant.set_state(&x)?;
        }
        Ok(plant)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::disturbance::PulseTrain;
    use crate::thesis_arx::ArxVariant;

    #[test]
    fn the_documented_example_parses() {
        let text = r#"
            [model]
            kind = "thesis-arx"
            variant = "integrating"
            initial-position-mm = [5.0, 0.0]

            [measurement]
            quantisation = [0.025, 0.025]
            noise-std = [0.01, 0.01]

            [uncertainty]
            gain-scale = 1.1

            [[disturbances]]
            kind = "pulse-train"
            input = 0
            amplitude = 10.0
            width = "100ms"
            period = "6s"
            start = "8s"
            alternate = true
        "#;
        let config: PlantConfig = toml::from_str(text).unwrap();
        assert_eq!(
            config.model,
            ModelConfig::ThesisArx(ThesisArxConfig {
                variant: ArxVariant::Integrating,
                initial_position_mm: [5.0, 0.0],
                ..ThesisArxConfig::default()
            })
        );
        assert_eq!(config.uncertainty.gain_scale, 1.1);
        assert_eq!(config.uncertainty.pole_scale, 1.0);
        assert_eq!(
            config.disturbances,
            vec![Disturbance::PulseTrain(PulseTrain::thesis(0))]
        );
    }

    #[test]
    fn every_model_kind_parses_and_builds() {
        let cases = [
            ("kind = \"thesis-arx\"\nvariant = \"nominal\"", 2, 2),
            (
                "kind = \"thesis-ss\"\ninitial-state = [5.0, 0.0, 0.0, 0.0]",
                1,
                4,
            ),
            ("kind = \"hydraulic\"\n[model.x]\ndead-band-ma = 0.0", 2, 2),
            ("kind = \"dc-motor\"", 1, 1),
            ("kind = \"satellite\"\nspring = 0.1", 1, 1),
            (
                "kind = \"state-space\"\na = [[0.5]]\nb = [[1.0, 2.0]]\nc = [[1.0], [2.0]]\nsample-period = \"10ms\"",
                2,
                2,
            ),
        ];
        for (model, inputs, outputs) in cases {
            let text = format!("[model]\n{model}\n");
            let config: PlantConfig =
                toml::from_str(&text).unwrap_or_else(|e| panic!("{text}: {e}"));
            let plant = config.model.build(&config.uncertainty).unwrap();
            assert_eq!(
                (plant.n_inputs(), plant.n_outputs()),
                (inputs, outputs),
                "{text}"
            );
        }
    }

    #[test]
    fn unknown_keys_are_errors_that_name_the_key() {
        for text in [
            "[model]\nkind = \"dc-motor\"\npoles = 3.0\n",
            "[model]\nkind = \"hydraulic\"\n[model.x]\nvelocity-gian = 3.0\n",
            "[model]\nkind = \"dc-motor\"\n[measurement]\nnoise = [0.1]\n",
            "[model]\nkind = \"dc-motor\"\n[[disturbances]]\nkind = \"sine\"\ninput = 0\namplitude = 1.0\nangular-frequency = \"5rad/s\"\nphaze = 1.0\n",
            "[model]\nkind = \"dc-motor\"\nextra = 1\n[uncertainty]\ngain = 2.0\n",
        ] {
            let err = toml::from_str::<PlantConfig>(text).unwrap_err().to_string();
            assert!(err.contains("unknown field"), "{text}: {err}");
        }
        let err = toml::from_str::<PlantConfig>("[model]\nkind = \"pendulum\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("pendulum"), "{err}");
    }

    #[test]
    fn norm_bounded_uncertainty_parses_and_only_continuous_linear_models_take_it() {
        let table = "[uncertainty.norm-bounded]\ng = [[0.0, 0.0], [0.0, 1.9]]\n\
                     e-a = [[0.0, 0.0], [0.0, 1.95]]\ne-b = [[0.0], [3.0]]\n\
                     f = [[0.0, 0.0], [0.0, 0.98]]\n";
        let parse = |model: &str| -> PlantConfig {
            toml::from_str(&format!("[model]\n{model}\n{table}")).unwrap()
        };
        let motor = parse("kind = \"dc-motor\"");
        let nb = motor.uncertainty.norm_bounded.as_ref().unwrap();
        assert_eq!((nb.angular_frequency, nb.phase), (1.0, 0.0));
        assert!(motor.model.build(&motor.uncertainty).is_ok());
        for refused in [
            "kind = \"thesis-arx\"",
            "kind = \"hydraulic\"",
            "kind = \"thesis-ss\"",
            "kind = \"state-space\"\na = [[0.5, 0.0], [0.0, 0.5]]\nb = [[1.0], [1.0]]\nc = [[1.0, 0.0]]\nsample-period = \"10ms\"",
        ] {
            let config = parse(refused);
            let err = config.model.build(&config.uncertainty).unwrap_err();
            assert!(
                matches!(err, ModelError::NotSupported { .. }),
                "{refused}: {err}"
            );
            assert!(err.to_string().contains("norm-bounded"), "{err}");
        }
        // A misspelt key is an error, as everywhere.
        let bad = format!("[model]\nkind = \"dc-motor\"\n{table}omega = 2.0\n");
        let err = toml::from_str::<PlantConfig>(&bad).unwrap_err().to_string();
        assert!(err.contains("unknown field"), "{err}");
    }

    #[test]
    fn thesis_ss_publishes_the_full_state_in_physical_units() {
        use crate::thesis_state_space::{A, B};
        let config: PlantConfig =
            toml::from_str("[model]\nkind = \"thesis-ss\"\ninitial-state = [5.0, 0.0, 0.0, 0.0]\n")
                .unwrap();
        let mut plant = config.model.build(&config.uncertainty).unwrap();
        assert_eq!(plant.outputs(), &[5.0, 0.0, 0.0, 0.0]);
        // One step of 4.2 mA (0.1 normalised) from x = [0.2, 0, 0, 0]: x⁺ = A x + B u, scaled.
        let mut faults = Vec::new();
        plant
            .step(crate::thesis_arx::ARX_PERIOD, &[4.2], &mut faults)
            .unwrap();
        for i in 0..4 {
            let x = A[i * 4] * 0.2 + B[i] * 0.1;
            let want = x * THESIS_SS_STATE_SCALE[i];
            assert!(
                (plant.outputs()[i] - want).abs() < 1e-9,
                "{:?}",
                plant.outputs()
            );
        }
        assert_eq!(plant.output_signals()[1].unit, "mm/s");
        let bad = "[model]\nkind = \"thesis-ss\"\ninitial-state = [5.0]\n";
        assert!(toml::from_str::<PlantConfig>(bad).is_err());
    }
}
