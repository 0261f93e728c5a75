//! `ControlSequence`: a plan of inputs for several future steps, controller to actuator, and
//! [`PlanView`], the borrowed form of a plan that the controller's laws produce and the
//! actuator's core consumes.
//!
//! The thesis's controller sends the whole predicted sequence `u(k), u(k+1), ..., u(k+Hu)` in
//! one time-stamped packet, so the actuator can bridge delays and losses from its buffer. Inputs
//! are stored flat, step-major (`m` values for the first step, then `m` for the next), which is
//! also their order on the wire.
//!
//! A plan is the same four things wherever it is: the step it was computed at, the step its
//! first input vector is for, `m`, and the flat inputs. [`ControlSequence`] owns them (it is what
//! is encoded and decoded); [`PlanView`] borrows them, so a control law can hand out its plan
//! without copying it and the actuator can take a decoded message's plan
//! ([`ControlSequence::view`]) without converting it. The step arithmetic is written once, on
//! the view.

use serde::Serialize;

use super::limits::{MAX_INPUTS_PER_STEP, MAX_STEPS};
use crate::error::{DecodeError, EncodeError};
use crate::wire::body::{check_finite, check_len};
use crate::wire::{BodyReader, MessageKind, emit_body};

/// Inputs for steps `first_step .. first_step + steps()`, computed at step `computed_at`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControlSequence {
    /// The step whose measurements the plan was computed from.
    pub computed_at: u64,
    /// The step the first input vector is for: `computed_at <= first_step <=
    /// computed_at + 65535`.
    pub first_step: u64,
    /// `m`, the inputs per step: 1 to [`MAX_INPUTS_PER_STEP`].
    pub inputs_per_step: u8,
    /// The inputs, flat and step-major: a non-zero multiple of `m` values, at most
    /// [`MAX_STEPS`] steps, all finite.
    pub inputs: Vec<f64>,
}

/// A plan, borrowed: inputs for steps `first_step .. first_step + steps()`, computed at step
/// `computed_at`, `inputs_per_step` values per step, flat and step-major.
///
/// What a control law returns from its tick and what the actuator's core takes; a received
/// [`ControlSequence`] gives one with [`ControlSequence::view`]. A view is not checked: a
/// `inputs_per_step` of 0 or a length that is not a multiple of it gives only the whole steps
/// there are (none for 0), and whoever applies a plan checks its shape and values first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanView<'a> {
    /// The step whose measurements the plan was computed from; larger is newer.
    pub computed_at: u64,
    /// The step the first input vector is for (normally `computed_at`).
    pub first_step: u64,
    /// `m`, the inputs per step.
    pub inputs_per_step: usize,
    /// The inputs, `steps() * m` values, step by step, in the inputs' physical units.
    pub inputs: &'a [f64],
}

impl<'a> PlanView<'a> {
    /// Number of whole steps the plan covers (0 if `inputs_per_step` is 0).
    pub fn steps(&self) -> usize {
        self.inputs
            .len()
            .checked_div(self.inputs_per_step)
            .unwrap_or(0)
    }

    /// The last step covered (`first_step` for a one-step plan).
    pub fn last_step(&self) -> u64 {
        self.first_step
            .saturating_add((self.steps() as u64).saturating_sub(1))
    }

    /// The input vector of the plan's `j`-th step (step `first_step + j`), if it has one.
    pub fn step_inputs(&self, j: usize) -> Option<&'a [f64]> {
        if j >= self.steps() {
            return None;
        }
        let start = j.checked_mul(self.inputs_per_step)?;
        self.inputs
            .get(start..start.checked_add(self.inputs_per_step)?)
    }

    /// The input vector for absolute step `step`, if the plan covers it.
    pub fn inputs_for(&self, step: u64) -> Option<&'a [f64]> {
        let j = usize::try_from(step.checked_sub(self.first_step)?).ok()?;
        self.step_inputs(j)
    }

    /// The step vectors in order.
    pub fn step_vectors(&self) -> impl Iterator<Item = &'a [f64]> + use<'a> {
        self.inputs
            .chunks_exact(self.inputs_per_step.max(1))
            .take(self.steps())
    }
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
pub(crate) struct Wire<'a> {
    pub(crate) computed_at: u64,
    /// `first_step - computed_at`.
    pub(crate) lead: u16,
    pub(crate) inputs_per_step: u8,
    pub(crate) inputs: &'a [f64],
}

impl ControlSequence {
    /// A plan from `computed_at` whose first vector is for `first_step`, from a list of step
    /// vectors.
    pub fn from_steps(computed_at: u64, first_step: u64, steps: &[&[f64]]) -> ControlSequence {
        let m = steps.first().map_or(0, |s| s.len());
        ControlSequence {
            computed_at,
            first_step,
            inputs_per_step: u8::try_from(m).unwrap_or(u8::MAX),
            inputs: steps.iter().flat_map(|s| s.iter().copied()).collect(),
        }
    }

    /// The plan, borrowed.
    pub fn view(&self) -> PlanView<'_> {
        PlanView {
            computed_at: self.computed_at,
            first_step: self.first_step,
            inputs_per_step: usize::from(self.inputs_per_step),
            inputs: &self.inputs,
        }
    }

    /// Number of steps the plan covers (0 if `inputs_per_step` is 0).
    pub fn steps(&self) -> usize {
        self.view().steps()
    }

    /// The last step covered (`first_step` for a one-step plan).
    pub fn last_step(&self) -> u64 {
        self.view().last_step()
    }

    /// The input vector for absolute step `step`, if the plan covers it.
    pub fn inputs_for(&self, step: u64) -> Option<&[f64]> {
        self.view().inputs_for(step)
    }

    /// The step vectors in order.
    pub fn step_vectors(&self) -> impl Iterator<Item = &[f64]> {
        self.view().step_vectors()
    }

    fn check(&self) -> Result<u16, EncodeError> {
        let m = usize::from(self.inputs_per_step);
        if m == 0 || m > MAX_INPUTS_PER_STEP {
            return Err(EncodeError::InvalidField {
                field: "inputs_per_step",
            });
        }
        check_len("steps", self.inputs.len() / m, MAX_STEPS)?;
        if self.inputs.is_empty() || !self.inputs.len().is_multiple_of(m) {
            return Err(EncodeError::InvalidField { field: "inputs" });
        }
        check_finite("inputs", &self.inputs)?;
        self.first_step
            .checked_sub(self.computed_at)
            .and_then(|lead| u16::try_from(lead).ok())
            .ok_or(EncodeError::InvalidField {
                field: "first_step",
            })
    }

    pub(crate) fn emit_body(&self, out: &mut [u8], overhead: usize) -> Result<usize, EncodeError> {
        let lead = self.check()?;
        let wire = Wire {
            computed_at: self.computed_at,
            lead,
            inputs_per_step: self.inputs_per_step,
            inputs: &self.inputs,
        };
        emit_body(MessageKind::ControlSequence, &wire, out, overhead)
    }

    pub(crate) fn parse_body(r: &mut BodyReader<'_>) -> Result<ControlSequence, DecodeError> {
        let computed_at: u64 = r.take("computed_at")?;
        let lead: u16 = r.take("lead")?;
        let m: u8 = r.take("inputs_per_step")?;
        if m == 0 || usize::from(m) > MAX_INPUTS_PER_STEP {
            return Err(DecodeError::InvalidField {
                field: "inputs_per_step",
            });
        }
        // The encoder's bound: at most MAX_STEPS steps of m values.
        let inputs = r.finite_f64s("inputs", MAX_STEPS * usize::from(m))?;
        if inputs.is_empty() || !inputs.len().is_multiple_of(usize::from(m)) {
            return Err(DecodeError::InvalidField { field: "inputs" });
        }
        let first_step = computed_at
            .checked_add(u64::from(lead))
            .ok_or(DecodeError::InvalidField { field: "lead" })?;
        Ok(ControlSequence {
            computed_at,
            first_step,
            inputs_per_step: m,
            inputs,
        })
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;
    use crate::messages::Message;
    use crate::time::RefTime;

    #[derive(Deserialize)]
    struct OwnedWire {
        computed_at: u64,
        lead: u16,
        inputs_per_step: u8,
        inputs: Vec<f64>,
    }

    fn plan() -> ControlSequence {
        ControlSequence::from_steps(300, 301, &[&[1.0, -1.0], &[2.0, -2.0], &[3.0, -3.0]])
    }

    fn parse(body: &[u8]) -> Result<Message, DecodeError> {
        Message::parse_body(MessageKind::ControlSequence, body, RefTime::from_nanos(0))
    }

    #[test]
    fn accessors() {
        let p = plan();
        assert_eq!(p.steps(), 3);
        assert_eq!(p.last_step(), 303);
        assert_eq!(p.inputs_for(300), None);
        assert_eq!(p.inputs_for(302), Some(&[2.0, -2.0][..]));
        assert_eq!(p.inputs_for(304), None);
        assert_eq!(p.step_vectors().count(), 3);
    }

    #[test]
    fn the_view_borrows_the_same_plan() {
        let p = plan();
        let view = p.view();
        assert_eq!(
            (view.computed_at, view.first_step, view.inputs_per_step),
            (300, 301, 2)
        );
        assert!(std::ptr::eq(view.inputs, p.inputs.as_slice()));
        assert_eq!(view.step_inputs(0), Some(&[1.0, -1.0][..]));
        assert_eq!(view.step_inputs(2), Some(&[3.0, -3.0][..]));
        assert_eq!(view.step_inputs(3), None);
        assert_eq!(view.inputs_for(303), Some(&[3.0, -3.0][..]));
        assert_eq!(view.last_step(), 303);
        // Malformed shapes give only the whole steps there are.
        let ragged = PlanView {
            inputs_per_step: 2,
            inputs: &[1.0, 2.0, 3.0],
            ..view
        };
        assert_eq!((ragged.steps(), ragged.step_inputs(1)), (1, None));
        let no_width = PlanView {
            inputs_per_step: 0,
            ..view
        };
        assert_eq!(
            (
                no_width.steps(),
                no_width.step_inputs(0),
                no_width.step_vectors().count()
            ),
            (0, None, 0)
        );
    }

    #[test]
    fn round_trip_and_plain_postcard_agree() {
        let mut buf = [0u8; 256];
        let n = plan().emit_body(&mut buf, 39).unwrap();
        // computed_at 300 = ac 02, lead 1, m 2 (raw byte), 6 values: 1+2+1+1+1+6*8.
        assert_eq!(&buf[..5], &[0xac, 0x02, 0x01, 0x02, 0x06]);
        assert_eq!(n, 53);
        let plain: OwnedWire = postcard::from_bytes(&buf[..n]).unwrap();
        assert_eq!(
            (plain.computed_at, plain.lead, plain.inputs_per_step),
            (300, 1, 2)
        );
        assert_eq!(plain.inputs, plan().inputs);
        assert_eq!(parse(&buf[..n]), Ok(Message::ControlSequence(plan())));
    }

    #[test]
    fn encode_refuses_malformed_plans() {
        let mut buf = [0u8; 1472];
        let mut p = plan();
        p.inputs_per_step = 0;
        assert_eq!(
            p.emit_body(&mut buf, 39),
            Err(EncodeError::InvalidField {
                field: "inputs_per_step"
            })
        );
        let mut p = plan();
        p.inputs.pop();
        assert_eq!(
            p.emit_body(&mut buf, 39),
            Err(EncodeError::InvalidField { field: "inputs" })
        );
        let mut p = plan();
        p.first_step = 299;
        assert_eq!(
            p.emit_body(&mut buf, 39),
            Err(EncodeError::InvalidField {
                field: "first_step"
            })
        );
        let mut p = plan();
        p.inputs = vec![0.0; 2 * (MAX_STEPS + 1)];
        assert_eq!(
            p.emit_body(&mut buf, 39),
            Err(EncodeError::TooLong {
                field: "steps",
                len: 65,
                max: 64
            })
        );
        let mut p = plan();
        p.inputs[3] = f64::NAN;
        assert_eq!(
            p.emit_body(&mut buf, 39),
            Err(EncodeError::NonFinite {
                field: "inputs",
                index: 3
            })
        );
        // 64 steps x 8 inputs fits the bounds but not one datagram.
        let mut p = plan();
        p.inputs_per_step = 8;
        p.inputs = vec![0.5; 64 * 8];
        assert!(matches!(
            p.emit_body(&mut buf, 39),
            Err(EncodeError::Oversize {
                kind: MessageKind::ControlSequence,
                ..
            })
        ));
    }

    #[test]
    fn decode_refuses_malformed_plans() {
        // m = 0
        assert_eq!(
            parse(&[0x01, 0x00, 0x00, 0x00]),
            Err(DecodeError::InvalidField {
                field: "inputs_per_step"
            })
        );
        // m = 9
        assert_eq!(
            parse(&[0x01, 0x00, 0x09, 0x00]),
            Err(DecodeError::InvalidField {
                field: "inputs_per_step"
            })
        );
        // m = 2 but no inputs
        assert_eq!(
            parse(&[0x01, 0x00, 0x02, 0x00]),
            Err(DecodeError::InvalidField { field: "inputs" })
        );
        // m = 2 and 3 inputs
        let mut b = vec![0x01, 0x00, 0x02, 0x03];
        b.extend_from_slice(&[0u8; 24]);
        assert_eq!(
            parse(&b),
            Err(DecodeError::InvalidField { field: "inputs" })
        );
        // computed_at = u64::MAX with lead 1 overflows
        let mut b = vec![0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01];
        b.extend_from_slice(&[0x01, 0x01, 0x01]);
        b.extend_from_slice(&[0u8; 8]);
        assert_eq!(parse(&b), Err(DecodeError::InvalidField { field: "lead" }));
        // more values than a plan may hold
        assert_eq!(
            parse(&[0x01, 0x00, 0x01, 0x81, 0x04]),
            Err(DecodeError::TooLong {
                field: "inputs",
                len: 513,
                max: MAX_STEPS
            })
        );
        // more steps than the encoder writes: 65 steps of one input, 65 of two
        let varint = |n: usize| -> Vec<u8> {
            let mut out = Vec::new();
            let mut n = n;
            while n >= 0x80 {
                out.push((n as u8 & 0x7f) | 0x80);
                n >>= 7;
            }
            out.push(n as u8);
            out
        };
        let body = |m: u8, values: usize| {
            let mut b = vec![0x01, 0x00, m];
            b.extend_from_slice(&varint(values));
            b.extend_from_slice(&vec![0u8; 8 * values]);
            b
        };
        for m in [1u8, 2] {
            let values = (MAX_STEPS + 1) * usize::from(m);
            assert_eq!(
                parse(&body(m, values)),
                Err(DecodeError::TooLong {
                    field: "inputs",
                    len: values as u64,
                    max: MAX_STEPS * usize::from(m)
                }),
                "m = {m}"
            );
            // One step less decodes, and is what the encoder writes.
            let Ok(Message::ControlSequence(plan)) = parse(&body(m, values - usize::from(m)))
            else {
                panic!("m = {m}: a plan of MAX_STEPS steps is refused");
            };
            assert_eq!(plan.steps(), MAX_STEPS);
            let mut out = [0u8; crate::BUFFER_LEN];
            assert!(plan.emit_body(&mut out, 0).is_ok());
        }
    }
}
