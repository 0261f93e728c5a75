//! The key reference, the JSON Schema and the parser cannot drift apart: the reference in
//! `docs/experiment-file.md` is the output of `ncs schema --markdown`, every key the schema
//! lists is one the parser takes, and every key the parser takes is in the schema.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use ncs_experiment::Experiment;
use ncs_experiment::schema::{self, PathStep, TableDoc};

/// The table at `path` inside `root`, created on the way.
fn table_at<'a>(root: &'a mut toml::Table, path: &[PathStep]) -> &'a mut toml::Table {
    let mut cursor = root;
    for step in path {
        cursor = match step {
            PathStep::Key(k) => cursor
                .entry(k.clone())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .unwrap(),
            PathStep::Item(k) => {
                let array = cursor
                    .entry(k.clone())
                    .or_insert_with(|| {
                        toml::Value::Array(vec![toml::Value::Table(toml::Table::new())])
                    })
                    .as_array_mut()
                    .unwrap();
                array[0].as_table_mut().unwrap()
            }
            PathStep::Named(_) => unreachable!("named tables are not built"),
        };
    }
    cursor
}

/// A file that reaches `table` (with the tags of the tables above it and its own), with
/// `key = value` in it; the text of what the parser says about it.
fn parse_with(table: &TableDoc, key: &str, value: toml::Value) -> String {
    let mut root = toml::Table::new();
    for (path, tag, tag_value) in table.context.iter().chain(
        table
            .tag
            .iter()
            .map(|(t, v)| (&table.path, t, v))
            .collect::<Vec<_>>()
            .iter()
            .map(|(p, t, v)| (*p, *t, *v))
            .collect::<Vec<_>>()
            .iter()
            .map(|(p, t, v)| ((*p).clone(), (*t).clone(), (*v).clone()))
            .collect::<Vec<_>>()
            .iter(),
    ) {
        table_at(&mut root, path).insert(tag.clone(), toml::Value::String(tag_value.clone()));
    }
    table_at(&mut root, &table.path).insert(key.to_owned(), value);
    let text = toml::to_string(&root).unwrap();
    match Experiment::from_toml_str(&text, "schema-test.toml") {
        Ok(_) => String::new(),
        Err(e) => format!("{e}\n--- file:\n{text}"),
    }
}

fn testable(table: &TableDoc) -> bool {
    !table
        .path
        .iter()
        .chain(table.context.iter().flat_map(|(p, _, _)| p.iter()))
        .any(|s| matches!(s, PathStep::Named(_)))
}

#[test]
fn the_committed_reference_is_the_commands_output() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/experiment-file.md");
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == schema::markdown(),
        "docs/experiment-file.md is not the output of `ncs schema --markdown`; regenerate it \
         with `cargo run -p ncs --bin ncs -- schema --markdown > docs/experiment-file.md`"
    );
}

#[test]
fn the_json_schema_is_draft_2020_12_and_closed() {
    let schema = schema::json_schema();
    assert_eq!(
        schema["$schema"],
        "https://json-schema.org/draft/2020-12/schema"
    );
    assert_eq!(schema["additionalProperties"], false);
    assert!(schema["properties"]["actuator"].is_object());
}

#[test]
fn every_key_in_the_schema_is_one_the_parser_takes() {
    let tables = schema::tables();
    assert!(tables.len() > 40, "{} tables", tables.len());
    let mut checked = 0;
    for table in tables.iter().filter(|t| testable(t)) {
        for key in &table.keys {
            let value = if key.default.is_empty() {
                toml::Value::Integer(0)
            } else {
                format!("v = {}", key.default)
                    .parse::<toml::Table>()
                    .ok()
                    .and_then(|mut t| t.remove("v"))
                    .unwrap_or(toml::Value::Integer(0))
            };
            let said = parse_with(table, &key.name, value);
            assert!(
                !said.contains(&format!("unknown field `{}`", key.name))
                    && !said.contains("unknown variant"),
                "{} {}: the schema lists a key the parser refuses:\n{said}",
                table.header(),
                key.name
            );
            checked += 1;
        }
    }
    assert!(checked > 200, "{checked} keys");
}

#[test]
fn every_key_the_parser_takes_is_in_the_schema() {
    const BOGUS: &str = "zz-not-a-key";
    let mut drift = Vec::new();
    for table in schema::tables().iter().filter(|t| testable(t)) {
        // serde does not refuse keys beside the tag of a variant without fields
        // (`kind = "none"`); the schema does (`additionalProperties: false`).
        let tag_only = table
            .tag
            .as_ref()
            .is_some_and(|(t, _)| table.all_keys == [t.clone()]);
        if tag_only {
            continue;
        }
        let said = parse_with(table, BOGUS, toml::Value::Integer(0));
        // A table inside one with required keys (`[[controller.pid.gains]]` needs `kp`) is
        // not reached by a file that sets only the bogus key.
        let message = said.split("--- file:").next().unwrap_or_default();
        if message.contains("missing field") && !message.contains(BOGUS) {
            continue;
        }
        let prefix = format!("unknown field `{BOGUS}`, ");
        let Some(start) = said.find(&prefix) else {
            drift.push(format!(
                "{}: a bogus key was not refused: {said}",
                table.header()
            ));
            continue;
        };
        let rest = &said[start + prefix.len()..];
        let list = rest.lines().next().unwrap_or_default();
        let parser: std::collections::BTreeSet<String> = if list.starts_with("there are no fields")
        {
            Default::default()
        } else {
            list.split('`')
                .skip(1)
                .step_by(2)
                .map(str::to_owned)
                .collect()
        };
        let tag = table.tag.as_ref().map(|(t, _)| t.clone());
        let schema: std::collections::BTreeSet<String> = table
            .all_keys
            .iter()
            .filter(|k| Some(*k) != tag.as_ref())
            .cloned()
            .collect();
        let parser: std::collections::BTreeSet<String> = parser
            .into_iter()
            .filter(|k| Some(k) != tag.as_ref())
            .collect();
        if parser != schema {
            drift.push(format!(
                "{}: the parser takes {parser:?}, the schema lists {schema:?}",
                table.header()
            ));
        }
    }
    assert!(drift.is_empty(), "{drift:#?}");
}
