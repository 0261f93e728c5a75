//! The published JSON Schema of `summary.json` (`docs/summary.schema.json`) is the summary's
//! layout: real summaries validate against it, and it is strict (`additionalProperties`
//! false, every always-written key required), so a key added, removed or renamed in the
//! types without the schema fails here. The Python loader (`docs/analysis/ncs_run.py`) is
//! tested on the same real run directory, with the standard library only.
//!
//! The validator is the subset of JSON Schema 2020-12 the schema uses: `type` (a name or a
//! list), `properties`, `required`, `additionalProperties`, `items`, `anyOf`, `minimum` and
//! local `$ref`s into `$defs`.

// Test helpers outside #[test] functions: a failure should fail the test at once.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use ncs_experiment::{Experiment, Override};
use ncs_testbed::report::{self, ReportOptions, files};
use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn schema() -> Value {
    let text = std::fs::read_to_string(repo().join("docs/summary.schema.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Every way `value` fails `schema`, as `path: problem` lines.
fn check(root: &Value, schema: &Value, value: &Value, path: &str, problems: &mut Vec<String>) {
    if let Some(reference) = schema.get("$ref").and_then(Value::as_str) {
        let name = reference.trim_start_matches("#/$defs/");
        match root["$defs"].get(name) {
            Some(target) => check(root, target, value, path, problems),
            None => problems.push(format!("{path}: no $defs/{name}")),
        }
        return;
    }
    if let Some(options) = schema.get("anyOf").and_then(Value::as_array) {
        let fits = options.iter().any(|option| {
            let mut p = Vec::new();
            check(root, option, value, path, &mut p);
            p.is_empty()
        });
        if !fits {
            problems.push(format!("{path}: {value} fits none of anyOf"));
        }
        return;
    }
    if let Some(ty) = schema.get("type") {
        let names: Vec<&str> = match ty {
            Value::String(one) => vec![one.as_str()],
            Value::Array(many) => many.iter().filter_map(Value::as_str).collect(),
            _ => Vec::new(),
        };
        let is = |name: &str| match name {
            "object" => value.is_object(),
            "array" => value.is_array(),
            "string" => value.is_string(),
            "boolean" => value.is_boolean(),
            "null" => value.is_null(),
            "number" => value.is_number(),
            "integer" => value.is_i64() || value.is_u64(),
            _ => false,
        };
        if !names.iter().any(|n| is(n)) {
            problems.push(format!("{path}: {value} is not {names:?}"));
            return;
        }
    }
    if let (Some(minimum), Some(v)) = (
        schema.get("minimum").and_then(Value::as_f64),
        value.as_f64(),
    ) && v < minimum
    {
        problems.push(format!("{path}: {v} < {minimum}"));
    }
    if let Some(object) = value.as_object() {
        let properties = schema.get("properties").and_then(Value::as_object);
        for key in schema
            .get("required")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
        {
            if !object.contains_key(key) {
                problems.push(format!("{path}: required key `{key}` missing"));
            }
        }
        for (key, v) in object {
            let at = format!("{path}.{key}");
            match properties.and_then(|p| p.get(key)) {
                Some(sub) => check(root, sub, v, &at, problems),
                None => match schema.get("additionalProperties") {
                    Some(Value::Bool(false)) => {
                        problems.push(format!("{at}: key not in the schema"));
                    }
                    Some(sub @ Value::Object(_)) => check(root, sub, v, &at, problems),
                    _ => {}
                },
            }
        }
    }
    if let (Some(items), Some(array)) = (schema.get("items"), value.as_array()) {
        for (i, v) in array.iter().enumerate() {
            check(root, items, v, &format!("{path}[{i}]"), problems);
        }
    }
}

fn problems(summary: &Value) -> Vec<String> {
    let schema = schema();
    let mut problems = Vec::new();
    check(&schema, &schema, summary, "summary", &mut problems);
    problems
}

/// A real run directory of `configs/faults.toml` (1.5 s) with a baseline run beside it, so
/// that the normalized IAE is there.
fn run_with_baseline() -> tempfile::TempDir {
    let dir = tempfile::Builder::new()
        .prefix("summary-schema-")
        .tempdir()
        .unwrap();
    let config = repo().join("configs/faults.toml");
    let overrides = [Override::parse("run.duration=\"1500ms\"").unwrap()];
    let exp = Experiment::load_with_overrides(config, &overrides).unwrap();
    ncs_testbed::engine::run(&exp, &dir.path().join(files::BASELINE_DIR)).unwrap();
    ncs_testbed::engine::run(&exp, dir.path()).unwrap();
    dir
}

#[test]
fn a_real_summary_validates_against_the_published_schema_and_the_schema_is_strict() {
    let run = run_with_baseline();
    let options = ReportOptions {
        baseline: None,
        skip_plots: true,
    };
    report::build_with(run.path(), &options).unwrap();
    let text = std::fs::read_to_string(run.path().join(files::SUMMARY)).unwrap();
    let summary: Value = serde_json::from_str(&text).unwrap();
    assert!(
        summary["tracking"][0]["normalized-iae"].is_number(),
        "{}",
        summary["tracking"]
    );
    let found = problems(&summary);
    assert!(found.is_empty(), "{}", found.join("\n"));

    // Strict both ways: an unknown key, a missing one and a wrong type are each caught.
    let mut extra = summary.clone();
    extra["run"]["new-key"] = Value::from(1);
    assert_eq!(
        problems(&extra),
        ["summary.run.new-key: key not in the schema"]
    );
    let mut missing = summary.clone();
    missing["delays"]
        .as_object_mut()
        .unwrap()
        .remove("tau-sc-ms");
    assert_eq!(
        problems(&missing),
        ["summary.delays: required key `tau-sc-ms` missing"]
    );
    let mut wrong = summary;
    wrong["run"]["seed"] = Value::from("7");
    assert_eq!(problems(&wrong).len(), 1, "{:?}", problems(&wrong));
}

#[test]
fn every_summary_key_is_kebab_case() {
    fn walk(schema: &Value, bad: &mut Vec<String>) {
        if let Some(properties) = schema.get("properties").and_then(Value::as_object) {
            for key in properties.keys() {
                let kebab = key
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-');
                if !kebab {
                    bad.push(key.clone());
                }
            }
        }
        if let Some(defs) = schema.get("$defs").and_then(Value::as_object) {
            for def in defs.values() {
                walk(def, bad);
            }
        }
    }
    let mut bad = Vec::new();
    walk(&schema(), &mut bad);
    assert!(bad.is_empty(), "{bad:?}");
}

#[test]
fn the_python_loader_reads_a_real_run_directory_with_the_standard_library() {
    let python = match Command::new("python3").arg("--version").output() {
        Ok(out) if out.status.success() => "python3",
        _ => {
            eprintln!("no python3: skipped");
            return;
        }
    };
    let run = run_with_baseline();
    report::build_with(
        run.path(),
        &ReportOptions {
            baseline: None,
            skip_plots: true,
        },
    )
    .unwrap();
    let loader = repo().join("docs/analysis/ncs_run.py");
    // Without pandas, whether or not it is installed: the stdlib path.
    let output = Command::new(python)
        .arg(&loader)
        .arg(run.path())
        .env("NCS_RUN_NO_PANDAS", "1")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    // What the loader read must be the run's: its row counts and the summary's IAE.
    let summary = report::read_summary(&run.path().join(files::SUMMARY)).unwrap();
    let plant_rows = std::fs::read_to_string(run.path().join(files::PLANT_TRACE))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert!(
        stdout.contains(&format!("plant-trace.csv: {plant_rows} rows")),
        "{stdout}"
    );
    let first = &summary.tracking[0];
    let prefix = format!("tracking {}: iae ", first.name);
    let read: f64 = stdout
        .lines()
        .find_map(|l| l.strip_prefix(&prefix))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|iae| iae.parse().ok())
        .unwrap_or_else(|| panic!("no `{prefix}` line: {stdout}"));
    assert_eq!(read, first.error.iae, "{stdout}");
    // The seconds column is the nanoseconds' less the epoch.
    assert!(stdout.contains("t_s checked against t_ns"), "{stdout}");
    // The plant's columns are labelled with its signals in the file, and read by name.
    assert!(
        stdout.contains("plant-trace column y_true0:x-position[mm]"),
        "{stdout}"
    );
    assert!(stdout.contains("y_true0: x-position (mm)"), "{stdout}");
}
