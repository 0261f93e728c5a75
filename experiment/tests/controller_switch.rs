//! The `[[controller.switch]]` schedule as a user writes it in an experiment file: parsed,
//! checked against the run's period, and every mistake reported with the file, the key and
//! what is expected.
#![allow(clippy::unwrap_used)]

use ncs_experiment::{EXIT_CONFIG, Experiment};

const SCHEDULE: &str = r#"
[controller]
strategy = "pid"
switch-rate-limit = [0.5]

[[controller.switch]]
at = "6s"
strategy = "gpc-ncs"

[[controller.switch]]
at = "12s"
strategy = "pid"
"#;

fn error_of(text: &str) -> String {
    let err = Experiment::from_toml_str(text, "configs/bad.toml").unwrap_err();
    assert_eq!(err.exit_code(), EXIT_CONFIG);
    err.to_string()
}

#[test]
fn a_schedule_parses_and_reads_back_identically() {
    let exp = Experiment::from_toml_str(SCHEDULE, "switch.toml").unwrap();
    let switches = &exp.controller.switch;
    assert_eq!(switches.len(), 2);
    assert_eq!(switches[0].at.as_nanos(), 6_000_000_000);
    assert_eq!(switches[1].strategy.as_str(), "pid");
    assert_eq!(switches[0].tick(exp.run.period), 600);
    assert_eq!(exp.controller.switch_rate_limit, Some(vec![0.5]));
    let again = Experiment::from_toml_str(&exp.to_resolved_toml().unwrap(), "again.toml").unwrap();
    assert_eq!(again.controller, exp.controller);
}

#[test]
fn a_bad_time_names_the_key_and_the_accepted_forms() {
    let msg = error_of(&SCHEDULE.replace("at = \"12s\"", "at = \"12\""));
    assert!(msg.contains("controller.switch"), "{msg}");
    assert!(
        msg.contains("\"12\" is not a duration with a unit"),
        "{msg}"
    );
}

#[test]
fn an_unordered_schedule_names_the_entry() {
    let msg = error_of(&SCHEDULE.replace("at = \"12s\"", "at = \"3s\""));
    assert!(
        msg.contains("controller.switch[1].at = 3s: switches must be in time order"),
        "{msg}"
    );
}

#[test]
fn an_unknown_strategy_is_a_parse_error() {
    let msg = error_of(&SCHEDULE.replace("strategy = \"gpc-ncs\"", "strategy = \"lqr\""));
    assert!(msg.contains("lqr"), "{msg}");
}
