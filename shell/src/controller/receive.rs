//! The receive thread: sensor samples, actuator reports and run control from the network,
//! stamped on arrival and handed to the node core at once.
//!
//! Every datagram is stamped by the kernel on arrival (`SO_TIMESTAMPNS`), and that stamp,
//! mapped to reference time through the node's time base, is the `now` the core sees: the
//! freshness check and the future-sample check then measure the network, not how long this
//! thread took to be scheduled. The core sits behind a mutex shared with the tick thread: a
//! sample that arrives while a tick computes waits a few microseconds and is used from the
//! next tick, exactly as if it had arrived just after the tick. Run-control commands that the
//! core accepted are also signalled to the tick thread, which waits for `Start` on that signal.
//! A supervisory command's acknowledgement, and a run-control command's, go back at once, from this socket, to the address
//! the command came from, tagged by the core's codec like every packet.

use std::sync::atomic::AtomicBool;
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use ncs_runtime::socket::UdpEndpoint;
use ncs_runtime::ticker::MappingHandle;
use serde::Serialize;

use ncs_protocol::BUFFER_LEN;

use crate::receive::{Datagram, Flow, receive_until, send_run_control_ack};

use controller_node::node::{ControllerNode, Handled, RunState};

/// What the receive thread saw besides what the core counts, returned when it ends.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct ReceiveCounters {
    /// Datagrams received.
    pub datagrams: u64,
    /// Datagrams longer than the receive buffer (dropped: no packet of ours is that long).
    pub truncated: u64,
    /// Socket errors other than timeouts.
    pub socket_errors: u64,
    /// Command and run-control acknowledgements sent.
    pub acks_sent: u64,
    /// Command and run-control acknowledgements that could not be encoded or sent.
    pub acks_failed: u64,
}

/// How often the thread looks at the shutdown flag while the socket is quiet.
pub(crate) const POLL: Duration = Duration::from_millis(20);

/// Locks the core. A holder that panicked (impossible with `panic = "abort"`) cannot leave it
/// half-updated in a way a lock could detect anyway.
pub(crate) fn lock(node: &Mutex<ControllerNode>) -> MutexGuard<'_, ControllerNode> {
    node.lock().unwrap_or_else(|e| e.into_inner())
}

/// Receives until `shutdown` is set. The endpoint must have a read timeout (see [`POLL`]).
pub(crate) fn receive_loop(
    endpoint: UdpEndpoint,
    node: Arc<Mutex<ControllerNode>>,
    time_base: MappingHandle,
    commands: SyncSender<RunState>,
    shutdown: Arc<AtomicBool>,
) -> ReceiveCounters {
    let mut counters = ReceiveCounters::default();
    let mut ack = [0u8; BUFFER_LEN];
    receive_until(
        &endpoint,
        &time_base,
        &shutdown,
        POLL,
        &mut counters.socket_errors,
        |datagram| {
            counters.datagrams += 1;
            if datagram.truncated {
                counters.truncated += 1;
                return Flow::Continue;
            }
            let handled = lock(&node).handle_datagram(datagram.at_ref, datagram.bytes);
            let encoded = lock(&node).poll_run_control_ack(datagram.at_ref, &mut ack);
            match send_run_control_ack(&endpoint, datagram.from, &ack, encoded) {
                Some(true) => counters.acks_sent += 1,
                Some(false) => counters.acks_failed += 1,
                None => {}
            }
            if matches!(handled, Ok(Handled::Supervisory { .. })) {
                send_acks(
                    &endpoint,
                    &node,
                    &datagram,
                    &mut ack,
                    (&mut counters.acks_sent, &mut counters.acks_failed),
                );
            }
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
    counters
}

/// Sends every acknowledgement the core has waiting to the sender of `datagram`.
fn send_acks(
    endpoint: &UdpEndpoint,
    node: &Mutex<ControllerNode>,
    datagram: &Datagram<'_>,
    buf: &mut [u8],
    (sent, failed): (&mut u64, &mut u64),
) {
    loop {
        let encoded = lock(node).poll_command_ack(datagram.at_ref, buf);
        match encoded {
            None => return,
            Some(Ok(len)) => match endpoint.send_to(&buf[..len], datagram.from) {
                Ok(_) => *sent += 1,
                Err(error) => {
                    *failed += 1;
                    tracing::warn!(%error, to = %datagram.from, "Command acknowledgement not sent");
                }
            },
            Some(Err(error)) => {
                *failed += 1;
                tracing::warn!(%error, "Command acknowledgement not encoded");
            }
        }
    }
}
