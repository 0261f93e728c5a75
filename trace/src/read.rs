//! Reading a trace back into its row structs.
//!
//! The `csv` crate parses the text into records; each record is handed to the row's serde
//! `Deserialize` through [`Record`], a deserializer that presents it as the struct's fields:
//! a field is the column of its name, a column group (`Vec` field `y`) the columns `y0`,
//! `y1`, ... as one sequence. Columns are found by name, never by position, so a row may gain
//! columns without breaking the reading of older files (the new field `#[serde(default)]` or
//! an `Option`), and columns a row does not name are ignored.
//!
//! An empty cell is `None` for an `Option` and an error for anything else; a cell that does not
//! parse is an error naming its line and column.

use std::fmt;

use csv::StringRecord;
use serde::Deserializer;
use serde::de::value::BorrowedStrDeserializer;
use serde::de::{
    self, DeserializeOwned, DeserializeSeed, IntoDeserializer, MapAccess, SeqAccess, Visitor,
};

use crate::row::field_names;

/// A trace that was read: its header and its whole rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace<R> {
    /// The header's column names.
    pub columns: Vec<String>,
    /// The rows, in file order.
    pub rows: Vec<R>,
    /// The 1-based number of a last line cut mid-write (no line end after it), which is left
    /// out of `rows`.
    pub cut_line: Option<usize>,
}

/// A line of a trace that is not a row of it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line {line}: {message}")]
pub struct ReadError {
    /// 1-based (the header is line 1).
    pub line: usize,
    /// What is wrong there.
    pub message: String,
}

impl<R: DeserializeOwned> Trace<R> {
    /// Reads the text of a trace the way a killed writer leaves it: `Ok(None)` when there is
    /// no complete header line (the writer died before its first flush); else the header and
    /// every whole row, a last line without its line end (cut mid-write) left out and named
    /// in `cut_line`. Damage anywhere else (a row with another number of cells, a cell that
    /// does not parse) is an error: only the end of a file can be cut by a writer's death.
    pub fn parse(text: &str) -> Result<Option<Trace<R>>, ReadError> {
        // Everything up to the last line end is whole; what follows it was cut.
        let whole = match text.rfind('\n') {
            Some(end) => &text[..=end],
            None => "",
        };
        if whole.lines().next().is_none_or(|h| h.trim().is_empty()) {
            return Ok(None);
        }
        let cut = !text[whole.len()..].trim().is_empty();
        let mut reader = csv::ReaderBuilder::new()
            .flexible(true)
            .from_reader(whole.as_bytes());
        let columns: Vec<String> = reader
            .headers()
            .map_err(csv_error)?
            .iter()
            .map(str::to_owned)
            .collect();
        let layout = Layout::new(field_names::<R>(), &columns);
        let mut rows = Vec::new();
        let mut record = StringRecord::new();
        while reader.read_record(&mut record).map_err(csv_error)? {
            let line = record
                .position()
                .map_or(0, |p| usize::try_from(p.line()).unwrap_or(usize::MAX));
            layout
                .check_width(&record)
                .map_err(|message| ReadError { line, message })?;
            let row = R::deserialize(Record {
                layout: &layout,
                record: &record,
            })
            .map_err(|error| error.at(line))?;
            rows.push(row);
        }
        let cut_line = cut.then(|| whole.lines().count() + 1);
        Ok(Some(Trace {
            columns,
            rows,
            cut_line,
        }))
    }
}

fn csv_error(error: csv::Error) -> ReadError {
    let line = error
        .position()
        .map_or(1, |p| usize::try_from(p.line()).unwrap_or(usize::MAX));
    ReadError {
        line,
        message: error.to_string(),
    }
}

/// Where each field of a row struct is in a file's records.
#[derive(Debug)]
struct Layout {
    /// The fields present in the header, in the struct's order.
    fields: Vec<(&'static str, Cells)>,
    /// Cells in a full record.
    width: usize,
    /// Cells in a record whose last column group has no values (the header ends with a
    /// group): its cells are left out.
    without_last_group: Option<usize>,
}

/// A field's cells.
#[derive(Debug)]
enum Cells {
    /// The column of the field's name.
    One(usize),
    /// The columns `{name}0`, `{name}1`, ..., at these positions.
    Group(Vec<usize>),
}

impl Layout {
    fn new(fields: &'static [&'static str], columns: &[String]) -> Layout {
        // A labelled member (`y_true0:x-position[mm]`) is found by its name.
        let position = |name: &str| {
            columns
                .iter()
                .position(|c| crate::row::column_name(c) == name)
        };
        let mut present = Vec::new();
        let mut without_last_group = None;
        for &field in fields {
            if let Some(i) = position(field) {
                present.push((field, Cells::One(i)));
                continue;
            }
            let group: Vec<usize> = (0..)
                .map_while(|i| position(&format!("{field}{i}")))
                .collect();
            if let (Some(&first), Some(&last)) = (group.first(), group.last())
                && last + 1 == columns.len()
                && last - first + 1 == group.len()
            {
                without_last_group = Some(first);
            }
            if !group.is_empty() {
                present.push((field, Cells::Group(group)));
            }
        }
        Layout {
            fields: present,
            width: columns.len(),
            without_last_group,
        }
    }

    fn check_width(&self, record: &StringRecord) -> Result<(), String> {
        let cells = record.len();
        if cells == self.width || Some(cells) == self.without_last_group {
            return Ok(());
        }
        Err(format!(
            "{cells} cells, the header has {} columns (a truncated or mixed file?)",
            self.width
        ))
    }
}

/// Why a record is not a row; located by [`Error::at`].
#[derive(Debug)]
struct Error {
    message: String,
    /// Whether `message` names its column already.
    in_column: bool,
    /// A field the header has no column for.
    missing: Option<&'static str>,
}

impl Error {
    fn cell(column: Column, message: impl fmt::Display) -> Error {
        Error {
            message: format!("column `{column}`{message}"),
            in_column: true,
            missing: None,
        }
    }

    /// Names `column`, unless the message does already.
    fn in_column(self, column: Column) -> Error {
        if self.in_column || self.missing.is_some() {
            return self;
        }
        Error::cell(column, format_args!(": {}", self.message))
    }

    /// The error of a record at `line`.
    fn at(self, line: usize) -> ReadError {
        match self.missing {
            Some(field) => ReadError {
                line: 1,
                message: format!("no column `{field}` in the header"),
            },
            None => ReadError {
                line,
                message: self.message,
            },
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Error {}

impl de::Error for Error {
    fn custom<T: fmt::Display>(message: T) -> Self {
        Error {
            message: message.to_string(),
            in_column: false,
            missing: None,
        }
    }

    fn missing_field(field: &'static str) -> Self {
        Error {
            message: format!("no column `{field}`"),
            in_column: false,
            missing: Some(field),
        }
    }
}

/// A column's name: a field's, or a member of a group (`y1`).
#[derive(Debug, Clone, Copy)]
enum Column {
    Field(&'static str),
    Member(&'static str, usize),
}

impl fmt::Display for Column {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Column::Field(name) => f.write_str(name),
            Column::Member(name, i) => write!(f, "{name}{i}"),
        }
    }
}

/// One record as a row struct's fields.
struct Record<'a> {
    layout: &'a Layout,
    record: &'a StringRecord,
}

impl<'de> Deserializer<'de> for Record<'_> {
    type Error = Error;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        visitor.visit_map(Fields {
            layout: self.layout,
            record: self.record,
            next: 0,
        })
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map struct enum
        identifier ignored_any
    }
}

/// The fields of one record, in the struct's order.
struct Fields<'a> {
    layout: &'a Layout,
    record: &'a StringRecord,
    next: usize,
}

impl<'de> MapAccess<'de> for Fields<'_> {
    type Error = Error;

    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, Error> {
        match self.layout.fields.get(self.next) {
            Some((name, _)) => seed
                .deserialize(BorrowedStrDeserializer::<Error>::new(name))
                .map(Some),
            None => Ok(None),
        }
    }

    fn next_value_seed<V: DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, Error> {
        let Some((name, cells)) = self.layout.fields.get(self.next) else {
            return Err(de::Error::custom("a value asked for past the last field"));
        };
        self.next += 1;
        let column = Column::Field(name);
        match cells {
            Cells::One(i) => seed.deserialize(Cell {
                text: self.record.get(*i).unwrap_or(""),
                column,
            }),
            Cells::Group(positions) => seed.deserialize(Group {
                name,
                positions,
                record: self.record,
            }),
        }
        .map_err(|error| error.in_column(column))
    }
}

/// One cell, parsed as the field's type asks.
struct Cell<'a> {
    text: &'a str,
    column: Column,
}

impl Cell<'_> {
    /// The cell parsed as `T`; `what` names `T` in the error.
    fn parse<T: std::str::FromStr>(&self, what: &str) -> Result<T, Error> {
        if self.text.is_empty() {
            return Err(Error::cell(self.column, " is empty"));
        }
        self.text
            .parse()
            .map_err(|_| Error::cell(self.column, format_args!(": {:?} is not {what}", self.text)))
    }
}

macro_rules! parse_as {
    ($($method:ident => $visit:ident as $ty:ty, $what:literal;)*) => {
        $(
            fn $method<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
                visitor.$visit(self.parse::<$ty>($what)?)
            }
        )*
    };
}

impl<'de> Deserializer<'de> for Cell<'_> {
    type Error = Error;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        visitor.visit_str(self.text)
    }

    parse_as! {
        deserialize_i8 => visit_i64 as i64, "an integer";
        deserialize_i16 => visit_i64 as i64, "an integer";
        deserialize_i32 => visit_i64 as i64, "an integer";
        deserialize_i64 => visit_i64 as i64, "an integer";
        deserialize_i128 => visit_i128 as i128, "an integer";
        deserialize_u8 => visit_u64 as u64, "a non-negative integer";
        deserialize_u16 => visit_u64 as u64, "a non-negative integer";
        deserialize_u32 => visit_u64 as u64, "a non-negative integer";
        deserialize_u64 => visit_u64 as u64, "a non-negative integer";
        deserialize_u128 => visit_u128 as u128, "a non-negative integer";
        deserialize_f32 => visit_f64 as f64, "a number";
        deserialize_f64 => visit_f64 as f64, "a number";
        deserialize_bool => visit_bool as bool, "`true` or `false`";
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        if self.text.is_empty() {
            visitor.visit_none()
        } else {
            visitor.visit_some(self)
        }
    }

    fn deserialize_unit<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        visitor.visit_unit()
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, Error> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Error> {
        visitor.visit_enum(IntoDeserializer::<Error>::into_deserializer(self.text))
    }

    fn deserialize_seq<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, Error> {
        Err(Error::cell(
            self.column,
            format_args!(
                ": one column, where a group `{0}0`, `{0}1`, ... was expected",
                self.column
            ),
        ))
    }

    fn deserialize_ignored_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        visitor.visit_unit()
    }

    serde::forward_to_deserialize_any! {
        char str string bytes byte_buf unit_struct tuple tuple_struct map struct identifier
    }
}

/// A column group's cells, as a sequence.
struct Group<'a> {
    name: &'static str,
    positions: &'a [usize],
    record: &'a StringRecord,
}

impl<'de> Deserializer<'de> for Group<'_> {
    type Error = Error;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        // A record without its last group's cells holds none of them.
        let present = self
            .positions
            .iter()
            .take_while(|&&i| i < self.record.len())
            .count();
        visitor.visit_seq(Members {
            group: self,
            next: 0,
            present,
        })
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map struct enum
        identifier ignored_any
    }
}

/// The members of a column group, in order.
struct Members<'a> {
    group: Group<'a>,
    next: usize,
    present: usize,
}

impl<'de> SeqAccess<'de> for Members<'_> {
    type Error = Error;

    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, Error> {
        if self.next >= self.present {
            return Ok(None);
        }
        let i = self.next;
        self.next += 1;
        let position = self.group.positions.get(i).copied().unwrap_or(usize::MAX);
        let column = Column::Member(self.group.name, i);
        seed.deserialize(Cell {
            text: self.group.record.get(position).unwrap_or(""),
            column,
        })
        .map(Some)
        .map_err(|error| error.in_column(column))
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.present - self.next)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use std::borrow::Cow;

    use serde::{Deserialize, Serialize};

    use super::*;
    use crate::{TraceRow, TraceWriter, header};

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Row {
        k: u64,
        #[serde(serialize_with = "crate::cell::opt_float")]
        a: Option<f64>,
        #[serde(serialize_with = "crate::cell::floats")]
        y: Vec<f64>,
        #[serde(default, serialize_with = "crate::cell::opt_floats")]
        yhat: Vec<Option<f64>>,
        state: Cow<'static, str>,
    }

    impl TraceRow for Row {
        fn time_ns(&self) -> i64 {
            0
        }
    }

    fn parse(text: &str) -> Result<Option<Trace<Row>>, ReadError> {
        Trace::parse(text)
    }

    #[test]
    fn rows_read_back_as_written() {
        let rows = vec![
            Row {
                k: 0,
                a: None,
                y: vec![1.5, -2.5e-7],
                yhat: vec![None, Some(2.5)],
                state: "running".into(),
            },
            Row {
                k: 1,
                a: Some(0.1),
                y: vec![f64::NAN, f64::INFINITY],
                yhat: vec![Some(-1.0), None],
                state: "".into(),
            },
        ];
        let mut w = TraceWriter::new(Vec::new(), &header::<Row>(&[("y", 2), ("yhat", 2)])).unwrap();
        for row in &rows {
            w.write(row).unwrap();
        }
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        assert_eq!(
            text,
            "k,a,y0,y1,yhat0,yhat1,state\n0,,1.5,-0.00000025,,2.5,running\n1,0.1,NaN,inf,-1,,\n"
        );
        let back = parse(&text).unwrap().unwrap();
        assert_eq!(back.columns.len(), 7);
        assert_eq!(back.cut_line, None);
        assert_eq!(back.rows[0], rows[0]);
        assert!(back.rows[1].y[0].is_nan());
        assert_eq!(back.rows[1].yhat, rows[1].yhat);
        assert_eq!(back.rows[1].y[1], f64::INFINITY);
    }

    #[test]
    fn columns_by_name_in_any_order_extra_ones_ignored() {
        let text = "state,extra,yhat1,y0,k,yhat0\nidle,x,2,0.5,7,\n";
        let t = parse(text).unwrap().unwrap();
        let row = &t.rows[0];
        assert_eq!((row.k, row.a), (7, None), "a column the file lacks is None");
        assert_eq!(row.y, [0.5]);
        assert_eq!(row.yhat, [None, Some(2.0)]);
        assert_eq!(row.state, "idle");
        // A group of no columns, `#[serde(default)]`, is empty.
        let t = parse("k,y0,state\n7,0.5,idle\n").unwrap().unwrap();
        assert!(t.rows[0].yhat.is_empty());
    }

    #[test]
    fn bad_cells_name_line_and_column() {
        let e = |text: &str| parse(text).unwrap_err().to_string();
        assert_eq!(
            e("k,y0,yhat0,state\n0,1,2,s\n1,oops,2,s\n"),
            "line 3: column `y0`: \"oops\" is not a number"
        );
        assert_eq!(
            e("k,y0,state\n-1,1,s\n"),
            "line 2: column `k`: \"-1\" is not a non-negative integer"
        );
        assert_eq!(e("k,y0,state\n,1,s\n"), "line 2: column `k` is empty");
        assert_eq!(e("y0,state\n1,s\n"), "line 1: no column `k` in the header");
        assert_eq!(
            e("k,y0,state\n0,1,s,4\n"),
            "line 2: 4 cells, the header has 3 columns (a truncated or mixed file?)"
        );
        assert_eq!(
            e("k,y,state\n0,1,s\n"),
            "line 2: column `y`: one column, where a group `y0`, `y1`, ... was expected"
        );
    }

    #[test]
    fn a_killed_writers_trace_is_read_as_far_as_it_is_whole() {
        // Nothing flushed, or only part of the header.
        for text in ["", "k,y0", "\n"] {
            assert_eq!(parse(text).unwrap(), None, "{text:?}");
        }
        // The header, and a row cut before its line end.
        let t = parse("k,y0,state\n0,1").unwrap().unwrap();
        assert!(t.rows.is_empty());
        assert_eq!(t.cut_line, Some(2));
        // Rows, the last one half written (a number cut short is still a number: the line is
        // dropped for having no line end, not for failing to parse).
        let t = parse("k,y0,state\n0,1,s\n1,2,s\n2,2.5").unwrap().unwrap();
        assert_eq!(t.rows.iter().map(|r| r.k).collect::<Vec<_>>(), [0, 1]);
        assert_eq!(t.cut_line, Some(4));
        // Empty lines are no rows.
        let t = parse("k,y0,state\n0,1,s\n\n1,2,s\n").unwrap().unwrap();
        assert_eq!(t.rows.len(), 2);
        // Damage before the end is not a killed writer's: still an error.
        let e = parse("k,y0,state\n0\n1,2,s\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.message.starts_with("1 cells"), "{e}");
    }

    #[test]
    fn a_record_may_leave_out_a_last_group_of_no_values() {
        #[derive(Debug, Serialize, Deserialize)]
        struct Event {
            t: i64,
            u: Vec<f64>,
        }
        let t: Trace<Event> = Trace::parse("t,u0,u1\n1,0.5,2\n2\n").unwrap().unwrap();
        assert_eq!(t.rows[0].u, [0.5, 2.0]);
        assert!(t.rows[1].u.is_empty());
        // Part of the group is damage.
        let e = Trace::<Event>::parse("t,u0,u1\n1,0.5\n").unwrap_err();
        assert!(e.message.starts_with("2 cells"), "{e}");
        // Only a group that ends the header may be left out.
        let e = Trace::<Row>::parse("k,y0,state\n1\n").unwrap_err();
        assert!(e.message.starts_with("1 cells"), "{e}");
    }
}
