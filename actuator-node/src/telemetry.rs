//! The actuator's live telemetry, sans-IO: from one [`ActuatorSample`] per tick to one
//! [`ActuatorTelemetry`] message per window.
//!
//! As the controller's (`controller_node::telemetry`): the shell copies a fixed-size
//! [`ActuatorSample`] out of the tick ([`ActuatorSample::new`], no allocation) and hands it to
//! its telemetry thread, which feeds an [`ActuatorTelemetryWindow`]; every `ticks_per_window`
//! ticks the window gives the message to encode and send. A window is sent as its last tick
//! and the ticks where each applied input reached its minimum and maximum, the buffer its
//! least and most depth and steps left, and the source its worst (a fallback or safe tick is
//! never decimated away) ([`ncs_protocol::decimation`]). The counts (fallback and hold ticks,
//! underruns, watchdog trips) are the core's own, since the start; the health is the tick
//! lateness's 99th percentile over the last second and the deadline misses (overdue plus
//! skipped ticks), as the controller's.

use std::collections::VecDeque;

use ncs_protocol::decimation::{extreme_indices, percentile};
use ncs_protocol::messages::MAX_POINTS;
use ncs_protocol::messages::limits::MAX_INPUTS_PER_STEP;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{ActuatorPoint, ActuatorTelemetry, AppliedSource, NodeHealth};

use crate::command::ActuatorState;
use crate::node::ActuatorNode;
use crate::record::{TickRecord, state_name};
use crate::report::applied_source;

/// One actuator tick as the telemetry sees it: `Copy`, so handing it to another thread
/// allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorSample {
    /// The step.
    pub k: u64,
    /// Its deadline, reference time.
    pub at: RefTime,
    /// Inputs held in `applied`.
    pub m: u8,
    /// The inputs applied.
    pub applied: [f64; MAX_INPUTS_PER_STEP],
    /// Where they came from.
    pub source: AppliedSource,
    /// Steps buffered ahead.
    pub buffer_depth: u32,
    /// Consecutive steps from `k + 1` the buffer covers.
    pub steps_left: u32,
    /// The state after the tick.
    pub state: ActuatorState,
    /// Ticks that applied the fallback so far.
    pub fallback_ticks: u64,
    /// Ticks that held the last value so far.
    pub hold_ticks: u64,
    /// Underruns so far.
    pub underruns: u64,
    /// Watchdog trips so far.
    pub watchdog_trips: u64,
    /// Time from the tick to the watchdog's expiry (`None`: not armed).
    pub watchdog_left: Option<TimeDelta>,
    /// Wake-up lateness.
    pub lateness: TimeDelta,
    /// Deadline misses at this tick: 1 if it ran overdue, plus the ticks skipped before it.
    pub missed: u64,
    /// The clock-sync bound, ns, when known.
    pub sync_bound_ns: Option<u64>,
}

impl ActuatorSample {
    /// The telemetry of the tick `record` of `node`, due at `at`; the shell fills in the
    /// timing (`lateness`, `missed`, `sync_bound_ns`).
    pub fn new(node: &ActuatorNode, record: &TickRecord, at: RefTime) -> ActuatorSample {
        let counters = node.core().counters();
        let mut applied = [0.0; MAX_INPUTS_PER_STEP];
        let finite = record.applied.len() <= MAX_INPUTS_PER_STEP
            && record.applied.iter().all(|v| v.is_finite());
        let m = if finite {
            applied[..record.applied.len()].copy_from_slice(&record.applied);
            u8::try_from(record.applied.len()).unwrap_or(0)
        } else {
            0
        };
        ActuatorSample {
            k: record.k,
            at,
            m,
            applied,
            source: applied_source(record.source),
            buffer_depth: u32::try_from(record.buffer_depth).unwrap_or(u32::MAX),
            steps_left: u32::try_from(record.steps_covered).unwrap_or(u32::MAX),
            state: record.state,
            fallback_ticks: counters.ticks_fallback,
            hold_ticks: counters.ticks_hold,
            underruns: counters.underruns,
            watchdog_trips: counters.watchdog_trips,
            watchdog_left: node.core().watchdog_deadline().map(|d| d - record.now),
            lateness: TimeDelta::ZERO,
            missed: 0,
            sync_bound_ns: None,
        }
    }

    fn point(&self) -> ActuatorPoint {
        ActuatorPoint {
            k: self.k,
            at: self.at,
            applied: self.applied[..usize::from(self.m)].to_vec(),
            source: self.source,
            buffer_depth: self.buffer_depth,
            steps_left: self.steps_left,
        }
    }
}

/// How bad a source is, for the decimation: the worst of a window is kept.
fn severity(source: AppliedSource) -> f64 {
    match source {
        AppliedSource::FreshSlot => 0.0,
        AppliedSource::Hold => 1.0,
        AppliedSource::Fallback => 2.0,
        AppliedSource::Safe => 3.0,
    }
}

/// Accumulates actuator ticks into windows of telemetry.
#[derive(Debug)]
pub struct ActuatorTelemetryWindow {
    epoch: RefTime,
    ticks_per_window: usize,
    ticks: Vec<ActuatorSample>,
    lateness: VecDeque<i64>,
    lateness_len: usize,
    deadline_misses: u64,
    sync_bound_ns: Option<u64>,
}

/// A window setting that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("actuator telemetry rate {rate_hz} Hz: expected more than 0 Hz and at most the tick rate")]
pub struct RateError {
    /// The rate asked for.
    pub rate_hz: f64,
}

impl ActuatorTelemetryWindow {
    /// Windows for a run with step 0 at `epoch` and period `period`, sent at `rate_hz` (at
    /// most the tick rate: one tick per window).
    pub fn new(epoch: RefTime, period: TimeDelta, rate_hz: f64) -> Result<Self, RateError> {
        if !(rate_hz > 0.0 && rate_hz.is_finite()) || period.as_nanos() <= 0 {
            return Err(RateError { rate_hz });
        }
        let tick_hz = 1e9 / period.as_nanos() as f64;
        let ticks_per_window = (tick_hz / rate_hz).round().max(1.0) as usize;
        let lateness_len = (tick_hz.round() as usize).clamp(1, 100_000);
        Ok(ActuatorTelemetryWindow {
            epoch,
            ticks_per_window,
            ticks: Vec::with_capacity(ticks_per_window),
            lateness: VecDeque::with_capacity(lateness_len),
            lateness_len,
            deadline_misses: 0,
            sync_bound_ns: None,
        })
    }

    /// Ticks in each window.
    pub fn ticks_per_window(&self) -> usize {
        self.ticks_per_window
    }

    /// Takes one tick; returns the window's message when it is complete. `dropped` is the
    /// sender's count of telemetry dropped so far.
    pub fn push(&mut self, tick: ActuatorSample, dropped: u64) -> Option<ActuatorTelemetry> {
        if self.lateness.len() == self.lateness_len {
            self.lateness.pop_front();
        }
        self.lateness.push_back(tick.lateness.as_nanos());
        self.deadline_misses += tick.missed;
        if tick.sync_bound_ns.is_some() {
            self.sync_bound_ns = tick.sync_bound_ns;
        }
        self.ticks.push(tick);
        (self.ticks.len() >= self.ticks_per_window).then(|| self.finish(dropped))
    }

    fn finish(&mut self, dropped: u64) -> ActuatorTelemetry {
        let ticks = std::mem::take(&mut self.ticks);
        self.ticks.reserve(self.ticks_per_window);
        let last = ticks[ticks.len() - 1];
        let m = MAX_INPUTS_PER_STEP;
        // Channels: each input, the source, the buffer depth and the steps left.
        let chosen = extreme_indices(ticks.len(), m + 3, MAX_POINTS, |i, c| {
            let t = &ticks[i];
            if c < m {
                (c < usize::from(t.m)).then(|| t.applied[c])
            } else if c == m {
                Some(severity(t.source))
            } else if c == m + 1 {
                Some(f64::from(t.buffer_depth))
            } else {
                Some(f64::from(t.steps_left))
            }
        });
        let mut sorted: Vec<i64> = self.lateness.iter().copied().collect();
        let p99 = percentile(&mut sorted, 0.99);
        ActuatorTelemetry {
            epoch: self.epoch,
            state: state_name(last.state).to_string(),
            points: chosen.iter().map(|&i| ticks[i].point()).collect(),
            fallback_ticks: last.fallback_ticks,
            hold_ticks: last.hold_ticks,
            underruns: last.underruns,
            watchdog_trips: last.watchdog_trips,
            watchdog_left: last.watchdog_left,
            health: NodeHealth {
                lateness_p99_ns: u64::try_from(p99).unwrap_or(0),
                deadline_misses: self.deadline_misses,
                sync_bound_ns: self.sync_bound_ns,
            },
            dropped,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(k: u64, u: f64, source: AppliedSource, depth: u32) -> ActuatorSample {
        ActuatorSample {
            k,
            at: RefTime::from_nanos(k as i64 * 10_000_000),
            m: 1,
            applied: [u, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            source,
            buffer_depth: depth,
            steps_left: depth,
            state: ActuatorState::Running,
            fallback_ticks: k / 10,
            hold_ticks: 0,
            underruns: k / 10,
            watchdog_trips: 0,
            watchdog_left: Some(TimeDelta::from_millis(100)),
            lateness: TimeDelta::from_micros(if k == 7 { 900 } else { 10 }),
            missed: u64::from(k == 7),
            sync_bound_ns: None,
        }
    }

    #[test]
    fn a_fallback_tick_and_the_buffers_extremes_survive_the_decimation() {
        // 100 Hz ticks, 10 Hz windows: ten ticks per window.
        let mut w =
            ActuatorTelemetryWindow::new(RefTime::from_nanos(0), TimeDelta::from_millis(10), 10.0)
                .unwrap();
        assert_eq!(w.ticks_per_window(), 10);
        let mut out = Vec::new();
        for k in 0..20 {
            let source = if k == 14 {
                AppliedSource::Fallback
            } else {
                AppliedSource::FreshSlot
            };
            let depth = if k == 12 { 30 } else { 5 };
            let u = if k == 16 { -3.0 } else { 1.0 };
            out.extend(w.push(tick(k, u, source, depth), 4));
        }
        assert_eq!(out.len(), 2);
        let t = &out[1];
        let ks: Vec<u64> = t.points.iter().map(|p| p.k).collect();
        // The last; the minimum input (16); the first fresh tick, the fallback (14); the least
        // and most depth (10, 12).
        assert_eq!(ks, [10, 12, 14, 16, 19]);
        assert_eq!(t.points[2].source, AppliedSource::Fallback);
        assert_eq!(t.points[1].buffer_depth, 30);
        assert_eq!(t.points[3].applied, [-3.0]);
        assert_eq!((t.fallback_ticks, t.underruns), (1, 1));
        assert_eq!(t.state, "running");
        assert_eq!(t.watchdog_left, Some(TimeDelta::from_millis(100)));
        assert_eq!(t.dropped, 4);
        assert_eq!(t.health.deadline_misses, 1);
        // Tick 7's 900 us is the largest of 20 values: the nearest-rank p99.
        assert_eq!(t.health.lateness_p99_ns, 900_000);
        assert!(
            ActuatorTelemetryWindow::new(RefTime::from_nanos(0), TimeDelta::from_millis(10), 0.0)
                .is_err()
        );
    }
}
