//! The nodes' final JSON stats (`sensor-stats.json`, `controller-stats.json`, ...), read as
//! untyped JSON.
//!
//! Why untyped: each node's stats struct is its own (and grows as the node does); the report
//! needs a handful of fields from each (ticker counters and lateness percentiles, packets sent,
//! samples taken) and must keep working on stats from an older or newer build. A field that is
//! missing is simply not reported; a file that is not JSON is an error naming its line.

use std::path::Path;

use serde_json::Value;

use super::error::ReportError;

/// One stats file.
#[derive(Debug, Clone)]
pub(crate) struct Stats {
    value: Value,
}

impl Stats {
    /// Reads `path` as a killed node may leave it: `(None, None)` when it does not exist,
    /// `(None, Some(why))` when it is empty (created, never written: missing data, not an
    /// error). Bad JSON is an error naming its line, a cut file included: the nodes write
    /// their stats once, at the end, so a cut one is a fault worth stopping for.
    pub(crate) fn read_lenient(
        path: &Path,
    ) -> Result<(Option<Stats>, Option<String>), ReportError> {
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((None, None)),
            Err(source) => {
                return Err(ReportError::Read {
                    file: path.to_owned(),
                    source,
                });
            }
        };
        if text.trim().is_empty() {
            return Ok((None, Some("empty; treated as missing".into())));
        }
        Stats::parse(path, &text).map(|s| (Some(s), None))
    }

    /// Parses the text of `path`.
    pub(crate) fn parse(path: &Path, text: &str) -> Result<Stats, ReportError> {
        let value: Value = serde_json::from_str(text)
            .map_err(|e| ReportError::malformed(path, e.line(), format!("not valid JSON: {e}")))?;
        if !value.is_object() {
            return Err(ReportError::malformed(path, 1, "expected a JSON object"));
        }
        Ok(Stats { value })
    }

    /// The value at a path of keys, e.g. `["ticker", "lateness", "p99-ns"]`.
    pub(crate) fn get(&self, path: &[&str]) -> Option<&Value> {
        path.iter().try_fold(&self.value, |v, key| v.get(key))
    }

    /// A number at `path` (integers and floats alike).
    pub(crate) fn f64(&self, path: &[&str]) -> Option<f64> {
        self.get(path).and_then(Value::as_f64)
    }

    /// An unsigned integer at `path`.
    pub(crate) fn u64(&self, path: &[&str]) -> Option<u64> {
        self.get(path).and_then(Value::as_u64)
    }

    /// A signed integer at `path`.
    pub(crate) fn i64(&self, path: &[&str]) -> Option<i64> {
        self.get(path).and_then(Value::as_i64)
    }

    /// A string at `path`.
    pub(crate) fn str(&self, path: &[&str]) -> Option<&str> {
        self.get(path).and_then(Value::as_str)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_and_errors() {
        let s = Stats::parse(
            Path::new("s.json"),
            r#"{"ticker": {"ticks": 5, "lateness": {"p99-ns": 1200}}, "strategy": "pid"}"#,
        )
        .unwrap();
        assert_eq!(s.u64(&["ticker", "ticks"]), Some(5));
        assert_eq!(s.f64(&["ticker", "lateness", "p99-ns"]), Some(1200.0));
        assert_eq!(s.str(&["strategy"]), Some("pid"));
        assert_eq!(s.u64(&["ticker", "nothing"]), None);
        let e = Stats::parse(Path::new("s.json"), "{\n\"a\": }")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("s.json:2: not valid JSON"), "{e}");
    }

    #[test]
    fn empty_stats_are_missing_data_and_bad_json_an_error() {
        let dir = tempfile::Builder::new()
            .prefix("report-stats-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("s.json");
        std::fs::write(&path, "").unwrap();
        let (stats, note) = Stats::read_lenient(&path).unwrap();
        assert!(stats.is_none());
        assert!(note.unwrap().starts_with("empty"));
        for bad in ["{\"a\": }", "{\"ticker\": {\"ticks\": 5"] {
            std::fs::write(&path, bad).unwrap();
            assert!(Stats::read_lenient(&path).is_err(), "{bad}");
        }
        std::fs::write(&path, "{\"a\": 1}").unwrap();
        assert_eq!(
            Stats::read_lenient(&path).unwrap().0.unwrap().u64(&["a"]),
            Some(1)
        );
        let (none, note) = Stats::read_lenient(&dir.path().join("absent.json")).unwrap();
        assert!(none.is_none() && note.is_none());
    }
}
