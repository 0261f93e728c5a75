//! The `[plant]` section of the experiment file.
//!
//! ```toml
//! [plant.model]
//! kind = "thesis-arx"          # or "hydraulic", "dc-motor", "satellite", "state-space"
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
//! [[plant.disturbances]]
//! kind = "pulse-train"
//! input = 0
//! amplitude = 10.0
//! width-s = 0.1
//! period-s = 6.0
//! start-s = 8.0
//! alternate = true
//! ```
//!
//! Every table is `deny_unknown_fields`: a misspelt key is an error naming the key, never a
//! silently ignored knob. Semantic checks (lengths against the model's outputs, positive
//! parameters) happen when the plant is built, in [`crate::SimulatedPlant::new`].

use serde::{Deserialize, Serialize};

use crate::dc_motor::DcMotorConfig;
use crate::disturbance::Disturbance;
use crate::error::ModelError;
use crate::hydraulic::{Hydraulic, HydraulicConfig};
use crate::measurement::MeasurementConfig;
use crate::plant::Plant;
use crate::satellite::SatelliteConfig;
use crate::state_space::StateSpaceConfig;
use crate::thesis_arx::{ThesisArx, ThesisArxConfig};
use crate::uncertainty::Uncertainty;

/// The whole `[plant]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum ModelConfig {
    /// The thesis's identified ARX models of both axes.
    ThesisArx(ThesisArxConfig),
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
        Ok(match self {
            ModelConfig::ThesisArx(c) => Box::new(ThesisArx::from_config(c, uncertainty)?),
            ModelConfig::Hydraulic(c) => Box::new(Hydraulic::from_config(c, uncertainty)?),
            ModelConfig::DcMotor(c) => Box::new(c.build(uncertainty)?),
            ModelConfig::Satellite(c) => Box::new(c.build(uncertainty)?),
            ModelConfig::StateSpace(c) => Box::new(c.build(uncertainty)?),
        })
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
            width-s = 0.1
            period-s = 6.0
            start-s = 8.0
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
            ("kind = \"hydraulic\"\n[model.x]\ndead-band-ma = 0.0", 2, 2),
            ("kind = \"dc-motor\"", 1, 1),
            ("kind = \"satellite\"\nspring = 0.1", 1, 1),
            (
                "kind = \"state-space\"\na = [[0.5]]\nb = [[1.0, 2.0]]\nc = [[1.0], [2.0]]\nsample-period-s = 0.01",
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
            "[model]\nkind = \"dc-motor\"\n[[disturbances]]\nkind = \"sine\"\ninput = 0\namplitude = 1.0\nangular-frequency = 5.0\nphaze = 1.0\n",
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
}
