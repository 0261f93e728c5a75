//! The per-tick record: what the controller knew and decided at tick `k`, for the trace.
//!
//! Filled by [`crate::ControllerNode::on_tick`]; the shell adds what only it can measure (the
//! compute time). The vectors are sized once (`p` outputs, `m` inputs) and overwritten every
//! tick, so keeping a record costs no allocation.

use ncs_protocol::time::{RefTime, TimeDelta};

use crate::node::RunState;

/// One tick of the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct TickRecord {
    /// The tick.
    pub k: u64,
    /// When it ran (reference time), as given to `on_tick`.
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
