//! The run directory's CSV files, column for column the daemons' (so `ncs report` reads a run
//! of either engine).
//!
//! Where a daemon's trace writer is public it is used as is (the controller's
//! [`ncs_shell::controller::trace::TraceFile`]); the sensor's, the actuator's and the
//! plant's row writers are private to their crates, so this module writes the same headers
//! (their public `HEADER` constants and `header` functions) and the same field formats:
//! integers, fixed keywords, empty fields for unknown values, and floats in Rust's shortest
//! round-trip form. The tests check the headers against the daemons' constants.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use actuator_node::{ActuatorState, InputSource};
use ncs_protocol::time::RefTime;
use ncs_shell::actuator::trace::{
    ARRIVAL_HEADER, EVENT_HEADER, TICK_HEADER, source_name as actuator_source,
    state_name as actuator_state,
};
use ncs_shell::plant::trace::{fault_label, header as plant_header};
use plant_sim::GroundTruth;

use super::network::PacketRecord;

/// Header of the testbed's own per-packet ground truth (`network-trace.csv`).
pub const NETWORK_HEADER: &str = "direction,id,kind,len,sent_ns,delivered_ns,delay_ns";

/// A CSV file with its header written.
#[derive(Debug)]
pub(crate) struct Csv {
    out: BufWriter<File>,
    line: String,
}

fn opt<T: std::fmt::Display>(line: &mut String, v: Option<T>) {
    line.push(',');
    if let Some(v) = v {
        // Writing to a String cannot fail.
        let _ = write!(line, "{v}");
    }
}

impl Csv {
    pub(crate) fn create(path: &Path, header: &str) -> std::io::Result<Csv> {
        let mut out = BufWriter::with_capacity(1 << 16, File::create(path)?);
        writeln!(out, "{header}")?;
        Ok(Csv {
            out,
            line: String::with_capacity(256),
        })
    }

    fn end_line(&mut self) -> std::io::Result<()> {
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())
    }

    pub(crate) fn finish(mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    /// A row of `sensor-trace.csv` (sensor-node's `daemon::trace::HEADER`, then `y0..`).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn sensor_row(
        &mut self,
        k: u64,
        k_fast: u64,
        sampled_at_ns: i64,
        plant_time_ns: Option<i64>,
        lateness_ns: i64,
        daq_read_ns: i64,
        sent_at_ns: Option<i64>,
        read_to_send_ns: Option<i64>,
        outputs: &[f64],
    ) -> std::io::Result<()> {
        self.line.clear();
        let _ = write!(self.line, "{k},{k_fast},{sampled_at_ns}");
        opt(&mut self.line, plant_time_ns);
        let _ = write!(self.line, ",{lateness_ns},{daq_read_ns}");
        opt(&mut self.line, sent_at_ns);
        opt(&mut self.line, read_to_send_ns);
        for y in outputs {
            let _ = write!(self.line, ",{y}");
        }
        self.end_line()
    }

    /// A row of `actuator-trace.csv` (actuator-node's `TICK_HEADER`, then `u0..`).
    pub(crate) fn actuator_tick(&mut self, row: &ActuatorTickRow<'_>) -> std::io::Result<()> {
        self.line.clear();
        let _ = write!(
            self.line,
            "{},{},{},{},{}",
            row.k,
            row.deadline_ns,
            row.lateness_ns,
            actuator_source(row.source),
            actuator_state(row.state)
        );
        opt(&mut self.line, row.plan_computed_at);
        opt(&mut self.line, row.tau_ca_ns);
        let _ = write!(self.line, ",{},{}", row.buffer_depth, row.steps_covered);
        opt(&mut self.line, row.daq_write_ns);
        opt(&mut self.line, row.tick_to_write_ns);
        opt(&mut self.line, row.rx_to_write_ns);
        for u in row.applied {
            let _ = write!(self.line, ",{u}");
        }
        self.end_line()
    }

    /// A row of `actuator-events.csv` (actuator-node's `EVENT_HEADER`, then `u0..`).
    pub(crate) fn actuator_event(
        &mut self,
        received_at: RefTime,
        command: &str,
        accepted: bool,
        state: ActuatorState,
        applied_now: Option<&[f64]>,
    ) -> std::io::Result<()> {
        self.line.clear();
        let _ = write!(
            self.line,
            "{},{},{},{},",
            received_at.as_nanos(),
            command,
            if accepted { "accepted" } else { "refused" },
            actuator_state(state)
        );
        for u in applied_now.unwrap_or(&[]) {
            let _ = write!(self.line, ",{u}");
        }
        self.end_line()
    }

    /// A row of `actuator-arrivals.csv` (actuator-node's `ARRIVAL_HEADER`, then `u0..`).
    pub(crate) fn actuator_arrival(&mut self, row: &ActuatorArrivalRow<'_>) -> std::io::Result<()> {
        self.line.clear();
        let _ = write!(self.line, "{}", row.arrived_at_ns);
        opt(&mut self.line, row.current_k);
        let _ = write!(self.line, ",{},{}", row.computed_at, row.plan_step);
        opt(&mut self.line, row.tau_ca_ns);
        opt(&mut self.line, row.daq_write_ns);
        opt(&mut self.line, row.rx_to_write_ns);
        for u in row.applied {
            let _ = write!(self.line, ",{u}");
        }
        self.end_line()
    }

    /// A row of `plant-trace.csv` (plant-sim's `daemon::trace::header`).
    pub(crate) fn plant_row(
        &mut self,
        record: &GroundTruth,
        epoch: RefTime,
        step_ns: i64,
    ) -> std::io::Result<()> {
        self.line.clear();
        let end_ns = record.end.as_nanos();
        let _ = write!(
            self.line,
            "{},{}",
            end_ns / step_ns,
            (epoch + record.end).as_nanos()
        );
        for values in [
            &record.true_outputs,
            &record.measured_outputs,
            &record.commanded,
            &record.applied,
        ] {
            for v in values {
                let _ = write!(self.line, ",{v}");
            }
        }
        self.line.push(',');
        for (i, fault) in record.faults.iter().enumerate() {
            if i > 0 {
                self.line.push(';');
            }
            self.line.push_str(&fault_label(fault));
        }
        self.end_line()
    }

    /// A row of `network-trace.csv`.
    pub(crate) fn packet(
        &mut self,
        direction: &str,
        id: usize,
        record: &PacketRecord,
    ) -> std::io::Result<()> {
        self.line.clear();
        let _ = write!(
            self.line,
            "{direction},{id},{},{},{}",
            record.kind.name(),
            record.len,
            record.sent_ns
        );
        opt(&mut self.line, record.delivered_ns);
        opt(
            &mut self.line,
            record.delivered_ns.map(|d| d - record.sent_ns),
        );
        self.end_line()
    }
}

/// One actuator tick, as the daemon's `TickRow`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ActuatorTickRow<'a> {
    pub(crate) k: u64,
    pub(crate) deadline_ns: i64,
    pub(crate) lateness_ns: i64,
    pub(crate) source: InputSource,
    pub(crate) state: ActuatorState,
    pub(crate) plan_computed_at: Option<u64>,
    pub(crate) tau_ca_ns: Option<i64>,
    pub(crate) buffer_depth: usize,
    pub(crate) steps_covered: usize,
    pub(crate) daq_write_ns: Option<i64>,
    pub(crate) tick_to_write_ns: Option<i64>,
    pub(crate) rx_to_write_ns: Option<i64>,
    pub(crate) applied: &'a [f64],
}

/// One input applied on a plan's arrival, as the daemon's `ArrivalRow`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ActuatorArrivalRow<'a> {
    pub(crate) arrived_at_ns: i64,
    pub(crate) current_k: Option<u64>,
    pub(crate) computed_at: u64,
    pub(crate) plan_step: u64,
    pub(crate) tau_ca_ns: Option<i64>,
    pub(crate) daq_write_ns: Option<i64>,
    pub(crate) rx_to_write_ns: Option<i64>,
    pub(crate) applied: &'a [f64],
}

/// The sensor trace's full header for `outputs` values.
pub(crate) fn sensor_header(outputs: usize) -> String {
    let mut header = ncs_shell::sensor::trace::HEADER.to_owned();
    for i in 0..outputs {
        let _ = write!(header, ",y{i}");
    }
    header
}

/// The actuator traces' full headers for `inputs` values.
pub(crate) fn actuator_headers(inputs: usize) -> (String, String) {
    let mut tick = TICK_HEADER.to_owned();
    let mut event = EVENT_HEADER.to_owned();
    for i in 0..inputs {
        let _ = write!(tick, ",u{i}");
        let _ = write!(event, ",u{i}");
    }
    (tick, event)
}

/// The on-arrival trace's full header for `inputs` values.
pub(crate) fn actuator_arrival_header(inputs: usize) -> String {
    let mut header = ARRIVAL_HEADER.to_owned();
    for i in 0..inputs {
        let _ = write!(header, ",u{i}");
    }
    header
}

/// The plant trace's header.
pub(crate) fn plant_trace_header(outputs: usize, inputs: usize) -> String {
    plant_header(outputs, inputs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_have_as_many_fields_as_their_headers() {
        let scratch = tempfile::Builder::new()
            .prefix("testbed-traces-")
            .tempdir()
            .unwrap();
        let dir = scratch.path();
        let (tick_header, event_header) = actuator_headers(2);
        let mut tick = Csv::create(&dir.join("t.csv"), &tick_header).unwrap();
        tick.actuator_tick(&ActuatorTickRow {
            k: 1,
            deadline_ns: 10,
            lateness_ns: 0,
            source: InputSource::Hold,
            state: ActuatorState::Running,
            plan_computed_at: None,
            tau_ca_ns: Some(5),
            buffer_depth: 0,
            steps_covered: 0,
            daq_write_ns: Some(1),
            tick_to_write_ns: None,
            rx_to_write_ns: None,
            applied: &[0.5, -1.0],
        })
        .unwrap();
        tick.finish().unwrap();
        let mut events = Csv::create(&dir.join("e.csv"), &event_header).unwrap();
        events
            .actuator_event(
                RefTime::from_nanos(3),
                "start",
                true,
                ActuatorState::Running,
                None,
            )
            .unwrap();
        events.finish().unwrap();
        let mut sensor = Csv::create(&dir.join("s.csv"), &sensor_header(2)).unwrap();
        sensor
            .sensor_row(3, 30, 7, None, 0, 40, Some(9), Some(2), &[0.1, 2.0])
            .unwrap();
        sensor.finish().unwrap();
        for (file, want) in [
            ("t.csv", "1,10,0,hold,running,,5,0,0,1,,,0.5,-1"),
            ("e.csv", "3,start,accepted,running,"),
            ("s.csv", "3,30,7,,0,40,9,2,0.1,2"),
        ] {
            let text = std::fs::read_to_string(dir.join(file)).unwrap();
            let lines: Vec<&str> = text.lines().collect();
            assert_eq!(lines[1], want, "{file}");
            let fields = |l: &str| l.split(',').count();
            if file != "e.csv" {
                assert_eq!(fields(lines[0]), fields(lines[1]), "{file}");
            } else {
                // No inputs applied at once: the u columns are absent, as in the daemon.
                assert_eq!(fields(lines[0]) - 2, fields(lines[1]), "{file}");
            }
        }
    }

    #[test]
    fn arrival_rows_are_the_daemons() {
        let scratch = tempfile::Builder::new()
            .prefix("testbed-arrivals-")
            .tempdir()
            .unwrap();
        let path = scratch.path().join("a.csv");
        let mut csv = Csv::create(&path, &actuator_arrival_header(1)).unwrap();
        for current_k in [Some(12), None] {
            csv.actuator_arrival(&ActuatorArrivalRow {
                arrived_at_ns: 127_300_000,
                current_k,
                computed_at: 12,
                plan_step: 12,
                tau_ca_ns: Some(6_800_000),
                daq_write_ns: Some(30_000),
                rx_to_write_ns: None,
                applied: &[-0.5],
            })
            .unwrap();
        }
        csv.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        // The same lines as actuator-node's `daemon::trace` test writes for the same row.
        assert_eq!(lines[0], format!("{ARRIVAL_HEADER},u0"));
        assert_eq!(lines[1], "127300000,12,12,12,6800000,30000,,-0.5");
        assert_eq!(lines[2], "127300000,,12,12,6800000,30000,,-0.5");
    }
}
