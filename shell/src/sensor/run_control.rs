//! The receive thread: run-control packets from the supervisor, decoded and handed over.
//!
//! The sensor only listens for run control (`Start`, `Stop`, ...); everything else that
//! arrives on its socket is dropped and counted. Decoding happens here, not in the tick thread,
//! so that a flood of garbage costs the 1 kHz loop nothing but a channel that stays empty.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::SyncSender;
use std::time::Duration;

use ncs_protocol::time::RefTime;
use ncs_protocol::{Codec, Message, RunControl};
use ncs_runtime::socket::UdpEndpoint;
use ncs_runtime::ticker::MappingHandle;

use crate::receive::{Flow, QueueCounters, hand_over, receive_until};

/// A run-control command, with its arrival time in reference time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ControlEvent {
    pub(crate) command: RunControl,
    pub(crate) received_at: RefTime,
}

/// What the receive thread saw (a run-control command the node does not take is an
/// `unexpected-kind`).
pub type ReceiveCounters = QueueCounters;

/// How often the thread looks at the shutdown flag while the socket is quiet.
pub(crate) const POLL: Duration = Duration::from_millis(50);

/// Receives until `shutdown` is set. The endpoint must have a read timeout (see [`POLL`]).
pub(crate) fn receive_loop(
    endpoint: UdpEndpoint,
    mut codec: Codec,
    time_base: MappingHandle,
    events: SyncSender<ControlEvent>,
    shutdown: Arc<AtomicBool>,
) -> ReceiveCounters {
    let span = tracing::error_span!("sensor-rx", local = ?endpoint.local_addr().ok());
    let _entered = span.enter();
    let mut counters = ReceiveCounters::default();
    receive_until(
        &endpoint,
        &time_base,
        &shutdown,
        POLL,
        &mut counters.socket_errors,
        |datagram| {
            let message = match codec.decode(datagram.bytes, datagram.at_ref) {
                Ok(accepted) => accepted.message,
                Err(error) => {
                    tracing::debug!(%error, from = %datagram.from, "Dropped packet");
                    return Flow::Continue;
                }
            };
            match message {
                Message::RunControl(command) => {
                    let event = ControlEvent {
                        command,
                        received_at: datagram.at_ref,
                    };
                    hand_over(&events, event, &mut counters.queue_full)
                }
                other => {
                    counters.unexpected_kind += 1;
                    tracing::debug!(kind = ?other.kind(), "Dropped packet of unexpected kind");
                    Flow::Continue
                }
            }
        },
    );
    counters.decode = *codec.counters();
    counters
}
