//! The run directory's CSV files are written with the very row types the daemons write
//! ([`sensor_node::record`], [`actuator_node::record`], [`plant_sim::record`],
//! [`controller_node::record`]) through the same [`ncs_shell::trace_file::TraceFile`], so
//! `ncs report` reads a run of either engine alike. This module holds the one file of the
//! testbed's own, `network-trace.csv`: every packet's ground truth.

use std::fmt::Write as _;

use ncs_trace::{TraceRow, push_opt};

use super::network::PacketRecord;

/// Header of the testbed's own per-packet ground truth (`network-trace.csv`).
pub const NETWORK_HEADER: &str = "direction,id,kind,len,sent_ns,delivered_ns,delay_ns";

/// A row of `network-trace.csv`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PacketRow<'a> {
    pub(crate) direction: &'a str,
    pub(crate) id: usize,
    pub(crate) record: &'a PacketRecord,
}

impl TraceRow for PacketRow<'_> {
    fn time_ns(&self) -> i64 {
        self.record.sent_ns
    }

    fn write_fields(&self, line: &mut String) {
        let r = self.record;
        // Writing to a String cannot fail.
        let _ = write!(
            line,
            "{},{},{},{},{}",
            self.direction,
            self.id,
            r.kind.name(),
            r.len,
            r.sent_ns
        );
        push_opt(line, r.delivered_ns);
        push_opt(line, r.delivered_ns.map(|d| d - r.sent_ns));
    }
}
