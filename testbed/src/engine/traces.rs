//! The run directory's CSV files, written with the very row types the daemons write
//! ([`sensor_node::record`], [`actuator_node::record`], [`plant_sim::record`], and the
//! controller's [`ncs_shell::controller::trace::TraceFile`]) through the same
//! [`ncs_trace::TraceWriter`], so `ncs report` reads a run of either engine alike. The one
//! file of the testbed's own is `network-trace.csv`, every packet's ground truth.

use std::fmt::Write as _;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use ncs_trace::{TraceRow, TraceWriter, push_opt};

use super::network::PacketRecord;

/// Header of the testbed's own per-packet ground truth (`network-trace.csv`).
pub const NETWORK_HEADER: &str = "direction,id,kind,len,sent_ns,delivered_ns,delay_ns";

/// A trace file with its header written.
#[derive(Debug)]
pub(crate) struct Csv(TraceWriter<BufWriter<File>>);

impl Csv {
    pub(crate) fn create(path: &Path, header: &str) -> std::io::Result<Csv> {
        let out = BufWriter::with_capacity(1 << 16, File::create(path)?);
        Ok(Csv(TraceWriter::new(out, header)?))
    }

    pub(crate) fn write(&mut self, row: &impl TraceRow) -> std::io::Result<()> {
        self.0.write(row)
    }

    pub(crate) fn finish(self) -> std::io::Result<()> {
        self.0.finish().map(|_| ())
    }
}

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
