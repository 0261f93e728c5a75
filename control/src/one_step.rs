//! The bookkeeping of a remote law that sends one step per tick from the newest measurement:
//! `pid` and the supervisor's `servo` differ only in the per-channel controller.
//!
//! [`OneStepLoop`] checks and keeps the newest sample, records reports and plans in the
//! [`LoopHistory`] a successor takes over, enforces monotonic ticks and counts, so each law's
//! [`crate::law::ControlLaw`] implementation is its controller and its parameters.

use ncs_protocol::PlanView;
use ncs_protocol::time::TimeDelta;

use crate::counters::PidCounters;
use crate::history::{
    HandOver, HistoryShape, InputHistoryMode, LoopHistory, NoPlanInput, SampleError,
};
use crate::law::NoPlan;
use crate::reference::Reference;
use crate::ring::SlotState;

/// What a law taking over from another one starts from (see [`OneStepLoop::take_over`]).
#[derive(Debug, Clone, Copy)]
pub struct TakeOverPoint<'a> {
    /// The first tick this law runs.
    pub next: u64,
    /// The newest measured output, one value per channel.
    pub measured: &'a [f64],
    /// The input the actuator applies at `next`, one per channel.
    pub applied: &'a [f64],
}

/// Newest sample, ticks, counters and history of a one-step law with one channel per
/// reference.
#[derive(Debug)]
pub struct OneStepLoop {
    references: Vec<Reference>,
    newest_k: Option<u64>,
    newest: Vec<f64>,
    last_tick: Option<u64>,
    out: Vec<f64>,
    counters: PidCounters,
    history: LoopHistory,
}

impl OneStepLoop {
    /// One channel per reference, ticking every `period`, keeping `history_steps` steps for a
    /// successor.
    pub fn new(references: Vec<Reference>, period: TimeDelta, history_steps: usize) -> Self {
        let n = references.len();
        OneStepLoop {
            references,
            newest_k: None,
            newest: vec![0.0; n],
            last_tick: None,
            out: Vec::with_capacity(n),
            counters: PidCounters::default(),
            history: LoopHistory::new(HistoryShape {
                output_scale: vec![1.0; n],
                input_scale: vec![1.0; n],
                capacity: history_steps,
                plan_steps: 1,
                plans: 8,
                period,
                mode: InputHistoryMode::Reported,
                no_plan_input: NoPlanInput::HoldLast,
            }),
        }
    }

    /// The last tick this loop computed (or took over), if any.
    pub fn last_tick(&self) -> Option<u64> {
        self.last_tick
    }

    /// The number of channels.
    pub fn channels(&self) -> usize {
        self.references.len()
    }

    /// The counters.
    pub fn counters(&self) -> PidCounters {
        self.counters
    }

    /// Replaces every channel's reference by the constant `values[i]`: one finite value per
    /// channel, else the reason and nothing changes.
    pub fn set_constant_references(&mut self, values: &[f64]) -> Result<(), String> {
        self.references = crate::reference::set_points(values, self.references.len())?;
        Ok(())
    }

    /// Channel `i`'s reference at step `k`.
    pub fn reference(&self, i: usize, k: i64) -> f64 {
        self.references[i].value(k)
    }

    /// A measurement `y(k)`: kept when it is the newest, counted either way.
    pub fn handle_sample(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        let result = self.accept(k, outputs);
        match result {
            Ok(()) => self.counters.samples += 1,
            Err(_) => self.counters.samples_dropped += 1,
        }
        result
    }

    fn accept(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        let p = self.channels();
        if outputs.len() != p {
            return Err(SampleError::Width {
                got: outputs.len(),
                want: p,
            });
        }
        if outputs.iter().any(|v| !v.is_finite()) {
            return Err(SampleError::NonFinite);
        }
        if self
            .last_tick
            .is_some_and(|last| k > last.saturating_add(1))
        {
            return Err(SampleError::Future(k));
        }
        match self.newest_k {
            Some(newest) if k == newest => Err(SampleError::Duplicate(k)),
            // A remote one-step law only ever uses the newest measurement.
            Some(newest) if k < newest => Err(SampleError::Stale(k)),
            _ => {
                self.newest_k = Some(k);
                self.newest.copy_from_slice(outputs);
                if let Ok(t) = i64::try_from(k) {
                    self.history.set_output(t, outputs, SlotState::Measured);
                }
                Ok(())
            }
        }
    }

    /// The law keeps its computed inputs, as the thesis's naive controller does: a report is
    /// checked for width and recorded for a successor only.
    pub fn handle_actuator_report(
        &mut self,
        step: u64,
        applied: &[f64],
        tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError> {
        if applied.len() != self.channels() {
            return Err(SampleError::Width {
                got: applied.len(),
                want: self.channels(),
            });
        }
        // Refusals here (late, duplicated) only leave the successor's history shorter.
        let _ = self.history.accept_report(step, applied, tau_ca);
        Ok(())
    }

    /// Tick `k`: `input(channel, reference, newest output)` per channel gives the plan
    /// `u(k)`, recorded for a successor.
    pub fn tick(
        &mut self,
        k: u64,
        mut input: impl FnMut(usize, f64, f64) -> f64,
    ) -> Result<PlanView<'_>, NoPlan> {
        if self.last_tick.is_some_and(|last| k <= last) {
            return Err(NoPlan::NotMonotonic);
        }
        self.last_tick = Some(k);
        let _ = self.history.begin_tick(k);
        self.counters.ticks += 1;
        if self.newest_k.is_none() {
            return Err(NoPlan::NoMeasurement);
        }
        let k_i = i64::try_from(k).unwrap_or(i64::MAX);
        self.out.clear();
        for i in 0..self.references.len() {
            let u = input(i, self.references[i].value(k_i), self.newest[i]);
            self.out.push(u);
        }
        if self.out.iter().any(|v| !v.is_finite()) {
            return Err(NoPlan::NonFinite);
        }
        self.history.record_plan(k_i, &self.out);
        self.counters.plans += 1;
        Ok(PlanView {
            computed_at: k,
            first_step: k,
            inputs_per_step: self.out.len(),
            inputs: &self.out,
        })
    }

    /// What a successor can take over.
    pub fn hand_over(&self) -> HandOver {
        self.history.hand_over()
    }

    /// Takes the history, the tick and the newest measurement over from `from`; the point a
    /// bumpless start needs, when `from` has both a measurement and an applied input of this
    /// width.
    pub fn take_over<'a>(&mut self, from: &'a HandOver) -> Option<TakeOverPoint<'a>> {
        self.history.take_over(from);
        self.last_tick = from.last_tick;
        let n = self.channels();
        let measured = from
            .newest_measured_output()
            .filter(|e| e.values.len() == n)?;
        self.newest_k = Some(measured.step);
        self.newest.copy_from_slice(&measured.values);
        let next = from.last_tick.map_or(0, |k| k.saturating_add(1));
        let applied = from.input_at(next).filter(|u| u.len() == n)?;
        Some(TakeOverPoint {
            next,
            measured: &measured.values,
            applied,
        })
    }
}
