//! `ncs validate`'s promise: every problem of a file at once, each with its key, its value and
//! what was expected, and nothing accepted that a run would trip over.
#![allow(clippy::unwrap_used)]

use ncs_experiment::{ConfigError, Experiment};

fn problems_of(text: &str) -> Vec<String> {
    match Experiment::from_toml_str(text, "bad.toml").unwrap_err() {
        ConfigError::Invalid { problems, .. } => problems.iter().map(|p| p.to_string()).collect(),
        other => vec![other.to_string()],
    }
}

#[test]
fn every_type_error_and_unknown_key_is_listed_with_its_line() {
    let text = "[run]\nseed = \"one\"\nperoid = \"5ms\"\n\n[actuator]\nbuffer-capacity = \"big\"\n\
                [controller.reference]\nkind = \"bogus\"\n";
    let problems = problems_of(text);
    assert_eq!(problems.len(), 4, "{problems:#?}");
    assert!(
        problems[0].starts_with("line 2: key `run.seed`"),
        "{problems:#?}"
    );
    assert!(problems[1].starts_with("line 3: key `run.peroid`: unknown field"));
    assert!(problems[2].starts_with("line 6: key `actuator.buffer-capacity`"));
    assert!(
        problems[2].contains("expected a whole number"),
        "{problems:#?}"
    );
    assert!(problems[3].starts_with("line 8: key `controller.reference.kind`"));
    assert!(
        problems[3].contains("unknown variant `bogus`"),
        "{problems:#?}"
    );
    // No word of Rust: no serde type names, no untagged enums.
    for p in &problems {
        assert!(
            !p.contains("untagged") && !p.contains("u64") && !p.contains("usize"),
            "{p}"
        );
    }
}

#[test]
fn a_single_type_error_keeps_its_line_and_column() {
    let e = Experiment::from_toml_str("[run]\nseed = \"one\"\n", "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("bad.toml:2:"), "{e}");
}

#[test]
fn a_bad_reference_names_the_key_inside_it() {
    let e = problems_of("[controller.reference]\nkind = \"sine\"\namplitude = \"big\"\n");
    assert!(
        e[0].starts_with("bad.toml:3:")
            && e[0].contains("key `controller.reference.amplitude`")
            && e[0].contains("\"big\", expected a number"),
        "{e:?}"
    );
    let e = problems_of("[controller]\nreference = 3\n");
    assert!(e[0].contains("a reference table with `kind`"), "{e:?}");
    let e = problems_of("[controller.pid]\ngains = 3\n");
    assert!(e[0].contains("a table of PID gains"), "{e:?}");
}

#[test]
fn a_strategy_whose_model_does_not_fit_the_plant_is_refused() {
    // The default plant has 2 outputs and 2 inputs; the default mpc model 4 states, 1 input.
    let e = problems_of("[controller]\nstrategy = \"mpc\"\n");
    assert_eq!(e.len(), 2, "{e:#?}");
    assert!(
        e[0].contains("controller.strategy")
            && e[0].contains("2 values (sensor.channels = 2)")
            && e[0].contains("reads 4 values"),
        "{e:#?}"
    );
    assert!(e[1].contains("drives 1 inputs"), "{e:#?}");
}

#[test]
fn an_alpha_beyond_hu_max_is_refused_not_clamped() {
    let e = problems_of("[controller.gpc.gpc]\nalpha = 30\nhu-max = 20\n");
    assert!(
        e[0].starts_with("controller.gpc.gpc.alpha = 30: expected") && e[0].contains("hu-max = 20"),
        "{e:#?}"
    );
}

#[test]
fn a_gpc_message_names_its_key_and_value() {
    let e = problems_of("[controller.gpc.gpc]\nh1 = 0\n");
    assert!(
        e[0].starts_with("controller.gpc.gpc.h1 = 0: expected at least 1"),
        "{e:#?}"
    );
}

#[test]
fn tau_max_zero_is_refused() {
    let e = problems_of("[controller.gpc.estimator]\ntau-max = 0\n");
    assert!(
        e[0].starts_with("controller.gpc.estimator.tau-max = 0: expected at least 1"),
        "{e:#?}"
    );
}

#[test]
fn a_buffer_shorter_than_the_longest_plan_is_refused() {
    let e = problems_of("[actuator]\nbuffer-capacity = 8\n[controller.gpc.gpc]\nhu-max = 20\n");
    assert_eq!(e.len(), 1, "{e:#?}");
    assert!(
        e[0].contains("actuator.buffer-capacity")
            && e[0].contains("21 steps (controller.gpc.gpc.hu-max + 1 = 21)")
            && e[0].contains("found 8 steps"),
        "{e:#?}"
    );
}

#[test]
fn an_empty_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.toml");
    std::fs::write(&path, "# only a comment\n\n").unwrap();
    let e = Experiment::load(&path).unwrap_err().to_string();
    assert!(e.contains("sets no key"), "{e}");
    let e = Experiment::load_with_overrides(&path, &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("sets no key"), "{e}");
}

#[test]
fn problems_after_overrides_cite_no_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.toml");
    std::fs::write(&path, "[run]\nseed = 1\n").unwrap();
    let set = [
        ncs_experiment::Override::parse("run.seed=\"a\"").unwrap(),
        ncs_experiment::Override::parse("actuator.inputs=\"b\"").unwrap(),
    ];
    let e = Experiment::load_with_overrides(&path, &set)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("run.seed") && e.contains("actuator.inputs"),
        "{e}"
    );
    assert!(!e.contains("line "), "{e}");
}

const ONE_OUTPUT_PID: &str = r#"
[plant.model]
kind = "state-space"
a = [[0.9]]
b = [[0.1]]
c = [[1.0]]
sample-period = "0.01s"
[controller]
strategy = "pid"
"#;

#[test]
fn counts_and_limits_follow_the_plant_unless_set() {
    let exp = Experiment::from_toml_str(ONE_OUTPUT_PID, "ss.toml").unwrap();
    assert_eq!(exp.sensor.channels, 1);
    assert_eq!(exp.actuator.inputs, 1);
    assert_eq!(exp.controller.pid.channels, 1);
    // The matrices' input has no range: no limit, not the thesis's 42 mA.
    assert_eq!(exp.controller.input_limit, vec![f64::INFINITY]);
    let controller_node::PidGains::All(pid) = &exp.controller.pid.gains else {
        panic!("{:?}", exp.controller.pid.gains);
    };
    assert_eq!((pid.u_min, pid.u_max), (f64::NEG_INFINITY, f64::INFINITY));
    // The resolved file reads back to the same experiment.
    let resolved = exp.to_resolved_toml().unwrap();
    assert_eq!(Experiment::from_toml_str(&resolved, "r.toml").unwrap(), exp);
    // The thesis's manipulator, the default plant, keeps the thesis's values.
    let default = Experiment::from_toml_str("", "d.toml").unwrap();
    assert_eq!(default.sensor.channels, 2);
    assert_eq!(default.actuator.inputs, 2);
    assert_eq!(default.controller.input_limit, vec![42.0]);
    // What the file says wins, and is checked against the plant.
    let e = problems_of(&format!("{ONE_OUTPUT_PID}[sensor]\nchannels = 2\n"));
    assert!(e.iter().any(|p| p.contains("sensor.channels")), "{e:#?}");
    let set =
        Experiment::from_toml_str(&format!("{ONE_OUTPUT_PID}input-limit = [5.0]\n"), "ss.toml")
            .unwrap();
    assert_eq!(set.controller.input_limit, vec![5.0]);
}

/// Every duration and frequency is a string with its unit: a key with the unit in its name is
/// refused with the key that replaces it and the form, the old value as the example, and all
/// of them are listed at once with their lines, with the other problems of the file.
#[test]
fn keys_with_a_unit_in_the_name_name_their_replacement() {
    let text = "[sensor]\nsample-rate-hz = 1000\nperiod-ms = 10.0\n\n[actuator]\nwatchdog-ms = 500.0\n\
                tick-offset-us = 500\nbuffer-capacity = \"big\"\n\n[controller]\ntick-offset-us = 500\n\
                [controller.reference]\nkind = \"step\"\nat = 100\nafter = 1.0\n\n\
                [[plant.disturbances]]\nkind = \"pulse-train\"\ninput = 0\namplitude = 1.0\n\
                width-s = 0.1\nperiod-s = 6.0\n";
    let problems = problems_of(text);
    let expect = [
        "line 2: key `sensor.sample-rate-hz`: this key is now `sample-rate` with a unit, e.g. sample-rate = \"1000Hz\"",
        "line 3: key `sensor.period-ms`: this key is now `period` with a unit, e.g. period = \"10ms\"",
        "line 6: key `actuator.watchdog-ms`: this key is now `watchdog` with a unit, e.g. watchdog = \"500ms\"",
        "line 7: key `actuator.tick-offset-us`: this key is now `tick-offset` with a unit, e.g. tick-offset = \"500us\"",
        "line 8: key `actuator.buffer-capacity`",
        "line 11: key `controller.tick-offset-us`: this key is now `tick-offset` with a unit, e.g. tick-offset = \"500us\"",
        "line 14: key `controller.reference.at`: invalid type: `100`, expected a duration with a unit",
        "line 21: key `plant.disturbances[0].width-s`: this key is now `width` with a unit, e.g. width = \"0.1s\"",
        "line 22: key `plant.disturbances[0].period-s`: this key is now `period` with a unit, e.g. period = \"6s\"",
    ];
    assert_eq!(problems.len(), expect.len(), "{problems:#?}");
    for (problem, start) in problems.iter().zip(expect) {
        assert!(
            problem.starts_with(start),
            "{problem}\nshould start with\n{start}"
        );
    }
}

/// The new keys read, and a resolved file writes them back in the same form.
#[test]
fn durations_and_frequencies_round_trip_through_the_resolved_file() {
    let text = "[sensor]\nsample-rate = \"2kHz\"\nperiod = \"10ms\"\n[sensor.filter]\ncutoff = \"100Hz\"\n\
                [actuator]\nwatchdog = \"0.5s\"\ntick-offset = \"0.5ms\"\n\
                [controller.reference]\nkind = \"step\"\nat = \"1s\"\nafter = 1.0\n";
    let exp = Experiment::from_toml_str(text, "good.toml").unwrap();
    assert_eq!(exp.sensor.sample_rate_hz, 2000.0);
    assert_eq!(exp.sensor.filter.cutoff_hz, 100.0);
    assert_eq!(exp.actuator.watchdog_ms, 500.0);
    assert_eq!(exp.actuator.tick_offset_us, 500);
    let resolved = exp.to_resolved_toml().unwrap();
    for line in [
        "sample-rate = \"2kHz\"",
        "cutoff = \"100Hz\"",
        "watchdog = \"500ms\"",
        "tick-offset = \"500us\"",
        "at = \"1s\"",
    ] {
        assert!(resolved.contains(line), "{line} missing from\n{resolved}");
    }
    let again = Experiment::from_toml_str(&resolved, "resolved.toml").unwrap();
    assert_eq!(again, exp);
}
