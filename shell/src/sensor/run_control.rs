//! The receive thread: run-control packets from the supervisor, handed to the node on arrival.
//!
//! The sensor only listens for run control (`Start`, `Stop`, ...). Each datagram is stamped on
//! arrival (kernel timestamp, mapped to reference time) and handed to
//! [`SensorNode::handle_datagram`] here, in this thread, so that decoding, authenticating and
//! counting a flood of garbage costs the 1 kHz tick thread nothing but a lock held for one
//! decode. The node sits behind a mutex shared with the tick thread; a command the node
//! applied is also signalled to the tick thread, which waits for `Start` on that signal and
//! looks at the node's run state at every tick. Each command's acknowledgement goes back at
//! once to the address it came from.

use std::sync::atomic::AtomicBool;
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use ncs_runtime::socket::UdpEndpoint;
use ncs_runtime::ticker::MappingHandle;

use crate::receive::{Flow, receive_until, send_run_control_ack};

use sensor_node::node::{Handled, RunState, SensorNode};

/// What the receive thread saw besides what the node counts (the codec's drops, the packets
/// of another kind): `decode` and `unexpected-kind` come from the node, `queue-full` stays 0
/// (commands are applied by the node on arrival; no packet waits in a queue).
pub type ReceiveCounters = crate::receive::QueueCounters;

/// How often the thread looks at the shutdown flag while the socket is quiet.
pub(crate) const POLL: Duration = Duration::from_millis(50);

/// Locks the node. A holder that panicked (impossible with `panic = "abort"`) cannot leave it
/// half-updated in a way a lock could detect anyway.
pub(crate) fn lock(node: &Mutex<SensorNode>) -> MutexGuard<'_, SensorNode> {
    node.lock().unwrap_or_else(|e| e.into_inner())
}

/// Receives until `shutdown` is set; returns the socket errors. The endpoint must have a read
/// timeout (see [`POLL`]).
pub(crate) fn receive_loop(
    endpoint: UdpEndpoint,
    node: Arc<Mutex<SensorNode>>,
    time_base: MappingHandle,
    commands: SyncSender<RunState>,
    shutdown: Arc<AtomicBool>,
) -> u64 {
    let span = tracing::error_span!("sensor-rx", local = ?endpoint.local_addr().ok());
    let _entered = span.enter();
    let mut socket_errors = 0;
    let mut ack = [0u8; ncs_protocol::BUFFER_LEN];
    receive_until(
        &endpoint,
        &time_base,
        &shutdown,
        POLL,
        &mut socket_errors,
        |datagram| {
            let (handled, encoded) = {
                let mut node = lock(&node);
                let handled = node.handle_datagram(datagram.at_ref, datagram.bytes);
                (
                    handled,
                    node.poll_run_control_ack(datagram.at_ref, &mut ack),
                )
            };
            // Logged when it cannot be sent; the supervisor retransmits.
            let _ = send_run_control_ack(&endpoint, datagram.from, &ack, encoded);
            match handled {
                // A full queue already holds a state change for the tick thread to see.
                Ok(Handled::Command { state, .. }) => match commands.try_send(state) {
                    Ok(()) | Err(TrySendError::Full(_)) => Flow::Continue,
                    Err(TrySendError::Disconnected(_)) => Flow::Stop,
                },
                Ok(_) => Flow::Continue,
                Err(error) => {
                    tracing::debug!(%error, from = %datagram.from, "Dropped packet");
                    Flow::Continue
                }
            }
        },
    );
    socket_errors
}
