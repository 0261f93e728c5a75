//! The run directory's CSV traces, written the same way by the daemons and by the
//! virtual-time testbed.
//!
//! Why one crate: a run of either engine must give files that `ncs report` reads alike, column
//! for column and byte for byte in the formats of the values. So each node's crate defines its
//! trace rows once, as types implementing [`TraceRow`] (the fields and their formats), and both
//! engines write them through one [`TraceWriter`]. A new column is one edit, in the row type.
//!
//! The format: a header line, then one line per row; every field is an integer, a fixed
//! keyword or empty (an unknown value); floats in Rust's shortest round-trip form (`Display`),
//! so a value read back is bit-for-bit the value written. No field holds a comma or a quote,
//! so no quoting is needed.
//!
//! Rows are buffered, and written out every [`FLUSH_EVERY_NS`] of *row* time (the rows' own
//! time stamps; no clock is read, so the schedule is pure and the same in both engines): a
//! node killed with SIGKILL runs no destructor, and its trace then ends at most that long
//! before its death instead of being lost with the buffer.
//!
//! Sans-IO in the sense that matters: the writer takes any [`std::io::Write`]; the caller opens
//! the file.
#![forbid(unsafe_code)]

mod flush;
mod writer;

pub use flush::{FLUSH_EVERY_NS, FlushSchedule};
pub use writer::{TraceRow, TraceWriter, header_with, push_opt, push_values};
