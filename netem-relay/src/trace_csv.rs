//! Delay traces as CSV: the format the relay replays and netprobe writes.
//!
//! A module of its own, below the profile (which loads a trace when it is read) and the delay
//! stage (which replays it).

use serde::{Deserialize, Serialize};

/// Unit of the numbers in a trace CSV.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum TraceUnit {
    /// Nanoseconds.
    Ns,
    /// Microseconds.
    Us,
    /// Milliseconds.
    #[default]
    Ms,
    /// Seconds.
    S,
}

impl TraceUnit {
    /// Nanoseconds per unit.
    pub fn nanos(self) -> f64 {
        match self {
            TraceUnit::Ns => 1.0,
            TraceUnit::Us => 1e3,
            TraceUnit::Ms => 1e6,
            TraceUnit::S => 1e9,
        }
    }
}

/// Parse a delay trace: one value per line in `column` (by header name; default the first
/// column), numbers in `unit`, an empty cell or `lost` for a lost packet, `#` comments.
pub fn parse_trace_csv(
    text: &str,
    column: Option<&str>,
    unit: TraceUnit,
) -> Result<Vec<Option<u64>>, String> {
    let mut index = 0usize;
    let mut need_header = column.is_some();
    let mut values = Vec::new();
    for (number, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if need_header {
            let name = column.unwrap_or_default();
            index = cells
                .iter()
                .position(|c| c.trim_matches('"') == name)
                .ok_or_else(|| {
                    format!(
                        "line {}: no column named `{name}` in the header",
                        number + 1
                    )
                })?;
            need_header = false;
            continue;
        }
        let cell = cells.get(index).copied().unwrap_or("");
        if cell.is_empty() || cell.eq_ignore_ascii_case("lost") {
            values.push(None);
            continue;
        }
        match cell.parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => {
                values.push(Some((v * unit.nanos()).round() as u64))
            }
            _ if values.is_empty() && column.is_none() => {} // a header line without `column`
            _ => {
                return Err(format!(
                    "line {}: `{cell}` is not a non-negative number of {unit:?}, empty, or `lost`",
                    number + 1
                ));
            }
        }
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trace_csv_with_header_column_and_losses() {
        let text = "# measured\nseq,rtt_ms,owd_ms\n1,2.0,1.5\n2,2.2,lost\n3,,\n4,3,1.25\n";
        let v = parse_trace_csv(text, Some("owd_ms"), TraceUnit::Ms).unwrap();
        assert_eq!(v, [Some(1_500_000), None, None, Some(1_250_000)]);
        let v = parse_trace_csv("delay\n10\n20\n", None, TraceUnit::Us).unwrap();
        assert_eq!(v, [Some(10_000), Some(20_000)]);
        let e = parse_trace_csv("1\nx\n", None, TraceUnit::Ms).unwrap_err();
        assert!(e.contains("line 2"), "{e}");
    }
}
