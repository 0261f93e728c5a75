//! The controller's live telemetry in virtual time: the daemon's own windowing core
//! ([`TelemetryWindow`], min/max decimation) fed one [`TickSample`] per controller tick, as
//! the daemon's telemetry thread feeds it, the windows kept for the caller
//! ([`super::Simulation::poll_telemetry`]).
//!
//! Only the caller sees the windows: nothing of them goes into the run directory, so a run
//! with telemetry writes the same files as one without.

use std::collections::VecDeque;

use controller_node::telemetry::{RateError, TelemetryWindow, TickSample};
use ncs_protocol::Telemetry;
use ncs_protocol::time::{RefTime, TimeDelta};

/// Windows not yet taken; beyond this the oldest go (a caller that stopped polling).
const READY_LIMIT: usize = 4096;

/// The windows of one run.
#[derive(Debug)]
pub(super) struct ControllerTelemetry {
    window: TelemetryWindow,
    ready: VecDeque<Telemetry>,
    /// Windows dropped because the caller did not take them.
    dropped: u64,
}

impl ControllerTelemetry {
    /// Windows for a run with step 0 at `epoch`, `rate_hz` windows per second.
    pub(super) fn new(
        epoch: RefTime,
        period: TimeDelta,
        rate_hz: f64,
    ) -> Result<ControllerTelemetry, RateError> {
        Ok(ControllerTelemetry {
            window: TelemetryWindow::new(epoch, period, rate_hz)?,
            ready: VecDeque::new(),
            dropped: 0,
        })
    }

    /// One tick.
    pub(super) fn push(&mut self, sample: TickSample) {
        if let Some(telemetry) = self.window.push(sample, self.dropped) {
            if self.ready.len() == READY_LIMIT {
                self.ready.pop_front();
                self.dropped += 1;
            }
            self.ready.push_back(telemetry);
        }
    }

    /// The oldest window not taken yet.
    pub(super) fn poll(&mut self) -> Option<Telemetry> {
        self.ready.pop_front()
    }
}
