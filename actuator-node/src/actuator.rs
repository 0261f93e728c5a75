//! The actuator core: buffer plans by step, apply one slot per tick, fail safe.
//!
//! The node ([`crate::ActuatorNode`], driven by the daemon and by the testbed) ticks this core
//! at `epoch + k h` in reference time and hands it every plan it receives. The core decides
//! what to write to the DAQ; it never reads a clock. Per tick
//! ([`ActuatorCore::handle_tick`]):
//!
//! 1. in `Running`, the watchdog is checked first: if no *newest* plan has arrived for
//!    `watchdog` (`now - last_newest >= watchdog`), the core latches into `Safe(Watchdog)`;
//! 2. the input is chosen: the slot for `k` (`FreshSlot`), or on an empty slot the fallback
//!    (`Hold` = the newest plan's input for the nearest step if that plan has not been applied
//!    yet, else the last applied value; `Fallback` = zero or the safe input), or in Holding the
//!    last applied value (`Hold`), or in Idle/Stopped/Safe the safe input (`Safe`);
//! 3. it is clamped to the input limits and then, except for the safe input, rate limited
//!    against the last applied value (the safe state must be reached at once);
//! 4. slots up to `k` are discarded.
//!
//! A plan is **newest** when its `computed_at` is larger than every plan accepted before, and
//! **fresh** when it is newest and filled at least one slot that can still be applied. Newest
//! plans feed the watchdog: replayed duplicates or late old plans prove nothing about the
//! controller being alive, but a newest plan does, even when it comes too late for its slots.
//! That is the normal case of a naive remote controller (`gpc-local`, `pid`), which sends only
//! `u(k)`: its input is applied at the next tick through the hold rule above and held after
//! that, which is how this project runs the thesis's naive remote baseline (thesis §3.3.1,
//! Fig. 3.4; the thesis does not define it further). The
//! controller-to-actuator delay `tau_ca` is measured on every accepted plan, in arrival order
//! (thesis §3.1.7's loop; even on one that came too late to apply: that is exactly when the
//! controller needs to lengthen its horizon), from this actuator's tick for the step the plan
//! was computed at, so that `ceil(tau_ca / h)` is the number of ticks that really passed
//! (`[actuator] tau-ca-from` and `tau-ca-plans` keep the send-time and newest-only measures).
//!
//! The applied value is never non-finite: plans with NaN or infinity are refused whole, the
//! safe input is checked at configuration, and a final guard replaces any non-finite result of
//! the limit arithmetic by the safe input (counted).
//!
//! ## Applying on arrival (`[actuator] apply = "on-arrival"`)
//!
//! The thesis's actuator is time-driven: a plan that arrives at `i_k h + tau` with
//! `0 < tau < h` waits for tick `i_k + 1`, so every delay in `(0, h)` acts as `h` and one past
//! `h` is a dropout. The paper's H∞ design (paper §1: Assumption 2 and the delay `τ(t)`)
//! assumes an event-driven zero-order hold instead: `u(i_k h)` acts from the instant
//! `i_k h + tau_k` its packet arrives, out-of-order packets discarded. With `apply =
//! "on-arrival"` the core does both:
//!
//! * when [`ActuatorCore::handle_plan`] accepts a plan that is the **newest** so far (larger
//!   `computed_at` than every plan before) while `Running`, it applies an input at once: the
//!   plan's input for the **current step** (the step of the last tick due by `now`,
//!   `floor((now - epoch - tick_offset) / h)`, or the last tick handled if that is later),
//!   or its nearest one: its first input if the current step is before the plan's first step
//!   (or no tick is due yet), its last if the plan ends before the current step (the same
//!   nearest-step rule as the hold fallback's late plans). The input goes through the same
//!   input and rate limits and the same finiteness guard as a tick's (the rate limit bounds
//!   each DAQ write's change from the last applied value, so between two ticks an arrival and
//!   a tick may each change it by `max-change-per-tick`). It becomes the last applied value,
//!   so the next ticks' hold fallback and rate limits continue from it, and the plan counts as
//!   applied for the hold fallback (it is not applied again from there).
//!   [`PlanOutcome::applied_now`] says so; [`ActuatorCore::last_applied`] is then the input
//!   to write to the DAQ at once (no allocation on this path; the node hands a copy to its
//!   engine);
//! * an older or duplicate plan (not newest) is never applied on arrival: it only fills the
//!   buffer slots it may still fill, exactly as with `on-tick` (A1's "out-of-order packets are
//!   discarded" holds for what is applied at once, while the buffer keeps its newest-per-slot
//!   rule);
//! * ticks are unchanged: tick `k` applies the buffered slot for `k` if a plan filled it, else
//!   the fallback, so a plan of N predicted inputs still serves the ticks after its arrival,
//!   and the watchdog, the safe state and the emergency stop behave as with `on-tick`. A
//!   one-input plan (the paper's controller) is therefore applied on arrival and held by the
//!   ticks (`fallback = "hold"`) until the next newest plan arrives: the paper's ZOH, with the
//!   ticks' underrun counters counting those held ticks;
//! * outside `Running` (Idle, Holding, Safe, Stopped) plans are refused as always, so nothing
//!   is applied on arrival.
//!
//! Applications on arrival are counted in [`ActuatorCounters::applied_on_arrival`]. With
//! `on-tick` (the default) none of this runs and the core behaves bit for bit as before.

use ncs_protocol::PlanView;
use ncs_protocol::time::{RefTime, TimeDelta};
use serde::{Deserialize, Serialize};

use crate::command::{ActuatorState, Command, CommandError, CommandOutcome, SafeReason};
use crate::config::{ActuatorConfig, ApplyMode, ConfigError, Fallback, TauCaFrom, TauCaPlans};
use crate::plan::{PlanError, validate};
use crate::plan_buffer::{InsertReport, PlanBuffer};

/// Where a tick's applied input came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InputSource {
    /// The buffered slot for this step.
    FreshSlot,
    /// The last applied value (empty slot with `fallback = "hold"`, or the Holding state).
    Hold,
    /// The configured fallback `zero` or `safe` for an empty slot.
    Fallback,
    /// The safe input of the Idle, Stopped or Safe state.
    Safe,
}

/// Counters since the core was built, for the actuator report, the trace and `summary.json`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub struct ActuatorCounters {
    /// Plans handed to the core.
    pub plans_received: u64,
    /// Plans accepted into the buffer.
    pub plans_accepted: u64,
    /// Accepted plans that were fresh (newest, and filled a slot still ahead).
    pub plans_fresh: u64,
    /// Plans refused for another run id.
    pub plans_wrong_run: u64,
    /// Plans refused for a NaN or infinite value.
    pub plans_non_finite: u64,
    /// Plans refused for their shape.
    pub plans_bad_shape: u64,
    /// Plans refused as computed beyond the buffer's reach.
    pub plans_too_far_ahead: u64,
    /// Plans refused because the state does not accept plans.
    pub plans_not_accepting: u64,
    /// Slot outcomes of accepted plans, summed.
    pub slots: InsertReport,
    /// Ticks.
    pub ticks: u64,
    /// Ticks that applied a buffered slot.
    pub ticks_fresh: u64,
    /// Ticks that applied the last value.
    pub ticks_hold: u64,
    /// Ticks that applied the zero/safe fallback for an empty slot.
    pub ticks_fallback: u64,
    /// Ticks in a safe-output state.
    pub ticks_safe: u64,
    /// Running ticks that found their slot empty.
    pub underruns: u64,
    /// Underruns that held the newest (late) plan's input rather than the last applied one.
    pub late_plan_holds: u64,
    /// Steps skipped between ticks (shell overruns).
    pub skipped_ticks: u64,
    /// Ticks whose step did not advance (re-applied the last output).
    pub repeated_ticks: u64,
    /// Values changed by the input limits.
    pub clamped_values: u64,
    /// Values changed by the rate limits.
    pub rate_limited_values: u64,
    /// Non-finite results of the limit arithmetic replaced by the safe input.
    pub non_finite_blocked: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// Emergency stops.
    pub emergency_stops: u64,
    /// Commands refused.
    pub commands_refused: u64,
    /// Plans whose input was applied at once on arrival (`apply = "on-arrival"`).
    #[serde(default)]
    pub applied_on_arrival: u64,
}

/// What one tick decided: the engine writes `applied` to the DAQ, the node builds the tick's
/// actuator report and trace record from it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TickOutput {
    /// The step.
    pub k: u64,
    /// The inputs applied.
    pub applied: Vec<f64>,
    /// Where they came from.
    pub source: InputSource,
    /// The state after the tick.
    pub state: ActuatorState,
    /// The `computed_at` of the plan whose slot was applied (with `FreshSlot`).
    pub plan_computed_at: Option<u64>,
    /// The latest measured controller-to-actuator delay (see [`ActuatorConfig::tau_ca_from`]
    /// and [`ActuatorConfig::tau_ca_plans`]).
    pub tau_ca: Option<TimeDelta>,
    /// Filled slots after this tick (steps after `k`).
    pub buffer_depth: usize,
    /// Consecutive filled slots from `k + 1`: ticks that can be served without a new plan.
    pub steps_covered: usize,
    /// The counters after this tick.
    pub counters: ActuatorCounters,
}

/// What an accepted plan did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlanOutcome {
    /// The plan was fresh: newest so far and applicable.
    pub fresh: bool,
    /// The plan is the newest so far (its delay was measured).
    pub newest: bool,
    /// Slot by slot.
    pub slots: InsertReport,
    /// With `apply = "on-arrival"`: the plan was applied at once, and
    /// [`ActuatorCore::last_applied`] must be written to the DAQ now.
    pub applied_now: Option<AppliedOnArrival>,
}

/// An input applied on a plan's arrival (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AppliedOnArrival {
    /// The actuator's current step at the arrival (the last tick due), `None` before tick 0.
    pub current_step: Option<u64>,
    /// The plan's step whose input was applied (the current step when the plan covers it).
    pub plan_step: u64,
}

/// The newest plan's contents, kept for the hold fallback (the received view is borrowed).
#[derive(Clone, Debug, Default, PartialEq)]
struct KeptPlan {
    computed_at: u64,
    first_step: u64,
    m: usize,
    inputs: Vec<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Schedule {
    epoch: RefTime,
    period: TimeDelta,
}

/// The report's view of the downlink over the whole run (kept across starts).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct ReportState {
    /// `computed_at` of the newest plan received.
    pub(crate) newest_plan: Option<u64>,
    /// Accepted plans that filled no slot and were not applied on arrival (late, or
    /// superseded in every step they covered).
    pub(crate) plans_discarded: u64,
}

impl ReportState {
    /// Accounts for an accepted plan.
    pub(crate) fn on_accepted(&mut self, computed_at: u64, outcome: &PlanOutcome) {
        if outcome.newest {
            self.newest_plan = Some(computed_at);
        }
        // A plan applied on arrival is used even when it fills no slot.
        if outcome.slots.contributed() == 0 && outcome.applied_now.is_none() {
            self.plans_discarded += 1;
        }
    }
}

/// The sans-IO actuator core. See the module docs.
#[derive(Debug)]
pub struct ActuatorCore {
    config: ActuatorConfig,
    run_id: u32,
    safe_input: Vec<f64>,
    watchdog: TimeDelta,
    buffer: PlanBuffer,
    state: ActuatorState,
    schedule: Option<Schedule>,
    /// Where Resume leads from Safe: the state the safe state interrupted (Running for a
    /// running or holding actuator, else Idle or Stopped).
    resume_to: ActuatorState,
    last_applied: Vec<f64>,
    last_source: InputSource,
    last_plan_applied: Option<u64>,
    last_tick: Option<u64>,
    newest_computed_at: Option<u64>,
    /// The newest plan received (copied; its slots may all be in the past), for the hold
    /// fallback: see [`ActuatorCore::handle_tick`].
    newest_plan: Option<KeptPlan>,
    /// Whether the newest plan's values have been applied since it arrived.
    newest_plan_used: bool,
    last_fresh_at: RefTime,
    tau_ca: Option<TimeDelta>,
    counters: ActuatorCounters,
    /// `computed_at` of the newest plan of the whole run (kept across starts), and the
    /// accepted plans that were of no use: the actuator report's view of the downlink.
    report_state: ReportState,
    /// Spare storage for an input applied on arrival, swapped with `last_applied` so that
    /// the arrival path does not allocate.
    scratch: Vec<f64>,
}

impl ActuatorCore {
    /// A core for run `run_id`, in the Idle state (applying the safe input).
    pub fn new(config: ActuatorConfig, run_id: u32) -> Result<Self, ConfigError> {
        config.check()?;
        let safe_input: Vec<f64> = (0..config.inputs).map(|i| config.safe(i)).collect();
        Ok(ActuatorCore {
            buffer: PlanBuffer::new(config.buffer_capacity, config.inputs),
            watchdog: TimeDelta::from_nanos(config.watchdog_nanos()),
            run_id,
            last_applied: safe_input.clone(),
            safe_input,
            state: ActuatorState::Idle,
            schedule: None,
            resume_to: ActuatorState::Idle,
            last_source: InputSource::Safe,
            last_plan_applied: None,
            last_tick: None,
            newest_computed_at: None,
            newest_plan: None,
            newest_plan_used: false,
            last_fresh_at: RefTime::from_nanos(0),
            tau_ca: None,
            counters: ActuatorCounters::default(),
            report_state: ReportState::default(),
            scratch: Vec::with_capacity(config.inputs),
            config,
        })
    }

    /// The current state.
    pub fn state(&self) -> ActuatorState {
        self.state
    }

    /// The epoch of the run's schedule (tick `k` is due at `epoch + k h` plus the tick
    /// offset), once a `Start` was accepted.
    pub fn epoch(&self) -> Option<RefTime> {
        self.schedule.map(|schedule| schedule.epoch)
    }

    /// The actuator report's bookkeeping ([`crate::report`]).
    pub(crate) fn report_state(&self) -> &ReportState {
        &self.report_state
    }

    /// The counters.
    pub fn counters(&self) -> ActuatorCounters {
        self.counters
    }

    /// The latest measured controller-to-actuator delay.
    pub fn tau_ca(&self) -> Option<TimeDelta> {
        self.tau_ca
    }

    /// The buffer (read-only).
    pub fn buffer(&self) -> &PlanBuffer {
        &self.buffer
    }

    /// The last applied inputs.
    pub fn last_applied(&self) -> &[f64] {
        &self.last_applied
    }

    /// The reference time at which the watchdog trips if no newer plan arrives, while it is
    /// armed (Running). The shell need not wake for it: the check happens at ticks.
    pub fn watchdog_deadline(&self) -> Option<RefTime> {
        (self.state == ActuatorState::Running).then(|| self.last_fresh_at + self.watchdog)
    }

    /// Handle a received plan of run `run_id`, stamped `sent_at` by the controller and received
    /// at `now` (both reference time).
    pub fn handle_plan(
        &mut self,
        plan: PlanView<'_>,
        run_id: u32,
        sent_at: RefTime,
        now: RefTime,
    ) -> Result<PlanOutcome, PlanError> {
        self.counters.plans_received += 1;
        let result = self.accept_plan(plan, run_id, sent_at, now);
        match &result {
            Ok(outcome) => {
                self.counters.plans_accepted += 1;
                self.counters.plans_fresh += u64::from(outcome.fresh);
                self.counters.slots.add(&outcome.slots);
                self.report_state.on_accepted(plan.computed_at, outcome);
            }
            Err(PlanError::WrongRun { .. }) => self.counters.plans_wrong_run += 1,
            Err(PlanError::NonFinite { .. }) => self.counters.plans_non_finite += 1,
            Err(PlanError::Shape { .. }) => self.counters.plans_bad_shape += 1,
            Err(PlanError::TooFarAhead { .. }) => self.counters.plans_too_far_ahead += 1,
            Err(PlanError::NotAccepting { .. }) => self.counters.plans_not_accepting += 1,
        }
        result
    }

    fn accept_plan(
        &mut self,
        plan: PlanView<'_>,
        run_id: u32,
        sent_at: RefTime,
        now: RefTime,
    ) -> Result<PlanOutcome, PlanError> {
        if run_id != self.run_id {
            return Err(PlanError::WrongRun {
                expected: self.run_id,
                got: run_id,
            });
        }
        validate(plan, self.config.inputs)?;
        if self.state != ActuatorState::Running {
            return Err(PlanError::NotAccepting {
                state: self.state.name(),
            });
        }
        let current = self.buffer.floor();
        let reach = current.saturating_add(self.buffer.capacity() as u64);
        if plan.computed_at >= reach {
            return Err(PlanError::TooFarAhead {
                computed_at: plan.computed_at,
                current,
                capacity: self.buffer.capacity(),
            });
        }
        let slots = self.buffer.insert(plan)?;
        let newest = self
            .newest_computed_at
            .is_none_or(|newest| plan.computed_at > newest);
        let fresh = newest && slots.contributed() > 0;
        if newest || self.config.tau_ca_plans == TauCaPlans::Every {
            self.tau_ca = Some(self.measure_tau_ca(plan.computed_at, sent_at, now));
        }
        if newest {
            self.newest_computed_at = Some(plan.computed_at);
            // Every newest plan proves a live controller, even one whose slots are all in the
            // past (a naive remote controller sends only u(k), which always arrives after tick
            // k): it feeds the watchdog and the hold fallback.
            self.last_fresh_at = now;
            let kept = self.newest_plan.get_or_insert_with(KeptPlan::default);
            kept.computed_at = plan.computed_at;
            kept.first_step = plan.first_step;
            kept.m = plan.inputs_per_step;
            kept.inputs.clear();
            kept.inputs.extend_from_slice(plan.inputs);
            self.newest_plan_used = false;
        }
        let applied_now = if newest && self.config.apply == ApplyMode::OnArrival {
            self.apply_on_arrival(plan, now)
        } else {
            None
        };
        Ok(PlanOutcome {
            fresh,
            newest,
            slots,
            applied_now,
        })
    }

    /// The delay of a plan computed at step `computed_at`, sent at `sent_at` and received at
    /// `now`, as [`ActuatorConfig::tau_ca_from`] says. Negative for a plan in before its own
    /// tick (it took no step).
    fn measure_tau_ca(&self, computed_at: u64, sent_at: RefTime, now: RefTime) -> TimeDelta {
        let origin = match (self.config.tau_ca_from, self.schedule) {
            (TauCaFrom::Tick, Some(schedule)) => i64::try_from(computed_at)
                .ok()
                .and_then(|k| k.checked_mul(schedule.period.as_nanos()))
                .map(|ns| schedule.epoch + TimeDelta::from_nanos(ns) + self.config.tick_offset()),
            _ => None,
        };
        now - origin.unwrap_or(sent_at)
    }

    /// The step of the last tick due by `now` (or the last tick handled, if later); `None`
    /// before the first tick or without a schedule.
    fn current_step(&self, now: RefTime) -> Option<u64> {
        let schedule = self.schedule?;
        let first_tick = schedule.epoch + self.config.tick_offset();
        let by_time = (now >= first_tick).then(|| {
            u64::try_from((now - first_tick).as_nanos() / schedule.period.as_nanos()).unwrap_or(0)
        });
        by_time.max(self.last_tick)
    }

    /// Apply the newest plan `plan` at once (see the module docs): its input for the current
    /// step, or the nearest one it has, limited as a tick's input.
    fn apply_on_arrival(&mut self, plan: PlanView<'_>, now: RefTime) -> Option<AppliedOnArrival> {
        let current_step = self.current_step(now);
        let steps = plan.steps() as u64;
        if steps == 0 {
            return None;
        }
        let index = match current_step {
            Some(step) if step > plan.first_step => (step - plan.first_step).min(steps - 1),
            _ => 0,
        };
        let inputs = plan.step_inputs(usize::try_from(index).ok()?)?;
        let mut values = std::mem::take(&mut self.scratch);
        values.clear();
        values.extend_from_slice(inputs);
        self.limit_in_place(&mut values, InputSource::FreshSlot);
        std::mem::swap(&mut self.last_applied, &mut values);
        self.scratch = values;
        self.last_source = InputSource::FreshSlot;
        self.last_plan_applied = Some(plan.computed_at);
        self.newest_plan_used = true;
        self.counters.applied_on_arrival += 1;
        Some(AppliedOnArrival {
            current_step,
            plan_step: plan.first_step.saturating_add(index),
        })
    }

    /// Handle a command received at `now`.
    pub fn handle_command(
        &mut self,
        command: Command,
        now: RefTime,
    ) -> Result<CommandOutcome, CommandError> {
        let result = self.apply_command(command, now);
        if result.is_err() {
            self.counters.commands_refused += 1;
        }
        result
    }

    fn apply_command(
        &mut self,
        command: Command,
        now: RefTime,
    ) -> Result<CommandOutcome, CommandError> {
        let not_allowed = |state: ActuatorState| CommandError::NotAllowed {
            command: command.name(),
            state: state.name(),
        };
        let mut apply_now = None;
        match (command, self.state) {
            (Command::EmergencyStop, _) => {
                self.counters.emergency_stops += 1;
                self.note_resume_state();
                self.state = ActuatorState::Safe(SafeReason::EmergencyStop);
                apply_now = Some(self.go_safe_now());
            }
            (_, ActuatorState::Safe(_)) if command == Command::Stop => {
                // Stop does not release the latch; nothing changes.
            }
            (Command::Start { .. }, ActuatorState::Safe(_))
            | (Command::Hold, ActuatorState::Safe(_)) => {
                return Err(not_allowed(self.state));
            }
            (Command::Start { epoch, period }, ActuatorState::Idle | ActuatorState::Stopped) => {
                if period <= TimeDelta::ZERO {
                    return Err(CommandError::InvalidPeriod(period));
                }
                let schedule = Schedule { epoch, period };
                self.schedule = Some(schedule);
                let step_now = if now > epoch {
                    u64::try_from((now - epoch).as_nanos() / period.as_nanos()).unwrap_or(0)
                } else {
                    0
                };
                self.buffer.reset(step_now);
                self.last_tick = None;
                self.newest_computed_at = None;
                self.newest_plan = None;
                self.tau_ca = None;
                self.last_fresh_at = now.max(epoch);
                self.state = ActuatorState::Running;
            }
            (Command::Start { epoch, period }, ActuatorState::Running | ActuatorState::Holding) => {
                if self.schedule != Some(Schedule { epoch, period }) {
                    return Err(CommandError::AlreadyRunning);
                }
            }
            (Command::Stop, ActuatorState::Stopped | ActuatorState::Idle) => {}
            (Command::Stop, _) => {
                self.state = ActuatorState::Stopped;
                apply_now = Some(self.go_safe_now());
            }
            (Command::Hold, ActuatorState::Running) => {
                self.state = ActuatorState::Holding;
                let floor = self.buffer.floor();
                self.buffer.reset(floor);
            }
            (Command::Hold, ActuatorState::Holding) => {}
            (Command::Hold, ActuatorState::Idle | ActuatorState::Stopped) => {
                return Err(not_allowed(self.state));
            }
            (Command::Resume, ActuatorState::Safe(_) | ActuatorState::Holding) => {
                let floor = self.buffer.floor();
                self.buffer.reset(floor);
                self.last_fresh_at = now;
                self.state = match self.state {
                    ActuatorState::Safe(_) => self.resume_to,
                    _ => ActuatorState::Running,
                };
            }
            (Command::Resume, _) => {}
        }
        Ok(CommandOutcome {
            state: self.state,
            apply_now,
        })
    }

    /// Remember where Resume should lead before entering Safe (a second trip keeps the first
    /// trip's target).
    fn note_resume_state(&mut self) {
        self.resume_to = match self.state {
            ActuatorState::Running | ActuatorState::Holding => ActuatorState::Running,
            ActuatorState::Idle => ActuatorState::Idle,
            ActuatorState::Stopped => ActuatorState::Stopped,
            ActuatorState::Safe(_) => self.resume_to,
        };
    }

    /// Empty the buffer and make the safe input the applied value, returned for immediate use.
    fn go_safe_now(&mut self) -> Vec<f64> {
        let floor = self.buffer.floor();
        self.buffer.reset(floor);
        self.last_applied.clone_from(&self.safe_input);
        self.last_source = InputSource::Safe;
        self.last_plan_applied = None;
        self.safe_input.clone()
    }

    /// The tick for step `k` at reference time `now`: choose, limit and return the input to
    /// apply.
    pub fn handle_tick(&mut self, k: u64, now: RefTime) -> TickOutput {
        self.counters.ticks += 1;
        if let Some(last) = self.last_tick {
            if k <= last {
                // A repeated or backward tick: re-apply what is on the DAQ, change nothing.
                self.counters.repeated_ticks += 1;
                return self.output(k, self.last_applied.clone(), self.last_source);
            }
            self.counters.skipped_ticks += k - last - 1;
        }
        self.last_tick = Some(k);

        if self.state == ActuatorState::Running && now - self.last_fresh_at >= self.watchdog {
            self.counters.watchdog_trips += 1;
            self.note_resume_state();
            self.state = ActuatorState::Safe(SafeReason::Watchdog);
            let floor = self.buffer.floor();
            self.buffer.reset(floor);
        }

        let mut plan_applied = None;
        let (candidate, source) = match self.state {
            ActuatorState::Running => match self.buffer.slot(k) {
                Some(slot) => {
                    plan_applied = Some(slot.computed_at);
                    if Some(slot.computed_at) == self.newest_computed_at {
                        self.newest_plan_used = true;
                    }
                    (slot.inputs.to_vec(), InputSource::FreshSlot)
                }
                None => {
                    self.counters.underruns += 1;
                    match self.config.fallback {
                        Fallback::Hold => match self.newest_unused_value(k) {
                            Some(values) => {
                                self.counters.late_plan_holds += 1;
                                plan_applied = self.newest_computed_at;
                                (values, InputSource::Hold)
                            }
                            None => (self.last_applied.clone(), InputSource::Hold),
                        },
                        Fallback::Zero => (vec![0.0; self.config.inputs], InputSource::Fallback),
                        Fallback::Safe => (self.safe_input.clone(), InputSource::Fallback),
                    }
                }
            },
            ActuatorState::Holding => (self.last_applied.clone(), InputSource::Hold),
            ActuatorState::Idle | ActuatorState::Stopped | ActuatorState::Safe(_) => {
                (self.safe_input.clone(), InputSource::Safe)
            }
        };
        self.buffer.advance_to(k.saturating_add(1));

        let applied = self.limit(candidate, source);
        match source {
            InputSource::FreshSlot => self.counters.ticks_fresh += 1,
            InputSource::Hold => self.counters.ticks_hold += 1,
            InputSource::Fallback => self.counters.ticks_fallback += 1,
            InputSource::Safe => self.counters.ticks_safe += 1,
        }
        self.last_applied.clone_from(&applied);
        self.last_source = source;
        self.last_plan_applied = plan_applied;
        self.output(k, applied, source)
    }

    /// The hold value a late plan brings: when the newest plan received has not been applied
    /// yet and none of its slots is still ahead, its input for the step nearest to `k` (the
    /// newest input there is, as the thesis's naive remote controller applies it: "the input
    /// with the newest stamp, held otherwise"). Once applied, holding continues with the last
    /// applied value as before, so an old plan is never replayed.
    fn newest_unused_value(&mut self, k: u64) -> Option<Vec<f64>> {
        if self.newest_plan_used {
            return None;
        }
        let plan = self.newest_plan.as_ref()?;
        let steps = (plan.inputs.len() / plan.m.max(1)) as u64;
        if steps == 0 || plan.first_step > k {
            return None;
        }
        let index = (k - plan.first_step).min(steps - 1) as usize;
        let values = plan.inputs[index * plan.m..(index + 1) * plan.m].to_vec();
        self.newest_plan_used = true;
        Some(values)
    }

    /// Clamp to the input limits, then rate-limit against the last applied value (not for the
    /// safe input, which must be reached at once and is within the limits by configuration).
    /// The last applied value is within the limits, so the result is too.
    fn limit(&mut self, mut values: Vec<f64>, source: InputSource) -> Vec<f64> {
        self.limit_in_place(&mut values, source);
        values
    }

    /// [`Self::limit`] in place (a non-finite result becomes the safe input).
    fn limit_in_place(&mut self, values: &mut Vec<f64>, source: InputSource) {
        for (i, value) in values.iter_mut().enumerate() {
            let (low, high) = (self.config.min(i), self.config.max(i));
            if *value < low || *value > high {
                self.counters.clamped_values += 1;
                *value = value.clamp(low, high);
            }
            if source != InputSource::Safe {
                let last = self.last_applied[i];
                let max_change = self.config.max_change(i);
                let change = *value - last;
                if change > max_change || change < -max_change {
                    self.counters.rate_limited_values += 1;
                    *value = last + change.clamp(-max_change, max_change);
                }
            }
        }
        if values.iter().any(|v| !v.is_finite()) {
            self.counters.non_finite_blocked += 1;
            values.clone_from(&self.safe_input);
        }
    }

    fn output(&self, k: u64, applied: Vec<f64>, source: InputSource) -> TickOutput {
        let next = k.saturating_add(1);
        TickOutput {
            k,
            applied,
            source,
            state: self.state,
            plan_computed_at: if source == InputSource::FreshSlot {
                self.last_plan_applied
            } else {
                None
            },
            tau_ca: self.tau_ca,
            buffer_depth: self.buffer.depth(),
            steps_covered: self.buffer.covered_from(next),
            counters: self.counters,
        }
    }
}
