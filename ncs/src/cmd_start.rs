//! `ncs start`: start a run at a common epoch on every node.
//!
//! Every node waits for `RunControl::Start { epoch, period }` and then ticks at
//! `epoch + k·h` in *reference time*. This command reads the epoch off its own
//! `CLOCK_MONOTONIC`, so it must run on the reference node's host (`[clock] reference`), whose
//! monotonic clock is reference time by definition; run elsewhere, the epoch would be off by
//! the two hosts' clock offset (anything from microseconds to days).
//!
//! Each address gets the same `Start` again (every `--spacing`, `--repeat` copies at most)
//! until its node answers, so that one lost datagram does not leave a node behind; with
//! `--no-wait` it gets all the copies. The daemons treat a repeated
//! identical `Start` as harmless (the sensor ignores it while running, the controller and the
//! actuator accept a `Start` with the epoch they already run, the plant refuses only another
//! epoch). Packets are authenticated with the experiment's key when it has one and carry the
//! run id of the file, like every other packet of the run. Each node answers with its
//! run-control acknowledgement, and the command waits for them ([`crate::acknowledged`]: the
//! report lists every node's state and outcome; exit 1 when a node refused the Start, 69 when
//! one did not answer; `--no-wait` waits for nothing).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use ncs_experiment::{EXIT_CONFIG, Experiment, NodeAddress, Target};
use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{Key, RunControl, SeqNum};
use ncs_runtime::clock::{now_local, now_realtime_ns};
use ncs_shell::run_control::{Answers, Delivery, RunControlSender};

/// Arguments of `ncs start`.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Run this on the reference node's host ([clock] reference): the epoch \
    is read from this host's CLOCK_MONOTONIC, which is reference time only there."
)]
pub struct StartArgs {
    /// Experiment file (run id, period, key).
    #[arg(long)]
    pub config: PathBuf,
    /// A node and its listen address, as ROLE=ADDR (repeat for every node; the plant's
    /// address is its DAQ address), e.g. `--to plant=127.0.0.1:9100 --to sensor=127.0.0.1:9001`.
    /// The role names the destination node id the Start is bound to.
    #[arg(long = "to", value_name = "ROLE=ADDR", required = true)]
    pub to: Vec<NodeAddress>,
    /// Time from now to the epoch, e.g. `2s` or `500ms`: long enough for every node to
    /// receive the Start before step 0 is due.
    #[arg(long, default_value = "2s")]
    pub lead: String,
    /// Copies of the Start at most to each address before the slower retransmissions
    /// (robustness against loss; a node that answers gets no more), 1 to 16.
    #[arg(long, default_value_t = 3)]
    pub repeat: u32,
    /// Time between copies, e.g. `20ms`.
    #[arg(long, default_value = "20ms")]
    pub spacing: String,
    /// Send the copies and do not wait for the nodes' acknowledgements.
    #[arg(long)]
    pub no_wait: bool,
}

/// Run `ncs start`.
pub fn run(args: StartArgs) -> ExitCode {
    let exp = match Experiment::load(&args.config) {
        Ok(exp) => exp,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    let plan = match Plan::new(&args, &exp) {
        Ok(plan) => plan,
        Err(problem) => {
            eprintln!("ncs start: {problem}");
            return ExitCode::from(ncs_shell::exit::EXIT_USAGE);
        }
    };
    let targets: Vec<Target> = args.to.iter().map(|&to| exp.nodes.target(to)).collect();
    let names: Vec<String> = args.to.iter().map(|to| to.role.to_string()).collect();
    match send(&plan, &targets, &names) {
        Ok((report, answers)) => {
            ncs_shell::outln!("{report}");
            answers.map_or(ExitCode::SUCCESS, |answers| {
                ExitCode::from(crate::acknowledged::exit_code(
                    "ncs start",
                    "Start",
                    &answers,
                ))
            })
        }
        // The nodes could not be reached (no socket, a send refused): EX_UNAVAILABLE.
        Err(error) => {
            eprintln!("ncs start: {error:#}");
            ExitCode::from(ncs_shell::exit::EXIT_UNAVAILABLE)
        }
    }
}

/// What to send, checked.
#[derive(Debug)]
struct Plan {
    lead: TimeDelta,
    spacing: TimeDelta,
    repeat: u32,
    period: TimeDelta,
    run_id: u32,
    key: Option<Key>,
    wait: bool,
}

impl Plan {
    fn new(args: &StartArgs, exp: &Experiment) -> Result<Plan, String> {
        let duration = |flag: &str, text: &str| {
            ncs_experiment::units::parse_duration(text).map_err(|e| format!("{flag} {text:?}: {e}"))
        };
        let lead = duration("--lead", &args.lead)?;
        if lead <= TimeDelta::ZERO {
            return Err("--lead must be positive".into());
        }
        let spacing = duration("--spacing", &args.spacing)?;
        if !(1..=16).contains(&args.repeat) {
            return Err(format!("--repeat {}: from 1 to 16", args.repeat));
        }
        let key = exp.load_key(&args.config)?;
        Ok(Plan {
            lead,
            spacing,
            repeat: args.repeat,
            period: exp.run.period,
            run_id: exp.run.effective_run_id(),
            key,
            wait: !args.no_wait,
        })
    }
}

/// The first sequence number: from the wall clock (16 per second, wrapping after 8 years),
/// so that a second `ncs start` against the same daemons is not refused as a replay of the
/// first one's numbers. At most 16 packets per address per invocation keep it unique.
fn initial_seq() -> SeqNum {
    let seconds = (now_realtime_ns() / 1_000_000_000).max(0) as u64;
    SeqNum(((seconds & 0x0FFF_FFFF) << 4) as u32)
}

/// Sends the Start to every target (named by `names`); returns a one-line JSON report and,
/// when the plan waits, the nodes' answers.
fn send(plan: &Plan, to: &[Target], names: &[String]) -> anyhow::Result<(String, Option<Answers>)> {
    let mut sender = RunControlSender::new(plan.run_id, plan.key.clone(), initial_seq(), to)
        .context("binding the supervisor's UDP socket")?;
    // This host's monotonic clock is reference time (we run on the reference node's host).
    let epoch = RefTime::from_nanos(now_local().as_nanos()) + plan.lead;
    let start = RunControl::Start {
        epoch,
        period: plan.period,
    };
    let (Delivery { sent, failed }, answers) = crate::acknowledged::send(
        &mut sender,
        start,
        plan.repeat,
        plan.spacing,
        plan.wait,
        names,
    )
    .context("encoding the Start")?;
    let left = epoch - RefTime::from_nanos(now_local().as_nanos());
    if left <= TimeDelta::ZERO {
        anyhow::bail!(
            "the epoch passed while the Starts were being sent ({} ms ago): use a longer --lead",
            -left.as_millis_f64()
        );
    }
    if sent == 0 {
        anyhow::bail!("no Start could be sent: {}", failed.join("; "));
    }
    let mut report = serde_json::json!({
        "epoch-ns": epoch.as_nanos(),
        "period-ns": plan.period.as_nanos(),
        "run-id": plan.run_id,
        "to": to.iter().map(|t| t.address.to_string()).collect::<Vec<_>>(),
        "sent": sent,
        "failed": failed,
        "epoch-in-ms": left.as_millis_f64(),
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

    fn args(lead: &str, repeat: u32) -> StartArgs {
        StartArgs {
            config: PathBuf::from("t.toml"),
            to: Vec::new(),
            lead: lead.into(),
            repeat,
            spacing: "1ms".into(),
            no_wait: false,
        }
    }

    #[test]
    fn every_address_gets_the_same_start_repeated_and_answers() {
        use crate::acknowledged::answering;
        let exp = experiment();
        let run = exp.run.effective_run_id();
        let plan = Plan::new(&args("2s", 3), &exp).unwrap();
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
        let before = now_local().as_nanos();
        let (report, answers) = send(&plan, &to, &names).unwrap();
        let report: serde_json::Value = serde_json::from_str(&report).unwrap();
        let sent = report["sent"].as_u64().unwrap();
        assert!((2..=6).contains(&sent), "{report}");
        assert_eq!(report["acknowledged"], true, "{report}");
        assert_eq!(report["nodes"][0]["outcome"], "applied", "{report}");
        assert_eq!(
            crate::acknowledged::exit_code("t", "Start", &answers.unwrap()),
            0
        );
        let epoch_ns = report["epoch-ns"].as_i64().unwrap();
        assert!(epoch_ns >= before + 2_000_000_000);
        for ((_, thread), target) in nodes.into_iter().zip(&to) {
            let got = thread.join().unwrap();
            assert!((1..=3).contains(&got.len()), "{got:?}");
            for (i, (header, message)) in got.iter().enumerate() {
                assert_eq!(header.sender, node_id::SUPERVISOR);
                assert_eq!(header.run_id, run);
                assert_eq!(header.destination, target.node);
                assert_eq!(
                    *message,
                    Message::RunControl(RunControl::Start {
                        epoch: RefTime::from_nanos(epoch_ns),
                        period: exp.run.period,
                    })
                );
                assert_eq!(header.seq.0, got[0].0.seq.0.wrapping_add(i as u32));
            }
        }
    }

    #[test]
    fn without_waiting_nothing_is_asked_again() {
        use crate::acknowledged::answering;
        let exp = experiment();
        let run = exp.run.effective_run_id();
        let mut no_wait = args("2s", 2);
        no_wait.no_wait = true;
        let plan = Plan::new(&no_wait, &exp).unwrap();
        let (address, thread) = answering::node(2, run, false, None);
        let to = [Target { node: 2, address }];
        let (report, answers) = send(&plan, &to, &["sensor".to_string()]).unwrap();
        let report: serde_json::Value = serde_json::from_str(&report).unwrap();
        assert_eq!(report["sent"], 2, "{report}");
        assert!(report.get("nodes").is_none(), "{report}");
        assert!(answers.is_none());
        assert_eq!(thread.join().unwrap().len(), 2);
    }

    #[test]
    fn bad_flags_are_refused() {
        let exp = experiment();
        assert!(Plan::new(&args("0s", 3), &exp).is_err());
        assert!(Plan::new(&args("soon", 3), &exp).is_err());
        assert!(Plan::new(&args("2s", 0), &exp).is_err());
        assert!(Plan::new(&args("2s", 17), &exp).is_err());
    }
}
