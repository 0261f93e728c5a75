//! Run control as the supervisor sends it: one command to several nodes, in several copies.
//!
//! `ncs start` (the `Start` with the run's epoch) and `ncs send` (an operator's `Resume`,
//! `Stop`, `Hold` or `EmergencyStop`) send the same way, written once here: from the
//! supervisor's node id (`ncs_protocol::node_id::SUPERVISOR`), each packet addressed to its
//! node's id and authenticated with the run's key when there is one, `repeat` copies spaced by
//! `spacing` (every run-control command is idempotent at its receiver, so a copy costs nothing
//! and survives a lost datagram). Each target has its own codec, so that each node sees
//! consecutive sequence numbers from `initial_seq` on; the caller picks `initial_seq` so that
//! a later invocation's numbers are newer than this one's.
//!
//! Every node answers every copy it authenticated with a `RunControlAck` (the copy's sequence
//! number, the command, the node's state after it, applied or refused), sent back to this
//! sender's socket. [`RunControlSender::send_acknowledged`] sends a copy to each node, and
//! another every `spacing` to those that have not answered, up to `repeat`, then a bounded
//! number more, further apart: on a lossless path each node gets one copy and the answer comes
//! within a round trip.
//!
//! The header timestamp is this host's `CLOCK_MONOTONIC`: reference time only on the reference
//! node's host, where the supervisor must run.

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use ncs_experiment::Target;
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::wire::{Header, Packet};
use ncs_protocol::{
    BUFFER_LEN, Codec, CodecConfig, CommandOutcome, EncodeError, Key, Message, RunControl,
    RunControlAck, SeqNum, node_id,
};
use ncs_runtime::clock::now_local;

/// The supervisor's side of run control, to a fixed set of nodes.
#[derive(Debug)]
pub struct RunControlSender {
    socket: UdpSocket,
    targets: Vec<(Target, Codec)>,
}

/// What one [`RunControlSender::send`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Delivery {
    /// Datagrams handed to the kernel.
    pub sent: u32,
    /// One line per datagram that could not be sent: `ADDR: error`.
    pub failed: Vec<String>,
}

/// What one [`RunControlSender::send_acknowledged`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct AcknowledgedDelivery {
    /// The datagrams sent.
    pub delivery: Delivery,
    /// Each target's first acknowledgement of the command, in the targets' order; `None` for
    /// a node that did not answer.
    pub acks: Vec<(Target, Option<RunControlAck>)>,
}

/// The nodes' answers to one command, per node as JSON (`node`, `address`, `acknowledged`,
/// and for a node that answered its `state`, `outcome` and `reason`), with the nodes that
/// did not answer and the refusals (`node: reason`) listed apart.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Answers {
    /// One object per target, in the targets' order.
    pub nodes: Vec<serde_json::Value>,
    /// The names of the nodes that did not answer.
    pub silent: Vec<String>,
    /// `name: reason` of each node that refused the command.
    pub refused: Vec<String>,
}

impl AcknowledgedDelivery {
    /// The answers, each target named by `name(i)`.
    pub fn answers(&self, name: impl Fn(usize) -> String) -> Answers {
        let mut answers = Answers::default();
        for (i, (target, ack)) in self.acks.iter().enumerate() {
            let node = name(i);
            let address = target.address.to_string();
            let Some(ack) = ack else {
                answers.nodes.push(serde_json::json!({
                    "node": node,
                    "address": address,
                    "acknowledged": false,
                }));
                answers.silent.push(node);
                continue;
            };
            let reason = match &ack.outcome {
                CommandOutcome::Applied => None,
                CommandOutcome::Refused { reason } => {
                    answers.refused.push(format!("{node}: {reason}"));
                    Some(reason.clone())
                }
            };
            answers.nodes.push(serde_json::json!({
                "node": node,
                "address": address,
                "acknowledged": true,
                "state": ack.state.name(),
                "outcome": if reason.is_some() { "refused" } else { "applied" },
                "reason": reason,
            }));
        }
        answers
    }
}

/// How [`RunControlSender::send_acknowledged`] retransmits to the nodes that have not
/// answered after the first copies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retransmit {
    /// Time between the later copies.
    pub every: Duration,
    /// Most later copies.
    pub tries: u32,
}

impl RunControlSender {
    /// A sender for run `run_id` (tagged with `key` when given) to `targets`, numbering each
    /// target's packets from `initial_seq`.
    pub fn new(
        run_id: u32,
        key: Option<Key>,
        initial_seq: SeqNum,
        targets: &[Target],
    ) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(SocketAddr::from(([0, 0, 0, 0], 0)))?;
        let mut config =
            CodecConfig::new(node_id::SUPERVISOR, run_id).with_initial_seq(initial_seq);
        config.key = key;
        let targets = targets
            .iter()
            .map(|&target| (target, Codec::new(config.clone())))
            .collect();
        Ok(RunControlSender { socket, targets })
    }

    /// Sends `message` to every target, `repeat` times, `spacing` apart. A datagram the kernel
    /// refuses is logged and listed in the result; a message that cannot be encoded is an error.
    pub fn send(
        &mut self,
        message: &Message,
        repeat: u32,
        spacing: TimeDelta,
    ) -> Result<Delivery, EncodeError> {
        let mut buf = [0u8; BUFFER_LEN];
        let mut delivery = Delivery::default();
        for copy in 0..repeat {
            if copy > 0 {
                std::thread::sleep(Duration::from_nanos(spacing.as_nanos().max(0) as u64));
            }
            for (target, codec) in &mut self.targets {
                let now = RefTime::from_nanos(now_local().as_nanos());
                let bytes = codec.encode_to(message, target.node, now, &mut buf)?;
                match self.socket.send_to(bytes, target.address) {
                    Ok(_) => delivery.sent += 1,
                    Err(error) => {
                        tracing::warn!(%error, address = %target.address, "Could not send run control");
                        delivery.failed.push(format!("{}: {error}", target.address));
                    }
                }
            }
        }
        Ok(delivery)
    }

    /// Sends `command` to every target and collects each node's acknowledgement: a copy to
    /// each, then another every `spacing` to each node that has not answered yet, `repeat`
    /// copies at most, then up to `retransmit.tries` more, `retransmit.every` apart; it returns
    /// as soon as every node has answered. An answer counts when it
    /// passes the target's codec (the run's key, the supervisor as destination, freshness,
    /// replay), comes from that node's id, and names this command and one of the copies sent
    /// to it; anything else that arrives is dropped. Blocks for at most
    /// `(repeat - 1) * spacing + retransmit.tries * retransmit.every` and a last `spacing`.
    pub fn send_acknowledged(
        &mut self,
        command: RunControl,
        repeat: u32,
        spacing: TimeDelta,
        retransmit: Retransmit,
    ) -> Result<AcknowledgedDelivery, EncodeError> {
        let message = Message::RunControl(command);
        let spacing = Duration::from_nanos(spacing.as_nanos().max(0) as u64);
        let mut buf = [0u8; BUFFER_LEN];
        let mut delivery = Delivery::default();
        let mut sent: Vec<Vec<SeqNum>> = vec![Vec::new(); self.targets.len()];
        let mut acks: Vec<Option<RunControlAck>> = vec![None; self.targets.len()];
        let copies = repeat.max(1) + retransmit.tries;
        for copy in 0..copies {
            let retry = copy >= repeat.max(1);
            if acks.iter().all(Option::is_some) {
                break;
            }
            for (i, (target, codec)) in self.targets.iter_mut().enumerate() {
                if acks[i].is_some() {
                    continue;
                }
                let now = RefTime::from_nanos(now_local().as_nanos());
                let seq = codec.next_seq();
                let bytes = codec.encode_to(&message, target.node, now, &mut buf)?;
                match self.socket.send_to(bytes, target.address) {
                    Ok(_) => {
                        delivery.sent += 1;
                        sent[i].push(seq);
                    }
                    Err(error) => {
                        tracing::warn!(%error, address = %target.address, "Could not send run control");
                        delivery.failed.push(format!("{}: {error}", target.address));
                    }
                }
            }
            let wait = if retry { retransmit.every } else { spacing };
            let until = std::time::Instant::now() + wait;
            self.collect_acks(command, &sent, &mut acks, until);
        }
        let acks = self
            .targets
            .iter()
            .map(|(target, _)| *target)
            .zip(acks)
            .collect();
        Ok(AcknowledgedDelivery { delivery, acks })
    }

    /// Takes acknowledgements until `until` or until every target has answered.
    fn collect_acks(
        &mut self,
        command: RunControl,
        sent: &[Vec<SeqNum>],
        acks: &mut [Option<RunControlAck>],
        until: std::time::Instant,
    ) {
        let mut buf = [0u8; BUFFER_LEN];
        while acks.iter().any(Option::is_none) {
            let left = until.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() || self.socket.set_read_timeout(Some(left)).is_err() {
                return;
            }
            let Ok((len, from)) = self.socket.recv_from(&mut buf) else {
                return;
            };
            let bytes = &buf[..len];
            let Some(sender) = Packet::new_checked(bytes)
                .and_then(|packet| Header::parse(&packet))
                .ok()
                .map(|header| header.sender)
            else {
                tracing::debug!(%from, "Dropped a datagram that is not a packet");
                continue;
            };
            let Some(i) = self
                .targets
                .iter()
                .position(|(target, _)| target.node == sender)
            else {
                tracing::debug!(%from, sender, "Dropped a packet from a node not commanded");
                continue;
            };
            let now = RefTime::from_nanos(now_local().as_nanos());
            match self.targets[i].1.decode(bytes, now) {
                Ok(received) => match received.message {
                    Message::RunControlAck(ack)
                        if ack.command == command && sent[i].contains(&ack.seq) =>
                    {
                        if acks[i].is_none() {
                            acks[i] = Some(ack);
                        }
                    }
                    other => {
                        tracing::debug!(kind = %other.kind(), %from, "Not an awaited acknowledgement")
                    }
                },
                Err(error) => {
                    tracing::debug!(%error, %from, "Dropped packet on the run-control link")
                }
            }
        }
    }
}
