//! The per-tick record: what the controller knew and decided at tick `k`, for the trace.
//!
//! Filled by [`crate::ControllerNode::handle_tick`]; the shell adds what only it can measure (the
//! compute time). The vectors are sized once (`p` outputs, `m` inputs) and overwritten every
//! tick, so keeping a record costs no allocation.

use ncs_protocol::time::{RefTime, TimeDelta};

use crate::run_state::RunState;

/// One tick of the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct TickRecord {
    /// The tick.
    pub k: u64,
    /// When it ran (reference time), as given to `handle_tick`.
    pub now: RefTime,
    /// The run state at the tick.
    pub state: RunState,
    /// `sent` or the [`crate::Silence`] keyword.
    pub outcome: &'static str,
    /// `r(k)` per output.
    pub reference: Vec<f64>,
    /// Index of the newest measurement, if any.
    pub measured_k: Option<u64>,
    /// The newest measurement (valid when `measured_k` is some).
    pub measured: Vec<f64>,
    /// `y(k)` as the strategy holds it: measured or estimated (`gpc-ncs` only; valid when
    /// `estimated_valid`).
    pub estimated: Vec<f64>,
    /// Whether `estimated` holds this tick's values.
    pub estimated_valid: bool,
    /// `now` minus the newest measurement's sample stamp: the measured `tau_sc`.
    pub tau_sc: Option<TimeDelta>,
    /// `k` minus the newest measurement's index.
    pub tau_sc_steps: Option<i128>,
    /// The newest `tau_ca` reported by the actuator.
    pub tau_ca: Option<TimeDelta>,
    /// Control horizon.
    pub hu: Option<usize>,
    /// Maximum prediction horizon.
    pub h2: Option<usize>,
    /// Output weight in use.
    pub weight: Option<f64>,
    /// Steps in the plan sent (0 when nothing was sent).
    pub plan_steps: usize,
    /// `u(k)`, the plan's first step as sent (valid when `u_valid`).
    pub u: Vec<f64>,
    /// Whether `u` holds this tick's values.
    pub u_valid: bool,
    /// The shell's measured compute time of the tick (`None` in virtual time).
    pub compute: Option<TimeDelta>,
}

impl TickRecord {
    /// An empty record for `p` outputs and `m` inputs.
    pub fn new(p: usize, m: usize) -> Self {
        TickRecord {
            k: 0,
            now: RefTime::from_nanos(0),
            state: RunState::Idle,
            outcome: "",
            reference: vec![f64::NAN; p],
            measured_k: None,
            measured: vec![f64::NAN; p],
            estimated: vec![f64::NAN; p],
            estimated_valid: false,
            tau_sc: None,
            tau_sc_steps: None,
            tau_ca: None,
            hu: None,
            h2: None,
            weight: None,
            plan_steps: 0,
            u: vec![f64::NAN; m],
            u_valid: false,
            compute: None,
        }
    }

    /// Resets the per-tick fields for tick `k`.
    pub(crate) fn begin(&mut self, k: u64, now: RefTime, state: RunState) {
        self.k = k;
        self.now = now;
        self.state = state;
        self.outcome = "";
        self.reference.fill(f64::NAN);
        self.measured_k = None;
        self.estimated_valid = false;
        self.tau_sc = None;
        self.tau_sc_steps = None;
        self.tau_ca = None;
        self.hu = None;
        self.h2 = None;
        self.weight = None;
        self.plan_steps = 0;
        self.u_valid = false;
        self.compute = None;
    }

    /// Copies `other` into `self` without allocating when both are for the same `p` and `m`
    /// (the derived `clone_from` would allocate new vectors).
    pub fn copy_from(&mut self, other: &TickRecord) {
        let TickRecord {
            k,
            now,
            state,
            outcome,
            reference,
            measured_k,
            measured,
            estimated,
            estimated_valid,
            tau_sc,
            tau_sc_steps,
            tau_ca,
            hu,
            h2,
            weight,
            plan_steps,
            u,
            u_valid,
            compute,
        } = other;
        self.k = *k;
        self.now = *now;
        self.state = *state;
        self.outcome = outcome;
        self.reference.clone_from(reference);
        self.measured_k = *measured_k;
        self.measured.clone_from(measured);
        self.estimated.clone_from(estimated);
        self.estimated_valid = *estimated_valid;
        self.tau_sc = *tau_sc;
        self.tau_sc_steps = *tau_sc_steps;
        self.tau_ca = *tau_ca;
        self.hu = *hu;
        self.h2 = *h2;
        self.weight = *weight;
        self.plan_steps = *plan_steps;
        self.u.clone_from(u);
        self.u_valid = *u_valid;
        self.compute = *compute;
    }

    /// `u(k)` if a plan was sent.
    pub fn sent_input(&self) -> Option<&[f64]> {
        self.u_valid.then_some(self.u.as_slice())
    }

    /// `y(k)` as the strategy holds it, if it keeps one.
    pub fn estimated_output(&self) -> Option<&[f64]> {
        self.estimated_valid.then_some(self.estimated.as_slice())
    }

    /// The newest measurement, if any.
    pub fn measured_output(&self) -> Option<&[f64]> {
        self.measured_k.map(|_| self.measured.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copy_from_copies_every_field_into_the_same_buffers() {
        let mut a = TickRecord::new(2, 2);
        a.k = 9;
        a.outcome = "sent";
        a.reference.copy_from_slice(&[1.0, 2.0]);
        a.measured_k = Some(8);
        a.measured.copy_from_slice(&[0.5, 0.25]);
        a.estimated.copy_from_slice(&[0.5, 0.5]);
        a.u.copy_from_slice(&[3.0, 4.0]);
        a.u_valid = true;
        a.compute = Some(TimeDelta::from_nanos(5));
        let mut b = TickRecord::new(2, 2);
        let buffer = b.u.as_ptr();
        b.copy_from(&a);
        assert_eq!(b, a);
        assert_eq!(b.u.as_ptr(), buffer, "reused, not reallocated");
    }
}
