//! The I-PD servo of thesis (7.1) behind the common control-law trait
//! ([`ncs_control::law::ControlLaw`], `docs/control-laws.md`), so the controller node can run
//! it as the strategy `servo`.
//!
//! One [`IpdServo`] per channel, each tracking its channel's reference from
//! `controller.reference`, on the newest measurement; only `u(k)` is sent (like `pid`). The
//! gains are per sample, as in the thesis (whose servo ran at 200 Hz): the same gains at
//! another period give another loop. Run-time parameters `kp[i]`, `ki[i]`, `kd[i]` within the
//! thesis's ranges `[0, 10]`, `[0, 1]`, `[0, 80]` (without the index for one channel). At a
//! hand-over the servo's state is set to the input being applied, so its first output is that
//! input plus the integral term of the first error (the velocity form has no other memory).
//! The law's counters are `pid`'s.

use ncs_control::history::{HandOver, SampleError};
use ncs_control::law::{ControlLaw, LawCounters, NoPlan, ParameterError, ParameterInfo, checked};
use ncs_control::one_step::OneStepLoop;
use ncs_control::reference::Reference;
use ncs_protocol::PlanView;
use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::servo::{GAIN_NAMES, GAIN_RANGES, Gains, IpdServo, ServoConfig, ServoError};

/// The `[controller.servo]` section: the servo of every channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ServoSection {
    /// Number of channels (outputs used = inputs driven).
    #[serde(default = "default_channels")]
    pub channels: usize,
    /// `K_P` (mA per mm), `[0, 10]`.
    #[serde(default = "default_kp")]
    pub kp: f64,
    /// `K_I` (mA per mm per sample), `[0, 1]`.
    #[serde(default = "default_ki")]
    pub ki: f64,
    /// `K_D` (mA per mm), `[0, 80]`.
    #[serde(default = "default_kd")]
    pub kd: f64,
    /// The dead-band current `I_a` (mA); 0 turns the term off.
    #[serde(default = "default_deadband")]
    pub deadband: f64,
    /// The largest current magnitude the servo gives (mA).
    #[serde(default = "default_u_limit")]
    pub u_limit: f64,
}

fn default_channels() -> usize {
    2
}
fn default_kp() -> f64 {
    crate::servo::THESIS_GOOD_GAINS.kp
}
fn default_ki() -> f64 {
    crate::servo::THESIS_GOOD_GAINS.ki
}
fn default_kd() -> f64 {
    crate::servo::THESIS_GOOD_GAINS.kd
}
fn default_deadband() -> f64 {
    2.0
}
fn default_u_limit() -> f64 {
    42.0
}

impl Default for ServoSection {
    /// Two channels, the thesis's good gains (4.3, 0.077, 2.2), `I_a = 2 mA`, ±42 mA.
    fn default() -> Self {
        ServoSection {
            channels: default_channels(),
            kp: default_kp(),
            ki: default_ki(),
            kd: default_kd(),
            deadband: default_deadband(),
            u_limit: default_u_limit(),
        }
    }
}

/// Why the `servo` law cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ServoLawError {
    /// A setting of the servo.
    #[error("controller.servo: {0}")]
    Servo(#[from] ServoError),
    /// No channels, or not one reference per channel.
    #[error(
        "controller.servo.channels = {channels} with {references} references: expected at least one channel and one reference per channel"
    )]
    Channels {
        /// Channels configured.
        channels: usize,
        /// References given.
        references: usize,
    },
    /// The input limit is not positive.
    #[error("controller.servo.u-limit = {0} mA: expected a positive value")]
    Limit(f64),
    /// The period is not positive.
    #[error("servo period {0:?}: expected a positive period")]
    Period(TimeDelta),
}

/// Steps of history kept for a successor law.
const HISTORY: usize = 64;

/// The strategy `servo`: the thesis's I-PD servo per channel.
#[derive(Debug)]
pub struct ServoLaw {
    servos: Vec<IpdServo>,
    channels: OneStepLoop,
}

impl ServoLaw {
    /// One servo per channel from `section`, tracking `references`, ticking every `period`.
    pub fn new(
        section: &ServoSection,
        references: Vec<Reference>,
        period: TimeDelta,
    ) -> Result<Self, ServoLawError> {
        let n = section.channels;
        if n == 0 || references.len() != n {
            return Err(ServoLawError::Channels {
                channels: n,
                references: references.len(),
            });
        }
        if !(section.u_limit.is_finite() && section.u_limit > 0.0) {
            return Err(ServoLawError::Limit(section.u_limit));
        }
        if period.as_nanos() <= 0 {
            return Err(ServoLawError::Period(period));
        }
        let config = ServoConfig {
            gains: Gains {
                kp: section.kp,
                ki: section.ki,
                kd: section.kd,
            },
            deadband: section.deadband,
            u_min: -section.u_limit,
            u_max: section.u_limit,
        };
        let servos = (0..n)
            .map(|_| IpdServo::new(config))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ServoLaw {
            servos,
            channels: OneStepLoop::new(references, period, HISTORY),
        })
    }

    /// The servos, one per channel.
    pub fn servos(&self) -> &[IpdServo] {
        &self.servos
    }

    fn gain_parameters(&self) -> Vec<ParameterInfo> {
        let n = self.servos.len();
        let descriptions = [
            "I-PD proportional gain on the output (mA per mm)",
            "I-PD integral gain on the error (mA per mm per sample)",
            "I-PD derivative gain on the output (mA per mm)",
        ];
        let mut list = Vec::with_capacity(3 * n);
        for (i, servo) in self.servos.iter().enumerate() {
            let values = servo.gains().as_array();
            for g in 0..3 {
                list.push(ParameterInfo {
                    name: if n == 1 {
                        GAIN_NAMES[g].to_owned()
                    } else {
                        format!("{}[{i}]", GAIN_NAMES[g])
                    },
                    description: descriptions[g],
                    value: values[g],
                    min: GAIN_RANGES[g].0,
                    max: GAIN_RANGES[g].1,
                    integer: false,
                });
            }
        }
        list
    }
}

impl ControlLaw for ServoLaw {
    fn name(&self) -> &'static str {
        "servo"
    }

    fn outputs(&self) -> usize {
        self.servos.len()
    }

    fn inputs(&self) -> usize {
        self.servos.len()
    }

    fn max_plan_steps(&self) -> usize {
        1
    }

    fn handle_sample(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        self.channels.handle_sample(k, outputs)
    }

    fn handle_actuator_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError> {
        self.channels.handle_actuator_report(step, applied, tau_ca)
    }

    fn tick_with_deadline(
        &mut self,
        k: u64,
        _deadline: &mut dyn FnMut() -> bool,
    ) -> Result<PlanView<'_>, NoPlan> {
        let servos = &mut self.servos;
        self.channels.tick(k, |i, reference, output| {
            servos[i].handle_sample(reference, output).i
        })
    }

    fn counters(&self) -> LawCounters {
        LawCounters::Pid(self.channels.counters())
    }

    fn handle_resume(&mut self) {
        for servo in &mut self.servos {
            servo.reset(0.0);
        }
    }

    fn parameters(&self) -> Vec<ParameterInfo> {
        self.gain_parameters()
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), ParameterError> {
        let list = self.gain_parameters();
        let info = checked("servo", &list, name, value)?;
        let index = list.iter().position(|p| p.name == info.name).unwrap_or(0);
        let (channel, which) = (index / 3, index % 3);
        let servo = &mut self.servos[channel];
        let mut gains = servo.gains().as_array();
        gains[which] = value;
        servo
            .set_gains(Gains::from_array(gains))
            .map_err(|e| ParameterError::Rejected {
                name: name.to_owned(),
                value,
                reason: e.to_string(),
            })
    }

    fn hand_over(&self) -> HandOver {
        self.channels.hand_over()
    }

    fn take_over(&mut self, from: &HandOver) {
        let Some(point) = self.channels.take_over(from) else {
            return;
        };
        for (servo, &u) in self.servos.iter_mut().zip(point.applied) {
            servo.reset(u);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: TimeDelta = TimeDelta::from_millis(5);

    fn law(channels: usize, deadband: f64) -> ServoLaw {
        let section = ServoSection {
            channels,
            kp: 2.0,
            ki: 0.1,
            kd: 3.0,
            deadband,
            u_limit: 42.0,
        };
        ServoLaw::new(&section, vec![Reference::Constant(5.0); channels], H).unwrap()
    }

    #[test]
    fn ticks_the_difference_form_of_7_1() {
        let mut l = law(1, 0.0);
        assert_eq!(l.tick(0).unwrap_err(), NoPlan::NoMeasurement);
        l.handle_sample(1, &[0.0]).unwrap();
        // As in the servo's own test: u = 0.5, then −4.1.
        assert_eq!(l.tick(1).unwrap().inputs, &[0.5]);
        l.handle_sample(2, &[1.0]).unwrap();
        let u = l.tick(2).unwrap().inputs[0];
        assert!((u + 4.1).abs() < 1e-12);
        assert_eq!(l.tick(2).unwrap_err(), NoPlan::NotMonotonic);
        assert_eq!(l.handle_sample(2, &[1.0]), Err(SampleError::Duplicate(2)));
    }

    #[test]
    fn the_deadband_term_reaches_the_plan() {
        let mut l = law(2, 2.0);
        l.handle_sample(0, &[0.0, 6.0]).unwrap();
        let plan = l.tick(0).unwrap();
        // Channel 0 below its 5 mm reference: 0.1·5 + 2; channel 1 above: 0.1·(−1) − 2.
        assert!((plan.inputs[0] - 2.5).abs() < 1e-12);
        assert!((plan.inputs[1] + 2.1).abs() < 1e-12);
    }

    #[test]
    fn gains_are_parameters_within_the_thesis_ranges() {
        let mut l = law(2, 0.0);
        let names: Vec<String> = l.parameters().into_iter().map(|p| p.name).collect();
        assert_eq!(
            names,
            ["kp[0]", "ki[0]", "kd[0]", "kp[1]", "ki[1]", "kd[1]"]
        );
        l.set_parameter("kd[1]", 80.0).unwrap();
        assert_eq!(l.servos()[1].gains().kd, 80.0);
        let e = l.set_parameter("ki[0]", 1.5).unwrap_err().to_string();
        assert!(e.contains("ki[0]") && e.contains("1.5"), "{e}");
        assert!(l.set_parameter("kp", 1.0).is_err());
        let one = law(1, 0.0);
        assert_eq!(one.parameters()[0].name, "kp");
    }

    #[test]
    fn takes_over_from_the_applied_input() {
        let mut from = law(1, 0.0);
        from.handle_sample(0, &[5.0]).unwrap();
        from.tick(0).unwrap();
        from.handle_actuator_report(1, &[7.0], None).unwrap();
        let mut h = from.hand_over();
        h.last_tick = Some(0);
        let mut to = law(1, 0.0);
        to.take_over(&h);
        // At the reference, the first output is the applied input: no bump.
        to.handle_sample(1, &[5.0]).unwrap();
        assert!((to.tick(1).unwrap().inputs[0] - 7.0).abs() < 1e-12);
    }

    #[test]
    fn bad_sections_are_refused() {
        let refs = vec![Reference::Constant(0.0); 2];
        let e = ServoLaw::new(
            &ServoSection {
                kp: 11.0,
                ..ServoSection::default()
            },
            refs.clone(),
            H,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "controller.servo: servo gain kp = 11 is outside its range: expected 0 to 10"
        );
        assert!(ServoLaw::new(&ServoSection::default(), refs[..1].to_vec(), H).is_err());
    }
}
