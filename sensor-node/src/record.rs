//! The sensor's trace row (`sensor-trace.csv`): one per measurement, sent or not.
//!
//! Defined once, here, and written by the daemon and the testbed alike through
//! [`ncs_trace::TraceWriter`].

use std::fmt::Write as _;

use ncs_trace::{TraceRow, header_with, push_opt, push_values};

/// Columns before the outputs (`y0`, `y1`, ...).
pub const HEADER: &str =
    "k,k_fast,sampled_at_ns,plant_time_ns,lateness_ns,daq_read_ns,sent_at_ns,read_to_send_ns";

/// The trace's header for `outputs` outputs.
pub fn header(outputs: usize) -> String {
    header_with(HEADER, "y", outputs)
}

/// One measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleRow<'a> {
    /// The control step.
    pub k: u64,
    /// The fast (sampling) step.
    pub k_fast: u64,
    /// When it was sampled (reference time, ns).
    pub sampled_at_ns: i64,
    /// The plant's own time of the sample, when the DAQ reports it.
    pub plant_time_ns: Option<i64>,
    /// How late the sampling tick ran.
    pub lateness_ns: i64,
    /// The DAQ read's duration.
    pub daq_read_ns: i64,
    /// When the packet was sent; `None` when it could not be.
    pub sent_at_ns: Option<i64>,
    /// From the read's return to the send.
    pub read_to_send_ns: Option<i64>,
    /// The (filtered) outputs sent.
    pub outputs: &'a [f64],
}

impl TraceRow for SampleRow<'_> {
    fn time_ns(&self) -> i64 {
        self.sampled_at_ns
    }

    fn write_fields(&self, line: &mut String) {
        // Writing to a String cannot fail.
        let _ = write!(line, "{},{},{}", self.k, self.k_fast, self.sampled_at_ns);
        push_opt(line, self.plant_time_ns);
        let _ = write!(line, ",{},{}", self.lateness_ns, self.daq_read_ns);
        push_opt(line, self.sent_at_ns);
        push_opt(line, self.read_to_send_ns);
        push_values(line, self.outputs);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use ncs_trace::TraceWriter;

    use super::*;

    #[test]
    fn rows_are_numbers_with_empty_missing_fields() {
        let mut trace = TraceWriter::new(Vec::new(), &header(2)).unwrap();
        trace
            .write(&SampleRow {
                k: 3,
                k_fast: 30,
                sampled_at_ns: 30_000_123,
                plant_time_ns: None,
                lateness_ns: 52_000,
                daq_read_ns: 40_000,
                sent_at_ns: Some(30_100_000),
                read_to_send_ns: None,
                outputs: &[0.1, -2.5e-7],
            })
            .unwrap();
        let text = String::from_utf8(trace.finish().unwrap()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], format!("{HEADER},y0,y1"));
        assert_eq!(
            lines[1],
            "3,30,30000123,,52000,40000,30100000,,0.1,-0.00000025"
        );
        let back: f64 = lines[1].rsplit(',').next().unwrap().parse().unwrap();
        assert_eq!(back, -2.5e-7);
    }
}
