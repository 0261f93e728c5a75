//! The supervisory layer of thesis Fig. 7.3 as its own node: fed the controller's servo ticks
//! as they arrive over the network, it returns the commands to send back.
//!
//! The thesis ran the attribute extractor, the performance evaluator, MRAFC and the selector
//! as remote clients of the control server, fed over UDP, and found delay, mis-synchronisation
//! and loss uncritical because the extractor works on buffered response history. This core is
//! that client: [`RemoteSupervisor::handle_state`] takes one protocol [`ServoState`] (a window
//! of the servo's recent ticks: tick `k`, and per channel the reference, the measured output,
//! the reference model's output when the controller sends it, the gains in force and whether
//! MRFC is engaged), in any order, late or not at all; each tick is taken once, the copies in
//! later windows are counted as repeats. [`RemoteSupervisor::poll_command`] gives the protocol
//! [`Command`]s for the controller's `servo` law: a gain set as one `SetGains` (the law's
//! safety layer checks and applies the set whole or not at all), MRFC on or off as
//! `SetParameter` of `mrfc[i]` (`mrfc` for one channel). [`RemoteSupervisor::handle_ack`] takes
//! the controller's [`CommandAck`]s.
//!
//! The history is put back in tick order before it reaches [`Supervision`]:
//! - a tick is held until a tick `reorder` newer has arrived, so one overtaken by a later one
//!   on the way still finds its place; a tick older than the last tick fed is dropped
//!   (counted as a repeat when it comes in a window, as late when handed over alone);
//! - a tick that never came is filled with the channel's previous values (the servo loop does
//!   not wait for the supervisor, and the extractor needs every sample); a run of more than
//!   `max-gap` missing ticks marks the step's window broken
//!   ([`Supervision::mark_window_broken`]): that step is measured but not evaluated, so no
//!   decision comes from a broken response;
//! - the reference model is the controller's when the ticks carry it, else the core runs its
//!   own (7.2), started at the first measured output as the law starts its own.
//!
//! Loss on the way back: each decision is an intent per channel (a gain set, MRFC on or off),
//! sent as commands with ids of their own. A command is sent again, with the same id (the
//! controller applies an id once and answers every copy), every `resend` ticks until it is
//! acknowledged, at most `retries` times, then the intent is dropped. An acknowledgement that
//! the controller refused the command (its safety layer, a latched fallback) drops the intent
//! at once. An intent whose every command was applied is done once the ticks show it in force;
//! if they still do not `resend` ticks later, something else replaced it (a safety fallback)
//! and it is dropped, counted as superseded. A decision sent again was not in force for the
//! start of the step it was made for (its first copy was lost): that step's window is marked
//! broken, and MRAFC and the selector do not act on the response it ran partly under the old
//! gains; a gain set is never part-applied, so this is the only mixed response. While an
//! intent is pending the supervision keeps the decided mode as the one in force; otherwise it
//! follows the ticks: MRFC engaged in a tick is MRFC in force, so MRAFC never learns from a
//! response recorded under MRFC even when the engagement was not its own.

use std::collections::BTreeMap;

use ncs_protocol::time::{RefTime, TimeDelta};
use ncs_protocol::{
    Command, CommandAck, CommandAction, CommandOutcome, ServoChannel, ServoState, ServoTick,
};
use serde::Serialize;

use crate::law::ServoSection;
use crate::reference_model::{ReferenceModel, ReferenceModelError};
use crate::selector::Mode;
use crate::servo::Gains;
use crate::supervision::{ControlMode, Decision, Supervision, SupervisionConfig, SupervisionError};

/// The settings of the remote supervisor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RemoteConfig {
    /// Servo channels.
    pub channels: usize,
    /// The control mode the supervision runs (thesis `controlMode` 0 to 3).
    pub control: ControlMode,
    /// The servo period.
    pub period: TimeDelta,
    /// The reference model's `ω_n` (rad/s), for reports without `y_m`.
    pub omega_n: f64,
    /// The reference model's `ζ`.
    pub zeta: f64,
    /// The supervisory cores.
    pub supervision: SupervisionConfig,
    /// How long a report waits for older ones overtaken on the way.
    pub reorder: TimeDelta,
    /// The longest run of missing ticks a step's window may have and still be evaluated.
    pub max_gap: TimeDelta,
    /// The wait for a sent intent to show in the reports before it is sent again.
    pub resend: TimeDelta,
    /// Sends of an intent after the first.
    pub retries: u32,
}

impl RemoteConfig {
    /// The supervisor of the `servo` law configured by `section`, under `control`, at `period`
    /// (the reordering, gap and resend settings are [`RemoteConfig::new`]'s).
    pub fn from_servo(section: &ServoSection, control: ControlMode, period: TimeDelta) -> Self {
        RemoteConfig {
            omega_n: section.omega_n,
            zeta: section.zeta,
            supervision: section.supervision_config(),
            ..RemoteConfig::new(section.channels, control, period)
        }
    }

    /// Defaults for `channels` servo channels at `period` under `control`: the thesis's
    /// reference model, 25 ms of reordering, 50 ms the longest gap, a resend after 300 ms,
    /// three retries.
    pub fn new(channels: usize, control: ControlMode, period: TimeDelta) -> Self {
        RemoteConfig {
            channels,
            control,
            period,
            omega_n: 5.0,
            zeta: 0.91,
            supervision: SupervisionConfig::default(),
            reorder: TimeDelta::from_millis(25),
            max_gap: TimeDelta::from_millis(50),
            resend: TimeDelta::from_millis(300),
            retries: 3,
        }
    }
}

/// Why the remote supervisor cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RemoteError {
    /// No channel.
    #[error("supervisor channels = 0: expected at least one")]
    Channels,
    /// The period is not positive.
    #[error("supervisor period {0:?}: expected a positive period")]
    Period(TimeDelta),
    /// A duration is negative.
    #[error("supervisor {name} = {value:?}: expected a duration of 0 s or more")]
    Duration {
        /// Which.
        name: &'static str,
        /// Its value.
        value: TimeDelta,
    },
    /// The reference model.
    #[error("supervisor reference model: {0}")]
    Model(#[from] ReferenceModelError),
    /// The supervisory cores.
    #[error("supervisor: {0}")]
    Supervision(#[from] SupervisionError),
}

/// What the remote supervisor counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct RemoteCounters {
    /// Servo-state datagrams taken.
    pub states: u64,
    /// Ticks taken.
    pub reports: u64,
    /// Ticks refused: another channel count, or a non-finite value.
    pub malformed: u64,
    /// Ticks already held or fed, handed over one by one ([`RemoteSupervisor::handle_report`]).
    pub duplicates: u64,
    /// Copies of ticks already held or fed, in later servo-state windows.
    pub repeats: u64,
    /// Ticks older than the last tick fed, handed over one by one.
    pub late: u64,
    /// Ticks never reported, filled with the previous values.
    pub missing_ticks: u64,
    /// Steps measured, all channels.
    pub steps: u64,
    /// Steps not evaluated because of a gap beyond `max-gap`, all channels.
    pub steps_skipped: u64,
    /// Decisions with gains or a mode change, all channels.
    pub decisions: u64,
    /// Commands handed out, resends included.
    pub commands: u64,
    /// Intents sent again.
    pub resends: u64,
    /// Commands the controller acknowledged as applied.
    pub acked: u64,
    /// Commands the controller refused (the intent is dropped).
    pub refused: u64,
    /// Acknowledgements of no pending command (a late copy, or of a dropped intent).
    pub stray_acks: u64,
    /// Intents seen in force in the ticks.
    pub confirmed: u64,
    /// Intents applied but no longer in force `resend` later (a safety fallback replaced
    /// them): dropped.
    pub superseded: u64,
    /// Intents dropped after the last retry.
    pub abandoned: u64,
}

/// One command of an intent: its id, and whether the controller acknowledged it applied.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sent {
    id: u32,
    acked: bool,
}

/// What one channel's last decision asked for, until the ticks show it.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Intent {
    gains: Option<(Gains, Sent)>,
    mrfc: Option<(bool, Sent)>,
    next_send: u64,
    retries_left: u32,
}

impl Intent {
    fn all_acked(&self) -> bool {
        self.gains.is_none_or(|(_, s)| s.acked) && self.mrfc.is_none_or(|(_, s)| s.acked)
    }
}

#[derive(Debug)]
struct Channel {
    supervision: Supervision,
    model: ReferenceModel,
    model_started: bool,
    last: Option<ServoChannel>,
    desired: Mode,
    intent: Option<Intent>,
}

/// The remote supervisor. See the module docs.
#[derive(Debug)]
pub struct RemoteSupervisor {
    config: RemoteConfig,
    channels: Vec<Channel>,
    pending: BTreeMap<u64, ServoTick>,
    next: Option<u64>,
    newest: Option<u64>,
    reorder_ticks: u64,
    max_gap_ticks: u64,
    resend_ticks: u64,
    out: std::collections::VecDeque<Command>,
    next_id: u32,
    counters: RemoteCounters,
}

fn ticks(d: TimeDelta, period: TimeDelta) -> u64 {
    let (d, h) = (d.as_nanos().max(0), period.as_nanos().max(1));
    u64::try_from(d.div_euclid(h) + i64::from(d.rem_euclid(h) != 0)).unwrap_or(u64::MAX)
}

impl RemoteSupervisor {
    /// A supervisor with `config`.
    pub fn new(config: RemoteConfig) -> Result<Self, RemoteError> {
        if config.channels == 0 {
            return Err(RemoteError::Channels);
        }
        if config.period.as_nanos() <= 0 {
            return Err(RemoteError::Period(config.period));
        }
        for (name, value) in [
            ("reorder", config.reorder),
            ("max-gap", config.max_gap),
            ("resend", config.resend),
        ] {
            if value.as_nanos() < 0 {
                return Err(RemoteError::Duration { name, value });
            }
        }
        let mut channels = Vec::with_capacity(config.channels);
        for _ in 0..config.channels {
            let supervision = Supervision::new(
                &config.supervision,
                config.control,
                config.period,
                RefTime::from_nanos(0),
            )?;
            channels.push(Channel {
                desired: supervision.active(),
                supervision,
                model: ReferenceModel::new(config.omega_n, config.zeta, config.period)?,
                model_started: false,
                last: None,
                intent: None,
            });
        }
        Ok(RemoteSupervisor {
            reorder_ticks: ticks(config.reorder, config.period),
            max_gap_ticks: ticks(config.max_gap, config.period),
            resend_ticks: ticks(config.resend, config.period).max(1),
            config,
            channels,
            pending: BTreeMap::new(),
            next: None,
            newest: None,
            out: std::collections::VecDeque::new(),
            next_id: 1,
            counters: RemoteCounters::default(),
        })
    }

    /// The counters.
    pub fn counters(&self) -> RemoteCounters {
        self.counters
    }

    /// The supervisory mode channel `i`'s supervision holds in force.
    pub fn mode(&self, i: usize) -> Option<Mode> {
        self.channels.get(i).map(|c| c.supervision.active())
    }

    /// The next tick the supervision is waiting for.
    pub fn next_tick(&self) -> Option<u64> {
        self.next
    }

    /// One servo-state datagram as it arrived: each of its ticks not seen before is taken
    /// ([`RemoteSupervisor::handle_report`]), the others counted as repeats.
    pub fn handle_state(&mut self, state: &ServoState) {
        self.counters.states += 1;
        for tick in &state.ticks {
            if self.next.is_some_and(|next| tick.k < next) || self.pending.contains_key(&tick.k) {
                self.counters.repeats += 1;
                continue;
            }
            self.handle_report(tick.clone());
        }
    }

    /// One tick as it arrived. Counted and dropped when malformed, a duplicate or late.
    pub fn handle_report(&mut self, report: ServoTick) {
        let finite = |c: &ServoChannel| {
            c.r.is_finite()
                && c.y.is_finite()
                && c.y_m.is_none_or(f64::is_finite)
                && c.gains.iter().all(|g| g.is_finite())
        };
        if report.channels.len() != self.channels.len() || !report.channels.iter().all(finite) {
            self.counters.malformed += 1;
            return;
        }
        if self.next.is_some_and(|next| report.k < next) {
            self.counters.late += 1;
            return;
        }
        if self.pending.contains_key(&report.k) {
            self.counters.duplicates += 1;
            return;
        }
        self.counters.reports += 1;
        self.newest = Some(self.newest.map_or(report.k, |n| n.max(report.k)));
        self.pending.insert(report.k, report);
        self.release(false);
    }

    /// The reports stopped (the run ended): every held report is fed now.
    pub fn handle_end(&mut self) {
        self.release(true);
    }

    /// The next command to send to the controller.
    pub fn poll_command(&mut self) -> Option<Command> {
        self.out.pop_front()
    }

    /// The controller's acknowledgement of one of the commands: applied, the command is not
    /// sent again (the ticks will show it); refused, its intent is dropped.
    pub fn handle_ack(&mut self, ack: &CommandAck) {
        let found = self.channels.iter().enumerate().find_map(|(c, ch)| {
            let intent = ch.intent?;
            let gains = intent.gains.is_some_and(|(_, s)| s.id == ack.id);
            let mrfc = intent.mrfc.is_some_and(|(_, s)| s.id == ack.id);
            (gains || mrfc).then_some((c, gains))
        });
        let Some((c, is_gains)) = found else {
            self.counters.stray_acks += 1;
            return;
        };
        let ch = &mut self.channels[c];
        match &ack.outcome {
            CommandOutcome::Applied => {
                if let Some(intent) = &mut ch.intent {
                    let sent = if is_gains {
                        intent.gains.as_mut().map(|(_, s)| s)
                    } else {
                        intent.mrfc.as_mut().map(|(_, s)| s)
                    };
                    if let Some(sent) = sent
                        && !sent.acked
                    {
                        sent.acked = true;
                        self.counters.acked += 1;
                    }
                }
            }
            CommandOutcome::Refused { reason } => {
                self.counters.refused += 1;
                ch.intent = None;
                tracing::warn!(channel = c, id = ack.id, %reason, "Supervisory decision refused");
            }
        }
    }

    fn release(&mut self, all: bool) {
        let Some(newest) = self.newest else { return };
        while let Some(entry) = self.pending.first_entry() {
            if !all && entry.key().saturating_add(self.reorder_ticks) > newest {
                break;
            }
            let report = entry.remove();
            self.feed(&report);
        }
    }

    fn feed(&mut self, report: &ServoTick) {
        let k = report.k;
        let next = self.next.unwrap_or(k);
        let gap = k - next;
        if gap > 0 {
            self.counters.missing_ticks += gap;
            let broken = gap > self.max_gap_ticks;
            for j in next..k {
                for c in 0..self.channels.len() {
                    if broken {
                        self.channels[c].supervision.mark_window_broken();
                    }
                    if let Some(last) = self.channels[c].last {
                        self.feed_channel(c, j, &last, false);
                    }
                }
            }
        }
        for (c, ch) in report.channels.iter().enumerate() {
            self.feed_channel(c, k, ch, true);
        }
        self.next = Some(k + 1);
    }

    fn name(&self, base: &str, c: usize) -> String {
        if self.channels.len() == 1 {
            base.to_owned()
        } else {
            format!("{base}[{c}]")
        }
    }

    fn new_id(&mut self) -> u32 {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        id
    }

    /// Tick `k` of channel `c`; `reported`: the values are the controller's, not a fill-in.
    fn feed_channel(&mut self, c: usize, k: u64, rep: &ServoChannel, reported: bool) {
        let now = RefTime::from_nanos(self.config.period.saturating_mul(k as i64).as_nanos());
        let ch = &mut self.channels[c];
        if !ch.model_started {
            ch.model.reset(rep.y);
            ch.model_started = true;
        }
        let own = ch.model.handle_reference(rep.r);
        let y_m = rep.y_m.unwrap_or(own);
        if reported {
            ch.last = Some(*rep);
        }
        let gains = Gains::from_array(rep.gains);
        let decision = ch.supervision.handle_sample(now, rep.r, y_m, rep.y, gains);
        if let Some(decision) = decision {
            self.handle_decision(c, k, now, decision);
        }
        if reported {
            self.sync(c, k, rep);
        }
    }

    fn handle_decision(&mut self, c: usize, k: u64, now: RefTime, decision: Decision) {
        let ch = &mut self.channels[c];
        self.counters.steps += 1;
        if !decision.evaluated {
            self.counters.steps_skipped += 1;
            tracing::info!(k, channel = c, "Step not evaluated: its window has a gap");
            return;
        }
        let mode_changes = decision.mode != ch.desired;
        let mrfc = (mode_changes && (decision.mode == Mode::Mrfc || ch.desired == Mode::Mrfc))
            .then_some(decision.mode == Mode::Mrfc);
        ch.desired = decision.mode;
        ch.supervision.set_active(decision.mode, now);
        if decision.gains.is_none() && mrfc.is_none() {
            return;
        }
        self.counters.decisions += 1;
        let gains = decision.gains.map(|g| {
            (
                g,
                Sent {
                    id: self.new_id(),
                    acked: false,
                },
            )
        });
        let mrfc = mrfc.map(|m| {
            (
                m,
                Sent {
                    id: self.new_id(),
                    acked: false,
                },
            )
        });
        let intent = Intent {
            gains,
            mrfc,
            next_send: k + self.resend_ticks,
            retries_left: self.config.retries,
        };
        let ch = &mut self.channels[c];
        ch.intent = Some(intent);
        tracing::info!(k, channel = c, gains = ?decision.gains, ?mrfc, "Supervisory decision");
        self.send(c, &intent);
    }

    /// Compares channel `c`'s pending intent with what report `k` says is in force: confirms,
    /// resends or abandons it; with none pending, the mode in force follows the report.
    fn sync(&mut self, c: usize, k: u64, rep: &ServoChannel) {
        let now = RefTime::from_nanos(self.config.period.saturating_mul(k as i64).as_nanos());
        let ch = &mut self.channels[c];
        if rep.mrfc && ch.supervision.active() != Mode::Mrfc {
            ch.supervision.note_mrfc_in_window();
        }
        if let Some(mut intent) = ch.intent {
            let gains_in = intent.gains.is_none_or(|(g, _)| g.as_array() == rep.gains);
            let mrfc_in = intent.mrfc.is_none_or(|(m, _)| m == rep.mrfc);
            if gains_in && mrfc_in {
                ch.intent = None;
                self.counters.confirmed += 1;
            } else if k >= intent.next_send {
                if intent.all_acked() {
                    ch.intent = None;
                    self.counters.superseded += 1;
                    tracing::info!(
                        k,
                        channel = c,
                        "Supervisory decision applied, then replaced"
                    );
                } else if intent.retries_left == 0 {
                    ch.intent = None;
                    self.counters.abandoned += 1;
                    tracing::warn!(k, channel = c, "Supervisory decision not in force: dropped");
                } else {
                    intent.retries_left -= 1;
                    intent.next_send = k + self.resend_ticks;
                    ch.intent = Some(intent);
                    // The step's response so far ran under what the decision replaced.
                    ch.supervision.mark_window_broken();
                    self.counters.resends += 1;
                    self.send(c, &intent);
                }
            }
            return;
        }
        let in_force = if rep.mrfc {
            Mode::Mrfc
        } else if ch.desired == Mode::Mrfc {
            Mode::AllOff
        } else {
            ch.desired
        };
        if ch.supervision.active() != in_force {
            ch.supervision.set_active(in_force, now);
        }
        if in_force != Mode::Mrfc {
            ch.desired = in_force;
        }
    }

    /// The commands of `intent` not acknowledged yet.
    fn send(&mut self, c: usize, intent: &Intent) {
        if let Some((gains, sent)) = intent.gains
            && !sent.acked
        {
            let [kp, ki, kd] = gains.as_array();
            self.out.push_back(Command {
                id: sent.id,
                action: CommandAction::SetGains {
                    // At most 16 channels (the protocol's bound on outputs).
                    channel: u8::try_from(c).unwrap_or(u8::MAX),
                    kp,
                    ki,
                    kd,
                },
            });
            self.counters.commands += 1;
        }
        if let Some((on, sent)) = intent.mrfc
            && !sent.acked
        {
            let name = self.name("mrfc", c);
            self.out.push_back(Command {
                id: sent.id,
                action: CommandAction::SetParameter {
                    name,
                    value: if on { 1.0 } else { 0.0 },
                },
            });
            self.counters.commands += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: TimeDelta = TimeDelta::from_millis(5);

    fn at(k: u64) -> RefTime {
        RefTime::from_nanos(H.as_nanos() * k as i64)
    }

    /// A second-order plant whose natural frequency and damping follow the gains (and are the
    /// model's under MRFC): responses whose indices the selector and MRAFC act on.
    struct Plant {
        model: ReferenceModel,
        gains: Option<(Gains, bool)>,
        y: f64,
    }

    impl Plant {
        fn handle(&mut self, r: f64, gains: Gains, mrfc: bool) -> f64 {
            if self.gains != Some((gains, mrfc)) {
                let (omega, zeta) = if mrfc {
                    (4.8, 0.9)
                } else {
                    (1.5 + 0.6 * gains.kp, (0.25 + 0.1 * gains.kd).min(1.5))
                };
                self.model = ReferenceModel::new(omega, zeta, H).unwrap();
                self.model.reset(self.y);
                self.gains = Some((gains, mrfc));
            }
            self.y = self.model.handle_reference(r);
            self.y
        }
    }

    /// What the in-law supervision did on a history it made: the reports, and per tick the
    /// gains and the MRFC state it put in force.
    struct Recorded {
        reports: Vec<ServoTick>,
        gains: Vec<(u64, Gains)>,
        mrfc: Vec<(u64, bool)>,
    }

    fn record(control: ControlMode, ticks: u64) -> Recorded {
        let mut sup = Supervision::new(&SupervisionConfig::default(), control, H, at(0)).unwrap();
        let mut model = ReferenceModel::new(5.0, 0.91, H).unwrap();
        model.reset(0.0);
        let mut gains = Gains::from_array([2.0, 0.05, 2.2]);
        let mut plant = Plant {
            model: ReferenceModel::new(5.0, 0.91, H).unwrap(),
            gains: None,
            y: 0.0,
        };
        let mut out = Recorded {
            reports: Vec::new(),
            gains: Vec::new(),
            mrfc: Vec::new(),
        };
        for k in 0..ticks {
            let r = if (k / 1000) % 2 == 0 { 5.0 } else { -5.0 };
            let y_m = model.handle_reference(r);
            let y = plant.handle(r, gains, sup.active() == Mode::Mrfc);
            let before = sup.active();
            let seen = gains;
            if let Some(d) = sup.handle_sample(at(k), r, y_m, y, gains) {
                if let Some(g) = d.gains {
                    gains = g;
                    out.gains.push((k, g));
                }
                sup.set_active(d.mode, at(k));
                if (d.mode == Mode::Mrfc) != (before == Mode::Mrfc) {
                    out.mrfc.push((k, d.mode == Mode::Mrfc));
                }
            }
            out.reports.push(ServoTick {
                k,
                channels: vec![ServoChannel {
                    r,
                    y,
                    y_m: Some(y_m),
                    gains: seen.as_array(),
                    mrfc: sup.active() == Mode::Mrfc,
                }],
            });
        }
        out
    }

    fn remote(control: ControlMode, reorder: TimeDelta) -> RemoteSupervisor {
        let mut config = RemoteConfig::new(1, control, H);
        config.reorder = reorder;
        RemoteSupervisor::new(config).unwrap()
    }

    /// The gain sets and MRFC switches the commands ask for, with the tick of the newest
    /// report fed when they came out.
    fn drive(sup: &mut RemoteSupervisor, reports: &[ServoTick]) -> Recorded {
        let mut out = Recorded {
            reports: Vec::new(),
            gains: Vec::new(),
            mrfc: Vec::new(),
        };
        for report in reports {
            sup.handle_report(report.clone());
            while let Some(c) = sup.poll_command() {
                let k = sup.next_tick().unwrap() - 1;
                match c.action {
                    CommandAction::SetGains {
                        channel,
                        kp,
                        ki,
                        kd,
                    } => {
                        assert_eq!(channel, 0);
                        out.gains.push((k, Gains::from_array([kp, ki, kd])));
                    }
                    CommandAction::SetParameter { name, value } if name == "mrfc" => {
                        out.mrfc.push((k, value == 1.0));
                    }
                    other => panic!("unexpected command {other:?}"),
                }
            }
        }
        out
    }

    #[test]
    fn in_order_without_loss_it_decides_as_the_in_law_supervision() {
        for control in [ControlMode::Mrafc, ControlMode::Auto] {
            let recorded = record(control, 12_000);
            assert!(
                recorded.gains.len() + recorded.mrfc.len() >= 2,
                "{control:?}: {:?} {:?}",
                recorded.gains,
                recorded.mrfc
            );
            let mut sup = remote(control, TimeDelta::ZERO);
            let got = drive(&mut sup, &recorded.reports);
            assert_eq!(got.gains, recorded.gains, "{control:?}");
            assert_eq!(got.mrfc, recorded.mrfc, "{control:?}");
            let c = sup.counters();
            assert_eq!((c.missing_ticks, c.steps_skipped, c.resends), (0, 0, 0));
            assert_eq!(c.steps, 11);
            // Without y_m in the reports the core's own reference model gives the same.
            let reports: Vec<ServoTick> = recorded
                .reports
                .iter()
                .map(|r| {
                    let mut r = r.clone();
                    r.channels[0].y_m = None;
                    r
                })
                .collect();
            let own = drive(&mut remote(control, TimeDelta::ZERO), &reports);
            assert_eq!(own.gains, recorded.gains, "{control:?}, own model");
        }
        let auto = record(ControlMode::Auto, 12_000);
        assert!(!auto.mrfc.is_empty(), "the selector engaged MRFC");
        assert!(record(ControlMode::Mrafc, 12_000).gains.len() >= 5);
    }

    #[test]
    fn reports_overtaken_within_the_reorder_window_change_nothing() {
        let recorded = record(ControlMode::Mrafc, 6_000);
        let mut shuffled = recorded.reports.clone();
        // Swap neighbours every 7 ticks and move one report 4 ticks late.
        for i in (0..shuffled.len() - 1).step_by(7) {
            shuffled.swap(i, i + 1);
        }
        let late = shuffled.remove(3001);
        shuffled.insert(3005, late);
        let in_order = drive(
            &mut remote(ControlMode::Mrafc, TimeDelta::from_millis(25)),
            &recorded.reports,
        );
        let mut sup = remote(ControlMode::Mrafc, TimeDelta::from_millis(25));
        let got = drive(&mut sup, &shuffled);
        let gains = |r: &Recorded| r.gains.iter().map(|(_, g)| *g).collect::<Vec<_>>();
        assert_eq!(gains(&got), gains(&recorded));
        assert_eq!(gains(&got), gains(&in_order));
        assert_eq!((sup.counters().late, sup.counters().missing_ticks), (0, 0));
        // A report older than the last tick fed is late, one seen twice a duplicate.
        sup.handle_report(recorded.reports[10].clone());
        let newest = recorded.reports.last().unwrap().clone();
        sup.handle_report(newest);
        assert_eq!((sup.counters().late, sup.counters().duplicates), (1, 1));
    }

    #[test]
    fn a_gap_beyond_the_bound_skips_the_step_and_short_ones_are_filled() {
        let recorded = record(ControlMode::Mrafc, 6_000);
        // 20 ticks (100 ms) missing in the second step's window: more than 50 ms.
        let holed: Vec<ServoTick> = recorded
            .reports
            .iter()
            .filter(|r| !(1500..1520).contains(&r.k))
            .cloned()
            .collect();
        let mut sup = remote(ControlMode::Mrafc, TimeDelta::ZERO);
        let got = drive(&mut sup, &holed);
        let c = sup.counters();
        assert_eq!((c.missing_ticks, c.steps_skipped, c.steps), (20, 1, 5));
        // The decision at the step that closes the broken window (tick 2000) is not made.
        assert!(got.gains.iter().all(|&(k, _)| k != 2000), "{:?}", got.gains);
        assert!(recorded.gains.iter().any(|&(k, _)| k == 2000));
        // Every third tick lost: filled, nothing skipped, still decisions.
        let thinned: Vec<ServoTick> = recorded
            .reports
            .iter()
            .filter(|r| r.k % 3 != 1)
            .cloned()
            .collect();
        // (The recorded history cannot show gains that differ from its own: no resends.)
        let mut config = RemoteConfig::new(1, ControlMode::Mrafc, H);
        config.reorder = TimeDelta::ZERO;
        config.resend = TimeDelta::from_millis(3_600_000);
        let mut sup = RemoteSupervisor::new(config).unwrap();
        let got = drive(&mut sup, &thinned);
        assert_eq!(sup.counters().steps_skipped, 0);
        assert_eq!(sup.counters().missing_ticks, 2000);
        assert!(!got.gains.is_empty());
    }

    #[test]
    fn an_intent_is_resent_until_in_force_then_dropped() {
        let recorded = record(ControlMode::Mrafc, 1_100);
        let (k0, _) = recorded.gains[0];
        // Reports that never show the new gains: the first send and three more, 300 ms apart.
        let mut stale = recorded.reports.clone();
        let before = stale[k0 as usize - 1].channels[0].gains;
        for r in &mut stale[k0 as usize..] {
            r.channels[0].gains = before;
        }
        let tail = stale.last().unwrap().k;
        // Then the next step at tick 2000 closes the window the decision was for.
        for k in tail + 1..2100 {
            let mut r = stale[tail as usize].clone();
            r.k = k;
            if k >= 2000 {
                r.channels[0].r = 5.0;
            }
            stale.push(r);
        }
        let mut sup = remote(ControlMode::Mrafc, TimeDelta::ZERO);
        let got = drive(&mut sup, &stale);
        let ks: Vec<u64> = got.gains.iter().map(|(k, _)| *k).collect();
        assert_eq!(ks, [k0, k0 + 60, k0 + 120, k0 + 180]);
        let c = sup.counters();
        assert_eq!((c.resends, c.abandoned, c.confirmed), (3, 1, 0));
        assert_eq!(c.steps_skipped, 1, "the step the decision was for");
        // Reports that show them at once: confirmed, sent once.
        let mut sup = remote(ControlMode::Mrafc, TimeDelta::ZERO);
        drive(&mut sup, &recorded.reports);
        let c = sup.counters();
        assert_eq!((c.resends, c.confirmed, c.commands), (0, 1, 1));
    }

    /// The commands `sup` hands out while taking `reports`, with the tick they came at.
    fn commands(sup: &mut RemoteSupervisor, reports: &[ServoTick]) -> Vec<(u64, Command)> {
        let mut out = Vec::new();
        for report in reports {
            sup.handle_report(report.clone());
            while let Some(c) = sup.poll_command() {
                out.push((report.k, c));
            }
        }
        out
    }

    /// The stale history of the test above: the decision at `k0` never shows in the ticks.
    fn stale_history() -> (u64, Vec<ServoTick>) {
        let recorded = record(ControlMode::Mrafc, 1_300);
        let (k0, _) = recorded.gains[0];
        let mut stale = recorded.reports.clone();
        let before = stale[k0 as usize - 1].channels[0].gains;
        for r in &mut stale[k0 as usize..] {
            r.channels[0].gains = before;
        }
        (k0, stale)
    }

    #[test]
    fn resends_keep_the_id_and_an_ack_stops_them() {
        let (k0, stale) = stale_history();
        let mut sup = remote(ControlMode::Mrafc, TimeDelta::ZERO);
        let first = commands(&mut sup, &stale[..=k0 as usize + 60]);
        assert_eq!(first.len(), 2, "{first:?}");
        assert_eq!(first[0].1.id, first[1].1.id, "a resend is the same command");
        // Acknowledged as applied: no more resends; the ticks never show it, so 300 ms later
        // it was replaced (a fallback) and is dropped.
        sup.handle_ack(&CommandAck {
            id: first[0].1.id,
            effective_tick: Some(k0 + 61),
            outcome: CommandOutcome::Applied,
        });
        let rest = commands(&mut sup, &stale[k0 as usize + 61..]);
        assert!(rest.is_empty(), "{rest:?}");
        let c = sup.counters();
        assert_eq!(
            (c.acked, c.resends, c.superseded, c.abandoned),
            (1, 1, 1, 0)
        );
        // A copy of the acknowledgement, now of no pending command.
        sup.handle_ack(&CommandAck {
            id: first[0].1.id,
            effective_tick: Some(k0 + 61),
            outcome: CommandOutcome::Applied,
        });
        assert_eq!(sup.counters().stray_acks, 1);
    }

    #[test]
    fn a_refused_decision_is_dropped_at_once() {
        let (k0, stale) = stale_history();
        let mut sup = remote(ControlMode::Mrafc, TimeDelta::ZERO);
        let first = commands(&mut sup, &stale[..=k0 as usize]);
        assert_eq!(first.len(), 1);
        sup.handle_ack(&CommandAck {
            id: first[0].1.id,
            effective_tick: None,
            outcome: CommandOutcome::refused("unstable"),
        });
        assert!(commands(&mut sup, &stale[k0 as usize + 1..]).is_empty());
        let c = sup.counters();
        assert_eq!((c.refused, c.resends, c.abandoned), (1, 0, 0));
    }

    #[test]
    fn overlapping_windows_feed_each_tick_once() {
        let recorded = record(ControlMode::Mrafc, 2_100);
        let mut sup = remote(ControlMode::Mrafc, TimeDelta::ZERO);
        // Windows of eight ticks every two, as the controller sends them.
        let mut decided = Vec::new();
        for end in (8..=recorded.reports.len()).step_by(2) {
            let state = ServoState {
                ticks: recorded.reports[end - 8..end].to_vec(),
            };
            sup.handle_state(&state);
            while let Some(c) = sup.poll_command() {
                decided.push(c);
            }
        }
        let c = sup.counters();
        assert_eq!(c.reports, 2_100);
        // 1047 windows of eight ticks, each tick taken once.
        assert_eq!(c.repeats, 1047 * 8 - 2_100);
        assert_eq!((c.late, c.duplicates, c.missing_ticks), (0, 0, 0));
        let in_order = drive(
            &mut remote(ControlMode::Mrafc, TimeDelta::ZERO),
            &recorded.reports,
        );
        assert_eq!(decided.len(), in_order.gains.len() + in_order.mrfc.len());
    }

    #[test]
    fn malformed_reports_are_counted_and_dropped() {
        let mut sup = remote(ControlMode::Mrafc, TimeDelta::ZERO);
        let good = ServoChannel {
            r: 1.0,
            y: 0.0,
            y_m: None,
            gains: [4.3, 0.077, 2.2],
            mrfc: false,
        };
        sup.handle_report(ServoTick {
            k: 0,
            channels: vec![good, good],
        });
        let mut nan = good;
        nan.y = f64::NAN;
        sup.handle_report(ServoTick {
            k: 1,
            channels: vec![nan],
        });
        assert_eq!(sup.counters().malformed, 2);
        assert_eq!(sup.next_tick(), None);
        let mut config = RemoteConfig::new(0, ControlMode::Auto, H);
        assert_eq!(
            RemoteSupervisor::new(config).unwrap_err(),
            RemoteError::Channels
        );
        config.channels = 1;
        config.max_gap = TimeDelta::from_millis(-1);
        assert!(
            RemoteSupervisor::new(config)
                .unwrap_err()
                .to_string()
                .contains("max-gap")
        );
    }
}
