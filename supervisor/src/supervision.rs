//! The supervisory layer of thesis Fig. 7.3 as one sans-IO core: fed with the servo's history
//! sample by sample, it returns the gain and mode decisions.
//!
//! [`Supervision`] holds the attribute extractor, the performance evaluator's settings, MRAFC
//! and the intelligent selector. Every servo period the caller gives it the reference, the
//! reference model's output, the measured output and the servo's gains now
//! ([`Supervision::handle_sample`]); once per measured step it returns a [`Decision`]: the mode
//! the control mode asks for from here on and, when MRAFC ran, the gains it proposes. The
//! caller (the controller node's servo law, or the direct-loop replay) decides whether to
//! accept them (the safety layer may refuse, [`crate::safety`]) and says what it did with
//! [`Supervision::set_active`]: the core keeps track of whether MRFC was engaged during the
//! current step's window, because MRAFC must never learn from a response recorded under MRFC
//! (the thesis: its attributes would be those of the adapted loop, not of the servo).
//!
//! With `mrfc_adapt` set it also adapts MRFC's scaling gains ([`crate::mrfc_scaling`]) from
//! the steps recorded with MRFC engaged for the whole window, and proposes them in the
//! [`Decision`]; the caller puts them into its MRFC.
//!
//! The core does not know where it runs: on the controller node, inside the servo law, or in
//! the remote supervisor ([`crate::remote`]), fed with the controller's ticks over the network.

use ncs_protocol::time::{RefTime, TimeDelta};

use crate::attributes::{AttributeExtractor, ExtractorConfig, ExtractorConfigError, StepRecord};
use crate::evaluator::{EvaluatorConfig, Indices, evaluate};
use crate::mrafc::{Mrafc, MrafcConfig, MrafcCounters, MrafcError, Outcome};
use crate::mrfc::Scaling;
use crate::mrfc_scaling::{
    ScalingAdaptConfig, ScalingAdaptError, ScalingAdapter, ScalingCounters, ScalingOutcome,
};
use crate::selector::{Mode, Selector, SelectorConfig, SelectorCounters, SelectorError};
use crate::servo::Gains;

/// The thesis's `controlMode` of the servo: what runs above the I-PD servo.
/// (The thesis's mode 4, the networked GPC, is another control law, not a servo mode.)
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ControlMode {
    /// 0: the servo alone (thesis Fig. 7.12).
    #[default]
    Pid,
    /// 1: the servo with MRFC in front of it all the time (Fig. 7.14).
    Mrfc,
    /// 2: the servo retuned by MRAFC after every full step response (Fig. 7.13).
    Mrafc,
    /// 3: the selector engages ALL-OFF, MRFC or MRAFC after every step (Fig. 7.15).
    Auto,
}

impl ControlMode {
    /// The four, in the order of their codes.
    pub const ALL: [ControlMode; 4] = [
        ControlMode::Pid,
        ControlMode::Mrfc,
        ControlMode::Mrafc,
        ControlMode::Auto,
    ];

    /// The thesis's code, 0 to 3.
    pub fn code(self) -> u8 {
        match self {
            ControlMode::Pid => 0,
            ControlMode::Mrfc => 1,
            ControlMode::Mrafc => 2,
            ControlMode::Auto => 3,
        }
    }

    /// The mode of code `code` (0 to 3).
    pub fn from_code(code: u8) -> Option<ControlMode> {
        ControlMode::ALL.into_iter().find(|m| m.code() == code)
    }

    /// A short name: `pid`, `mrfc`, `mrafc`, `auto`.
    pub fn name(self) -> &'static str {
        match self {
            ControlMode::Pid => "pid",
            ControlMode::Mrfc => "mrfc",
            ControlMode::Mrafc => "mrafc",
            ControlMode::Auto => "auto",
        }
    }

    /// The supervisory mode the control mode starts in.
    pub fn initial(self) -> Mode {
        match self {
            ControlMode::Mrfc => Mode::Mrfc,
            ControlMode::Mrafc => Mode::Mrafc,
            ControlMode::Pid | ControlMode::Auto => Mode::AllOff,
        }
    }
}

/// The settings of the supervisory cores.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SupervisionConfig {
    /// The attribute extractor.
    pub extractor: ExtractorConfig,
    /// The performance evaluator.
    pub evaluator: EvaluatorConfig,
    /// MRAFC.
    pub mrafc: MrafcConfig,
    /// The selector (used in [`ControlMode::Auto`]).
    pub selector: SelectorConfig,
    /// MRFC's scaling gains as configured (the centre of the adaptation's bounds).
    pub mrfc: Scaling,
    /// The adaptation of MRFC's scaling gains; none when `None`.
    pub mrfc_adapt: Option<ScalingAdaptConfig>,
}

/// Why the supervision cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SupervisionError {
    /// The extractor's settings.
    #[error(transparent)]
    Extractor(#[from] ExtractorConfigError),
    /// MRAFC's.
    #[error(transparent)]
    Mrafc(#[from] MrafcError),
    /// The selector's.
    #[error(transparent)]
    Selector(#[from] SelectorError),
    /// The scaling adaptation's.
    #[error(transparent)]
    MrfcAdapt(#[from] ScalingAdaptError),
}

/// What the supervision decided at the end of a measured step.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    /// What the extractor measured.
    pub record: StepRecord,
    /// The indices of deviation.
    pub indices: Indices,
    /// The mode during the step's window (MRFC if it was engaged at any time in it).
    pub mode_during: Mode,
    /// The mode the control mode asks for from here on.
    pub mode: Mode,
    /// The gains MRAFC proposes (`None`: it did not run or changed nothing).
    pub gains: Option<Gains>,
    /// Why MRAFC changed nothing, when it ran.
    pub outcome: Option<Outcome>,
    /// Whether the step was evaluated: `false` when the caller marked its window broken
    /// ([`Supervision::mark_window_broken`]); the selector, MRAFC and the scaling adaptation
    /// then did not run, the mode stays the one in force and no gains are proposed.
    pub evaluated: bool,
    /// The MRFC scaling gains the adaptation proposes (`None`: it did not run or changed
    /// nothing).
    pub mrfc_scaling: Option<Scaling>,
    /// What the scaling adaptation did, when it is configured and the step was evaluated.
    pub mrfc_outcome: Option<ScalingOutcome>,
}

/// What the supervision counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SupervisionCounters {
    /// Steps measured.
    pub steps: u64,
    /// MRAFC's counters.
    pub mrafc: MrafcCounters,
    /// The selector's counters.
    pub selector: SelectorCounters,
    /// Steps measured but not evaluated: their window was marked broken.
    pub skipped: u64,
    /// The scaling adaptation's counters (zero without it).
    pub mrfc_scaling: ScalingCounters,
}

/// The supervisory layer of one servo channel. See the module docs.
#[derive(Debug)]
pub struct Supervision {
    control: ControlMode,
    period: TimeDelta,
    extractor: AttributeExtractor,
    evaluator: EvaluatorConfig,
    mrafc: Mrafc,
    selector: Selector,
    active: Mode,
    mrfc_in_window: bool,
    mrfc_throughout: bool,
    scaling: Option<ScalingAdapter>,
    window_broken: bool,
    steps: u64,
    skipped: u64,
}

impl Supervision {
    /// The supervision of control mode `control` for a servo ticking every `period`, started
    /// at `now`.
    pub fn new(
        config: &SupervisionConfig,
        control: ControlMode,
        period: TimeDelta,
        now: RefTime,
    ) -> Result<Self, SupervisionError> {
        let active = control.initial();
        Ok(Supervision {
            control,
            period,
            extractor: AttributeExtractor::new(config.extractor, period)?,
            evaluator: config.evaluator,
            mrafc: Mrafc::new(config.mrafc)?,
            selector: Selector::new(config.selector, active, now)?,
            active,
            mrfc_in_window: active == Mode::Mrfc,
            mrfc_throughout: active == Mode::Mrfc,
            scaling: config
                .mrfc_adapt
                .map(|adapt| ScalingAdapter::new(adapt, config.mrfc))
                .transpose()?,
            window_broken: false,
            steps: 0,
            skipped: 0,
        })
    }

    /// The control mode.
    pub fn control_mode(&self) -> ControlMode {
        self.control
    }

    /// The operator changes the control mode: from the next step on its decisions are
    /// `control`'s (the caller puts `control.initial()` in force through its safety layer).
    pub fn set_control_mode(&mut self, control: ControlMode) {
        self.control = control;
    }

    /// The servo period the supervision was built for.
    pub fn period(&self) -> TimeDelta {
        self.period
    }

    /// The supervisory mode in force (what the caller last accepted).
    pub fn active(&self) -> Mode {
        self.active
    }

    /// The counters.
    pub fn counters(&self) -> SupervisionCounters {
        SupervisionCounters {
            steps: self.steps,
            mrafc: self.mrafc.counters(),
            selector: self.selector.counters(),
            skipped: self.skipped,
            mrfc_scaling: self
                .scaling
                .as_ref()
                .map(ScalingAdapter::counters)
                .unwrap_or_default(),
        }
    }

    /// The history of the current step's window has a hole the caller could not fill (lost
    /// samples beyond its bound): the step that ends it is measured but not evaluated, so
    /// neither the selector nor MRAFC acts on a broken response.
    pub fn mark_window_broken(&mut self) {
        self.window_broken = true;
    }

    /// MRFC ran at a sample of the current window although the mode in force says otherwise
    /// (a remote supervisor's switch not yet applied): MRAFC will not learn from this step.
    pub fn note_mrfc_in_window(&mut self) {
        self.mrfc_in_window = true;
        self.mrfc_throughout = false;
    }

    /// The MRFC scaling gains the adaptation last proposed, when it is configured.
    pub fn mrfc_scaling(&self) -> Option<Scaling> {
        self.scaling.as_ref().map(ScalingAdapter::scaling)
    }

    /// One servo period at `now`: the reference `r`, the reference model's output `y_m`, the
    /// measured output `y` and the servo's gains. A [`Decision`] when a step was measured.
    pub fn handle_sample(
        &mut self,
        now: RefTime,
        r: f64,
        y_m: f64,
        y: f64,
        gains: Gains,
    ) -> Option<Decision> {
        self.extractor.handle_sample(r, y_m, y);
        let record = self.extractor.poll_step()?;
        self.steps += 1;
        let indices = evaluate(&record.model, &record.system, &self.evaluator);
        let mode_during = if self.mrfc_in_window {
            Mode::Mrfc
        } else {
            self.active
        };
        let mrfc_throughout =
            std::mem::replace(&mut self.mrfc_throughout, self.active == Mode::Mrfc);
        if std::mem::take(&mut self.window_broken) {
            self.skipped += 1;
            self.mrfc_in_window = self.active == Mode::Mrfc;
            return Some(Decision {
                record,
                indices,
                mode_during,
                mode: self.active,
                gains: None,
                outcome: None,
                evaluated: false,
                mrfc_scaling: None,
                mrfc_outcome: None,
            });
        }
        let mrfc_outcome = self
            .scaling
            .as_mut()
            .map(|adapter| adapter.handle_step(&indices, record.itae, mrfc_throughout));
        let mrfc_scaling = match mrfc_outcome {
            Some(ScalingOutcome::Updated { scaling, .. }) => Some(scaling),
            _ => None,
        };
        let mode = match self.control {
            ControlMode::Auto => self.selector.handle_indices(now, &indices).mode,
            ControlMode::Pid => Mode::AllOff,
            ControlMode::Mrfc => Mode::Mrfc,
            ControlMode::Mrafc => Mode::Mrafc,
        };
        let (gains, outcome) = if mode == Mode::Mrafc {
            let outcome = self
                .mrafc
                .handle_step(gains, &indices, record.itae, self.mrfc_in_window);
            match outcome {
                Outcome::Updated { gains, .. } => (Some(gains), Some(outcome)),
                other => (None, Some(other)),
            }
        } else {
            (None, None)
        };
        // A new window starts now: MRFC in it only if it stays or comes on.
        self.mrfc_in_window = self.active == Mode::Mrfc && mode == Mode::Mrfc;
        self.mrfc_throughout = mode == Mode::Mrfc;
        Some(Decision {
            record,
            indices,
            mode_during,
            mode,
            gains,
            outcome,
            evaluated: true,
            mrfc_scaling,
            mrfc_outcome,
        })
    }

    /// The caller put `mode` in force at `now` (the decision's, or another when the safety
    /// layer refused it or fell back). The selector is told when it disagrees, so that its
    /// hysteresis and dwell time start from the mode actually running.
    pub fn set_active(&mut self, mode: Mode, now: RefTime) {
        if mode == Mode::Mrfc {
            self.mrfc_in_window = true;
        } else {
            self.mrfc_throughout = false;
        }
        if self.selector.mode() != mode {
            self.selector.set_mode(mode, now);
        }
        self.active = mode;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference_model::ReferenceModel;

    const H: TimeDelta = TimeDelta::from_millis(5);

    fn at(k: u64) -> RefTime {
        RefTime::from_nanos(H.as_nanos() * k as i64)
    }

    #[test]
    fn codes_are_the_thesis_control_modes() {
        let codes: Vec<u8> = ControlMode::ALL.iter().map(|m| m.code()).collect();
        assert_eq!(codes, [0, 1, 2, 3]);
        assert_eq!(ControlMode::from_code(2), Some(ControlMode::Mrafc));
        assert_eq!(ControlMode::from_code(4), None);
        assert_eq!(ControlMode::Mrfc.initial(), Mode::Mrfc);
        assert_eq!(ControlMode::Auto.initial(), Mode::AllOff);
    }

    /// A plant that follows the model exactly but `lag` samples late and `scale` times as far:
    /// the indices are then known in sign.
    fn run(control: ControlMode, scale: f64, gains: Gains) -> Vec<Decision> {
        let mut sup = Supervision::new(&SupervisionConfig::default(), control, H, at(0)).unwrap();
        let mut model = ReferenceModel::new(5.0, 0.91, H).unwrap();
        let mut decisions = Vec::new();
        for k in 0..6000u64 {
            let r = if (k / 2000) % 2 == 0 { 5.0 } else { -5.0 };
            let y_m = model.handle_reference(r);
            let y = y_m * scale;
            if let Some(d) = sup.handle_sample(at(k), r, y_m, y, gains) {
                sup.set_active(d.mode, at(k));
                decisions.push(d);
            }
        }
        decisions
    }

    #[test]
    fn pid_never_proposes_and_mrfc_never_adapts() {
        let pid = run(ControlMode::Pid, 0.5, Gains::from_array([4.3, 0.077, 2.2]));
        assert_eq!(pid.len(), 2);
        assert!(
            pid.iter()
                .all(|d| d.mode == Mode::AllOff && d.gains.is_none())
        );
        let mrfc = run(ControlMode::Mrfc, 0.5, Gains::from_array([4.3, 0.077, 2.2]));
        assert!(
            mrfc.iter()
                .all(|d| d.mode == Mode::Mrfc && d.gains.is_none())
        );
        assert!(mrfc.iter().all(|d| d.mode_during == Mode::Mrfc));
    }

    #[test]
    fn mrafc_proposes_from_a_plant_that_misses_the_model() {
        // Half the model's amplitude: an offset of −0.5, so the gains change.
        let d = run(
            ControlMode::Mrafc,
            0.5,
            Gains::from_array([4.3, 0.077, 2.2]),
        );
        assert!(!d.is_empty());
        assert!(d.iter().all(|d| d.mode == Mode::Mrafc));
        assert!(d[0].gains.is_some(), "{:?}", d[0].outcome);
        // A plant equal to the model: every index 0, ITAE 0, the neutral zone.
        let d = run(
            ControlMode::Mrafc,
            1.0,
            Gains::from_array([4.3, 0.077, 2.2]),
        );
        assert!(d.iter().all(|d| d.gains.is_none()));
    }

    #[test]
    fn a_step_recorded_under_mrfc_is_not_learnt_from() {
        let mut sup =
            Supervision::new(&SupervisionConfig::default(), ControlMode::Mrafc, H, at(0)).unwrap();
        let mut model = ReferenceModel::new(5.0, 0.91, H).unwrap();
        let g = Gains::from_array([4.3, 0.077, 2.2]);
        let mut outcomes = Vec::new();
        for k in 0..4000u64 {
            let r = if k < 2000 { 5.0 } else { -5.0 };
            let y_m = model.handle_reference(r);
            if k == 500 {
                // The operator engaged MRFC for a moment during the first window.
                sup.set_active(Mode::Mrfc, at(k));
                sup.set_active(Mode::Mrafc, at(k));
            }
            if let Some(d) = sup.handle_sample(at(k), r, y_m, 0.5 * y_m, g) {
                outcomes.push((d.mode_during, d.outcome));
            }
        }
        assert_eq!(outcomes.len(), 1);
        assert_eq!(outcomes[0].0, Mode::Mrfc);
        assert!(matches!(
            outcomes[0].1,
            Some(Outcome::Skipped(crate::mrafc::Skip::RecordedUnderMrfc))
        ));
    }

    /// Control mode `control` with the scaling adaptation, around a plant that follows the
    /// model 100 samples (0.5 s) late; `broken` marks every window broken.
    fn adapted(control: ControlMode, broken: bool) -> Vec<Decision> {
        let config = SupervisionConfig {
            mrfc_adapt: Some(ScalingAdaptConfig::default()),
            ..SupervisionConfig::default()
        };
        let mut sup = Supervision::new(&config, control, H, at(0)).unwrap();
        let mut model = ReferenceModel::new(5.0, 0.91, H).unwrap();
        let mut late = std::collections::VecDeque::from(vec![0.0; 100]);
        let g = Gains::from_array([4.3, 0.077, 2.2]);
        let mut decisions = Vec::new();
        for k in 0..6000u64 {
            let r = if (k / 2000) % 2 == 0 { 5.0 } else { -5.0 };
            let y_m = model.handle_reference(r);
            late.push_back(y_m);
            let y = late.pop_front().unwrap_or(0.0);
            if broken {
                sup.mark_window_broken();
            }
            if let Some(d) = sup.handle_sample(at(k), r, y_m, y, g) {
                sup.set_active(d.mode, at(k));
                decisions.push(d);
            }
        }
        decisions
    }

    #[test]
    fn the_scaling_adapts_only_from_whole_windows_under_mrfc() {
        // A late plant rises later than the model: each evaluated step raises K_u.
        let d = adapted(ControlMode::Mrfc, false);
        assert!(d.len() >= 2);
        let mut previous = Scaling::default().output;
        for decision in &d {
            let s = decision.mrfc_scaling.expect("an update");
            assert!(s.output > previous, "{s:?}");
            previous = s.output;
        }
        // A broken window is measured, not evaluated, and adapts nothing.
        let d = adapted(ControlMode::Mrfc, true);
        assert!(!d.is_empty());
        assert!(
            d.iter()
                .all(|d| !d.evaluated && d.mrfc_scaling.is_none() && d.mrfc_outcome.is_none())
        );
        // Without MRFC the adaptation has nothing to learn from.
        let d = adapted(ControlMode::Pid, false);
        assert!(d.iter().all(|d| d.mrfc_scaling.is_none()
            && d.mrfc_outcome
                == Some(ScalingOutcome::Skipped(
                    crate::mrfc_scaling::ScalingSkip::NotUnderMrfc
                ))));
    }
}
