//! `--set key=value` overrides: change one key of an experiment file from the command line
//! (`ncs sim`, `ncs sweep`) without editing the file.
//!
//! The override is applied to the TOML document before it is parsed, so an overridden value
//! goes through exactly the same parsing and checking as one written in the file, and a typo
//! in the key is reported as an unknown key of the file. The value is read as a TOML value
//! (`3`, `0.5`, `true`, `[1, 2]`, `"text"`); anything that is not valid TOML is taken as a
//! string, so `--set run.period=5ms` works without quotes.

use toml::{Table, Value};

/// Why an override cannot be applied.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum OverrideError {
    /// The override has no `=`.
    #[error("override {0:?}: expected KEY=VALUE, e.g. run.seed=3")]
    NoEquals(String),
    /// The key is empty or has an empty part.
    #[error("override {0:?}: the key must be a dotted path such as network.uplink.juggle")]
    BadKey(String),
    /// A part of the path is a value, not a table.
    #[error("override {key:?}: `{prefix}` is a value, not a table")]
    NotATable {
        /// The whole key.
        key: String,
        /// The part that is not a table.
        prefix: String,
    },
}

/// One parsed `KEY=VALUE`.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    /// The dotted key path.
    pub key: Vec<String>,
    /// The value.
    pub value: Value,
}

impl Override {
    /// Parse `KEY=VALUE`.
    pub fn parse(text: &str) -> Result<Override, OverrideError> {
        let (key, value) = text
            .split_once('=')
            .ok_or_else(|| OverrideError::NoEquals(text.to_owned()))?;
        let key: Vec<String> = key.trim().split('.').map(|p| p.trim().to_owned()).collect();
        if key.iter().any(String::is_empty) {
            return Err(OverrideError::BadKey(text.to_owned()));
        }
        Ok(Override {
            key,
            value: parse_value(value.trim()),
        })
    }

    /// Apply to a parsed TOML document, creating tables on the way.
    pub fn apply(&self, doc: &mut Table) -> Result<(), OverrideError> {
        let mut table = doc;
        let (last, parents) = self
            .key
            .split_last()
            .ok_or_else(|| OverrideError::BadKey(self.key.join(".")))?;
        for (i, part) in parents.iter().enumerate() {
            let entry = table
                .entry(part.clone())
                .or_insert_with(|| Value::Table(Table::new()));
            table = match entry {
                Value::Table(t) => t,
                _ => {
                    return Err(OverrideError::NotATable {
                        key: self.key.join("."),
                        prefix: self.key[..=i].join("."),
                    });
                }
            };
        }
        table.insert(last.clone(), self.value.clone());
        Ok(())
    }
}

fn parse_value(text: &str) -> Value {
    let wrapped = format!("v = {text}");
    match wrapped.parse::<Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| Value::String(text.to_owned())),
        Err(_) => Value::String(text.to_owned()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_typed_like_toml() {
        assert_eq!(
            Override::parse("run.seed=3").unwrap().value,
            Value::Integer(3)
        );
        assert_eq!(Override::parse("a=0.5").unwrap().value, Value::Float(0.5));
        assert_eq!(
            Override::parse("run.period=5ms").unwrap().value,
            Value::String("5ms".into())
        );
        assert_eq!(
            Override::parse("a=\"x y\"").unwrap().value,
            Value::String("x y".into())
        );
        assert!(matches!(
            Override::parse("a=[1, 2]").unwrap().value,
            Value::Array(_)
        ));
    }

    #[test]
    fn bad_overrides_are_explained() {
        assert!(matches!(
            Override::parse("run.seed"),
            Err(OverrideError::NoEquals(_))
        ));
        assert!(matches!(
            Override::parse("run..seed=1"),
            Err(OverrideError::BadKey(_))
        ));
        let mut doc: Table = "[run]\nseed = 1\n".parse().unwrap();
        let err = Override::parse("run.seed.x=1")
            .unwrap()
            .apply(&mut doc)
            .unwrap_err();
        assert!(matches!(err, OverrideError::NotATable { .. }));
    }

    #[test]
    fn apply_creates_tables() {
        let mut doc = Table::new();
        Override::parse("network.uplink.juggle=15")
            .unwrap()
            .apply(&mut doc)
            .unwrap();
        assert_eq!(doc["network"]["uplink"]["juggle"], Value::Integer(15));
    }
}
