//! netprobe's core: time-stamped UDP probes, a reflector, and the statistics of a path.
//!
//! A path is measured once, then emulated again: the prober sends probes at a fixed interval
//! to a reflector (through a relay, a real network, or directly), the reflector stamps each
//! when it arrives and when it leaves and sends it back, and the prober reports round-trip
//! and one-way delay distributions, loss, duplicates and reordering. Its CSV
//! ([`ProbeSession::write_csv`]) is a delay trace the relay replays:
//! `[delay] trace = { file = "path.csv", column = "owd_fwd_ms", unit = "ms" }` (a lost probe
//! is an empty cell, which the trace replays as a loss).
//!
//! One-way delays need the two clocks on one timescale ([`OneWayBasis`]): on one host
//! `CLOCK_MONOTONIC` is shared by every process, so the reflector's stamps are directly
//! comparable; across hosts, a clocksync estimate of the reflector's offset is needed, and
//! without one only the round trip is reported.
//!
//! Sans-IO: [`ProbeSession`] decides what to send when and digests replies, with time passed
//! in; [`reflect`] turns a probe into its reply in place. The `netprobe` binary owns the
//! sockets and the clock.

mod report;
mod wire;

use ncs_protocol::time::{LocalTime, TimeDelta};

pub use report::{DelaySummary, ProbeReport, TargetReport};
pub use wire::{HEADER_LEN, Kind, ProbePacket, WireError, reflect};

/// How the prober relates the reflector's stamps to its own clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OneWayBasis {
    /// Both ends read the same clock (one host: `CLOCK_MONOTONIC` is shared).
    SharedClock,
    /// The reflector's clock minus the prober's (from clocksync).
    Offset(TimeDelta),
    /// Unknown: only round trips are reported.
    None,
}

impl OneWayBasis {
    fn describe(self) -> String {
        match self {
            OneWayBasis::SharedClock => "shared-clock (one host: CLOCK_MONOTONIC)".into(),
            OneWayBasis::Offset(d) => {
                format!("offset {} ns (reflector minus prober)", d.as_nanos())
            }
            OneWayBasis::None => "none (round trip only)".into(),
        }
    }
}

/// What to send.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeConfig {
    /// Target names; each tick sends one probe to every target (side by side, the order
    /// rotating every tick so no target always goes first).
    pub targets: Vec<String>,
    /// Time between ticks.
    pub interval: TimeDelta,
    /// Probes per target.
    pub count: u64,
    /// Datagram size in bytes (at least [`HEADER_LEN`]).
    pub size: usize,
    /// One-way delays.
    pub one_way: OneWayBasis,
}

/// A configuration that cannot work.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ProbeConfigError {
    /// No target.
    #[error("at least one target is needed")]
    NoTarget,
    /// More targets than the wire's 16-bit target field.
    #[error("at most 65535 targets")]
    TooManyTargets,
    /// Interval not positive.
    #[error("the interval must be positive")]
    Interval,
    /// Size out of range.
    #[error("size must be {HEADER_LEN}..=65507 bytes, got {0}")]
    Size(usize),
}

#[derive(Debug, Clone, Copy, Default)]
struct Record {
    send_ns: i64,
    rtt_ns: Option<i64>,
    forward_ns: Option<i64>,
    reverse_ns: Option<i64>,
    copies: u32,
}

#[derive(Debug, Default)]
struct TargetState {
    records: Vec<Record>,
    max_seq: Option<u64>,
    reordered: u64,
}

/// A probe to send: emit it with [`ProbeSession::emit`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outgoing {
    /// Index of the target.
    pub target: usize,
    /// Sequence number.
    pub seq: u64,
}

/// What a reply was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplyOutcome {
    /// The first reply to this probe.
    First,
    /// A second (or later) copy.
    Duplicate,
}

/// One probing run.
#[derive(Debug)]
pub struct ProbeSession {
    config: ProbeConfig,
    start: LocalTime,
    ticks_sent: u64,
    targets: Vec<TargetState>,
    invalid: u64,
}

impl ProbeSession {
    /// A run whose first tick is at `start`.
    pub fn new(config: ProbeConfig, start: LocalTime) -> Result<Self, ProbeConfigError> {
        if config.targets.is_empty() {
            return Err(ProbeConfigError::NoTarget);
        }
        if config.targets.len() > usize::from(u16::MAX) {
            return Err(ProbeConfigError::TooManyTargets);
        }
        if config.interval <= TimeDelta::ZERO {
            return Err(ProbeConfigError::Interval);
        }
        if !(HEADER_LEN..=65_507).contains(&config.size) {
            return Err(ProbeConfigError::Size(config.size));
        }
        let targets = config
            .targets
            .iter()
            .map(|_| TargetState::default())
            .collect();
        Ok(ProbeSession {
            config,
            start,
            ticks_sent: 0,
            targets,
            invalid: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ProbeConfig {
        &self.config
    }

    /// When the next tick is due; `None` once every probe was sent.
    pub fn next_send_time(&self) -> Option<LocalTime> {
        (self.ticks_sent < self.config.count)
            .then(|| self.start + self.config.interval.saturating_mul(self.ticks_sent as i64))
    }

    /// Every probe due at `now` (ticks missed while the caller was late are due at once, so
    /// the rate holds on average). Write each with [`ProbeSession::emit`] right before sending
    /// it, so its stamp is its own send time.
    pub fn poll_send(&mut self, now: LocalTime) -> Vec<Outgoing> {
        let mut out = Vec::new();
        while let Some(due) = self.next_send_time() {
            if due > now {
                break;
            }
            let seq = self.ticks_sent;
            let n = self.targets.len();
            for i in 0..n {
                let target = (i + seq as usize) % n;
                self.targets[target].records.push(Record {
                    send_ns: i64::MIN,
                    ..Record::default()
                });
                out.push(Outgoing { target, seq });
            }
            self.ticks_sent += 1;
        }
        out
    }

    /// The datagram of `probe`, stamped `now`, into `buf`.
    pub fn emit(&mut self, probe: Outgoing, now: LocalTime, buf: &mut Vec<u8>) {
        let packet = ProbePacket {
            kind: Kind::Probe,
            target: probe.target as u16,
            seq: probe.seq,
            client_send_ns: now.as_nanos(),
            reflector_rx_ns: 0,
            reflector_tx_ns: 0,
        };
        packet.emit(self.config.size, buf);
        if let Some(record) = self
            .targets
            .get_mut(probe.target)
            .and_then(|t| t.records.get_mut(probe.seq as usize))
        {
            record.send_ns = now.as_nanos();
        }
    }

    /// A datagram arrived at `now` (the kernel's receive stamp, ideally).
    pub fn handle_reply(
        &mut self,
        now: LocalTime,
        datagram: &[u8],
    ) -> Result<ReplyOutcome, WireError> {
        let packet = match ProbePacket::parse(datagram) {
            Ok(p) if p.kind == Kind::Reply => p,
            Ok(_) => {
                self.invalid += 1;
                return Err(WireError::NotAReply);
            }
            Err(e) => {
                self.invalid += 1;
                return Err(e);
            }
        };
        let Some(target) = self.targets.get_mut(usize::from(packet.target)) else {
            self.invalid += 1;
            return Err(WireError::UnknownProbe);
        };
        let Some(record) = usize::try_from(packet.seq)
            .ok()
            .and_then(|i| target.records.get_mut(i))
        else {
            self.invalid += 1;
            return Err(WireError::UnknownProbe);
        };
        if record.send_ns != packet.client_send_ns {
            self.invalid += 1;
            return Err(WireError::UnknownProbe);
        }
        record.copies += 1;
        if record.copies > 1 {
            return Ok(ReplyOutcome::Duplicate);
        }
        match target.max_seq {
            Some(max) if packet.seq < max => target.reordered += 1,
            _ => target.max_seq = Some(packet.seq),
        }
        let rx = now.as_nanos();
        record.rtt_ns = Some(rx.saturating_sub(packet.client_send_ns));
        let offset = match self.config.one_way {
            OneWayBasis::SharedClock => Some(0),
            OneWayBasis::Offset(d) => Some(d.as_nanos()),
            OneWayBasis::None => None,
        };
        if let Some(offset) = offset {
            record.forward_ns = Some(
                packet
                    .reflector_rx_ns
                    .saturating_sub(offset)
                    .saturating_sub(packet.client_send_ns),
            );
            record.reverse_ns =
                Some(rx.saturating_sub(packet.reflector_tx_ns.saturating_sub(offset)));
        }
        Ok(ReplyOutcome::First)
    }

    /// Probes sent per target so far.
    pub fn sent(&self) -> u64 {
        self.ticks_sent
    }

    /// Replies received (first copies) over all targets.
    pub fn received(&self) -> u64 {
        self.targets
            .iter()
            .map(|t| t.records.iter().filter(|r| r.copies > 0).count() as u64)
            .sum()
    }

    /// The statistics so far.
    pub fn report(&self) -> ProbeReport {
        let targets = self
            .targets
            .iter()
            .zip(&self.config.targets)
            .map(|(t, name)| {
                report::target_report(name, &t.records, t.reordered, self.config.interval)
            })
            .collect();
        ProbeReport {
            interval_ns: self.config.interval.as_nanos(),
            size: self.config.size,
            one_way: self.config.one_way.describe(),
            invalid_replies: self.invalid,
            targets,
        }
    }

    /// One target's probes as CSV: `seq,send_ns,rtt_ms,owd_fwd_ms,owd_rev_ms`, one row per
    /// probe in send order, empty cells for a lost probe (or an unknown one-way delay).
    pub fn write_csv(&self, target: usize, out: &mut String) {
        use std::fmt::Write as _;
        out.push_str("seq,send_ns,rtt_ms,owd_fwd_ms,owd_rev_ms\n");
        let ms = |v: Option<i64>| {
            v.map(|ns| format!("{:.6}", ns as f64 / 1e6))
                .unwrap_or_default()
        };
        for (seq, r) in self
            .targets
            .get(target)
            .map(|t| t.records.as_slice())
            .unwrap_or_default()
            .iter()
            .enumerate()
        {
            let (rtt, fwd, rev) = if r.copies > 0 {
                (ms(r.rtt_ns), ms(r.forward_ns), ms(r.reverse_ns))
            } else {
                Default::default()
            };
            let _ = writeln!(out, "{seq},{},{rtt},{fwd},{rev}", r.send_ns);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::delay::parse_trace_csv;
    use crate::profile::TraceUnit;

    fn ms(v: i64) -> LocalTime {
        LocalTime::from_nanos(v * 1_000_000)
    }

    fn config(targets: &[&str]) -> ProbeConfig {
        ProbeConfig {
            targets: targets.iter().map(|s| s.to_string()).collect(),
            interval: TimeDelta::from_millis(10),
            count: 5,
            size: 64,
            one_way: OneWayBasis::SharedClock,
        }
    }

    /// The reflector's part, with its clock `offset` ahead and `owd` each way.
    fn bounce(d: &[u8], at: LocalTime, owd: i64, offset: i64) -> (LocalTime, Vec<u8>) {
        let mut d = d.to_vec();
        let rx = at.as_nanos() + owd + offset;
        reflect(&mut d, rx, rx + 1000).unwrap();
        (LocalTime::from_nanos(at.as_nanos() + 2 * owd + 1000), d)
    }

    #[test]
    fn paces_sends_and_catches_up_when_late() {
        let mut s = ProbeSession::new(config(&["a", "b"]), ms(0)).unwrap();
        assert_eq!(s.poll_send(ms(0)).len(), 2);
        assert!(s.poll_send(ms(5)).is_empty());
        assert_eq!(s.next_send_time(), Some(ms(10)));
        let late = s.poll_send(ms(35)); // ticks 1, 2, 3
        assert_eq!(late.len(), 6);
        // Rotating order: tick 1 starts with target 1.
        assert_eq!(late[0], Outgoing { target: 1, seq: 1 });
        assert_eq!(s.poll_send(ms(100)).len(), 2);
        assert_eq!(s.next_send_time(), None);
    }

    #[test]
    fn measures_rtt_one_way_loss_duplicates_and_reordering() {
        let mut c = config(&["a"]);
        c.one_way = OneWayBasis::Offset(TimeDelta::from_millis(500));
        let mut s = ProbeSession::new(c, ms(0)).unwrap();
        let mut replies = Vec::new();
        for t in 0..5 {
            for o in s.poll_send(ms(t * 10)) {
                let mut d = Vec::new();
                s.emit(o, ms(t * 10), &mut d);
                replies.push(bounce(&d, ms(t * 10), 2_000_000, 500_000_000));
            }
        }
        // Probe 1 lost; probe 3 arrives before 2; probe 4 twice.
        let order = [0usize, 3, 2, 4, 4];
        for &i in &order {
            let (at, d) = &replies[i];
            let _ = s.handle_reply(*at, d).unwrap();
        }
        assert!(s.handle_reply(ms(1), b"junk").is_err());
        let r = s.report();
        let t = &r.targets[0];
        assert_eq!(
            (t.sent, t.received, t.lost, t.duplicates, t.reordered),
            (5, 4, 1, 1, 1)
        );
        let rtt = t.rtt.as_ref().unwrap();
        assert_eq!(rtt.min_ns, 4_001_000);
        let fwd = t.owd_forward.as_ref().unwrap();
        assert_eq!((fwd.min_ns, fwd.max_ns), (2_000_000, 2_000_000));
        assert_eq!(t.forward_steps.get(&0), Some(&4));
        // 2 ms one-way at a 10 ms interval: no later probe had left.
        assert_eq!(t.forward_steps_by_sends.get(&0), Some(&4));
        assert_eq!(r.invalid_replies, 1);
    }

    #[test]
    fn csv_is_a_trace_the_engine_replays_with_losses() {
        let mut s = ProbeSession::new(config(&["a"]), ms(0)).unwrap();
        let mut replies = Vec::new();
        for t in 0..5 {
            for o in s.poll_send(ms(t * 10)) {
                let mut d = Vec::new();
                s.emit(o, ms(t * 10), &mut d);
                replies.push(bounce(&d, ms(t * 10), 1_500_000 + t * 100_000, 0));
            }
        }
        for (i, (at, d)) in replies.iter().enumerate() {
            if i != 2 {
                s.handle_reply(*at, d).unwrap();
            }
        }
        let mut csv = String::new();
        s.write_csv(0, &mut csv);
        let trace = parse_trace_csv(&csv, Some("owd_fwd_ms"), TraceUnit::Ms).unwrap();
        assert_eq!(
            trace,
            vec![
                Some(1_500_000),
                Some(1_600_000),
                None,
                Some(1_800_000),
                Some(1_900_000)
            ]
        );
    }

    #[test]
    fn rejects_bad_configs() {
        let mut c = config(&[]);
        assert_eq!(
            ProbeSession::new(c.clone(), ms(0)).unwrap_err(),
            ProbeConfigError::NoTarget
        );
        c.targets = vec!["a".into()];
        c.size = 10;
        assert_eq!(
            ProbeSession::new(c.clone(), ms(0)).unwrap_err(),
            ProbeConfigError::Size(10)
        );
        c.size = 64;
        c.interval = TimeDelta::ZERO;
        assert_eq!(
            ProbeSession::new(c, ms(0)).unwrap_err(),
            ProbeConfigError::Interval
        );
    }
}
