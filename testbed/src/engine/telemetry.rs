//! The live telemetry in virtual time: the daemons' own windowing cores, the controller's
//! ([`TelemetryWindow`]) and the actuator's ([`ActuatorTelemetryWindow`]), min/max decimation,
//! fed one sample per tick as the daemons' telemetry threads feed them, the windows kept for
//! the caller ([`super::Simulation::poll_telemetry`],
//! [`super::Simulation::poll_actuator_telemetry`]).
//!
//! Only the caller sees the windows: nothing of them goes into the run directory, so a run
//! with telemetry writes the same files as one without.

use std::collections::VecDeque;

use actuator_node::telemetry::{ActuatorSample, ActuatorTelemetryWindow};
use controller_node::telemetry::{ParameterWatch, RateError, TelemetryWindow, TickSample};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{ActuatorTelemetry, Telemetry};

/// Windows not yet taken; beyond this the oldest go (a caller that stopped polling).
const READY_LIMIT: usize = 4096;

/// Windows not taken yet, the oldest dropped beyond [`READY_LIMIT`].
#[derive(Debug)]
struct Ready<T> {
    windows: VecDeque<T>,
    /// Windows dropped because the caller did not take them.
    dropped: u64,
}

impl<T> Ready<T> {
    fn new() -> Self {
        Ready {
            windows: VecDeque::new(),
            dropped: 0,
        }
    }

    fn push(&mut self, window: T) {
        if self.windows.len() == READY_LIMIT {
            self.windows.pop_front();
            self.dropped += 1;
        }
        self.windows.push_back(window);
    }
}

/// The controller's windows of one run.
#[derive(Debug)]
pub(super) struct ControllerTelemetry {
    window: TelemetryWindow,
    ready: Ready<Telemetry>,
    /// The law's parameters after a command or a switch, as the daemon's tick reads them.
    pub(super) watch: ParameterWatch,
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
            ready: Ready::new(),
            watch: ParameterWatch::default(),
        })
    }

    /// One tick.
    pub(super) fn push(&mut self, sample: TickSample) {
        if let Some(telemetry) = self.window.push(sample, self.ready.dropped) {
            self.ready.push(telemetry);
        }
    }

    /// The oldest window not taken yet.
    pub(super) fn poll(&mut self) -> Option<Telemetry> {
        self.ready.windows.pop_front()
    }
}

/// The actuator's windows of one run.
#[derive(Debug)]
pub(super) struct ActuatorTelemetryQueue {
    window: ActuatorTelemetryWindow,
    ready: Ready<ActuatorTelemetry>,
}

impl ActuatorTelemetryQueue {
    /// Windows for a run with step 0 at `epoch`, `rate_hz` windows per second.
    pub(super) fn new(
        epoch: RefTime,
        period: TimeDelta,
        rate_hz: f64,
    ) -> Result<ActuatorTelemetryQueue, actuator_node::telemetry::RateError> {
        Ok(ActuatorTelemetryQueue {
            window: ActuatorTelemetryWindow::new(epoch, period, rate_hz)?,
            ready: Ready::new(),
        })
    }

    /// One tick.
    pub(super) fn push(&mut self, sample: ActuatorSample) {
        if let Some(telemetry) = self.window.push(sample, self.ready.dropped) {
            self.ready.push(telemetry);
        }
    }

    /// The oldest window not taken yet.
    pub(super) fn poll(&mut self) -> Option<ActuatorTelemetry> {
        self.ready.windows.pop_front()
    }
}
