//! The knowledge-based supervisory controller of thesis Ch. 7, as sans-IO cores.
//!
//! The thesis's hierarchy has two layers (thesis Ch. 7, Figs. 7.1–7.3): on the controller, at the
//! servo rate, the I-PD servo law and MRFC, a signal adapter in front of it; at the
//! supervisor, once per step of the reference, the attribute extractor, the performance
//! evaluator, MRAFC (which retunes the servo's gains) and the intelligent selector (which
//! engages MRFC, MRAFC or neither). Each is a plain struct stepped with explicit samples and
//! times; none reads a clock, a socket or a file.
//!
//! | module | thesis | what |
//! |---|---|---|
//! | [`servo`] | (7.1) | the I-PD servo with the dead-band term, gain ranges |
//! | [`reference_model`] | (7.2) | the second-order reference model, ZOH at the servo period |
//! | [`mrfc`] | (7.3), (7.4), Figs. 7.6–7.7, Table 7.3 | the 49 rules, the 41 × 41 look-up table, the adapter |
//! | [`mrfc_scaling`] | Ch. 8, future work | the adaptation of MRFC's scaling gains, once per step recorded under MRFC |
//! | [`attributes`] | Ch. 7 | the six step-response attributes per detected step, ITAE |
//! | [`evaluator`] | Table 7.4 | the indices of deviation |
//! | [`mrafc`] | Figs. 7.8–7.9, Table 7.5 | the 30 rules and the gain update law |
//! | [`selector`] | Fig. 7.11, Table 7.6 | zero-order TSK selection of ALL-OFF, MRFC, MRAFC |
//! | [`fuzzy`] | — | membership functions and centroid defuzzification |
//! | [`supervision`] | Fig. 7.3 | the supervisory layer as one core: fed the servo's history, returns gain and mode decisions; the control modes 0–3 |
//! | [`remote`] | Fig. 7.3 | the supervision as its own node: the controller's `ServoState` in (late, lost, out of order), `Command`s out (gain sets, MRFC switches), acknowledgements in |
//! | [`safety`] | — | the Simplex-style safety layer: ranges, the closed loop with the linearised plant, the envelope, the latched fallback |
//! | [`law`] | (7.1) | the servo as the controller node's strategy `servo`, with its supervision and safety layer, behind `ncs_control::law::ControlLaw` |
//! | [`replay`] | the case study of Ch. 7 | the cores in a direct loop around one plant, Table 7.8's energies |
//!
//! Driving the servo layer once per servo period, and the supervisory layer once per step:
//!
//! ```
//! use ncs_protocol::time::{RefTime, TimeDelta};
//! use ncs_supervisor::attributes::{AttributeExtractor, ExtractorConfig};
//! use ncs_supervisor::evaluator::{EvaluatorConfig, evaluate};
//! use ncs_supervisor::mrafc::{Mrafc, MrafcConfig};
//! use ncs_supervisor::mrfc::{Mrfc, MrfcConfig};
//! use ncs_supervisor::reference_model::ReferenceModel;
//! use ncs_supervisor::selector::{Mode, Selector, SelectorConfig};
//! use ncs_supervisor::servo::{IpdServo, ServoConfig};
//!
//! let h = TimeDelta::from_millis(5); // 200 Hz, the thesis's servo rate
//! let mut model = ReferenceModel::new(5.0, 0.91, h)?;
//! let mut servo = IpdServo::new(ServoConfig::default())?;
//! let mut mrfc = Mrfc::new(MrfcConfig::default(), h)?;
//! let mut extractor = AttributeExtractor::new(ExtractorConfig::default(), h)?;
//! let mut mrafc = Mrafc::new(MrafcConfig::default())?;
//! let mut selector = Selector::new(SelectorConfig::default(), Mode::AllOff, RefTime::from_nanos(0))?;
//!
//! let (r, y) = (5.0, 0.0); // the reference and the measured position at sample k (mm)
//! let y_m = model.handle_reference(r);
//! let command = match selector.mode() {
//!     Mode::Mrfc => mrfc.handle_sample(r, y_m, y).command,
//!     _ => r,
//! };
//! let valve = servo.handle_sample(command, y).i; // mA to the valve
//! extractor.handle_sample(r, y_m, y);
//! if let Some(step) = extractor.poll_step() {
//!     let indices = evaluate(&step.model, &step.system, &EvaluatorConfig::default());
//!     let now = RefTime::from_nanos(0);
//!     selector.handle_indices(now, &indices);
//!     if selector.mode() == Mode::Mrafc {
//!         mrafc.handle_step(servo.gains(), &indices, step.itae, false);
//!     }
//! }
//! # let _ = valve;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! The supervisory layer runs inside the controller node's `servo` law, through
//! [`supervision::Supervision`], or as its own node ([`remote::RemoteSupervisor`]) that the
//! law, with `supervision = "remote"`, takes its decisions from as protocol commands (the
//! daemon `supervisor-node`); what is built of that node and what is not is listed in
//! `docs/supervisor.md`.
#![forbid(unsafe_code)]

pub mod attributes;
pub mod evaluator;
pub mod fuzzy;
pub mod law;
pub mod mrafc;
pub mod mrfc;
pub mod mrfc_scaling;
pub mod reference_model;
pub mod remote;
pub mod replay;
pub mod safety;
pub mod selector;
pub mod servo;
pub mod supervision;
