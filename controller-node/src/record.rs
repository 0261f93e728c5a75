//! The per-tick record: what the controller knew and decided at tick `k`, for the trace.
//!
//! Filled by [`crate::ControllerNode::handle_tick`]; the shell adds what only it can measure (the
//! compute time). The vectors are sized once (`p` outputs, `m` inputs) and overwritten every
//! tick, so keeping a record costs no allocation.
//!
//! The controller's trace row (`controller-trace.csv`, [`TickRow`]) is defined here too, once:
//! a record plus the engine's timing ([`ShellTiming`]), written by the daemon and the testbed
//! alike through [`ncs_trace::TraceWriter`] and read back by the report.

use std::borrow::Cow;

use ncs_protocol::time::{RefTime, TimeDelta};
use serde::{Deserialize, Serialize};

use ncs_control::law::SupervisionTick;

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
    /// The control law that ran the tick (`gpc-ncs`, `pid`, ...; empty when none ran: the
    /// node was not running).
    pub law: &'static str,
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
    /// A supervised law's state after the tick (the servo of thesis Ch. 7; valid when
    /// `supervised`).
    pub supervision: SupervisionTick,
    /// Whether `supervision` holds this tick's values.
    pub supervised: bool,
}

impl TickRecord {
    /// An empty record for `p` outputs and `m` inputs.
    pub fn new(p: usize, m: usize) -> Self {
        TickRecord {
            k: 0,
            now: RefTime::from_nanos(0),
            state: RunState::Idle,
            outcome: "",
            law: "",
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
            supervision: SupervisionTick::new(p),
            supervised: false,
        }
    }

    /// Resets the per-tick fields for tick `k`.
    pub(crate) fn begin(&mut self, k: u64, now: RefTime, state: RunState) {
        self.k = k;
        self.now = now;
        self.state = state;
        self.outcome = "";
        self.law = "";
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
        self.supervised = false;
    }

    /// Copies `other` into `self` without allocating when both are for the same `p` and `m`
    /// (the derived `clone_from` would allocate new vectors).
    pub fn copy_from(&mut self, other: &TickRecord) {
        let TickRecord {
            k,
            now,
            state,
            outcome,
            law,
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
            supervision,
            supervised,
        } = other;
        self.k = *k;
        self.now = *now;
        self.state = *state;
        self.outcome = outcome;
        self.law = law;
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
        self.supervision.clone_from(supervision);
        self.supervised = *supervised;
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

/// What the engine adds to a record: the tick's deadline, its lateness, its send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShellTiming {
    /// The tick's deadline, reference time (ns).
    pub deadline_ns: i64,
    /// Wake-up lateness.
    pub lateness: TimeDelta,
    /// From the deadline to the return of `send` (`None` when nothing was sent).
    pub tick_to_send: Option<TimeDelta>,
}

/// A row of `controller-trace.csv`: a tick's record and the engine's timing of it. The fields
/// are the columns; an unknown value is an empty cell.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TickRow {
    /// The tick.
    pub k: u64,
    /// When it ran (reference time).
    pub now_ns: i64,
    /// Its deadline (reference time).
    pub deadline_ns: i64,
    /// Wake-up lateness.
    pub lateness_ns: i64,
    /// The run state at the tick ([`RunState::name`]).
    pub state: Cow<'static, str>,
    /// `sent` or the [`crate::Silence`] keyword.
    pub outcome: Cow<'static, str>,
    /// The control law that ran the tick; empty when none ran.
    pub law: Cow<'static, str>,
    /// Index of the newest measurement.
    pub measured_k: Option<u64>,
    /// The measured `tau_sc`: the tick's time minus the newest measurement's sample stamp.
    pub tau_sc_ns: Option<i64>,
    /// `k` minus the newest measurement's index.
    pub tau_sc_steps: Option<i128>,
    /// The newest `tau_ca` reported by the actuator.
    pub tau_ca_ns: Option<i64>,
    /// Control horizon.
    pub hu: Option<usize>,
    /// Maximum prediction horizon.
    pub h2: Option<usize>,
    /// Output weight in use.
    #[serde(serialize_with = "ncs_trace::cell::opt_float")]
    pub weight: Option<f64>,
    /// Steps in the plan sent (0 when nothing was sent).
    pub plan_steps: usize,
    /// The shell's measured compute time (empty in virtual time).
    pub compute_ns: Option<i64>,
    /// From the deadline to the return of `send`; empty when nothing was sent.
    pub tick_to_send_ns: Option<i64>,
    /// Gain changes and mode switches the servo's safety layer refused so far; empty for a law
    /// without one.
    #[serde(default)]
    pub safety_refused: Option<u64>,
    /// Fallbacks of the servo's safety layer to its baseline so far.
    #[serde(default)]
    pub safety_fallbacks: Option<u64>,
    /// Whether a fallback is latched (1) or not (0).
    #[serde(default)]
    pub safety_latched: Option<u8>,
    /// `r(k)` per output (`r0`, ...); empty where the output is not tracked.
    #[serde(default, serialize_with = "ncs_trace::cell::opt_floats")]
    pub r: Vec<Option<f64>>,
    /// The newest measurement (`y0`, ...).
    #[serde(default, serialize_with = "ncs_trace::cell::opt_floats")]
    pub y: Vec<Option<f64>>,
    /// The strategy's `y(k)`, measured or estimated (`yhat0`, ...; `gpc-ncs` only).
    #[serde(default, serialize_with = "ncs_trace::cell::opt_floats")]
    pub yhat: Vec<Option<f64>>,
    /// The plan's first step as sent (`u0`, ...).
    #[serde(default, serialize_with = "ncs_trace::cell::opt_floats")]
    pub u: Vec<Option<f64>>,
    /// The servo's reference model output `y_m` per channel (`ym0`, ...; supervised laws).
    #[serde(default, serialize_with = "ncs_trace::cell::opt_floats")]
    pub ym: Vec<Option<f64>>,
    /// The supervisory mode per channel: 0 ALL-OFF, 1 MRFC, 2 MRAFC (`mode0`, ...).
    #[serde(default, serialize_with = "ncs_trace::cell::opt_floats")]
    pub mode: Vec<Option<f64>>,
    /// The servo's `K_P` per channel (`kp0`, ...).
    #[serde(default, serialize_with = "ncs_trace::cell::opt_floats")]
    pub kp: Vec<Option<f64>>,
    /// `K_I` per channel.
    #[serde(default, serialize_with = "ncs_trace::cell::opt_floats")]
    pub ki: Vec<Option<f64>>,
    /// `K_D` per channel.
    #[serde(default, serialize_with = "ncs_trace::cell::opt_floats")]
    pub kd: Vec<Option<f64>>,
}

impl TickRow {
    /// The row of `record` and `shell`.
    pub fn new(record: &TickRecord, shell: &ShellTiming) -> TickRow {
        let mut row = TickRow::default();
        row.set(record, shell);
        row
    }

    /// Overwrites the row with `record` and `shell`, reusing the per-channel buffers.
    pub fn set(&mut self, record: &TickRecord, shell: &ShellTiming) {
        let r = record;
        self.k = r.k;
        self.now_ns = r.now.as_nanos();
        self.deadline_ns = shell.deadline_ns;
        self.lateness_ns = shell.lateness.as_nanos();
        self.state = Cow::Borrowed(r.state.name());
        self.outcome = Cow::Borrowed(r.outcome);
        self.law = Cow::Borrowed(r.law);
        self.measured_k = r.measured_k;
        self.tau_sc_ns = r.tau_sc.map(TimeDelta::as_nanos);
        self.tau_sc_steps = r.tau_sc_steps;
        self.tau_ca_ns = r.tau_ca.map(TimeDelta::as_nanos);
        self.hu = r.hu;
        self.h2 = r.h2;
        self.weight = r.weight;
        self.plan_steps = r.plan_steps;
        self.compute_ns = r.compute.map(TimeDelta::as_nanos);
        self.tick_to_send_ns = shell.tick_to_send.map(TimeDelta::as_nanos);
        fill(
            &mut self.r,
            r.reference.iter().map(|v| v.is_finite().then_some(*v)),
        );
        fill(
            &mut self.y,
            r.measured.iter().map(|v| r.measured_k.map(|_| *v)),
        );
        fill(
            &mut self.yhat,
            r.estimated.iter().map(|v| r.estimated_valid.then_some(*v)),
        );
        fill(&mut self.u, r.u.iter().map(|v| r.u_valid.then_some(*v)));
        let sup = &r.supervision;
        let on = r.supervised;
        self.safety_refused = on.then_some(sup.refused);
        self.safety_fallbacks = on.then_some(sup.fallbacks);
        self.safety_latched = on.then_some(u8::from(sup.latched));
        fill(&mut self.ym, sup.model.iter().map(|v| on.then_some(*v)));
        fill(&mut self.mode, sup.mode.iter().map(|v| on.then_some(*v)));
        fill(&mut self.kp, sup.gains.iter().map(|g| on.then_some(g[0])));
        fill(&mut self.ki, sup.gains.iter().map(|g| on.then_some(g[1])));
        fill(&mut self.kd, sup.gains.iter().map(|g| on.then_some(g[2])));
    }
}

/// Overwrites `cells` with `values`, keeping its buffer.
fn fill(cells: &mut Vec<Option<f64>>, values: impl Iterator<Item = Option<f64>>) {
    cells.clear();
    cells.extend(values);
}

impl ncs_trace::TraceRow for TickRow {
    fn time_ns(&self) -> i64 {
        self.deadline_ns
    }
}

/// The full header for `p` outputs and `m` inputs.
pub fn trace_header(p: usize, m: usize) -> String {
    ncs_trace::header::<TickRow>(&[
        ("r", p),
        ("y", p),
        ("yhat", p),
        ("u", m),
        ("ym", p),
        ("mode", p),
        ("kp", p),
        ("ki", p),
        ("kd", p),
    ])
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

    #[test]
    fn a_row_has_a_value_or_an_empty_cell_per_column() {
        let mut csv = ncs_trace::TraceWriter::new(Vec::new(), &trace_header(2, 2)).unwrap();
        let mut r = TickRecord::new(2, 2);
        r.k = 7;
        r.now = RefTime::from_nanos(70_000_100);
        r.state = RunState::Running;
        r.outcome = "sent";
        r.law = "gpc-ncs";
        r.reference.copy_from_slice(&[1.5, -2.0]);
        r.measured_k = Some(5);
        r.measured.copy_from_slice(&[1.25, -1.75]);
        r.tau_sc = Some(TimeDelta::from_micros(20_100));
        r.tau_sc_steps = Some(2);
        r.hu = Some(6);
        r.h2 = Some(7);
        r.weight = Some(0.1);
        r.plan_steps = 7;
        r.u.copy_from_slice(&[3.0, 4.5]);
        r.u_valid = true;
        r.compute = Some(TimeDelta::from_nanos(12_345));
        let shell = ShellTiming {
            deadline_ns: 70_000_000,
            lateness: TimeDelta::from_nanos(100),
            tick_to_send: Some(TimeDelta::from_nanos(30_000)),
        };
        let row = TickRow::new(&r, &shell);
        csv.write(&row).unwrap();
        let text = String::from_utf8(csv.finish().unwrap()).unwrap();
        let back = ncs_trace::Trace::<TickRow>::parse(&text).unwrap().unwrap();
        assert_eq!(back.rows, [row]);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "k,now_ns,deadline_ns,lateness_ns,state,outcome,law,measured_k,tau_sc_ns,tau_sc_steps,tau_ca_ns,hu,h2,weight,plan_steps,compute_ns,tick_to_send_ns,safety_refused,safety_fallbacks,safety_latched,r0,r1,y0,y1,yhat0,yhat1,u0,u1,ym0,ym1,mode0,mode1,kp0,kp1,ki0,ki1,kd0,kd1"
        );
        assert_eq!(
            lines[1],
            "7,70000100,70000000,100,running,sent,gpc-ncs,5,20100000,2,,6,7,0.1,7,12345,30000,,,,1.5,-2,1.25,-1.75,,,3,4.5,,,,,,,,,,"
        );
        assert_eq!(
            lines[0].split(',').count(),
            lines[1].split(',').count(),
            "one cell per column"
        );
    }
}
