//! `[realtime]`: what the daemons ask of the kernel for their periodic threads.
//!
//! Real-time scheduling is a property of the host, not of the experiment's physics, so the
//! virtual-time testbed ignores this section. The defaults ask for nothing, because
//! `SCHED_FIFO` and `mlockall` need privileges and a runaway FIFO thread can stall a machine;
//! every daemon reports at start-up what was applied and what was refused, and why.

use ncs_protocol::time::TimeDelta;
use ncs_runtime::process::RealtimeRequest;
use serde::{Deserialize, Serialize};

use crate::error::Problem;
use crate::units;

/// The `[realtime]` section, for every daemon's periodic thread.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct RealtimeSection {
    /// `SCHED_FIFO` priority (1 to 99) for the tick threads; none: the default scheduler.
    #[serde(default)]
    pub fifo_priority: Option<u8>,
    /// Lock all memory (`mlockall`), so no page fault stalls the loop.
    #[serde(default)]
    pub lock_memory: bool,
    /// Pin the tick threads to these CPUs.
    #[serde(default)]
    pub cpu_affinity: Option<Vec<usize>>,
    /// Busy-wait this long before each deadline for a precise wake-up (costs CPU).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(default, with = "units::duration")]
    pub spin: TimeDelta,
}

impl RealtimeSection {
    /// The request the daemons hand to `ncs_runtime::process::apply_realtime`.
    pub fn request(&self) -> RealtimeRequest {
        RealtimeRequest {
            fifo_priority: self.fifo_priority,
            lock_memory: self.lock_memory,
            cpu_affinity: self.cpu_affinity.clone(),
        }
    }

    pub(crate) fn check(&self, period: TimeDelta, problems: &mut Vec<Problem>) {
        if let Some(p) = self.fifo_priority
            && !(1..=99).contains(&p)
        {
            problems.push(Problem::new(
                "realtime.fifo-priority",
                "a SCHED_FIFO priority from 1 to 99",
                p,
            ));
        }
        if self.spin.as_nanos() * 2 > period.as_nanos() {
            problems.push(Problem::new(
                "realtime.spin",
                format!(
                    "at most half the control period ({})",
                    units::format_duration(period)
                ),
                units::format_duration(self.spin),
            ));
        }
        if let Some(cpus) = &self.cpu_affinity
            && (cpus.is_empty() || cpus.iter().any(|&c| c >= 1024))
        {
            problems.push(Problem::new(
                "realtime.cpu-affinity",
                "a non-empty list of CPU numbers below 1024",
                format!("{cpus:?}"),
            ));
        }
    }
}
