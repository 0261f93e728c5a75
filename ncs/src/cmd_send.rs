//! `ncs send`: send one operator command (`Resume`, `Stop`, `Hold`, `EmergencyStop`) to
//! running nodes.
//!
//! The actuator latches its safe state (a watchdog trip, an emergency stop) until an explicit
//! `Resume`: this is how an operator gives it. The packet is the same run-control message the
//! supervisor (`ncs start`) sends, from the same sender id, authenticated with the
//! experiment's key when it has one and carrying the file's run id, so the nodes accept it
//! exactly as they accept the Start.
//!
//! Each address gets the command again (every `--spacing`, `--repeat` copies at most) until
//! its node answers, all the copies with `--no-wait`: every one of these commands is
//! idempotent at the receiver (a second `Resume` in `Running` does
//! nothing, a second `Stop` leaves it stopped), so repeating costs nothing and survives a
//! lost datagram. Each node answers with its run-control acknowledgement, and the command
//! waits for them ([`crate::acknowledged`]: the report lists every node's state and outcome;
//! exit 1 when a node refused, 69 when one did not answer; `--no-wait` waits for nothing).
//! The header timestamp is this host's `CLOCK_MONOTONIC`, so like `ncs start`
//! this must run on the reference node's host (a timestamp off by more than the receivers'
//! freshness bound, one second, is refused as stale).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use ncs_experiment::{EXIT_CONFIG, Experiment, NodeAddress, Target};
use ncs_protocol::time::TimeDelta;
use ncs_protocol::{Key, RunControl, SeqNum};
use ncs_runtime::clock::now_realtime_ns;
use ncs_shell::run_control::{Answers, RunControlSender};

/// The operator commands `ncs send` can give.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Operator {
    /// Leave Hold or a latched safe state (watchdog trip, emergency stop); re-arm the servo's
    /// latched safety fallback once its latch time has passed.
    Resume,
    /// End the run: stop ticking, outputs to the safe state.
    Stop,
    /// Keep ticking, freeze at the last applied input.
    Hold,
    /// Safe state at once, latched until `resume`.
    EmergencyStop,
}

impl Operator {
    /// The run-control message.
    pub fn message(self) -> RunControl {
        match self {
            Operator::Resume => RunControl::Resume,
            Operator::Stop => RunControl::Stop,
            Operator::Hold => RunControl::Hold,
            Operator::EmergencyStop => RunControl::EmergencyStop,
        }
    }
}

/// Arguments of `ncs send`.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Run this on the reference node's host ([clock] reference): packets are \
    stamped with this host's CLOCK_MONOTONIC, which is reference time only there."
)]
pub struct SendArgs {
    /// The command.
    #[arg(value_enum)]
    pub command: Operator,
    /// Experiment file (run id, key).
    #[arg(long)]
    pub config: PathBuf,
    /// A node and its listen address, as ROLE=ADDR (e.g. `actuator=127.0.0.1:9004`; repeat
    /// for every node that should get the command). The role names the destination node id
    /// the packet is bound to.
    #[arg(long = "to", value_name = "ROLE=ADDR", required = true)]
    pub to: Vec<NodeAddress>,
    /// Copies at most to each address before the slower retransmissions (robustness against
    /// loss; a node that answers gets no more), 1 to 16.
    #[arg(long, default_value_t = 3)]
    pub repeat: u32,
    /// Time between copies, e.g. `20ms`.
    #[arg(long, default_value = "20ms")]
    pub spacing: String,
    /// Send the copies and do not wait for the nodes' acknowledgements.
    #[arg(long)]
    pub no_wait: bool,
}

/// Run `ncs send`.
pub fn run(args: SendArgs) -> ExitCode {
    let exp = match Experiment::load(&args.config) {
        Ok(exp) => exp,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    let plan = match SendPlan::new(&args, &exp) {
        Ok(plan) => plan,
        Err(problem) => {
            eprintln!("ncs send: {problem}");
            return ExitCode::from(ncs_shell::exit::EXIT_USAGE);
        }
    };
    let targets: Vec<Target> = args.to.iter().map(|&to| exp.nodes.target(to)).collect();
    let names: Vec<String> = args.to.iter().map(|to| to.role.to_string()).collect();
    match send(&plan, &targets, &names) {
        Ok((report, answers)) => {
            ncs_shell::outln!("{report}");
            let command = format!("{:?}", plan.command);
            answers.map_or(ExitCode::SUCCESS, |answers| {
                ExitCode::from(crate::acknowledged::exit_code(
                    "ncs send", &command, &answers,
                ))
            })
        }
        // The nodes could not be reached (no socket, a send refused): EX_UNAVAILABLE.
        Err(error) => {
            eprintln!("ncs send: {error:#}");
            ExitCode::from(ncs_shell::exit::EXIT_UNAVAILABLE)
        }
    }
}

/// What to send, checked.
#[derive(Debug, Clone)]
pub struct SendPlan {
    /// The message.
    pub command: RunControl,
    /// Copies per address.
    pub repeat: u32,
    /// Time between copies.
    pub spacing: TimeDelta,
    /// The run id of the experiment.
    pub run_id: u32,
    /// The experiment's key, if any.
    pub key: Option<Key>,
    /// Wait for the nodes' acknowledgements.
    pub wait: bool,
}

impl SendPlan {
    /// Checks the flags against the experiment (`args.config` locates a relative key file).
    pub fn new(args: &SendArgs, exp: &Experiment) -> Result<SendPlan, String> {
        let spacing = ncs_experiment::units::parse_duration(&args.spacing)
            .map_err(|e| format!("--spacing {:?}: {e}", args.spacing))?;
        if spacing < TimeDelta::ZERO {
            return Err("--spacing must not be negative".into());
        }
        if !(1..=16).contains(&args.repeat) {
            return Err(format!("--repeat {}: from 1 to 16", args.repeat));
        }
        Ok(SendPlan {
            command: args.command.message(),
            repeat: args.repeat,
            spacing,
            run_id: exp.run.effective_run_id(),
            key: exp.load_key(&args.config)?,
            wait: !args.no_wait,
        })
    }
}

/// The first sequence number: from the wall clock in milliseconds, times 16 (at most 16
/// packets per address per invocation), so that consecutive invocations (and an `ncs start`
/// shortly before, which numbers by the second) do not reuse numbers. After a wrap (every
/// 3 days) the receivers' replay windows still accept the packets, because their timestamps
/// are newer than anything accepted before.
fn initial_seq() -> SeqNum {
    let millis = (now_realtime_ns() / 1_000_000).max(0) as u64;
    SeqNum((millis << 4) as u32)
}

/// Sends the plan's command to every target (named by `names`); returns a one-line JSON
/// report and, when the plan waits, the nodes' answers.
pub fn send(
    plan: &SendPlan,
    to: &[Target],
    names: &[String],
) -> anyhow::Result<(String, Option<Answers>)> {
    let mut sender = RunControlSender::new(plan.run_id, plan.key.clone(), initial_seq(), to)
        .context("binding the supervisor's UDP socket")?;
    let (delivery, answers) = crate::acknowledged::send(
        &mut sender,
        plan.command,
        plan.repeat,
        plan.spacing,
        plan.wait,
        names,
    )
    .context("encoding the command")?;
    if delivery.sent == 0 {
        anyhow::bail!("nothing could be sent: {}", delivery.failed.join("; "));
    }
    let mut report = serde_json::json!({
        "command": format!("{:?}", plan.command),
        "run-id": plan.run_id,
        "to": to.iter().map(|t| t.address.to_string()).collect::<Vec<_>>(),
        "sent": delivery.sent,
        "failed": delivery.failed,
    });
    crate::acknowledged::report(&mut report, answers.as_ref());
    Ok((report.to_string(), answers))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ncs_protocol::{Message, node_id};

    fn experiment() -> Experiment {
        Experiment::from_toml_str("[run]\nname = \"t\"\nduration = \"1s\"\n", "t.toml").unwrap()
    }

    fn args(command: Operator, repeat: u32, spacing: &str) -> SendArgs {
        SendArgs {
            command,
            config: PathBuf::from("t.toml"),
            to: Vec::new(),
            repeat,
            spacing: spacing.into(),
            no_wait: false,
        }
    }

    #[test]
    fn every_address_gets_the_command_repeated_and_every_answer_is_reported() {
        use crate::acknowledged::answering;
        let exp = experiment();
        let run = exp.run.effective_run_id();
        let plan = SendPlan::new(&args(Operator::Resume, 3, "1ms"), &exp).unwrap();
        let nodes = [
            answering::node(2, run, true, None),
            answering::node(4, run, true, None),
        ];
        let to: Vec<Target> = nodes
            .iter()
            .zip([2, 4])
            .map(|((address, _), node)| Target {
                node,
                address: *address,
            })
            .collect();
        let names = ["sensor".to_string(), "actuator".to_string()];
        let (report, answers) = send(&plan, &to, &names).unwrap();
        let report: serde_json::Value = serde_json::from_str(&report).unwrap();
        // Each answered its first copy (or, after a stall, one of the first three).
        let sent = report["sent"].as_u64().unwrap();
        assert!((2..=6).contains(&sent), "{report}");
        assert_eq!(report["acknowledged"], true, "{report}");
        assert_eq!(report["nodes"][1]["node"], "actuator", "{report}");
        assert_eq!(report["nodes"][1]["state"], "running", "{report}");
        assert_eq!(report["nodes"][1]["outcome"], "applied", "{report}");
        let answers = answers.unwrap();
        assert_eq!(crate::acknowledged::exit_code("t", "Resume", &answers), 0);
        for ((_, thread), target) in nodes.into_iter().zip(&to) {
            let got = thread.join().unwrap();
            assert!((1..=3).contains(&got.len()), "{got:?}");
            for (i, (header, message)) in got.iter().enumerate() {
                assert_eq!(header.sender, node_id::SUPERVISOR);
                assert_eq!(header.run_id, run);
                assert_eq!(header.destination, target.node);
                assert_eq!(*message, Message::RunControl(RunControl::Resume));
                assert_eq!(header.seq.0, got[0].0.seq.0.wrapping_add(i as u32));
            }
        }
    }

    #[test]
    fn a_silent_node_is_asked_again_and_named_and_a_refusal_is_reported() {
        use crate::acknowledged::answering;
        let exp = experiment();
        let run = exp.run.effective_run_id();
        let plan = SendPlan::new(&args(Operator::Hold, 3, "1ms"), &exp).unwrap();
        let nodes = [
            answering::node(3, run, true, Some("only a running controller can hold")),
            answering::node(4, run, false, None),
        ];
        let to: Vec<Target> = nodes
            .iter()
            .zip([3, 4])
            .map(|((address, _), node)| Target {
                node,
                address: *address,
            })
            .collect();
        let names = ["controller".to_string(), "actuator".to_string()];
        let (report, answers) = send(&plan, &to, &names).unwrap();
        let report: serde_json::Value = serde_json::from_str(&report).unwrap();
        // The controller answers its first copy (or one of the first three); the silent
        // actuator gets 3 and then 5 more.
        let sent = report["sent"].as_u64().unwrap();
        assert!((9..=11).contains(&sent), "{report}");
        assert_eq!(report["acknowledged"], false, "{report}");
        assert_eq!(report["nodes"][0]["outcome"], "refused", "{report}");
        assert_eq!(report["nodes"][1]["acknowledged"], false, "{report}");
        let answers = answers.unwrap();
        assert_eq!(answers.silent, ["actuator"]);
        assert_eq!(
            answers.refused,
            ["controller: only a running controller can hold"]
        );
        assert_eq!(
            crate::acknowledged::exit_code("t", "Hold", &answers),
            ncs_shell::exit::EXIT_UNAVAILABLE
        );
        let silent = nodes.into_iter().nth(1).unwrap().1.join().unwrap();
        assert_eq!(silent.len(), 8);
    }

    #[test]
    fn each_operator_command_maps_to_its_message() {
        assert_eq!(Operator::Resume.message(), RunControl::Resume);
        assert_eq!(Operator::Stop.message(), RunControl::Stop);
        assert_eq!(Operator::Hold.message(), RunControl::Hold);
        assert_eq!(Operator::EmergencyStop.message(), RunControl::EmergencyStop);
    }

    #[test]
    fn bad_flags_are_refused() {
        let exp = experiment();
        assert!(SendPlan::new(&args(Operator::Stop, 0, "1ms"), &exp).is_err());
        assert!(SendPlan::new(&args(Operator::Stop, 17, "1ms"), &exp).is_err());
        assert!(SendPlan::new(&args(Operator::Stop, 1, "often"), &exp).is_err());
        assert!(SendPlan::new(&args(Operator::Stop, 1, "0ms"), &exp).is_ok());
    }
}
