//! The loop's history as a controller sees it: measured (or estimated) outputs, the inputs the
//! actuator applied (reported) or is expected to have applied, and the plans sent, all indexed
//! by the sample index `k`.
//!
//! Why one type: every law that looks back in time needs the same bookkeeping and the same
//! refusals. A sample or report is refused when it has the wrong width, a non-finite value, an
//! index after the next tick, an index the ring has already moved past, or an index already
//! measured; the newest report (by step) sets the `τ_ca` used to predict which element of the
//! remembered plans the actuator applies; a step with no report gets that expected element.
//! `gpc-ncs` and `mpc` keep their whole state here, and the baselines record what they see in
//! one too, so a law switched in mid-run can take the input and output history over from
//! whichever law ran before it ([`HandOver`]).
//!
//! Values are stored in the law's normalised units (physical value / scale); the scales are
//! given at construction.

use ncs_protocol::time::TimeDelta;
use serde::{Deserialize, Serialize};

use crate::horizon::delay_steps;
use crate::plan::PlanStore;
use crate::ring::{IndexedRing, SlotState};

/// Why a sensor sample or actuator report was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SampleError {
    /// Wrong number of values.
    #[error("expected {want} values, got {got}")]
    Width {
        /// Values given.
        got: usize,
        /// Values expected.
        want: usize,
    },
    /// A value is NaN or infinite.
    #[error("non-finite value")]
    NonFinite,
    /// The index is after the next tick.
    #[error("index {0} is in the future")]
    Future(u64),
    /// The index is older than the history.
    #[error("index {0} is older than the history")]
    Stale(u64),
    /// The index was already measured (or reported).
    #[error("index {0} already received")]
    Duplicate(u64),
}

/// Which inputs the controller's history holds (the thesis does not say; this project's modes).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum InputHistoryMode {
    /// The first element of the plan computed at each tick (literal reading; unstable at
    /// round trips of 6 steps and more; ablation only).
    Computed,
    /// The element the actuator is expected to apply, from the remembered plans and the latest
    /// `τ_ca`.
    Expected,
    /// The actuator's reports of what it applied; `expected` until a report arrives.
    #[default]
    Reported,
}

/// What the actuator is taken to apply at a step no remembered plan covers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoPlanInput {
    /// The input of the step before (the actuator holds its last value).
    HoldLast,
    /// Zero (the actuator's fallback before any plan arrives).
    Zero,
}

/// One step of a handed-over history, in physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct HistoryEntry {
    /// The step (sample index).
    pub step: u64,
    /// The values at that step.
    pub values: Vec<f64>,
    /// Measured (a sensor sample, an actuator report) rather than estimated or expected.
    pub measured: bool,
}

/// A plan as it was sent to the actuator (physical units, after the node's limits).
#[derive(Debug, Clone, PartialEq)]
pub struct SentPlan {
    /// The step of its first input.
    pub first_step: u64,
    /// Inputs per step.
    pub m: usize,
    /// The inputs, `m` per step.
    pub inputs: Vec<f64>,
}

/// What a law hands to the law that replaces it ([`crate::law::ControlLaw::take_over`]). Allocated once per
/// switch, never on the tick path.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HandOver {
    /// The outgoing law's last tick: the incoming law continues after it.
    pub last_tick: Option<u64>,
    /// Inputs applied (reported) or expected, oldest first.
    pub inputs: Vec<HistoryEntry>,
    /// Outputs measured or estimated, oldest first.
    pub outputs: Vec<HistoryEntry>,
    /// The newest `τ_ca` the actuator reported.
    pub tau_ca: Option<TimeDelta>,
    /// The plan the node sent last (the node fills it in: only it knows what was sent).
    pub last_plan: Option<SentPlan>,
}

impl HandOver {
    /// The input the actuator applies at `step` as far as the hand-over tells: the sent plan's
    /// element for that step (its last past the end), else the newest input at or before it.
    pub fn input_at(&self, step: u64) -> Option<&[f64]> {
        if let Some(plan) = self.last_plan.as_ref().filter(|p| p.m > 0)
            && step >= plan.first_step
            && !plan.inputs.is_empty()
        {
            let steps = plan.inputs.len() / plan.m;
            let j = usize::try_from(step - plan.first_step)
                .unwrap_or(usize::MAX)
                .min(steps - 1);
            return Some(&plan.inputs[j * plan.m..(j + 1) * plan.m]);
        }
        self.inputs
            .iter()
            .rev()
            .find(|e| e.step <= step)
            .map(|e| e.values.as_slice())
    }

    /// The newest measured output.
    pub fn newest_measured_output(&self) -> Option<&HistoryEntry> {
        self.outputs.iter().rev().find(|e| e.measured)
    }
}

/// The sizes and units of a [`LoopHistory`].
#[derive(Clone, Debug, PartialEq)]
pub struct HistoryShape {
    /// Physical units per normalised output, one per output.
    pub output_scale: Vec<f64>,
    /// Physical units per normalised input, one per input.
    pub input_scale: Vec<f64>,
    /// Steps kept in each ring.
    pub capacity: usize,
    /// Longest plan remembered (steps).
    pub plan_steps: usize,
    /// Plans remembered.
    pub plans: usize,
    /// The control period (converts `τ_ca` to steps).
    pub period: TimeDelta,
    /// Which inputs the history holds.
    pub mode: InputHistoryMode,
    /// The input assumed where no plan is remembered.
    pub no_plan_input: NoPlanInput,
}

/// The shared output, input and plan history of a controller core. See the module docs.
#[derive(Clone, Debug)]
pub struct LoopHistory {
    outputs: IndexedRing,
    inputs: IndexedRing,
    plans: PlanStore,
    out_scale: Vec<f64>,
    in_scale: Vec<f64>,
    mode: InputHistoryMode,
    no_plan_input: NoPlanInput,
    period: TimeDelta,
    newest_measured: i64,
    newest_report: i64,
    tau_ca: TimeDelta,
    tau_ca_known: bool,
    last_tick: Option<i64>,
    scratch_p: Vec<f64>,
    scratch_m: Vec<f64>,
}

impl LoopHistory {
    /// An empty history of `shape` (the scales give `p` and `m`).
    pub fn new(shape: HistoryShape) -> Self {
        let (p, m) = (shape.output_scale.len(), shape.input_scale.len());
        LoopHistory {
            outputs: IndexedRing::new(p, shape.capacity),
            inputs: IndexedRing::new(m, shape.capacity),
            plans: PlanStore::new(m, shape.plan_steps, shape.plans),
            out_scale: shape.output_scale,
            in_scale: shape.input_scale,
            mode: shape.mode,
            no_plan_input: shape.no_plan_input,
            period: shape.period,
            newest_measured: -1,
            newest_report: -1,
            tau_ca: TimeDelta::ZERO,
            tau_ca_known: false,
            last_tick: None,
            scratch_p: vec![0.0; p],
            scratch_m: vec![0.0; m],
        }
    }

    /// Outputs `p`.
    pub fn outputs_len(&self) -> usize {
        self.out_scale.len()
    }

    /// Inputs `m`.
    pub fn inputs_len(&self) -> usize {
        self.in_scale.len()
    }

    /// The output ring (normalised).
    pub fn outputs(&self) -> &IndexedRing {
        &self.outputs
    }

    /// The input ring (normalised).
    pub fn inputs(&self) -> &IndexedRing {
        &self.inputs
    }

    /// The output ring to fill estimates into, with the input ring they are estimated from.
    pub fn outputs_mut_with_inputs(&mut self) -> (&mut IndexedRing, &IndexedRing) {
        (&mut self.outputs, &self.inputs)
    }

    /// Newest measured sample index (-1: none).
    pub fn newest_measured(&self) -> i64 {
        self.newest_measured
    }

    /// The last tick run, if any.
    pub fn last_tick(&self) -> Option<i64> {
        self.last_tick
    }

    /// The newest reported `τ_ca` (zero before any).
    pub fn tau_ca(&self) -> TimeDelta {
        self.tau_ca
    }

    /// The newest reported `τ_ca` in whole steps, rounded up.
    pub fn tau_ca_steps(&self) -> usize {
        delay_steps(self.tau_ca, self.period)
    }

    /// The control period.
    pub fn period(&self) -> TimeDelta {
        self.period
    }

    /// Physical units per normalised output.
    pub fn output_scale(&self) -> &[f64] {
        &self.out_scale
    }

    /// Physical units per normalised input.
    pub fn input_scale(&self) -> &[f64] {
        &self.in_scale
    }

    /// The output value at `k` in physical units (measured or estimated).
    pub fn output_physical(&self, k: i64, out: &mut [f64]) {
        for (i, v) in self.outputs.get(k).iter().enumerate() {
            out[i] = v * self.out_scale[i];
        }
    }

    /// The input value at `k` in physical units.
    pub fn input_physical(&self, k: i64, out: &mut [f64]) {
        for (i, v) in self.inputs.get(k).iter().enumerate() {
            out[i] = v * self.in_scale[i];
        }
    }

    /// The newest index that may be in the histories.
    fn reach(&self) -> i64 {
        self.last_tick.unwrap_or(-1).max(self.newest_measured)
    }

    fn check_index(&self, index: u64) -> Result<i64, SampleError> {
        let k = i64::try_from(index).map_err(|_| SampleError::Future(index))?;
        if self.last_tick.is_some_and(|last| k > last + 1) {
            return Err(SampleError::Future(index));
        }
        // A slot older than the ring would overwrite a newer sample.
        let depth = self.outputs.capacity().min(self.inputs.capacity()) as i64;
        if k + depth <= self.reach() {
            return Err(SampleError::Stale(index));
        }
        Ok(k)
    }

    /// A sample `y(k_sample)` in physical units; it replaces any estimate of that index.
    pub fn accept_sample(&mut self, k_sample: u64, values: &[f64]) -> Result<(), SampleError> {
        if values.len() != self.outputs_len() {
            return Err(SampleError::Width {
                got: values.len(),
                want: self.outputs_len(),
            });
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(SampleError::NonFinite);
        }
        let k = self.check_index(k_sample)?;
        if self.outputs.state(k) == SlotState::Measured {
            return Err(SampleError::Duplicate(k_sample));
        }
        for (i, v) in values.iter().enumerate() {
            self.scratch_p[i] = v / self.out_scale[i];
        }
        self.outputs.set(k, &self.scratch_p, SlotState::Measured);
        self.newest_measured = self.newest_measured.max(k);
        Ok(())
    }

    /// The actuator applied `applied` (physical units) at `step`; `tau_ca` is the newest
    /// plan arrival delay it had measured (None before any plan arrived). The newest report
    /// (by step) sets the delay; in `reported` mode the values replace the expectation.
    pub fn accept_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError> {
        if applied.len() != self.inputs_len() {
            return Err(SampleError::Width {
                got: applied.len(),
                want: self.inputs_len(),
            });
        }
        if applied.iter().any(|v| !v.is_finite()) {
            return Err(SampleError::NonFinite);
        }
        let s = self.check_index(step)?;
        if self.inputs.state(s) == SlotState::Measured {
            return Err(SampleError::Duplicate(step));
        }
        if s > self.newest_report {
            self.newest_report = s;
            if let Some(tau) = tau_ca {
                self.tau_ca = tau.max(TimeDelta::ZERO);
                self.tau_ca_known = true;
            }
        }
        if self.mode == InputHistoryMode::Reported {
            for (i, v) in applied.iter().enumerate() {
                self.scratch_m[i] = v / self.in_scale[i];
            }
            self.inputs.set(s, &self.scratch_m, SlotState::Measured);
        }
        Ok(())
    }

    /// Tick `k` begins: refused unless `k` is after the last tick. The inputs of ticks skipped
    /// since the last one get what the actuator is expected to have applied.
    pub fn begin_tick(&mut self, k: u64) -> Option<i64> {
        let k = i64::try_from(k).ok()?;
        if self.last_tick.is_some_and(|last| k <= last) {
            return None;
        }
        if let Some(last) = self.last_tick {
            let from = (last + 1).max(k - self.inputs.capacity() as i64 + 1);
            for t in from..k {
                self.set_expected_input(t);
            }
        }
        self.last_tick = Some(k);
        Some(k)
    }

    /// Sets `u(t)` to the expected applied input unless a report already filled it.
    pub fn set_expected_input(&mut self, t: i64) {
        if self.inputs.state(t) == SlotState::Measured {
            return;
        }
        let delay = delay_steps(self.tau_ca, self.period);
        match self.plans.expected(t, delay) {
            Some(v) => self.scratch_m.copy_from_slice(v),
            None => match self.no_plan_input {
                NoPlanInput::HoldLast => {
                    let (inputs, scratch) = (&self.inputs, &mut self.scratch_m);
                    scratch.copy_from_slice(inputs.get(t - 1));
                }
                NoPlanInput::Zero => self.scratch_m.fill(0.0),
            },
        }
        self.inputs.set(t, &self.scratch_m, SlotState::Estimated);
    }

    /// The plan computed at `k` (normalised, `m` per step) was sent: remember it, and set
    /// `u(k)` as the history mode says.
    pub fn record_plan(&mut self, k: i64, plan: &[f64]) {
        self.plans.insert(k, plan);
        let m = self.inputs_len();
        match self.mode {
            InputHistoryMode::Computed => {
                if self.inputs.state(k) != SlotState::Measured {
                    self.inputs.set(k, &plan[..m], SlotState::Estimated);
                }
            }
            InputHistoryMode::Expected | InputHistoryMode::Reported => self.set_expected_input(k),
        }
    }

    /// Stores `u(t)` (normalised) as the law computed it, unless a report filled it.
    pub fn set_input(&mut self, t: i64, values: &[f64], state: SlotState) {
        self.inputs.set(t, values, state);
    }

    /// Stores `y(t)` (normalised) directly: for laws that keep their own acceptance rules.
    pub fn set_output(&mut self, t: i64, values: &[f64], state: SlotState) {
        self.outputs.set(t, values, state);
        if state == SlotState::Measured {
            self.newest_measured = self.newest_measured.max(t);
        }
    }

    /// The newest measured sample at or before `k` (-1: none in the ring).
    pub fn newest_measured_upto(&self, k: i64) -> i64 {
        if self.newest_measured <= k {
            return self.newest_measured;
        }
        ((k - self.outputs.capacity() as i64).max(0)..=k)
            .rev()
            .find(|&t| self.outputs.state(t) == SlotState::Measured)
            .unwrap_or(-1)
    }

    /// The history in physical units, oldest first, for a law taking over from this one: the
    /// inputs up to the last tick (and reports beyond it) and the outputs up to the newest
    /// measured or estimated sample.
    pub fn hand_over(&self) -> HandOver {
        let top = self.reach().saturating_add(1);
        let entries = |ring: &IndexedRing, scale: &[f64]| {
            let from = (top - ring.capacity() as i64 + 1).max(0);
            (from..=top)
                .filter_map(|t| {
                    let state = ring.state(t);
                    (state != SlotState::Empty).then(|| HistoryEntry {
                        step: t as u64,
                        values: ring.get(t).iter().zip(scale).map(|(v, s)| v * s).collect(),
                        measured: state == SlotState::Measured,
                    })
                })
                .collect::<Vec<_>>()
        };
        HandOver {
            last_tick: self.last_tick.and_then(|k| u64::try_from(k).ok()),
            inputs: entries(&self.inputs, &self.in_scale),
            outputs: entries(&self.outputs, &self.out_scale),
            tau_ca: self.tau_ca_known.then_some(self.tau_ca),
            last_plan: None,
        }
    }

    /// Takes the history handed over by the law that ran before: the last tick, `τ_ca`, the
    /// inputs and outputs of matching width, and the plan last sent (so the expected input of
    /// the next steps is what the actuator still holds). Anything of another width is left out.
    pub fn take_over(&mut self, from: &HandOver) {
        if let Some(k) = from.last_tick.and_then(|k| i64::try_from(k).ok()) {
            self.last_tick = Some(self.last_tick.map_or(k, |own| own.max(k)));
        }
        if let Some(tau) = from.tau_ca {
            self.tau_ca = tau.max(TimeDelta::ZERO);
            self.tau_ca_known = true;
        }
        let (p, m) = (self.outputs_len(), self.inputs_len());
        for entry in from.inputs.iter().filter(|e| e.values.len() == m) {
            let Ok(t) = i64::try_from(entry.step) else {
                continue;
            };
            for (i, v) in entry.values.iter().enumerate() {
                self.scratch_m[i] = v / self.in_scale[i];
            }
            let state = if entry.measured {
                SlotState::Measured
            } else {
                SlotState::Estimated
            };
            self.inputs.set(t, &self.scratch_m, state);
            if entry.measured {
                self.newest_report = self.newest_report.max(t);
            }
        }
        for entry in from.outputs.iter().filter(|e| e.values.len() == p) {
            let Ok(t) = i64::try_from(entry.step) else {
                continue;
            };
            for (i, v) in entry.values.iter().enumerate() {
                self.scratch_p[i] = v / self.out_scale[i];
            }
            let state = if entry.measured {
                SlotState::Measured
            } else {
                SlotState::Estimated
            };
            self.outputs.set(t, &self.scratch_p, state);
            if entry.measured {
                self.newest_measured = self.newest_measured.max(t);
            }
        }
        if let Some(plan) = from.last_plan.as_ref().filter(|p| p.m == m && m > 0)
            && let Ok(k) = i64::try_from(plan.first_step)
        {
            let normalised: Vec<f64> = plan
                .inputs
                .iter()
                .enumerate()
                .map(|(i, v)| v / self.in_scale[i % m])
                .collect();
            self.plans.insert(k, &normalised);
        }
        // The actuator holds the outgoing law's last value until this law's plans arrive.
        self.no_plan_input = NoPlanInput::HoldLast;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn history(mode: InputHistoryMode) -> LoopHistory {
        LoopHistory::new(HistoryShape {
            output_scale: vec![2.0],
            input_scale: vec![10.0],
            capacity: 16,
            plan_steps: 4,
            plans: 8,
            period: TimeDelta::from_millis(10),
            mode,
            no_plan_input: NoPlanInput::Zero,
        })
    }

    #[test]
    fn refusals_name_the_cause() {
        let mut h = history(InputHistoryMode::Reported);
        assert_eq!(
            h.accept_sample(0, &[1.0, 2.0]),
            Err(SampleError::Width { got: 2, want: 1 })
        );
        assert_eq!(h.accept_sample(0, &[f64::NAN]), Err(SampleError::NonFinite));
        h.accept_sample(0, &[1.0]).unwrap();
        assert_eq!(h.accept_sample(0, &[1.0]), Err(SampleError::Duplicate(0)));
        assert_eq!(h.begin_tick(0), Some(0));
        assert_eq!(h.begin_tick(0), None, "not monotonic");
        assert_eq!(h.accept_sample(2, &[1.0]), Err(SampleError::Future(2)));
        assert_eq!(h.begin_tick(40), Some(40));
        assert_eq!(h.accept_sample(3, &[1.0]), Err(SampleError::Stale(3)));
        h.accept_report(40, &[5.0], Some(TimeDelta::from_millis(25)))
            .unwrap();
        assert_eq!(h.tau_ca_steps(), 3);
        assert_eq!(h.inputs().get(40), &[0.5]);
    }

    #[test]
    fn hand_over_carries_inputs_outputs_and_the_last_plan_in_physical_units() {
        let mut a = history(InputHistoryMode::Reported);
        for k in 0..5u64 {
            a.accept_sample(k, &[k as f64]).unwrap();
            a.begin_tick(k).unwrap();
            a.accept_report(k, &[3.0 * k as f64], Some(TimeDelta::from_millis(5)))
                .unwrap();
        }
        let mut handed = a.hand_over();
        assert_eq!(handed.last_tick, Some(4));
        assert_eq!(handed.tau_ca, Some(TimeDelta::from_millis(5)));
        assert_eq!(handed.inputs.last().unwrap().values, vec![12.0]);
        assert_eq!(handed.outputs.len(), 5);
        handed.last_plan = Some(SentPlan {
            first_step: 4,
            m: 1,
            inputs: vec![12.0, 13.0],
        });
        let mut b = history(InputHistoryMode::Reported);
        b.take_over(&handed);
        assert_eq!(b.last_tick(), Some(4));
        assert_eq!(b.newest_measured(), 4);
        assert_eq!(b.inputs().get(3), &[0.9]);
        assert_eq!(b.outputs().get(2), &[1.0]);
        // Step 5 has no report: the actuator is expected to apply the handed plan's element.
        b.begin_tick(6).unwrap();
        assert_eq!(b.inputs().get(5), &[1.3]);
    }
}
