//! The error messages a user sees for a bad experiment file: each names the file, the key and
//! what was expected.
#![allow(clippy::unwrap_used)]

use ncs_experiment::{ConfigError, EXIT_CONFIG, Experiment, ResyncPolicy, Role};

fn error_of(text: &str) -> String {
    let err = Experiment::from_toml_str(text, "configs/bad.toml").unwrap_err();
    assert_eq!(err.exit_code(), EXIT_CONFIG);
    err.to_string()
}

#[test]
fn empty_file_gives_the_documented_defaults() {
    let exp = Experiment::from_toml_str("", "empty.toml").unwrap();
    assert_eq!(exp.run.period.as_nanos(), 10_000_000);
    assert_eq!(exp.run.steps(), 2000);
    assert_eq!(exp.clock.samples, 100);
    assert_eq!(exp.clock.reference, Role::Actuator);
    assert_eq!(exp.clock.resync, ResyncPolicy::Periodic);
    assert_eq!(exp.nodes.node(Role::Controller).id, 3);
}

#[test]
fn unknown_key_names_file_key_and_position() {
    let msg = error_of("[run]\nperiod = \"10ms\"\nperoid = \"5ms\"\n");
    assert!(msg.starts_with("configs/bad.toml:3:"), "{msg}");
    assert!(msg.contains("unknown field `peroid`"), "{msg}");
    assert!(msg.contains("`period`"), "lists the accepted keys: {msg}");
}

#[test]
fn unknown_section_is_refused() {
    let msg = error_of("[rnu]\nseed = 3\n");
    assert!(msg.contains("unknown field `rnu`"), "{msg}");
}

#[test]
fn bad_unit_names_the_dotted_key_and_the_accepted_forms() {
    let msg = error_of("[clock]\ninterval = \"10 parsecs\"\n");
    assert!(msg.contains("key `clock.interval`"), "{msg}");
    assert!(msg.contains("ns, us, ms, s or min"), "{msg}");
    assert!(msg.contains("configs/bad.toml:2:"), "{msg}");
}

#[test]
fn bare_number_for_a_duration_is_refused() {
    let msg = error_of("[run]\nperiod = 10\n");
    assert!(msg.contains("key `run.period`"), "{msg}");
    assert!(msg.contains("a duration with a unit"), "{msg}");
}

#[test]
fn wrong_type_names_the_key() {
    let msg = error_of("[run]\nseed = \"one\"\n");
    assert!(msg.contains("key `run.seed`"), "{msg}");
}

#[test]
fn syntax_error_gives_line_and_column() {
    let msg = error_of("[run\nseed = 1\n");
    assert!(msg.starts_with("configs/bad.toml:1:"), "{msg}");
}

#[test]
fn semantic_problems_are_all_listed() {
    let text = r#"
[run]
period = "1us"
[nodes.sensor]
id = 3
address = "localhost"
[clock]
samples = 2
reference = "sensor"
[clock.simulated.sensor]
offset = "5ms"
"#;
    let err = Experiment::from_toml_str(text, "configs/bad.toml").unwrap_err();
    let ConfigError::Invalid { problems, .. } = &err else {
        panic!("expected semantic problems, got {err}");
    };
    let keys: Vec<&str> = problems.iter().map(|p| p.key.as_str()).collect();
    for key in [
        "run.period",
        "nodes.sensor.address",
        "nodes.controller.id",
        "clock.samples",
        "clock.simulated.sensor",
        "sensor.period",
    ] {
        assert!(keys.contains(&key), "{key} missing from {keys:?}");
    }
    let msg = err.to_string();
    assert!(msg.contains("configs/bad.toml: 6 problem(s)"), "{msg}");
    assert!(
        msg.contains("expected a period from 10us to 10s, found 1us"),
        "{msg}"
    );
}

#[test]
fn resolved_config_reads_back_identically() {
    let text = r#"
[run]
name = "fig-3-3"
duration = "5s"
seed = 7
[clock]
resync = "continuous"
keep-fastest = "25%"
[clock.simulated.controller]
offset = "-3ms"
drift-ppm = 50.0
"#;
    let exp = Experiment::from_toml_str(text, "a.toml").unwrap();
    let resolved = exp.to_resolved_toml().unwrap();
    let again = Experiment::from_toml_str(&resolved, "resolved.toml").unwrap();
    assert_eq!(exp, again);
    assert_eq!(
        again.clock.simulated[&Role::Controller].offset.as_nanos(),
        -3_000_000
    );
}

#[test]
fn run_id_is_stable_and_depends_on_name_and_seed() {
    let a = Experiment::from_toml_str("[run]\nname = \"a\"\n", "a.toml").unwrap();
    let b = Experiment::from_toml_str("[run]\nname = \"b\"\n", "b.toml").unwrap();
    assert_ne!(a.run.effective_run_id(), b.run.effective_run_id());
    assert_eq!(a.run.effective_run_id(), a.clone().run.effective_run_id());
    let fixed = Experiment::from_toml_str("[run]\nrun-id = 42\n", "c.toml").unwrap();
    assert_eq!(fixed.run.effective_run_id(), 42);
}

#[test]
#[ignore = "prints the messages for a human to read"]
fn show_messages() {
    for text in [
        "[run]\nperoid = \"5ms\"\n",
        "[clock]\ninterval = \"10 parsecs\"\n",
        "[run]\nperiod = \"1us\"\n[clock]\nsamples = 2\n",
    ] {
        println!("{}\n", error_of(text));
    }
}

#[test]
fn overrides_go_through_the_same_checks() {
    use ncs_experiment::Override;
    let dir = tempfile::Builder::new()
        .prefix("ncs-overrides-")
        .tempdir()
        .unwrap();
    let path = dir.path().join("o.toml");
    std::fs::write(&path, "[run]\nseed = 1\n").unwrap();
    let exp = Experiment::load_with_overrides(
        &path,
        &[
            Override::parse("run.seed=9").unwrap(),
            Override::parse("run.period=5ms").unwrap(),
            Override::parse("sensor.period=5ms").unwrap(),
        ],
    )
    .unwrap();
    assert_eq!(exp.run.seed, 9);
    assert_eq!(exp.run.period.as_nanos(), 5_000_000);
    let err = Experiment::load_with_overrides(&path, &[Override::parse("run.sede=3").unwrap()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("unknown field `sede`"), "{err}");
    assert!(err.contains("o.toml"), "{err}");
}

#[test]
fn channel_counts_must_match_the_plant() {
    let text = "[sensor]\nchannels = 3\n[actuator]\ninputs = 1\n";
    let msg = error_of(text);
    assert!(
        msg.contains("key `sensor.channels`: expected the plant's number of outputs (2), found 3"),
        "{msg}"
    );
    assert!(
        msg.contains("key `actuator.inputs`: expected the plant's number of inputs (2), found 1"),
        "{msg}"
    );
}

#[test]
fn actuator_tick_offset_must_be_below_the_period() {
    let text = "[run]\nperiod = \"10ms\"\n[actuator]\ntick-offset = \"10ms\"\n";
    let error = error_of(text);
    assert!(error.contains("actuator.tick-offset"), "{error}");
    let ok = Experiment::from_toml_str(
        "[run]\nperiod = \"10ms\"\n[actuator]\ntick-offset = \"2ms\"\n",
        "x.toml",
    )
    .unwrap();
    assert_eq!(ok.actuator.tick_offset_us, 2000);
}

#[test]
fn actuator_apply_mode_names_the_key_and_the_accepted_values() {
    let error = error_of("[actuator]\napply = \"on-receipt\"\n");
    assert!(error.starts_with("configs/bad.toml:2:"), "{error}");
    assert!(error.contains("key `actuator.apply`"), "{error}");
    assert!(
        error.contains("`on-tick` or `on-arrival`"),
        "lists the accepted values: {error}"
    );
    let ok = Experiment::from_toml_str("[actuator]\napply = \"on-arrival\"\n", "x.toml").unwrap();
    assert_eq!(ok.actuator.apply, actuator_node::ApplyMode::OnArrival);
    let default = Experiment::from_toml_str("", "x.toml").unwrap();
    assert_eq!(default.actuator.apply, actuator_node::ApplyMode::OnTick);
}
