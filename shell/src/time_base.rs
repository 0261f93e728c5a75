//! A node's time base: the mapping from its clock to reference time, and the clock-sync
//! service that keeps it current.
//!
//! The reference node's clock *is* reference time (the identity, for ever). Any other node
//! runs the clocksync service ([`crate::clock_service`]) against the reference node's server;
//! [`TimeBase`] holds it for the daemon's whole run. At the end the daemon calls
//! [`TimeBase::finish`]: the service stops, the whole snapshot goes to `<node>-clock.json`, and
//! the record comes back for the stats file, which is then written once and complete
//! ([`crate::stats::write_stats`]).

use std::path::PathBuf;

use ncs_protocol::time::ClockMapping;
use ncs_runtime::ticker::{MappingHandle, TickerError};

use crate::clock_service::ClockService;

/// The node's time base for one run.
#[derive(Debug)]
pub struct TimeBase {
    handle: MappingHandle,
    record: Option<ClockRecord>,
}

/// What to record about the clock at the end of the run, and where.
#[derive(Debug)]
struct ClockRecord {
    /// The node's name, for the file (`controller`, `supervisor`).
    node: String,
    out_dir: PathBuf,
    service: Option<ClockService>,
    /// The record when there is no service (the reference node, or an assumed identity).
    fixed: Option<serde_json::Value>,
    /// The first estimate's snapshot, recorded as `initial` beside the final one so that a
    /// report can show how the periodic re-fit moved the bound.
    initial: Option<serde_json::Value>,
}

impl TimeBase {
    /// The identity mapping with nothing recorded (tests and tools that own their clock).
    pub fn identity() -> Result<Self, TickerError> {
        Ok(MappingHandle::new(ClockMapping::IDENTITY)?.into())
    }

    /// The reference node, or a node that assumes its clock is reference time: the identity,
    /// recorded as `fixed` (e.g. `{"source": "reference", "uncertainty-ns": 0.0}`).
    pub fn fixed(
        node: impl std::fmt::Display,
        out_dir: PathBuf,
        fixed: serde_json::Value,
    ) -> Result<Self, TickerError> {
        Ok(TimeBase {
            handle: MappingHandle::new(ClockMapping::IDENTITY)?,
            record: Some(ClockRecord {
                node: node.to_string(),
                out_dir,
                service: None,
                fixed: Some(fixed),
                initial: None,
            }),
        })
    }

    /// A node synchronised by `service` (which has its first estimate).
    pub fn synchronised(
        node: impl std::fmt::Display,
        out_dir: PathBuf,
        service: ClockService,
    ) -> Self {
        let initial = serde_json::to_value(service.snapshot()).ok();
        TimeBase {
            handle: service.handle(),
            record: Some(ClockRecord {
                node: node.to_string(),
                out_dir,
                service: Some(service),
                fixed: None,
                initial,
            }),
        }
    }

    /// The mapping the ticker and the packet stamps follow.
    pub fn handle(&self) -> &MappingHandle {
        &self.handle
    }

    /// The bound on this node's offset from reference time now, ns: 0 on the reference node
    /// (or an identity assumed by configuration), the clocksync service's current bound on a
    /// synchronised node, `None` when nothing is recorded or no estimate exists.
    pub fn sync_bound_ns(&self) -> Option<f64> {
        let record = self.record.as_ref()?;
        match &record.service {
            Some(service) => service.snapshot().uncertainty_now_ns,
            None => record
                .fixed
                .as_ref()
                .and_then(|f| f.get("uncertainty-ns"))
                .and_then(serde_json::Value::as_f64),
        }
    }

    /// Stops the clock sync, writes `<node>-clock.json` into the out directory (if it exists:
    /// the daemon owns it, and one that failed before creating it leaves nothing behind) and
    /// returns the record for `clock-sync` in the stats. `None` when nothing is recorded; a
    /// second call returns `None`.
    pub fn finish(&mut self) -> Option<serde_json::Value> {
        self.record.take().and_then(ClockRecord::finish)
    }
}

impl From<MappingHandle> for TimeBase {
    fn from(handle: MappingHandle) -> Self {
        TimeBase {
            handle,
            record: None,
        }
    }
}

impl Drop for TimeBase {
    fn drop(&mut self) {
        // A daemon that failed before its end still leaves the clock file behind.
        let _ = self.finish();
    }
}

impl ClockRecord {
    fn finish(mut self) -> Option<serde_json::Value> {
        let snapshot = match self.service.take() {
            Some(service) => serde_json::to_value(service.stop()),
            None => Ok(self.fixed.take().unwrap_or(serde_json::Value::Null)),
        };
        let mut snapshot = match snapshot {
            Ok(snapshot) => snapshot,
            Err(error) => {
                tracing::warn!(%error, "Could not serialise the clock-sync snapshot");
                return None;
            }
        };
        if let (Some(initial), Some(object)) = (self.initial.take(), snapshot.as_object_mut()) {
            object.insert("initial".into(), initial);
        }
        self.write_clock_file(&snapshot);
        Some(snapshot)
    }

    fn write_clock_file(&self, snapshot: &serde_json::Value) {
        if !self.out_dir.is_dir() {
            return;
        }
        let clock_file = self.out_dir.join(format!("{}-clock.json", self.node));
        let text = match serde_json::to_string_pretty(snapshot) {
            Ok(text) => text + "\n",
            Err(error) => {
                tracing::warn!(%error, "Could not serialise the clock-sync snapshot");
                return;
            }
        };
        if let Err(error) = std::fs::write(&clock_file, text) {
            tracing::warn!(%error, file = %clock_file.display(), "Could not write the clock-sync snapshot");
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use ncs_experiment::Role;

    #[test]
    fn a_fixed_time_base_records_once_and_writes_the_clock_file() {
        let dir = tempfile::tempdir().unwrap();
        let fixed = serde_json::json!({"source": "reference", "uncertainty-ns": 0.0});
        let mut time_base =
            TimeBase::fixed(Role::Plant, dir.path().to_owned(), fixed.clone()).unwrap();
        assert_eq!(time_base.finish(), Some(fixed.clone()));
        assert_eq!(time_base.finish(), None);
        let written: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("plant-clock.json")).unwrap())
                .unwrap();
        assert_eq!(written, fixed);
    }

    #[test]
    fn a_bare_mapping_records_nothing() {
        let mut time_base = TimeBase::identity().unwrap();
        assert_eq!(time_base.finish(), None);
    }
}
