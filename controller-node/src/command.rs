//! Supervisory commands: what the node does with a [`Command`] and what it answers.
//!
//! A command (a parameter, the control mode, the law, the set-points, a re-arm) comes from the
//! supervisor (the web service) and may arrive several times: the sender retransmits until
//! it gets the [`CommandAck`]. The node applies the first copy and answers every copy with the
//! same acknowledgement; [`CommandLog`] keeps the acknowledgements of the most recent ids
//! (a bounded number, so a flood of ids cannot grow the node) for that. A command applied
//! during the run is in force from the next tick, which the acknowledgement names.

use std::collections::VecDeque;

use ncs_protocol::{CommandAck, CommandOutcome};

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

/// The acknowledgements of the most recent commands, by id.
#[derive(Debug, Default)]
pub struct CommandLog {
    recent: VecDeque<CommandAck>,
}

impl CommandLog {
    /// The acknowledgement of command `id`, if it is among the recent ones.
    pub fn find(&self, id: u32) -> Option<&CommandAck> {
        self.recent.iter().find(|ack| ack.id == id)
    }

    /// Remembers `ack`, forgetting the oldest beyond [`REMEMBERED_COMMANDS`].
    pub fn record(&mut self, ack: CommandAck) {
        if self.recent.len() == REMEMBERED_COMMANDS {
            self.recent.pop_front();
        }
        self.recent.push_back(ack);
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
        for id in 0..(REMEMBERED_COMMANDS as u32 + 1) {
            log.record(acknowledgement(id, Some(u64::from(id)), Ok(())));
        }
        assert!(log.find(0).is_none());
        assert_eq!(log.find(1).map(|a| a.effective_tick), Some(Some(1)));
        assert!(log.find(REMEMBERED_COMMANDS as u32).is_some());
    }

    #[test]
    fn strategies_are_found_by_their_file_name() {
        assert_eq!(strategy_named("gpc-ncs"), Ok(StrategyKind::GpcNcs));
        assert_eq!(strategy_named("servo"), Ok(StrategyKind::Servo));
        let e = strategy_named("lqr").unwrap_err();
        assert!(e.contains("\"lqr\"") && e.contains("gpc-ncs"), "{e}");
    }
}
