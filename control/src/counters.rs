//! The laws' event counters: what each law counts of its ticks, samples and reports, as the
//! node's stats file shows them (a serde snapshot).
//!
//! Why in one module: the [`crate::law::LawCounters`] snapshot names every law's counters, and
//! every law names the trait; keeping the counter types here lets both refer to them without
//! the law modules and the trait module importing each other.

use serde::Serialize;

/// Event counters (a serde snapshot for the node's observer and trace).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct GpcNcsCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Plans produced.
    pub plans: u64,
    /// Ticks refused because `k` did not increase.
    pub non_monotonic_ticks: u64,
    /// Ticks that produced non-finite values (nothing sent).
    pub non_finite: u64,
    /// Ticks with more than `tau-max` samples missing (nothing sent).
    pub sensor_link_failed: u64,
    /// Ticks where the GPC failed (nothing sent).
    pub solver_failed: u64,
    /// Sensor samples accepted.
    pub samples: u64,
    /// Sensor samples dropped (any cause).
    pub samples_dropped: u64,
    /// Actuator reports accepted.
    pub reports: u64,
    /// Actuator reports dropped.
    pub reports_dropped: u64,
    /// RLS updates applied.
    pub rls_updates: u64,
    /// RLS updates refused or models rejected.
    pub rls_rejected: u64,
    /// Gains rebuilt.
    pub gain_rebuilds: u64,
}

/// Counters of the naive controller.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct GpcLocalCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Inputs produced.
    pub plans: u64,
    /// Ticks with non-finite results or solver failures (nothing sent).
    pub failed: u64,
    /// Samples accepted.
    pub samples: u64,
    /// Samples dropped.
    pub samples_dropped: u64,
}

/// Counters of the `pid` law.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct PidCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Inputs produced.
    pub plans: u64,
    /// Samples accepted.
    pub samples: u64,
    /// Samples dropped.
    pub samples_dropped: u64,
}

/// Event counters (a serde snapshot for the node's observer and trace).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct MpcCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Plans produced.
    pub plans: u64,
    /// Ticks refused because `k` did not increase.
    pub non_monotonic_ticks: u64,
    /// Ticks with no usable state (none yet, or older than `tau-max`; nothing sent).
    pub sensor_link_failed: u64,
    /// Ticks where the QP failed or produced non-finite values (nothing sent).
    pub solver_failed: u64,
    /// Plans sent after the budget (iteration cap or deadline) stopped the QP: feasible,
    /// suboptimal.
    pub budget_exhausted: u64,
    /// Plans of those: the QP's deadline (the node's wall-clock budget) stopped it, not the
    /// iteration cap.
    pub deadline_exhausted: u64,
    /// Ticks whose hard state bounds could not hold (the exact-penalty solve needed a slack).
    pub soft_constraint_active: u64,
    /// Ticks of those whose plan was re-solved with `infeasible-slack-penalty`.
    pub infeasible_resolved: u64,
    /// QP iterations summed over all ticks.
    pub qp_iterations: u64,
    /// Sensor samples accepted.
    pub samples: u64,
    /// Sensor samples dropped (any cause).
    pub samples_dropped: u64,
    /// Actuator reports accepted.
    pub reports: u64,
    /// Actuator reports dropped.
    pub reports_dropped: u64,
    /// Plans taken from the explicit tree instead of the online QP (see
    /// [`Mpc::set_explicit`]); the other ticks fell back to the QP.
    pub explicit_plans: u64,
}

/// Event counters (serde snapshot for the node's stats).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct HinfCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Plans produced (including the `u = 0` plans before the first sample).
    pub plans: u64,
    /// Samples accepted (newer than every sample before).
    pub samples: u64,
    /// Distinct samples the law was evaluated on.
    pub samples_used: u64,
    /// Samples discarded because a newer one had arrived (out of order, A1).
    pub stale_discarded: u64,
    /// Samples discarded as a repeat of the newest index.
    pub duplicates: u64,
    /// Samples refused for width, non-finite values or an index in the future.
    pub rejected: u64,
    /// Ticks before any sample: `u = 0` was sent.
    pub ticks_without_sample: u64,
    /// Ticks with no sample newer than the previous tick's (the same sample used again).
    pub ticks_on_old_sample: u64,
    /// Ticks whose index did not increase.
    pub non_monotonic_ticks: u64,
    /// Ticks refused because the sample was too old to predict from.
    pub sample_too_old: u64,
    /// Ticks whose result was not finite.
    pub non_finite: u64,
}
