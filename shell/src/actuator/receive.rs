//! The receive thread: plans and run control from the network, stamped, decoded and handed to
//! the tick thread.
//!
//! Every datagram is stamped by the kernel on arrival (`SO_TIMESTAMPNS`), and that stamp,
//! mapped to reference time, is the plan's arrival time: `tau_ca` then measures the network,
//! not how long this thread took to be scheduled. Authentication, the run id, freshness and
//! replay are checked by the [`Codec`]; what fails is dropped and counted here, so a flood of
//! malformed or forged packets never reaches the tick thread. The queue to the tick thread is
//! bounded; when it is full the packet is dropped and counted rather than blocking the socket.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc::SyncSender;
use std::time::Duration;

use ncs_protocol::time::{LocalTime, RefTime};
use ncs_protocol::{Codec, Message, RunControl};
use ncs_runtime::clock::now_local;
use ncs_runtime::socket::UdpEndpoint;
use ncs_runtime::ticker::MappingHandle;

use crate::receive::{Flow, QueueCounters, hand_over, receive_until};

use actuator_node::command::Command;
use actuator_node::plan::Plan;

/// Arrival stamps of one packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Arrival {
    /// Kernel receive stamp (or user-space fallback), reference time.
    pub(crate) at_ref: RefTime,
    /// The same instant on this node's clock.
    pub(crate) at_local: LocalTime,
}

/// What the receive thread hands over.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Event {
    /// A control sequence, as a plan for the core.
    Plan {
        plan: Plan,
        run_id: u32,
        sent_at: RefTime,
        arrival: Arrival,
    },
    /// A run-control command.
    Command { command: Command, arrival: Arrival },
}

/// What the receive thread saw.
pub type ReceiveCounters = QueueCounters;

/// How often the thread looks at the shutdown flag while the socket is quiet.
pub(crate) const POLL: Duration = Duration::from_millis(50);

/// The core's command for a run-control message.
pub(crate) fn command_of(control: RunControl) -> Command {
    match control {
        RunControl::Start { epoch, period } => Command::Start { epoch, period },
        RunControl::Stop => Command::Stop,
        RunControl::Hold => Command::Hold,
        RunControl::EmergencyStop => Command::EmergencyStop,
        RunControl::Resume => Command::Resume,
    }
}

/// Receives until `shutdown` is set. The endpoint must have a read timeout (see [`POLL`]).
pub(crate) fn receive_loop(
    endpoint: UdpEndpoint,
    mut codec: Codec,
    time_base: MappingHandle,
    events: SyncSender<Event>,
    shutdown: Arc<AtomicBool>,
) -> ReceiveCounters {
    let span = tracing::error_span!("actuator-rx", local = ?endpoint.local_addr().ok());
    let _entered = span.enter();
    let mut counters = ReceiveCounters::default();
    receive_until(
        &endpoint,
        &time_base,
        &shutdown,
        POLL,
        &mut counters.socket_errors,
        |datagram| {
            let arrival = Arrival {
                at_ref: datagram.at_ref,
                at_local: datagram.at_local,
            };
            let accepted = match codec.decode(datagram.bytes, arrival.at_ref) {
                Ok(accepted) => accepted,
                Err(error) => {
                    tracing::debug!(%error, from = %datagram.from, "Dropped packet");
                    return Flow::Continue;
                }
            };
            let event = match accepted.message {
                Message::ControlSequence(sequence) => Event::Plan {
                    plan: Plan {
                        computed_at: sequence.computed_at,
                        first_step: sequence.first_step,
                        m: usize::from(sequence.inputs_per_step),
                        inputs: sequence.inputs,
                    },
                    run_id: accepted.header.run_id,
                    sent_at: accepted.header.timestamp,
                    arrival,
                },
                Message::RunControl(control) => Event::Command {
                    command: command_of(control),
                    arrival,
                },
                other => {
                    counters.unexpected_kind += 1;
                    tracing::debug!(kind = ?other.kind(), "Dropped packet of unexpected kind");
                    return Flow::Continue;
                }
            };
            hand_over(&events, event, &mut counters.queue_full)
        },
    );
    counters.decode = *codec.counters();
    counters
}

/// How long after its arrival a packet was handed over (for the rx-to-core statistic).
pub(crate) fn since(arrival: &Arrival) -> ncs_protocol::time::TimeDelta {
    now_local() - arrival.at_local
}
