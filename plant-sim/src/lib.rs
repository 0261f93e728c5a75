//! Plant models stepped in explicit time, and the realism that surrounds them.
//!
//! The control loop closes through a plant. On the rig of the thesis that is a
//! two-axis electro-hydraulic manipulator behind a DAQ card; here it is one of these models,
//! each a sans-IO core implementing [`Plant`]: the caller passes the elapsed time and the
//! inputs held over it, the model advances. Nothing reads a clock or a global RNG, so the
//! virtual-time testbed and the real-time DAQ daemon run the very same code.
//!
//! | `kind` | model | inputs → outputs |
//! |---|---|---|
//! | `thesis-arx` | [`ThesisArx`]: identified ARX per axis, h = 10 ms, `nominal` or `integrating` | mA → mm |
//! | `hydraulic` | [`Hydraulic`]: valve, flow gain, dead-band, saturation, end stops, 1 kHz | mA → mm |
//! | `dc-motor` | the paper's Quanser motor `36.96/(s(s+24.15))` ([`DcMotorConfig`]) | V → rad |
//! | `satellite` | the paper's two-body flexible satellite ([`SatelliteConfig`]) | torque → rad |
//! | `state-space` | any `A, B, C, D`, continuous (exact ZOH) or discrete ([`LinearPlant`]) | — |
//!
//! The thesis's Ch. 4 four-state X-axis model is [`thesis_state_space::x_axis_model`] (a
//! discrete `state-space` plant).
//!
//! [`SimulatedPlant`] adds the experiment's realism knobs from `[plant]` ([`PlantConfig`]):
//! input disturbances (sines, the thesis's pulse trains), parameter uncertainty (constant
//! scale factors, or the paper's time-varying `G F(t) [E_a E_b]`), sensor noise
//! from a seeded ChaCha20 RNG, quantisation, and end-stop contacts recorded as [`Fault`]s. Each
//! step returns a [`GroundTruth`] record for the trace.
//!
//! Driving it, as the daemon's 1 kHz loop or the testbed does:
//!
//! ```no_run
//! # use ncs_protocol::time::TimeDelta;
//! # use plant_sim::{PlantConfig, SimulatedPlant};
//! # fn daq_write() -> Vec<f64> { vec![0.0, 0.0] }
//! # fn trace(_: &plant_sim::GroundTruth) {}
//! # let config: PlantConfig = toml::from_str("[model]\nkind = \"thesis-arx\"").unwrap();
//! let mut plant = SimulatedPlant::new(&config, 42).unwrap();
//! loop {
//!     let inputs = daq_write();                     // latest values written by the actuator
//!     let record = plant.step(TimeDelta::from_millis(1), &inputs).unwrap();
//!     trace(&record);                               // ground truth, for evaluation
//!     // plant.measured() is what the sensor node reads
//! }
//! ```
//!
//! The plant-sim node around it is [`PlantNode`] ([`node`]): the plant on a fixed physics grid
//! in reference time ([`GridPlant`], [`grid`]) behind the virtual DAQ server, with run control,
//! the ground-truth rows ([`record`]) and every counter of the plant's stats. It takes
//! datagrams and reference time and returns replies and rows, so the plant-sim daemon
//! (`ncs_shell::plant`, the socket and the files) and the virtual-time testbed drive the same
//! code, through the same DAQ request bytes.
#![forbid(unsafe_code)]

pub mod config;
pub mod dc_motor;
pub mod discretise;
pub mod disturbance;
pub mod error;
pub mod fault;
pub mod grid;
pub mod hydraulic;
pub mod measurement;
pub mod node;
pub mod norm_bounded;
pub mod plant;
mod poles;
pub mod record;
mod sample_clock;
pub mod satellite;
pub mod simulated;
pub mod state_space;
pub mod thesis_arx;
pub mod thesis_state_space;
pub mod uncertainty;

pub use config::{ModelConfig, PlantConfig};
pub use dc_motor::DcMotorConfig;
pub use discretise::{DiscretisationError, zero_order_hold};
pub use disturbance::{
    ChirpDisturbance, Disturbance, NoiseDisturbance, PulseTrain, SineDisturbance,
};
pub use error::ModelError;
pub use fault::{Fault, StrokeEnd};
pub use grid::{GridError, GridPlant, StartError};
pub use hydraulic::{Hydraulic, HydraulicAxisConfig, HydraulicAxisParams, HydraulicConfig};
pub use measurement::{Measurement, MeasurementConfig};
pub use node::{
    DropReason, Handled, MAX_LISTED_FAULTS, NodeError, PlantNode, PlantNodeConfig,
    PlantNodeSnapshot, RunControlCounters, RunState, SignalInfo,
};
pub use norm_bounded::{NormBounded, NormBoundedConfig};
pub use plant::{Plant, Signal, StepError};
pub use record::{GroundTruthRow, GroundTruthStep, StrokeLimitRecord};
pub use satellite::SatelliteConfig;
pub use simulated::{GroundTruth, PlantCounters, SimulatedPlant};
pub use state_space::{
    LinearPlant, StateSpaceConfig, StateSpaceError, StateSpaceModel, TimeDomain,
};
pub use thesis_arx::{ArxCoefficients, ArxVariant, ThesisArx, ThesisArxConfig};
pub use uncertainty::Uncertainty;
