//! The experiment file's schema: a JSON Schema (draft 2020-12) derived by `schemars` from the
//! same types and serde attributes the parser reads, with the fields' doc comments as the keys'
//! meanings, and the key reference (`ncs schema --markdown`, `docs/experiment-file.md`) built
//! from that schema. Parser, JSON Schema and reference have one source, the config types, and
//! the tests check that every key the schema lists is one the parser takes and the reverse.

use serde_json::{Map, Value};

use crate::Experiment;

/// The JSON Schema of an experiment file.
pub fn json_schema() -> Value {
    let schema = schemars::schema_for!(Experiment);
    let mut value = schema.to_value();
    if let Value::Object(map) = &mut value {
        map.insert("title".into(), Value::String("ncs experiment file".into()));
        map.insert(
            "description".into(),
            Value::String(
                "One TOML file that describes a whole networked-control run (ncs sim, the \
                 daemons, ncs sweep). Durations and frequencies are strings with their unit."
                    .into(),
            ),
        );
    }
    value
}

/// One step of a table's path: a key, or the one element of an array of tables.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PathStep {
    /// `[a.b]`.
    Key(String),
    /// `[[a.b]]`: an element of the array `b`.
    Item(String),
    /// A table of tables keyed by name (`[clock.simulated.<name>]`).
    Named(String),
}

/// One key of a table.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyDoc {
    /// The key.
    pub name: String,
    /// Its type in the words of the file (`duration`, `number`, `one of "a", "b"`).
    pub kind: String,
    /// The unit its value takes, when the type carries one.
    pub unit: String,
    /// The default, as TOML would write it; empty when the key is required or has none.
    pub default: String,
    /// What it means (the field's doc comment).
    pub meaning: String,
    /// Whether the file must set it.
    pub required: bool,
}

/// One table of the file (a section, a sub-section, or one variant of a tagged table).
#[derive(Debug, Clone, PartialEq)]
pub struct TableDoc {
    /// Where it is.
    pub path: Vec<PathStep>,
    /// The tag key and value that select this variant (`kind = "state-space"`).
    pub tag: Option<(String, String)>,
    /// The tags the tables above it need (`kind = "hydraulic"` of `[plant.model]` for
    /// `[plant.model.x]`): the table's path up to the tagged table, the tag and its value.
    pub context: Vec<(Vec<PathStep>, String, String)>,
    /// What the table is (its doc comment).
    pub meaning: String,
    /// Its keys, sub-tables excluded.
    pub keys: Vec<KeyDoc>,
    /// Every key the table takes, sub-tables included.
    pub all_keys: Vec<String>,
}

impl TableDoc {
    /// The table's header, `[plant.model]` or `[[controller.switch]]`.
    pub fn header(&self) -> String {
        let dotted = dotted(&self.path);
        match self.path.last() {
            Some(PathStep::Item(_)) => format!("[[{dotted}]]"),
            _ if dotted.is_empty() => "(top level)".to_owned(),
            _ => format!("[{dotted}]"),
        }
    }

    /// Which plant, strategy or tool reads the table, when not every run does.
    pub fn read_by(&self) -> Option<String> {
        read_by(&dotted(&self.path))
    }
}

/// `a.b.c` for a path.
pub fn dotted(path: &[PathStep]) -> String {
    path.iter()
        .map(|s| match s {
            PathStep::Key(k) | PathStep::Item(k) => k.clone(),
            PathStep::Named(k) => format!("{k}.<name>"),
        })
        .collect::<Vec<_>>()
        .join(".")
}

/// The sections only some runs read, and who reads them: a strategy's section, the analysis
/// and design tools' sections. `None`: every run reads it.
pub fn read_by(dotted: &str) -> Option<String> {
    const READERS: [(&str, &str); 8] = [
        ("controller.gpc", "strategy gpc-ncs and gpc-local"),
        ("controller.pid", "strategy pid"),
        ("controller.mpc", "strategy mpc (and ncs analyze)"),
        ("controller.hinf", "strategy hinf"),
        ("controller.servo", "strategy servo"),
        ("hinf", "ncs design hinf"),
        ("stability", "ncs analyze stability"),
        ("estimation-bound", "ncs analyze estimation-bound"),
    ];
    READERS.iter().find_map(|(prefix, who)| {
        (dotted == *prefix || dotted.starts_with(&format!("{prefix}."))).then(|| (*who).to_owned())
    })
}

/// Every table of the experiment file, in the order the reference lists them.
pub fn tables() -> Vec<TableDoc> {
    let schema = json_schema();
    let defs = schema
        .get("$defs")
        .and_then(Value::as_object)
        .cloned()
        .unwrap_or_default();
    let walker = Walker { defs };
    let mut out = Vec::new();
    walker.table(
        &schema,
        Vec::new(),
        None,
        Vec::new(),
        String::new(),
        &mut out,
    );
    out
}

struct Walker {
    defs: Map<String, Value>,
}

/// What a property's schema is, once references are followed.
enum Shape<'a> {
    /// A table: its schema (with `properties`).
    Table(&'a Value),
    /// A table of one of several kinds, chosen by `tag`.
    Tagged(Vec<&'a Value>, String),
    /// An array of tables.
    Items(&'a Value),
    /// An array of tables of several kinds.
    TaggedItems(Vec<&'a Value>, String),
    /// A map from names to tables.
    Named(&'a Value),
    /// A value.
    Value,
}

impl Walker {
    fn resolve<'a>(&'a self, schema: &'a Value) -> &'a Value {
        let mut schema = schema;
        for _ in 0..16 {
            match schema.get("$ref").and_then(Value::as_str) {
                Some(r) => match r.strip_prefix("#/$defs/").and_then(|n| self.defs.get(n)) {
                    Some(def) => schema = def,
                    None => return schema,
                },
                None => return schema,
            }
        }
        schema
    }

    /// The schema without `null` (an optional key), followed through references.
    fn non_null<'a>(&'a self, schema: &'a Value) -> &'a Value {
        let schema = self.resolve(schema);
        for key in ["anyOf", "oneOf"] {
            if let Some(alternatives) = schema.get(key).and_then(Value::as_array) {
                let rest: Vec<&Value> = alternatives
                    .iter()
                    .filter(|a| a.get("type").and_then(Value::as_str) != Some("null"))
                    .collect();
                if rest.len() == 1 && alternatives.len() == 2 {
                    return self.resolve(rest[0]);
                }
            }
        }
        schema
    }

    fn alternatives<'a>(&'a self, schema: &'a Value) -> Vec<&'a Value> {
        ["oneOf", "anyOf"]
            .iter()
            .filter_map(|k| schema.get(*k).and_then(Value::as_array))
            .flatten()
            .map(|a| self.resolve(a))
            .filter(|a| a.get("type").and_then(Value::as_str) != Some("null"))
            .collect()
    }

    /// The tag key of alternatives that are all tables with a constant property.
    fn tag_of(alternatives: &[&Value]) -> Option<String> {
        let first = alternatives.first()?.get("properties")?.as_object()?;
        let tag = first
            .iter()
            .find(|(_, p)| p.get("const").is_some())
            .map(|(k, _)| k.clone())?;
        alternatives
            .iter()
            .all(|a| {
                a.get("properties")
                    .and_then(|p| p.get(&tag))
                    .and_then(|t| t.get("const"))
                    .is_some()
            })
            .then_some(tag)
    }

    fn shape<'a>(&'a self, schema: &'a Value) -> Shape<'a> {
        let schema = self.non_null(schema);
        if schema.get("properties").is_some() {
            return Shape::Table(schema);
        }
        let alternatives = self.alternatives(schema);
        if !alternatives.is_empty() {
            if let Some(tag) = Self::tag_of(&alternatives) {
                return Shape::Tagged(alternatives, tag);
            }
            // An untagged choice (a table or an array of them, a path or a table): document
            // the table form.
            for alternative in &alternatives {
                if alternative.get("properties").is_some() {
                    return Shape::Table(alternative);
                }
                let inner = self.alternatives(alternative);
                if let Some(tag) = Self::tag_of(&inner) {
                    return Shape::Tagged(inner, tag);
                }
            }
            return Shape::Value;
        }
        if let Some(items) = schema.get("items") {
            let items = self.resolve(items);
            if items.get("properties").is_some() {
                return Shape::Items(items);
            }
            let alternatives = self.alternatives(items);
            if let Some(tag) = Self::tag_of(&alternatives) {
                return Shape::TaggedItems(alternatives, tag);
            }
            return Shape::Value;
        }
        if let Some(values) = schema.get("additionalProperties")
            && values.is_object()
        {
            let values = self.resolve(values);
            if values.get("properties").is_some() {
                return Shape::Named(values);
            }
        }
        Shape::Value
    }

    fn table(
        &self,
        schema: &Value,
        path: Vec<PathStep>,
        tag: Option<(String, String)>,
        context: Vec<(Vec<PathStep>, String, String)>,
        meaning: String,
        out: &mut Vec<TableDoc>,
    ) {
        let schema = self.non_null(schema);
        let Some(properties) = schema.get("properties").and_then(Value::as_object) else {
            return;
        };
        let required: Vec<&str> = schema
            .get("required")
            .and_then(Value::as_array)
            .map(|r| r.iter().filter_map(Value::as_str).collect())
            .unwrap_or_default();
        let mut inner = context.clone();
        if let Some((t, v)) = &tag {
            inner.push((path.clone(), t.clone(), v.clone()));
        }
        let mut doc = TableDoc {
            path: path.clone(),
            tag,
            context,
            all_keys: properties.keys().cloned().collect(),
            meaning: if meaning.is_empty() {
                describe(schema)
            } else {
                meaning
            },
            keys: Vec::new(),
        };
        let mut below = Vec::new();
        for (name, property) in properties {
            let mut sub = path.clone();
            match self.shape(property) {
                Shape::Table(table) => {
                    sub.push(PathStep::Key(name.clone()));
                    below.push((table, sub, None, describe(property)));
                }
                Shape::Items(table) => {
                    sub.push(PathStep::Item(name.clone()));
                    below.push((table, sub, None, describe(property)));
                }
                Shape::Named(table) => {
                    sub.push(PathStep::Named(name.clone()));
                    below.push((table, sub, None, describe(property)));
                }
                Shape::Tagged(alternatives, tag) | Shape::TaggedItems(alternatives, tag) => {
                    let item = matches!(self.shape(property), Shape::TaggedItems(..));
                    sub.push(if item {
                        PathStep::Item(name.clone())
                    } else {
                        PathStep::Key(name.clone())
                    });
                    for alternative in alternatives {
                        let value = alternative
                            .get("properties")
                            .and_then(|p| p.get(&tag))
                            .and_then(|t| t.get("const"))
                            .and_then(Value::as_str)
                            .unwrap_or_default()
                            .to_owned();
                        let meaning = match describe(alternative) {
                            m if m.is_empty() => describe(property),
                            m => m,
                        };
                        below.push((
                            alternative,
                            sub.clone(),
                            Some((tag.clone(), value)),
                            meaning,
                        ));
                    }
                }
                Shape::Value => {
                    doc.keys
                        .push(self.key(name, property, required.contains(&name.as_str())))
                }
            }
        }
        out.push(doc);
        for (table, sub, tag, meaning) in below {
            self.table(table, sub, tag, inner.clone(), meaning, out);
        }
    }

    fn key(&self, name: &str, property: &Value, required: bool) -> KeyDoc {
        let (kind, unit) = self.kind_of(property);
        let default = property.get("default").map(toml_text).unwrap_or_default();
        KeyDoc {
            name: name.to_owned(),
            kind,
            unit,
            default,
            meaning: describe(property),
            required,
        }
    }

    /// The type of a value and the unit it carries.
    fn kind_of(&self, property: &Value) -> (String, String) {
        if let Some(r) = property.get("$ref").and_then(Value::as_str) {
            let name = r.trim_start_matches("#/$defs/");
            match name {
                "Duration" => return ("duration".into(), "ns, us, ms, s, min".into()),
                "SignedDuration" => {
                    return (
                        "duration, may be negative".into(),
                        "ns, us, ms, s, min".into(),
                    );
                }
                "Frequency" => return ("frequency".into(), "Hz, kHz, MHz".into()),
                "AngularFrequency" => {
                    return ("angular frequency".into(), "rad/s, Hz, kHz, MHz".into());
                }
                "Percent" => return ("percentage or fraction".into(), "%".into()),
                "Span" => return ("duration (tc form)".into(), "ns, us, ms, s".into()),
                "Probability" => return ("probability".into(), "%".into()),
                "Rate" => return ("rate".into(), "bit/s, kbit, mbit, ... (tc)".into()),
                _ => {}
            }
        }
        let schema = self.resolve(property);
        let alternatives = self.alternatives(schema);
        if !alternatives.is_empty() {
            let non_null: Vec<&Value> = ["oneOf", "anyOf"]
                .iter()
                .filter_map(|k| schema.get(*k).and_then(Value::as_array))
                .flatten()
                .filter(|a| a.get("type").and_then(Value::as_str) != Some("null"))
                .collect();
            let consts: Vec<String> = alternatives
                .iter()
                .filter_map(|a| {
                    a.get("const")
                        .or_else(|| a.get("enum").and_then(|e| e.get(0)))
                        .map(toml_text)
                })
                .collect();
            if consts.len() == alternatives.len() {
                return (format!("one of {}", consts.join(", ")), String::new());
            }
            let kinds: Vec<(String, String)> = non_null.iter().map(|a| self.kind_of(a)).collect();
            let unit = kinds
                .iter()
                .map(|(_, u)| u.clone())
                .find(|u| !u.is_empty())
                .unwrap_or_default();
            let mut names: Vec<String> = kinds.into_iter().map(|(k, _)| k).collect();
            names.dedup();
            return (names.join(" or "), unit);
        }
        if let Some(values) = schema.get("enum").and_then(Value::as_array) {
            let values: Vec<String> = values.iter().map(toml_text).collect();
            return (format!("one of {}", values.join(", ")), String::new());
        }
        if let Some(c) = schema.get("const") {
            return (toml_text(c), String::new());
        }
        let types: Vec<&str> = match schema.get("type") {
            Some(Value::String(t)) => vec![t.as_str()],
            Some(Value::Array(ts)) => ts.iter().filter_map(Value::as_str).collect(),
            _ => Vec::new(),
        };
        let mut words = Vec::new();
        let mut unit = String::new();
        for t in types {
            match t {
                "null" => {}
                "array" => {
                    let (item, item_unit) = schema
                        .get("items")
                        .map(|i| self.kind_of(i))
                        .unwrap_or_else(|| ("value".into(), String::new()));
                    unit = item_unit;
                    words.push(format!("array of {item}"));
                }
                "object" => words.push("table".into()),
                "integer" => words.push("integer".into()),
                other => words.push(other.to_owned()),
            }
        }
        if words.is_empty() {
            words.push("value".into());
        }
        (words.join(" or "), unit)
    }
}

/// A schema's description on one line.
fn describe(schema: &Value) -> String {
    schema
        .get("description")
        .and_then(Value::as_str)
        .map(|d| d.split_whitespace().collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

/// A JSON value as TOML writes it.
fn toml_text(value: &Value) -> String {
    match value {
        Value::String(s) => format!("{s:?}"),
        Value::Null => String::new(),
        Value::Array(items) => format!(
            "[{}]",
            items.iter().map(toml_text).collect::<Vec<_>>().join(", ")
        ),
        Value::Object(map) => format!(
            "{{ {} }}",
            map.iter()
                .map(|(k, v)| format!("{k} = {}", toml_text(v)))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        other => other.to_string(),
    }
}

/// The key reference: every table and key, with type, unit, default, meaning and who reads
/// it, as Markdown (`docs/experiment-file.md`).
pub fn markdown() -> String {
    let mut out = String::new();
    out.push_str(MARKDOWN_HEAD);
    for table in tables() {
        if table.keys.is_empty() && table.tag.is_none() {
            continue;
        }
        let header = table.header();
        let title = match &table.tag {
            Some((tag, value)) => format!("`{header}` with `{tag} = \"{value}\"`"),
            None => format!("`{header}`"),
        };
        out.push_str(&format!("\n### {title}\n\n"));
        if !table.meaning.is_empty() {
            out.push_str(&table.meaning);
            out.push_str("\n\n");
        }
        if let Some(who) = table.read_by() {
            out.push_str(&format!("Read by: {who}.\n\n"));
        }
        let keys: Vec<&KeyDoc> = table
            .keys
            .iter()
            .filter(|k| table.tag.as_ref().is_none_or(|(tag, _)| &k.name != tag))
            .collect();
        if keys.is_empty() {
            continue;
        }
        out.push_str("| key | type | unit | default | meaning |\n|---|---|---|---|---|\n");
        for key in keys {
            let default = match (&key.default, key.required) {
                (_, true) => "required".to_owned(),
                (d, false) if d.is_empty() => "unset".to_owned(),
                (d, false) => format!("`{}`", d.replace('|', "\\|")),
            };
            out.push_str(&format!(
                "| `{}` | {} | {} | {} | {} |\n",
                key.name,
                cell(&key.kind),
                cell(&key.unit),
                default,
                cell(&key.meaning),
            ));
        }
    }
    out
}

fn cell(text: &str) -> String {
    text.replace('|', "\\|")
}

const MARKDOWN_HEAD: &str = "# The experiment file: every key

Generated by `ncs schema --markdown` from the types the parser reads (their doc comments are the
meanings); `cargo test -p ncs-experiment --test schema` fails when this file is not the
command's output. Do not edit it by hand: change the doc comment and regenerate with

```sh
cargo run -p ncs --bin ncs -- schema --markdown > docs/experiment-file.md
```

## Conventions

- Every duration is a string with its unit: `\"500ms\"`, `\"0.5ms\"`, `\"10 s\"`, `\"250us\"`,
  `\"2min\"` (ns, us, ms, s, min; a bare `0` is also accepted). Every frequency likewise:
  `\"100Hz\"`, `\"1kHz\"` (Hz, kHz, MHz). A key with the unit in its name (`watchdog-ms`,
  `tick-offset-us`, `sample-rate-hz`) is refused with the key that replaces it and the form.
- References are written in time (`at = \"1s\"`, `period = \"6.28s\"`); the controller takes
  the first tick k with k h >= t for an instant (as for `[[controller.switch]]`), and T / h
  steps for a period, so a file means the same trajectory at any control period. There is no
  step-count form.
- Tables marked \"Read by\" are read only by that strategy or tool: `ncs resolve FILE
  --only-used` leaves out the ones the file's strategy (and its `[[controller.switch]]` laws)
  does not read.
- `default` is what a run uses when the key is absent; values that follow the plant
  (`sensor.channels`, `actuator.inputs`, `controller.pid.channels`, the input limits) are filled
  in by the loader from the `[plant]` model, and `ncs resolve FILE` shows them.

## Editor support

`ncs schema --json > ncs-experiment.schema.json` writes a JSON Schema (draft 2020-12) of the
file. With Taplo (the Even Better TOML extension for VS Code, or `taplo lint`), put

```toml
#:schema ./ncs-experiment.schema.json
```

as the first line of an experiment file, or map the files to it in `.taplo.toml`:

```toml
[[rule]]
include = [\"configs/*.toml\"]
schema = { path = \"./ncs-experiment.schema.json\" }
```

The editor then completes keys, shows these meanings on hover and marks unknown keys. The
schema checks keys and forms; `ncs validate FILE` is the full check (units, ranges, the
plant's dimensions, every problem at once).

## Sections
";
