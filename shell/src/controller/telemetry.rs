//! The controller's live telemetry: its [`TelemetryWindow`] on the node's telemetry thread
//! ([`crate::telemetry`]), which never holds up a tick.

use controller_node::telemetry::{TelemetryWindow, TickSample};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::MessageKind;
use ncs_protocol::{CodecConfig, Message};
use ncs_runtime::ticker::MappingHandle;

pub use crate::telemetry::{DEFAULT_RATE_HZ, TelemetryCounters, TelemetryError, TelemetryTarget};

/// The tick thread's end of the controller's telemetry.
pub type TelemetrySender = crate::telemetry::TelemetrySender<TickSample>;

/// The controller's windows.
struct Windows(TelemetryWindow);

impl crate::telemetry::Windowing for Windows {
    type Sample = TickSample;
    const KIND: MessageKind = MessageKind::Telemetry;

    fn push(&mut self, sample: TickSample, dropped: u64) -> Option<Message> {
        self.0.push(sample, dropped).map(Message::Telemetry)
    }
}

/// Starts the controller's telemetry thread for a run with step 0 at `epoch` and period
/// `period`; `codec` is the node's (id, run, key).
pub fn start(
    target: TelemetryTarget,
    codec: CodecConfig,
    epoch: RefTime,
    period: TimeDelta,
    mapping: MappingHandle,
) -> Result<TelemetrySender, TelemetryError> {
    let window = TelemetryWindow::new(epoch, period, target.rate_hz)
        .map_err(|e| TelemetryError::Rate(e.to_string()))?;
    TelemetrySender::start(
        "controller-telemetry",
        target,
        codec,
        Windows(window),
        mapping,
    )
}
