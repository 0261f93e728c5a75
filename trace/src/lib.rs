//! The run directory's CSV traces, written the same way by the daemons and by the
//! virtual-time testbed, and read back by the report.
//!
//! Why one crate: a run of either engine must give files that `ncs report` reads alike, column
//! for column and byte for byte in the formats of the values. So each node's crate defines each
//! of its traces once, as a row struct implementing [`TraceRow`] (serde `Serialize` and
//! `Deserialize`; its fields are the columns, in order, named as in the header). Both engines
//! write these rows through one [`TraceWriter`], and the report reads them back into the same
//! structs with [`Trace::parse`]. A new column is one edit: a field of the row struct (with
//! `#[serde(default)]` or as an `Option`, so that runs recorded without it still read).
//!
//! The format: a header line, then one line per row; every field is a number, a fixed keyword
//! or empty (an unknown value, an `Option`'s `None`). Floats are in Rust's shortest round-trip
//! form (`Display`: `0.1`, `-0.00000025`, `1`), so a value read back is bit-for-bit the value
//! written; the row structs ask for it with `#[serde(serialize_with = ...)]` and the
//! functions of [`cell`], because the `csv` crate's own float format (`ryu`) writes `1.0` and
//! `1e-7` instead. No field holds a comma, a quote or a line end, so nothing is quoted.
//!
//! Columns whose number depends on the plant (`y0,y1,...`, `u0,...`) are one `Vec` field of the
//! row, a *column group*: the header names its columns `{field}{i}` ([`header`]), the writer
//! writes its values in place (the `csv` serializer writes a sequence inside a record as
//! consecutive fields), and the reader collects the columns `{field}0`, `{field}1`, ... back
//! into the `Vec`; a group field is `#[serde(default)]`, as a group of no columns (a plant
//! without inputs) has nothing in the header to read. The `csv` crate's own deserializer maps one header name to one field, and
//! serde's `flatten` through it loses the rule that an empty cell is `None` (values are
//! buffered untyped), so the reader hands serde each record through a small deserializer of
//! its own ([`read`]) that knows the groups; parsing the CSV (quoting, lines, UTF-8) is the
//! `csv` crate's.
//!
//! In a run directory the members of the groups that follow a plant signal are labelled with
//! it ([`label_columns`]): `y_true0:x-position[mm]`, `u_applied1:y-current[mA]`; a reader
//! finds them by the name before the `:` ([`column_name`]), so labelled and plain headers
//! read alike.
//!
//! A trace of a run directory is written [`TraceWriter::timed`]: its first column, `t_s`, is
//! the row's time in seconds from the run's epoch (exact decimals), beside the row's own
//! nanosecond stamps, for analysis tools; the reader ignores it like any column that is not
//! a field.
//!
//! Rows are buffered, and written out every [`FLUSH_EVERY_NS`] of *row* time (the rows' own
//! time stamps; no clock is read, so the schedule is pure and the same in both engines): a
//! node killed with SIGKILL runs no destructor, and its trace then ends at most that long
//! before its death instead of being lost with the buffer. The reader takes a trace as such a
//! node leaves it: a missing or partial header, or a last line cut mid-write, is reported, not
//! an error ([`Trace::parse`]).
//!
//! A trace that cannot be written (a full disk) is closed at its first failure: the writer
//! returns that error once, counts every later row as lost and writes nothing more, so the
//! file stays a prefix of the trace that a reader can use ([`TraceWriter::write`],
//! [`TraceStatus`]). The node's run goes on.
//!
//! Sans-IO in the sense that matters: the writer takes any [`std::io::Write`] and the reader a
//! string; the caller opens the file.
#![forbid(unsafe_code)]

pub mod cell;
mod flush;
pub mod read;
mod row;
mod writer;

pub use flush::{FLUSH_EVERY_NS, FlushSchedule};
pub use read::{ReadError, Trace};
pub use row::{TraceRow, column_name, header, label_columns, signal_label};
pub use writer::{NotWritten, TIME_COLUMN, TraceStatus, TraceWriter, seconds};
