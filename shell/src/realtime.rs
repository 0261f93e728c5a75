//! Real-time scheduling asked for on a tool's command line (`--realtime-priority`, `--cpu`).
//!
//! The node daemons take their real-time settings per tick thread from their configuration;
//! the relay and netprobe apply them once to the main thread before they start their threads,
//! which inherit both the policy and the affinity.

use ncs_runtime::process::{RealtimeRequest, apply_realtime};

/// SCHED_FIFO with mlockall, and CPU affinity, for this thread and every thread started after
/// it (threads inherit both), when asked; a refusal is reported and the program goes on.
pub fn apply_requested(priority: Option<u8>, cpus: &[usize]) {
    if priority.is_none() && cpus.is_empty() {
        return;
    }
    let report = apply_realtime(&RealtimeRequest {
        fifo_priority: priority,
        lock_memory: priority.is_some(),
        cpu_affinity: (!cpus.is_empty()).then(|| cpus.to_vec()),
    });
    if report.all_applied() {
        tracing::info!(%report, "Real-time set-up");
    } else {
        tracing::warn!(%report, "Real-time set-up incomplete");
    }
}
