//! The actuator report (`ActuatorReport`): what the actuator tells the controller after each
//! tick (the step, the input applied and where it came from, `tau_ca`, the buffer's depth and
//! the downlink counters).
//!
//! Built here, from the core's own state, so that the daemon and the testbed send the same
//! report from the same tick; [`crate::ActuatorNode::poll_report`] encodes it and the engines
//! only send it.

use ncs_protocol::{ActuatorCounters as ReportCounters, ActuatorReport, AppliedSource};

use crate::actuator::{ActuatorCore, InputSource, TickOutput};

/// The protocol's word for where an input came from.
pub fn applied_source(source: InputSource) -> AppliedSource {
    match source {
        InputSource::FreshSlot => AppliedSource::FreshSlot,
        InputSource::Hold => AppliedSource::Hold,
        InputSource::Fallback => AppliedSource::Fallback,
        InputSource::Safe => AppliedSource::Safe,
    }
}

impl ActuatorCore {
    /// The report of the tick that returned `out`.
    pub fn report(&self, out: &TickOutput) -> ActuatorReport {
        ActuatorReport {
            step: out.k,
            applied: out.applied.clone(),
            source: applied_source(out.source),
            newest_plan: self.report_state().newest_plan,
            tau_ca: out.tau_ca,
            buffer_depth: u32::try_from(out.buffer_depth).unwrap_or(u32::MAX),
            counters: ReportCounters {
                plans_received: out.counters.plans_accepted,
                plans_discarded: self.report_state().plans_discarded,
                slots_missed: out.counters.ticks - out.counters.ticks_fresh,
            },
        }
    }

    /// Accepted plans that were of no use (see the report's `plans_discarded`).
    pub fn plans_discarded(&self) -> u64 {
        self.report_state().plans_discarded
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use ncs_protocol::time::{RefTime, TimeDelta};

    use super::*;
    use ncs_protocol::ControlSequence;

    use crate::{ActuatorConfig, Command};

    const RUN: u32 = 7;

    fn ms(ms: i64) -> RefTime {
        RefTime::from_nanos(ms * 1_000_000)
    }

    fn plan(k: u64, len: usize) -> ControlSequence {
        ControlSequence {
            computed_at: k,
            first_step: k,
            inputs_per_step: 1,
            inputs: vec![k as f64; len],
        }
    }

    #[test]
    fn the_report_names_the_newest_plan_and_counts_useless_ones() {
        let config = ActuatorConfig {
            inputs: 1,
            watchdog_ms: 1e6,
            ..ActuatorConfig::default()
        };
        let mut core = ActuatorCore::new(config, RUN).unwrap();
        let start = Command::Start {
            epoch: ms(0),
            period: TimeDelta::from_millis(10),
        };
        let _started = core.handle_command(start, ms(0)).unwrap();
        // Plan 0 covers steps 0..3 and arrives in time.
        core.handle_plan(plan(0, 3).view(), RUN, ms(0), ms(2))
            .unwrap();
        let out = core.handle_tick(0, ms(0));
        let report = core.report(&out);
        assert_eq!(report.step, 0);
        assert_eq!(report.newest_plan, Some(0));
        assert_eq!(report.source, AppliedSource::FreshSlot);
        assert_eq!(report.counters.plans_discarded, 0);
        // Plan 1 of one step arrives after its step: accepted, of no use.
        for k in 1..3 {
            core.handle_tick(k, ms(10 * k as i64));
        }
        core.handle_plan(plan(1, 1).view(), RUN, ms(10), ms(25))
            .unwrap();
        let out = core.handle_tick(3, ms(30));
        let report = core.report(&out);
        assert_eq!(report.newest_plan, Some(1), "newest, though late");
        assert_eq!(report.counters.plans_discarded, 1);
        assert_eq!(core.plans_discarded(), 1);
        assert_eq!(report.counters.plans_received, 2);
        assert_eq!(
            report.counters.slots_missed,
            out.counters.ticks - out.counters.ticks_fresh
        );
    }
}
