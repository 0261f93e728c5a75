//! The receive thread: plans and run control from the network, stamped on arrival and handed
//! to the node at once; what must be written to the DAQ now is queued for the tick thread.
//!
//! Every datagram is stamped by the kernel on arrival (`SO_TIMESTAMPNS`), and that stamp,
//! mapped to reference time through the node's time base, is the `now` the node sees: `tau_ca`
//! and the codec's freshness check then measure the network, not how long this thread took to
//! be scheduled. The [`ActuatorNode`] sits behind a mutex shared with the tick thread; this
//! thread decodes, authenticates and applies each datagram under that lock, so a flood of
//! malformed or forged packets costs this thread its decoding and never reaches the tick
//! thread, which waits at most for one datagram's handling to take the lock.
//!
//! What the node says must happen at once is queued for the tick thread, which owns the DAQ:
//! the safe input of a `Stop` or `EmergencyStop` (every command goes, for its row in
//! `actuator-events.csv`) and, with `apply = "on-arrival"`, the input a newest plan brought.
//! The item is queued while the lock is still held, so the tick thread, which takes the queue's
//! items under the same lock just before each tick, writes an input applied before a tick
//! before that tick's own write, never after it. The queue is bounded; when it is full the
//! item is dropped and counted rather than blocking the socket (the node has applied it all
//! the same, and the next tick writes what the node holds).
//!
//! A run-control command's acknowledgement goes back at once, from this socket, to the
//! address the command came from.
//!
//! Once the tick thread has ended the run it raises `run_over` (under the lock); this thread
//! then stops without handing anything more to the node, so the state the stats file reports
//! is the one the run ended in.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use ncs_protocol::time::LocalTime;
use ncs_runtime::clock::now_local;
use ncs_runtime::socket::UdpEndpoint;
use ncs_runtime::ticker::{LatenessHistogram, MappingHandle};

use crate::receive::{Flow, hand_over, receive_until, send_run_control_ack};

use actuator_node::node::{ActuatorNode, DropReason, Handled};
use actuator_node::record::{ArrivalRecord, EventRecord};

/// What the receive thread hands to the tick thread: something to write to the DAQ at once
/// and trace, with its arrival on this node's clock (for the write's latency).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Immediate {
    /// A run-control command the node handled (accepted or refused).
    Command {
        event: EventRecord,
        at_local: LocalTime,
    },
    /// A plan's input applied on arrival (`apply = "on-arrival"`).
    Arrival {
        record: ArrivalRecord,
        at_local: LocalTime,
    },
}

/// What the receive thread measured and counted besides what the node counts, returned when
/// it ends.
#[derive(Debug, Clone, Default)]
pub(crate) struct ReceiveThreadCounters {
    /// Items dropped because the tick thread's queue was full.
    pub(crate) queue_full: u64,
    /// Socket errors other than timeouts.
    pub(crate) socket_errors: u64,
    /// From a plan's arrival (kernel stamp) to its hand-over to the node.
    pub(crate) rx_to_core: LatenessHistogram,
}

/// How often the thread looks at the shutdown flag while the socket is quiet.
pub(crate) const POLL: Duration = Duration::from_millis(50);

/// Locks the node. A holder that panicked (impossible with `panic = "abort"`) cannot leave it
/// half-updated in a way a lock could detect anyway.
pub(crate) fn lock(node: &Mutex<ActuatorNode>) -> MutexGuard<'_, ActuatorNode> {
    node.lock().unwrap_or_else(|e| e.into_inner())
}

/// Receives until `shutdown` is set or the run is over. The endpoint must have a read timeout
/// (see [`POLL`]).
pub(crate) fn receive_loop(
    endpoint: UdpEndpoint,
    node: Arc<Mutex<ActuatorNode>>,
    time_base: MappingHandle,
    queue: SyncSender<Immediate>,
    run_over: Arc<AtomicBool>,
    shutdown: Arc<AtomicBool>,
) -> ReceiveThreadCounters {
    let span = tracing::error_span!("actuator-rx", local = ?endpoint.local_addr().ok());
    let _entered = span.enter();
    let mut counters = ReceiveThreadCounters::default();
    let ReceiveThreadCounters {
        queue_full,
        socket_errors,
        rx_to_core,
    } = &mut counters;
    let mut ack = [0u8; ncs_protocol::BUFFER_LEN];
    receive_until(
        &endpoint,
        &time_base,
        &shutdown,
        POLL,
        socket_errors,
        |datagram| {
            let mut node = lock(&node);
            if run_over.load(Ordering::Relaxed) {
                return Flow::Stop;
            }
            let handed_over = now_local() - datagram.at_local;
            let at_local = datagram.at_local;
            let handled = node.handle_datagram(datagram.at_ref, datagram.bytes);
            let encoded = node.poll_run_control_ack(datagram.at_ref, &mut ack);
            // Logged when it cannot be sent; the supervisor retransmits.
            let _ = send_run_control_ack(&endpoint, datagram.from, &ack, encoded);
            // The item is queued before the lock is released (see the module docs).
            match handled {
                Ok(Handled::Plan { applied_now, .. }) => {
                    rx_to_core.record(handed_over);
                    match applied_now {
                        Some(record) => {
                            hand_over(&queue, Immediate::Arrival { record, at_local }, queue_full)
                        }
                        None => Flow::Continue,
                    }
                }
                Ok(Handled::Command(event)) => {
                    hand_over(&queue, Immediate::Command { event, at_local }, queue_full)
                }
                Err(error @ DropReason::Plan(_)) => {
                    rx_to_core.record(handed_over);
                    tracing::debug!(%error, "Plan refused");
                    Flow::Continue
                }
                Err(error) => {
                    tracing::debug!(%error, from = %datagram.from, "Dropped packet");
                    Flow::Continue
                }
            }
        },
    );
    counters
}
