//! Supervisory commands: what the node does with a [`Command`] and what it answers.
//!
//! A command (a parameter, the control mode, the law, the set-points, a gain set, a re-arm)
//! comes from one of two senders and may arrive several times: the sender retransmits until
//! it gets the [`CommandAck`]. The node applies the first copy and answers every copy with the
//! same acknowledgement; [`CommandLog`] keeps the acknowledgements of the most recent ids per
//! sender (a bounded number, so a flood of ids cannot grow the node) for that. A command
//! applied during the run is in force from the next tick, which the acknowledgement names.
//!
//! Who may send what ([`permitted_from`]): the run supervisor (`node_id::SUPERVISOR`, the web
//! service and `ncs send`) every command; the supervisor node (`node_id::SUPERVISION`, the
//! remote supervision of thesis Fig. 7.3) only what supervision decides: gain sets
//! (`SetGains`) and the servo's MRFC switch (`SetParameter` of `mrfc` or `mrfc[i]`). Anything
//! else from it is refused, counted and acknowledged as refused. The codec's routes already
//! refuse a command from any other sender.

use std::collections::VecDeque;

use ncs_protocol::{CommandAck, CommandAction, CommandOutcome, node_id};

use crate::config::StrategyKind;

/// How many recent command ids the node remembers (the sender retransmits for well under a
/// second, a few commands a second at most).
pub const REMEMBERED_COMMANDS: usize = 64;

/// Acknowledgements waiting to be sent, at most (a burst of commands between two polls).
pub const PENDING_ACKS: usize = 16;

/// Every strategy, to look a [`ncs_protocol::CommandAction::SetLaw`] name up.
pub const STRATEGIES: [StrategyKind; 6] = [
    StrategyKind::GpcNcs,
    StrategyKind::GpcLocal,
    StrategyKind::Pid,
    StrategyKind::Mpc,
    StrategyKind::Hinf,
    StrategyKind::Servo,
];

/// The strategy named `name` as the experiment file writes it, or the refusal.
pub fn strategy_named(name: &str) -> Result<StrategyKind, String> {
    STRATEGIES
        .into_iter()
        .find(|s| s.as_str() == name)
        .ok_or_else(|| {
            let known: Vec<&str> = STRATEGIES.iter().map(|s| s.as_str()).collect();
            format!("no strategy {name:?}: expected one of {}", known.join(", "))
        })
}

/// Whether node `from` may send `action`, or the refusal (see the module docs).
pub fn permitted_from(from: u16, action: &CommandAction) -> Result<(), String> {
    if from != node_id::SUPERVISION {
        return Ok(());
    }
    match action {
        CommandAction::SetGains { .. } => Ok(()),
        CommandAction::SetParameter { name, .. } if is_mrfc_switch(name) => Ok(()),
        other => Err(format!(
            "{} from the supervisor node: it may send gain sets and mrfc[i] only",
            other.name()
        )),
    }
}

/// `mrfc` or `mrfc[i]`.
fn is_mrfc_switch(name: &str) -> bool {
    name == "mrfc"
        || name
            .strip_prefix("mrfc[")
            .and_then(|rest| rest.strip_suffix(']'))
            .is_some_and(|i| !i.is_empty() && i.bytes().all(|b| b.is_ascii_digit()))
}

/// The acknowledgements of the most recent commands, by sender and id (each sender numbers
/// its own commands).
#[derive(Debug, Default)]
pub struct CommandLog {
    recent: VecDeque<(u16, CommandAck)>,
}

impl CommandLog {
    /// The acknowledgement of `from`'s command `id`, if it is among the recent ones.
    pub fn find(&self, from: u16, id: u32) -> Option<&CommandAck> {
        self.recent
            .iter()
            .find(|(sender, ack)| *sender == from && ack.id == id)
            .map(|(_, ack)| ack)
    }

    /// Remembers `from`'s `ack`, forgetting the oldest beyond [`REMEMBERED_COMMANDS`].
    pub fn record(&mut self, from: u16, ack: CommandAck) {
        if self.recent.len() == REMEMBERED_COMMANDS {
            self.recent.pop_front();
        }
        self.recent.push_back((from, ack));
    }
}

/// Builds the acknowledgement of command `id` from the result of applying it.
pub fn acknowledgement(
    id: u32,
    effective_tick: Option<u64>,
    result: Result<(), String>,
) -> CommandAck {
    match result {
        Ok(()) => CommandAck {
            id,
            effective_tick,
            outcome: CommandOutcome::Applied,
        },
        Err(reason) => CommandAck {
            id,
            effective_tick: None,
            outcome: CommandOutcome::refused(reason),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_log_keeps_the_most_recent_ids() {
        let mut log = CommandLog::default();
        let web = node_id::SUPERVISOR;
        for id in 0..(REMEMBERED_COMMANDS as u32 + 1) {
            log.record(web, acknowledgement(id, Some(u64::from(id)), Ok(())));
        }
        assert!(log.find(web, 0).is_none());
        assert_eq!(log.find(web, 1).map(|a| a.effective_tick), Some(Some(1)));
        assert!(log.find(web, REMEMBERED_COMMANDS as u32).is_some());
        // Another sender's id 1 is another command.
        assert!(log.find(node_id::SUPERVISION, 1).is_none());
    }

    #[test]
    fn the_supervisor_node_may_send_gain_sets_and_mrfc_switches_only() {
        let node = node_id::SUPERVISION;
        let gains = CommandAction::SetGains {
            channel: 0,
            kp: 1.0,
            ki: 0.1,
            kd: 2.0,
        };
        let set = |name: &str| CommandAction::SetParameter {
            name: name.into(),
            value: 1.0,
        };
        assert_eq!(permitted_from(node, &gains), Ok(()));
        assert_eq!(permitted_from(node, &set("mrfc")), Ok(()));
        assert_eq!(permitted_from(node, &set("mrfc[1]")), Ok(()));
        for refused in [
            set("kp"),
            set("mrfc[]"),
            set("mrfc[x]"),
            CommandAction::SetControlMode { mode: 0 },
            CommandAction::Rearm,
            CommandAction::SetLaw {
                strategy: "pid".into(),
            },
        ] {
            let e = permitted_from(node, &refused).unwrap_err();
            assert!(e.contains("supervisor node"), "{e}");
        }
        assert_eq!(
            permitted_from(node_id::SUPERVISOR, &CommandAction::Rearm),
            Ok(())
        );
    }

    #[test]
    fn strategies_are_found_by_their_file_name() {
        assert_eq!(strategy_named("gpc-ncs"), Ok(StrategyKind::GpcNcs));
        assert_eq!(strategy_named("servo"), Ok(StrategyKind::Servo));
        let e = strategy_named("lqr").unwrap_err();
        assert!(e.contains("\"lqr\"") && e.contains("gpc-ncs"), "{e}");
    }
}
