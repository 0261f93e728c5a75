//! The controller's live telemetry, sans-IO: from one [`TickSample`] per tick to one
//! [`Telemetry`] message per window.
//!
//! The shell copies a [`TickSample`] out of the tick (fixed-size arrays, no allocation) and
//! hands it to another thread, which feeds a [`TelemetryWindow`]; every `ticks_per_window`
//! ticks the window gives the message to encode and send. Decimation is min/max: a window is
//! sent as its last tick and the ticks at which each output and each input reached its minimum
//! and maximum and each delay its maximum ([`extreme_indices`]), so a peak is never averaged
//! away or skipped. The same selection serves the web service's slower subscribers.
//!
//! The law's state travels with the windows: its run-time parameters ([`ParameterWatch`] reads
//! them on the tick after a command was applied or the law switched, the only times they
//! change, so the tick allocates nothing otherwise; the window sends them then and once a
//! second), a supervised law's mode, model output, gains and safety counts (copied every tick),
//! and each output's performance attributes ([`StepResponses`], run here on the telemetry's
//! side, sent when a step is measured and once a second).
//!
//! Counts kept across windows: sensor samples lost (indices the node never got up to the
//! newest it got), plans lost (plans sent up to the actuator's newest, minus those it reports
//! received), deadline misses (ticks run late by design or skipped) and the 99th percentile of
//! the wake-up lateness over the last second.

use std::collections::VecDeque;
use std::sync::Arc;

use ncs_protocol::messages::limits::{MAX_INPUTS_PER_STEP, MAX_OUTPUTS};
use ncs_protocol::messages::{MAX_LAW_LEN, MAX_LAW_PARAMETERS, MAX_PARAMETER_NAME_LEN, MAX_POINTS};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{LawParameter, NodeHealth, SupervisionState, Telemetry, TelemetryPoint};
use ncs_supervisor::attributes::ExtractorConfig;

use crate::node::{ActuatorView, ControllerNode};
use crate::record::TickRecord;
pub use crate::step_response::StepResponses;
pub use ncs_protocol::decimation::{extreme_indices, percentile};

/// The law's parameters as one shared list: handing it to another thread is a reference
/// count, not a copy.
pub type ParameterList = Arc<[LawParameter]>;

/// A supervised law's state at one tick, in fixed-size arrays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisionSample {
    /// Channels held.
    pub channels: u8,
    /// The supervisory mode per channel.
    pub mode: [u8; MAX_OUTPUTS],
    /// The reference model's output per channel.
    pub model: [f64; MAX_OUTPUTS],
    /// The gains in force per channel.
    pub gains: [[f64; 3]; MAX_OUTPUTS],
    /// Safety refusals so far.
    pub refused: u64,
    /// Safety fallbacks so far.
    pub fallbacks: u64,
    /// Whether a fallback is latched.
    pub latched: bool,
}

impl SupervisionSample {
    fn state(&self) -> SupervisionState {
        let n = usize::from(self.channels);
        SupervisionState {
            mode: self.mode[..n].to_vec(),
            model: self.model[..n].to_vec(),
            gains: self.gains[..n].to_vec(),
            refused: self.refused,
            fallbacks: self.fallbacks,
            latched: self.latched,
        }
    }
}

/// Reads the law's parameters when they may have changed: at the first call, and after a
/// supervisory command was applied or the law switched (the node's counters say so). Between
/// those it returns `None` without allocating, so the tick thread can call it every tick.
#[derive(Debug, Default)]
pub struct ParameterWatch {
    seen: Option<(u64, u64)>,
}

impl ParameterWatch {
    /// The law's parameters (at most [`MAX_LAW_PARAMETERS`], names of at most
    /// [`MAX_PARAMETER_NAME_LEN`] bytes, finite values) when they may have changed.
    pub fn poll(&mut self, node: &ControllerNode) -> Option<ParameterList> {
        let counters = node.counters();
        let key = (counters.supervisory_applied, counters.law_switches);
        if self.seen == Some(key) {
            return None;
        }
        self.seen = Some(key);
        Some(
            node.law()
                .parameters()
                .into_iter()
                .filter(|p| p.name.len() <= MAX_PARAMETER_NAME_LEN && p.value.is_finite())
                .take(MAX_LAW_PARAMETERS)
                .map(|p| LawParameter {
                    name: p.name,
                    value: p.value,
                })
                .collect(),
        )
    }
}

/// One tick as the telemetry sees it: fixed-size arrays and a shared parameter list, so
/// handing it to another thread allocates nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct TickSample {
    /// The tick.
    pub k: u64,
    /// Its deadline, reference time.
    pub at: RefTime,
    /// Outputs held in `y` (0 when the node had no measurement yet).
    pub p: u8,
    /// Outputs held in `r` (0 when the law had no reference).
    pub pr: u8,
    /// Inputs held in `u` (0 when nothing was sent).
    pub m: u8,
    /// The newest measurement.
    pub y: [f64; MAX_OUTPUTS],
    /// The reference.
    pub r: [f64; MAX_OUTPUTS],
    /// The input sent.
    pub u: [f64; MAX_INPUTS_PER_STEP],
    /// `tau_sc` at the tick.
    pub tau_sc: Option<TimeDelta>,
    /// The newest `tau_ca`.
    pub tau_ca: Option<TimeDelta>,
    /// The index of the newest measurement.
    pub measured_k: Option<u64>,
    /// Distinct samples that arrived so far (taken, or refused as too late).
    pub samples_arrived: u64,
    /// Plans sent so far, this tick's included.
    pub plans_sent: u64,
    /// The newest actuator report's view of the plans.
    pub actuator: Option<ActuatorView>,
    /// Wake-up lateness.
    pub lateness: TimeDelta,
    /// Deadline misses at this tick: 1 if it ran late by design, plus the ticks skipped
    /// before it.
    pub missed: u64,
    /// The clock-sync bound, ns, when known.
    pub sync_bound_ns: Option<u64>,
    /// The law that ran (empty when none did).
    pub law: &'static str,
    /// A supervised law's state (`None`: no supervision).
    pub supervision: Option<SupervisionSample>,
    /// The law's parameters, on a tick where they may have changed ([`ParameterWatch`]).
    pub parameters: Option<ParameterList>,
}

impl TickSample {
    /// The telemetry of `record`; the shell fills in the rest.
    pub fn from_record(record: &TickRecord, at: RefTime) -> TickSample {
        let mut sample = TickSample {
            k: record.k,
            at,
            p: 0,
            pr: 0,
            m: 0,
            y: [0.0; MAX_OUTPUTS],
            r: [0.0; MAX_OUTPUTS],
            u: [0.0; MAX_INPUTS_PER_STEP],
            tau_sc: record.tau_sc,
            tau_ca: record.tau_ca,
            measured_k: record.measured_k,
            samples_arrived: 0,
            plans_sent: 0,
            actuator: None,
            lateness: TimeDelta::ZERO,
            missed: 0,
            sync_bound_ns: None,
            law: record.law,
            supervision: None,
            parameters: None,
        };
        if record.supervised {
            let sup = &record.supervision;
            let mut state = SupervisionSample {
                channels: 0,
                mode: [0; MAX_OUTPUTS],
                model: [0.0; MAX_OUTPUTS],
                gains: [[0.0; 3]; MAX_OUTPUTS],
                refused: sup.refused,
                fallbacks: sup.fallbacks,
                latched: sup.latched,
            };
            let n = sup.model.len().min(sup.mode.len()).min(sup.gains.len());
            let finite = sup.model[..n].iter().all(|v| v.is_finite())
                && sup.gains[..n].as_flattened().iter().all(|v| v.is_finite());
            if n <= MAX_OUTPUTS && finite {
                state.channels = u8::try_from(n).unwrap_or(0);
                state.model[..n].copy_from_slice(&sup.model[..n]);
                state.gains[..n].copy_from_slice(&sup.gains[..n]);
                for (out, mode) in state.mode.iter_mut().zip(&sup.mode[..n]) {
                    *out = mode.clamp(0.0, f64::from(u8::MAX)) as u8;
                }
            }
            sample.supervision = Some(state);
        }
        sample.p = copy_finite(record.measured_output(), &mut sample.y);
        sample.pr = copy_finite(Some(&record.reference), &mut sample.r);
        sample.m = copy_finite(record.sent_input(), &mut sample.u);
        sample
    }

    fn point(&self) -> TelemetryPoint {
        TelemetryPoint {
            k: self.k,
            at: self.at,
            y: self.y[..usize::from(self.p)].to_vec(),
            r: self.r[..usize::from(self.pr)].to_vec(),
            u: self.u[..usize::from(self.m)].to_vec(),
            tau_sc: self.tau_sc,
            tau_ca: self.tau_ca,
        }
    }
}

/// Copies `values` into `out` when every one is finite and they fit; the count copied.
fn copy_finite(values: Option<&[f64]>, out: &mut [f64]) -> u8 {
    match values {
        Some(v) if v.len() <= out.len() && v.iter().all(|x| x.is_finite()) => {
            out[..v.len()].copy_from_slice(v);
            u8::try_from(v.len()).unwrap_or(0)
        }
        _ => 0,
    }
}

/// Accumulates ticks into windows of telemetry.
#[derive(Debug)]
pub struct TelemetryWindow {
    epoch: RefTime,
    ticks_per_window: usize,
    ticks: Vec<TickSample>,
    first_measured: Option<u64>,
    sent_by_k: VecDeque<(u64, u64)>,
    lateness: VecDeque<i64>,
    lateness_len: usize,
    deadline_misses: u64,
    sync_bound_ns: Option<u64>,
    steps: StepResponses,
    parameters: Option<ParameterList>,
    parameters_fresh: bool,
    /// Windows in a second: how often the parameters and attributes are repeated.
    repeat_windows: usize,
    windows_since_repeat: usize,
}

/// A window setting that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("telemetry rate {rate_hz} Hz: expected more than 0 Hz and at most the tick rate")]
pub struct RateError {
    /// The rate asked for.
    pub rate_hz: f64,
}

impl TelemetryWindow {
    /// Windows for a run with step 0 at `epoch` and period `period`, sent at `rate_hz` (at
    /// most the tick rate: one tick per window).
    pub fn new(epoch: RefTime, period: TimeDelta, rate_hz: f64) -> Result<Self, RateError> {
        let tick_hz = 1e9 / period.as_nanos().max(1) as f64;
        if !(rate_hz > 0.0 && rate_hz.is_finite()) {
            return Err(RateError { rate_hz });
        }
        let ticks_per_window = (tick_hz / rate_hz).round().max(1.0) as usize;
        // One second of ticks for the lateness percentile.
        let lateness_len = (tick_hz.round() as usize).clamp(1, 100_000);
        let steps = StepResponses::new(ExtractorConfig::default(), period)
            .map_err(|_| RateError { rate_hz })?;
        Ok(TelemetryWindow {
            epoch,
            ticks_per_window,
            ticks: Vec::with_capacity(ticks_per_window),
            first_measured: None,
            sent_by_k: VecDeque::new(),
            lateness: VecDeque::with_capacity(lateness_len),
            lateness_len,
            deadline_misses: 0,
            sync_bound_ns: None,
            steps,
            parameters: None,
            parameters_fresh: false,
            repeat_windows: (rate_hz.min(tick_hz).round() as usize).max(1),
            windows_since_repeat: 0,
        })
    }

    /// Ticks in each window.
    pub fn ticks_per_window(&self) -> usize {
        self.ticks_per_window
    }

    /// Takes one tick; returns the window's message when it is complete. `dropped` is the
    /// sender's count of windows dropped so far.
    pub fn push(&mut self, tick: TickSample, dropped: u64) -> Option<Telemetry> {
        if let Some(k) = tick.measured_k {
            self.first_measured = Some(self.first_measured.map_or(k, |f| f.min(k)));
        }
        // Plans sent by tick k, for the actuator's newest plan (a few seconds' worth).
        self.sent_by_k.push_back((tick.k, tick.plans_sent));
        while self.sent_by_k.len() > 4096 {
            self.sent_by_k.pop_front();
        }
        if self.lateness.len() == self.lateness_len {
            self.lateness.pop_front();
        }
        self.lateness.push_back(tick.lateness.as_nanos());
        self.deadline_misses += tick.missed;
        if tick.sync_bound_ns.is_some() {
            self.sync_bound_ns = tick.sync_bound_ns;
        }
        if let Some(parameters) = &tick.parameters {
            self.parameters = Some(Arc::clone(parameters));
            self.parameters_fresh = true;
        }
        self.steps.push(
            tick.k,
            &tick.y[..usize::from(tick.p)],
            &tick.r[..usize::from(tick.pr)],
        );
        self.ticks.push(tick);
        (self.ticks.len() >= self.ticks_per_window).then(|| self.finish(dropped))
    }

    fn finish(&mut self, dropped: u64) -> Telemetry {
        let ticks = std::mem::take(&mut self.ticks);
        self.ticks.reserve(self.ticks_per_window);
        let last = &ticks[ticks.len() - 1];
        let (p, m) = (MAX_OUTPUTS, MAX_INPUTS_PER_STEP);
        // Channels: each output, each input, then the two delays (maximum only matters, but
        // the minimum costs nothing more).
        let chosen = extreme_indices(ticks.len(), p + m + 2, MAX_POINTS, |i, c| {
            let t = &ticks[i];
            if c < p {
                (c < usize::from(t.p)).then(|| t.y[c])
            } else if c < p + m {
                (c - p < usize::from(t.m)).then(|| t.u[c - p])
            } else if c == p + m {
                t.tau_sc.map(|d| d.as_nanos() as f64)
            } else {
                t.tau_ca.map(|d| d.as_nanos() as f64)
            }
        });
        let samples_lost = match (self.first_measured, last.measured_k) {
            (Some(first), Some(newest)) => {
                (newest.saturating_sub(first) + 1).saturating_sub(last.samples_arrived)
            }
            _ => 0,
        };
        let plans_lost = last
            .actuator
            .and_then(|view| {
                let newest = view.newest_plan?;
                let sent = self
                    .sent_by_k
                    .iter()
                    .rev()
                    .find(|(k, _)| *k <= newest)
                    .map(|(_, sent)| *sent)?;
                Some(sent.saturating_sub(view.plans_received))
            })
            .unwrap_or(0);
        let mut sorted: Vec<i64> = self.lateness.iter().copied().collect();
        let p99 = percentile(&mut sorted, 0.99);
        let mut law = last.law.to_string();
        law.truncate(MAX_LAW_LEN);
        self.windows_since_repeat += 1;
        let repeat = self.windows_since_repeat >= self.repeat_windows;
        if repeat {
            self.windows_since_repeat = 0;
        }
        let steps_fresh = self.steps.take_fresh();
        let parameters = (std::mem::take(&mut self.parameters_fresh) || repeat)
            .then(|| self.parameters.as_ref().map(|p| p.to_vec()))
            .flatten();
        let attributes = if steps_fresh || repeat {
            self.steps.latest().to_vec()
        } else {
            Vec::new()
        };
        Telemetry {
            epoch: self.epoch,
            law,
            points: chosen.iter().map(|&i| ticks[i].point()).collect(),
            samples_lost,
            plans_lost,
            health: NodeHealth {
                lateness_p99_ns: u64::try_from(p99).unwrap_or(0),
                deadline_misses: self.deadline_misses,
                sync_bound_ns: self.sync_bound_ns,
            },
            dropped,
            parameters,
            supervision: last.supervision.map(|s| s.state()),
            attributes,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(k: u64, y: f64) -> TickSample {
        let mut record = TickRecord::new(1, 1);
        record.k = k;
        record.law = "pid";
        record.reference[0] = 1.0;
        record.measured_k = Some(k);
        record.measured[0] = y;
        record.u[0] = -y;
        record.u_valid = true;
        let mut t = TickSample::from_record(&record, RefTime::from_nanos(k as i64 * 1_000_000));
        t.samples_arrived = k + 1;
        t.plans_sent = k + 1;
        t
    }

    #[test]
    fn a_window_of_ten_ticks_keeps_its_peak() {
        // 1 kHz ticks, 100 Hz telemetry: ten ticks per window.
        let mut w =
            TelemetryWindow::new(RefTime::from_nanos(0), TimeDelta::from_millis(1), 100.0).unwrap();
        assert_eq!(w.ticks_per_window(), 10);
        let mut out = Vec::new();
        for k in 0..20 {
            let y = if k == 13 { 50.0 } else { k as f64 * 0.1 };
            out.extend(w.push(tick(k, y), 0));
        }
        assert_eq!(out.len(), 2);
        let ks: Vec<u64> = out[1].points.iter().map(|p| p.k).collect();
        assert_eq!(ks, [10, 13, 19]);
        assert_eq!(out[1].points[1].y, [50.0]);
        assert_eq!(out[1].points[1].u, [-50.0]);
        assert_eq!(out[1].law, "pid");
        assert_eq!(out[1].samples_lost, 0);
        assert!(out[0].points.iter().all(|p| p.k < 10));
    }

    #[test]
    fn losses_are_counted_from_the_indices_and_the_actuators_view() {
        let mut w = TelemetryWindow::new(RefTime::from_nanos(0), TimeDelta::from_millis(10), 100.0)
            .unwrap();
        let mut t = tick(5, 1.0);
        t.samples_arrived = 4; // indices 5 and earlier: the first seen is 5, so 1 expected
        let first = w.push(t, 0).unwrap();
        assert_eq!(first.samples_lost, 0);
        let mut t = tick(9, 1.0);
        t.samples_arrived = 3; // indices 5..=9: 5 expected, 3 arrived
        t.plans_sent = 10;
        t.actuator = Some(ActuatorView {
            newest_plan: Some(5),
            plans_received: 4,
        });
        let second = w.push(t, 7).unwrap();
        assert_eq!(second.samples_lost, 2);
        // Plans sent by tick 5: 6 (tick(5) sets k + 1), the actuator has 4.
        assert_eq!(second.plans_lost, 2);
        assert_eq!(second.dropped, 7);
    }

    #[test]
    fn parameters_come_when_given_and_once_a_second_supervision_every_window() {
        // 100 Hz ticks, 50 Hz windows: two ticks per window, 50 windows a second.
        let mut w =
            TelemetryWindow::new(RefTime::from_nanos(0), TimeDelta::from_millis(10), 50.0).unwrap();
        let list: ParameterList = Arc::from(vec![LawParameter {
            name: "kp".into(),
            value: 2.0,
        }]);
        let mut windows = Vec::new();
        for k in 0..200 {
            let mut t = tick(k, 0.0);
            if k == 3 {
                t.parameters = Some(Arc::clone(&list));
            }
            let mut record = TickRecord::new(1, 1);
            record.supervised = k >= 100;
            record.supervision.model[0] = 0.25;
            record.supervision.mode[0] = 2.0;
            record.supervision.gains[0] = [1.0, 0.5, 0.0];
            record.supervision.refused = 4;
            record.supervision.latched = true;
            t.supervision = TickSample::from_record(&record, t.at).supervision;
            windows.extend(w.push(t, 0));
        }
        assert_eq!(windows.len(), 100);
        let with: Vec<usize> = windows
            .iter()
            .enumerate()
            .filter(|(_, t)| t.parameters.is_some())
            .map(|(i, _)| i)
            .collect();
        // Window 1 holds tick 3; then every 50th window repeats them.
        assert_eq!(with, [1, 49, 99]);
        assert_eq!(windows[1].parameters.as_deref(), Some(&list[..]));
        assert!(windows[..50].iter().all(|t| t.supervision.is_none()));
        let s = windows[50].supervision.as_ref().unwrap();
        assert_eq!(
            (s.mode.as_slice(), s.model.as_slice()),
            (&[2][..], &[0.25][..])
        );
        assert_eq!(
            (s.gains[0], s.refused, s.latched),
            ([1.0, 0.5, 0.0], 4, true)
        );
    }

    #[test]
    fn a_measured_step_comes_in_the_next_window_and_once_a_second() {
        let mut w =
            TelemetryWindow::new(RefTime::from_nanos(0), TimeDelta::from_millis(10), 50.0).unwrap();
        let mut windows = Vec::new();
        for k in 0..400u64 {
            let mut t = tick(k, 0.0);
            // r steps to 1 at tick 0 and back to 0 at tick 200; y follows a first order.
            t.r[0] = if k < 200 { 1.0 } else { 0.0 };
            t.y[0] = if k < 200 {
                1.0 - (-(k as f64) / 10.0).exp()
            } else {
                1.0
            };
            windows.extend(w.push(t, 0));
        }
        let with: Vec<usize> = windows
            .iter()
            .enumerate()
            .filter(|(_, t)| !t.attributes.is_empty())
            .map(|(i, _)| i)
            .collect();
        // Measured at tick 200 (window 100), repeated at the once-a-second windows after it.
        assert_eq!(with, [100, 149, 199]);
        let a = windows[100].attributes[0];
        assert_eq!((a.output, a.step_k, a.target), (0, 0, 1.0));
        assert!(a.rise_time_s > 0.25 && a.rise_time_s < 0.35, "{a:?}");
    }

    #[test]
    fn lateness_p99_and_misses_accumulate() {
        let mut w =
            TelemetryWindow::new(RefTime::from_nanos(0), TimeDelta::from_millis(10), 1.0).unwrap();
        let mut last = None;
        for k in 0..100 {
            let mut t = tick(k, 0.0);
            t.lateness = TimeDelta::from_micros(if k == 50 { 900 } else { 10 });
            t.missed = u64::from(k == 50);
            last = w.push(t, 0).or(last);
        }
        let last = last.unwrap();
        assert_eq!(last.health.lateness_p99_ns, 10_000);
        assert_eq!(last.health.deadline_misses, 1);
        assert!(
            TelemetryWindow::new(RefTime::from_nanos(0), TimeDelta::from_millis(10), 0.0).is_err()
        );
    }
}
