//! The row trait and a trace's header, derived from the row struct's fields.
//!
//! The header is built from the field names serde's derive gives the struct (the list it
//! hands to `deserialize_struct`, read by a deserializer that asks for nothing else), so the
//! columns are named once, by the fields themselves.

use std::fmt;

use serde::de::{self, DeserializeOwned, Visitor};
use serde::{Deserializer, Serialize};

/// One row of a trace: a struct whose fields are the trace's columns, in order, and the time
/// stamp that drives the flush schedule.
///
/// Serialized, a row must give one value per column of its [`header`]: a column group (a
/// `Vec` field) as many as the group's width.
pub trait TraceRow: Serialize + DeserializeOwned {
    /// The row's time stamp in ns (reference time, or any clock that increases with the run).
    fn time_ns(&self) -> i64;
}

/// The header of a trace of `R` rows: its fields, comma-separated, with each column group
/// `(name, n)` of `groups` as `name0,...,name{n-1}` in the field's place (`n` = 0: no
/// columns).
pub fn header<R: DeserializeOwned>(groups: &[(&str, usize)]) -> String {
    let mut columns = Vec::new();
    for &field in field_names::<R>() {
        match groups.iter().find(|(name, _)| *name == field) {
            Some(&(name, n)) => columns.extend((0..n).map(|i| format!("{name}{i}"))),
            None => columns.push(field.to_owned()),
        }
    }
    columns.join(",")
}

/// `header` with the members of each column group `(name, labels)` of `groups` labelled:
/// `{name}{i}` becomes `{name}{i}:{labels[i]}` (a member beyond `labels`, or with an empty
/// label, stays as it is). The reader finds a member by the name before the `:`, so labelled
/// and plain headers read alike. A label is the plant signal's name and unit,
/// [`signal_label`]: `y_true0:x-position[mm]`.
pub fn label_columns(header: &str, groups: &[(&str, &[String])]) -> String {
    header
        .split(',')
        .map(|column| {
            for (name, labels) in groups {
                let label = column
                    .strip_prefix(name)
                    .filter(|i| !i.is_empty() && i.bytes().all(|b| b.is_ascii_digit()))
                    .and_then(|i| i.parse::<usize>().ok())
                    .and_then(|i| labels.get(i))
                    .filter(|l| !l.is_empty());
                if let Some(label) = label {
                    return format!("{column}:{label}");
                }
            }
            column.to_owned()
        })
        .collect::<Vec<_>>()
        .join(",")
}

/// A column label for a signal: `name[unit]` (`name` alone without a unit), with the
/// characters a header cannot hold (`,`, `"`, `:`, line ends) replaced by `_`.
pub fn signal_label(name: &str, unit: &str) -> String {
    let clean = |text: &str| -> String {
        text.chars()
            .map(|c| match c {
                ',' | '"' | ':' | '\n' | '\r' => '_',
                c => c,
            })
            .collect()
    };
    if unit.is_empty() {
        clean(name)
    } else {
        format!("{}[{}]", clean(name), clean(unit))
    }
}

/// The name a reader finds a column by: a labelled group member's name before its label
/// (`y_true0` of `y_true0:x-position[mm]`), any other column's whole name.
pub fn column_name(column: &str) -> &str {
    column.split_once(':').map_or(column, |(name, _)| name)
}

/// The field names of the struct `R` as serde's derive lists them (empty if `R` is not a
/// struct).
pub(crate) fn field_names<R: DeserializeOwned>() -> &'static [&'static str] {
    let mut fields: &'static [&'static str] = &[];
    // The probe always ends with its own error, once it has the names.
    let _ = R::deserialize(FieldNames(&mut fields));
    fields
}

/// A deserializer that records the fields a struct asks for and stops.
struct FieldNames<'a>(&'a mut &'static [&'static str]);

/// How [`FieldNames`] stops.
#[derive(Debug)]
struct Stop;

impl fmt::Display for Stop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("field names taken")
    }
}

impl std::error::Error for Stop {}

impl de::Error for Stop {
    fn custom<T: fmt::Display>(_: T) -> Self {
        Stop
    }
}

impl<'de> Deserializer<'de> for FieldNames<'_> {
    type Error = Stop;

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        fields: &'static [&'static str],
        _visitor: V,
    ) -> Result<V::Value, Stop> {
        *self.0 = fields;
        Err(Stop)
    }

    fn deserialize_any<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, Stop> {
        Err(Stop)
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map enum identifier
        ignored_any
    }
}

#[cfg(test)]
mod tests {
    use serde::{Deserialize, Serialize};

    use super::*;

    #[derive(Serialize, Deserialize)]
    struct Row {
        k: u64,
        y: Vec<f64>,
        #[serde(default)]
        late: Option<i64>,
        u: Vec<f64>,
    }

    #[test]
    fn group_members_are_labelled_with_their_signals() {
        let header = header::<Row>(&[("y", 2), ("u", 1)]);
        let outputs = [signal_label("x-position", "mm"), String::new()];
        let inputs = [signal_label("x,current", "")];
        assert_eq!(
            label_columns(&header, &[("y", &outputs), ("u", &inputs)]),
            "k,y0:x-position[mm],y1,late,u0:x_current"
        );
        assert_eq!(column_name("y0:x-position[mm]"), "y0");
        assert_eq!(column_name("late"), "late");
        // `y` does not label `yhat0`, nor a member the labels do not reach.
        assert_eq!(label_columns("yhat0,y2", &[("y", &outputs)]), "yhat0,y2");
    }

    #[test]
    fn the_header_is_the_fields_with_groups_expanded_in_place() {
        assert_eq!(header::<Row>(&[("y", 2), ("u", 1)]), "k,y0,y1,late,u0");
        assert_eq!(header::<Row>(&[("y", 0), ("u", 3)]), "k,late,u0,u1,u2");
        // A group given no width is one column under its own name.
        assert_eq!(header::<Row>(&[]), "k,y,late,u");
        assert_eq!(header::<u64>(&[]), "");
    }
}
