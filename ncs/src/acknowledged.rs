//! What `ncs start` and `ncs send` make of the nodes' answers.
//!
//! Every node answers each copy of a run-control command it authenticated with a
//! `RunControlAck` (its state after the command, applied or refused with the reason). Both
//! commands send with [`ncs_shell::run_control::RunControlSender::send_acknowledged`] (a
//! copy, then another every `--spacing` to a node that has not answered, `--repeat` at most,
//! then up to five more 100 ms apart), and then say what came back: in the JSON
//! report (`nodes`, one object per node) and in the exit code: 0 when every node applied it, 1
//! when a node refused it (a negative answer, not an error of the command), 69 when a node did
//! not answer. `--no-wait` sends the copies and waits for nothing, as for nodes that do not
//! answer.

use std::time::Duration;

use ncs_protocol::time::TimeDelta;
use ncs_protocol::{EncodeError, Message, RunControl};
use ncs_shell::exit::EXIT_UNAVAILABLE;
use ncs_shell::run_control::{Answers, Delivery, Retransmit, RunControlSender};

/// Copies to one address in one invocation at most: the callers' sequence numbers leave room
/// for 16.
const MAX_COPIES: u32 = 16;

/// Time between the later copies to a node that has not answered.
const RETRY_EVERY: Duration = Duration::from_millis(100);

/// Later copies at most, within [`MAX_COPIES`] in all.
const RETRIES: u32 = 5;

/// The later copies after `repeat` first ones: every 100 ms, at most 5, never more than 16
/// copies in all.
pub fn retransmit(repeat: u32) -> Retransmit {
    Retransmit {
        every: RETRY_EVERY,
        tries: MAX_COPIES.saturating_sub(repeat).min(RETRIES),
    }
}

/// Sends `command` with `sender`: with `wait`, until every node has answered (or the
/// retransmissions are spent), each target named by `names`, and returns the answers too;
/// without, `repeat` copies `spacing` apart and no answers.
pub fn send(
    sender: &mut RunControlSender,
    command: RunControl,
    repeat: u32,
    spacing: TimeDelta,
    wait: bool,
    names: &[String],
) -> Result<(Delivery, Option<Answers>), EncodeError> {
    if !wait {
        let delivery = sender.send(&Message::RunControl(command), repeat, spacing)?;
        return Ok((delivery, None));
    }
    let acknowledged = sender.send_acknowledged(command, repeat, spacing, retransmit(repeat))?;
    let answers = acknowledged.answers(|i| names.get(i).cloned().unwrap_or_else(|| "?".into()));
    Ok((acknowledged.delivery, Some(answers)))
}

/// Adds the answers to a command's JSON report: `acknowledged` (every node answered) and
/// `nodes`.
pub fn report(report: &mut serde_json::Value, answers: Option<&Answers>) {
    if let Some(answers) = answers {
        report["acknowledged"] = answers.silent.is_empty().into();
        report["nodes"] = answers.nodes.clone().into();
    }
}

/// The exit code of `answers` to `command`, with a line on stderr for each node that did not
/// answer or refused.
pub fn exit_code(tool: &str, command: &str, answers: &Answers) -> u8 {
    for node in &answers.silent {
        eprintln!("{tool}: no acknowledgement of {command} from {node}");
    }
    for refusal in &answers.refused {
        eprintln!("{tool}: {command} refused by {refusal}");
    }
    if !answers.silent.is_empty() {
        EXIT_UNAVAILABLE
    } else if !answers.refused.is_empty() {
        1
    } else {
        0
    }
}

/// A stand-in node for the commands' tests: it answers every run-control copy it can decode
/// with an acknowledgement (applied, or refused with `refuse`) and records the copies.
#[cfg(test)]
pub(crate) mod answering {
    use std::net::{SocketAddr, UdpSocket};
    use std::thread::JoinHandle;
    use std::time::Duration;

    use ncs_protocol::time::RefTime;
    use ncs_protocol::wire::{Header, MessageKind};
    use ncs_protocol::{
        BUFFER_LEN, Codec, CodecConfig, CommandOutcome, Message, NodeRunState, RunControlAck,
        node_id,
    };
    use ncs_runtime::clock::now_local;

    /// Node `node` of run `run_id` on a loopback port; ends after 1 s without a datagram and
    /// returns what it received. With `answer = false` it never answers.
    pub fn node(
        node: u16,
        run_id: u32,
        answer: bool,
        refuse: Option<&'static str>,
    ) -> (SocketAddr, JoinHandle<Vec<(Header, Message)>>) {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_secs(1)))
            .unwrap();
        let address = socket.local_addr().unwrap();
        let thread = std::thread::spawn(move || {
            let mut codec = Codec::new(
                CodecConfig::new(node, run_id)
                    .accepting(MessageKind::RunControl, node_id::SUPERVISOR)
                    .sending(MessageKind::RunControlAck, node_id::SUPERVISOR),
            );
            let mut got = Vec::new();
            let mut buf = [0u8; BUFFER_LEN];
            while let Ok((len, from)) = socket.recv_from(&mut buf) {
                let now = RefTime::from_nanos(now_local().as_nanos());
                let Ok(received) = codec.decode(&buf[..len], now) else {
                    continue;
                };
                got.push((received.header, received.message.clone()));
                let Message::RunControl(command) = received.message else {
                    continue;
                };
                if !answer {
                    continue;
                }
                let ack = RunControlAck {
                    seq: received.header.seq,
                    command,
                    state: NodeRunState::Running,
                    outcome: match refuse {
                        None => CommandOutcome::Applied,
                        Some(reason) => CommandOutcome::Refused {
                            reason: reason.into(),
                        },
                    },
                };
                let mut out = [0u8; BUFFER_LEN];
                let bytes = codec
                    .encode_to(
                        &Message::RunControlAck(ack),
                        node_id::SUPERVISOR,
                        now,
                        &mut out,
                    )
                    .unwrap();
                socket.send_to(bytes, from).unwrap();
            }
            got
        });
        (address, thread)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn never_more_than_sixteen_copies() {
        assert_eq!(retransmit(3).tries, 5);
        assert_eq!(retransmit(12).tries, 4);
        assert_eq!(retransmit(16).tries, 0);
    }

    #[test]
    fn silence_outranks_a_refusal() {
        let mut answers = Answers::default();
        assert_eq!(exit_code("ncs send", "Stop", &answers), 0);
        answers.refused.push("controller: not running".into());
        assert_eq!(exit_code("ncs send", "Stop", &answers), 1);
        answers.silent.push("actuator".into());
        assert_eq!(exit_code("ncs send", "Stop", &answers), EXIT_UNAVAILABLE);
    }
}
