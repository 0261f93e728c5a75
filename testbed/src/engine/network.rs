//! The network paths: each direction of the loop is netem-relay's [`Impairment`] engine, the
//! very code the relay daemon runs, crossed `1 + juggle` times.
//!
//! The juggling rule is the experiment file's (`ncs-experiment`'s `network` module): a packet
//! crosses its direction's profile once on entering the relay and once per bounce between the
//! two hops, and each crossing draws its own delay, loss and the rest. Here each crossing is
//! one engine with its own random stream; the packet released by crossing `i` arrives at
//! crossing `i + 1` at its release time, and the last crossing delivers it.
//!
//! Besides the relay's own counters per crossing, each path keeps the ground truth the
//! daemons cannot see: every packet's true send and delivery time (`network-trace.csv`) and
//! the end-to-end delay and loss statistics (`testbed-stats.json`).

use ncs_experiment::PathConfig;
use ncs_protocol::time::{Reference, Timestamp};
use netem_relay::{ArrivalOutcome, DelayHistogram, Impairment, Stats};
use serde::Serialize;

use super::EngineError;
use super::seeds::stream_seed;

/// What a packet carries, for the traces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PacketKind {
    SensorSample,
    ActuatorReport,
    ControlSequence,
    ServoState,
    Command,
    CommandAck,
}

impl PacketKind {
    pub(crate) fn name(self) -> &'static str {
        match self {
            PacketKind::SensorSample => "sensor-sample",
            PacketKind::ActuatorReport => "actuator-report",
            PacketKind::ControlSequence => "control-sequence",
            PacketKind::ServoState => "servo-state",
            PacketKind::Command => "command",
            PacketKind::CommandAck => "command-ack",
        }
    }
}

/// The ground truth of one packet.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PacketRecord {
    pub(crate) kind: PacketKind,
    pub(crate) len: usize,
    pub(crate) sent_ns: i64,
    /// First delivery (a duplicate's second copy is counted, not recorded here).
    pub(crate) delivered_ns: Option<i64>,
}

/// A packet leaving the path.
#[derive(Debug)]
pub(crate) struct Delivery {
    pub(crate) id: usize,
    pub(crate) payload: Vec<u8>,
    pub(crate) at: i64,
}

/// End-to-end statistics of one direction, in true time.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct PathReport {
    /// Crossings of the profile per packet (`1 + juggle`).
    pub crossings: usize,
    /// Packets sent into the path.
    pub sent: u64,
    /// Packets delivered at least once.
    pub delivered: u64,
    /// Packets never delivered (dropped at some crossing).
    pub lost: u64,
    /// Packets still inside the path at the end of the run.
    pub in_flight: u64,
    /// `lost / (sent - in_flight)`.
    pub loss_fraction: f64,
    /// Extra copies delivered (duplication).
    pub duplicates_delivered: u64,
    /// Packets delivered after a packet sent later.
    pub reordered: u64,
    /// One-way delay of the first delivery of each packet (ns).
    pub delay: DelayHistogram,
    /// The relay engine's counters, crossing by crossing.
    pub crossing_stats: Vec<Stats>,
}

/// One direction.
#[derive(Debug)]
pub(crate) struct Path {
    stages: Vec<Impairment<usize, Reference>>,
    /// The time a poll of each stage is queued for.
    poll_at: Vec<Option<i64>>,
    packets: Vec<PacketRecord>,
    delivered: u64,
    duplicates: u64,
    reordered: u64,
    newest_delivered: Option<usize>,
    delay: DelayHistogram,
}

impl Path {
    /// The path `name` ("uplink" or "downlink") of a run seeded `run_seed`, whose schedules
    /// count from `origin` (the run's epoch).
    pub(crate) fn new(
        name: &str,
        config: &PathConfig,
        run_seed: u64,
        origin: i64,
    ) -> Result<Self, EngineError> {
        let crossings = 1 + config.juggle as usize;
        let mut stages = Vec::with_capacity(crossings);
        for i in 0..crossings {
            let seed = stream_seed(run_seed, name, i as u64);
            let stage = match &config.schedule {
                Some(schedule) => {
                    Impairment::with_schedule(schedule.clone(), seed, Timestamp::from_nanos(origin))
                }
                None => Impairment::new(config.profile.clone(), seed),
            }
            .map_err(|e| EngineError::Network(format!("network.{name}: {e}")))?;
            stages.push(stage);
        }
        Ok(Path {
            poll_at: vec![None; crossings],
            stages,
            packets: Vec::new(),
            delivered: 0,
            duplicates: 0,
            reordered: 0,
            newest_delivered: None,
            delay: DelayHistogram::default(),
        })
    }

    /// Sends a datagram into the path at true time `now`. Returns the stage polls to queue.
    pub(crate) fn send(
        &mut self,
        now: i64,
        kind: PacketKind,
        payload: Vec<u8>,
    ) -> Vec<(usize, i64)> {
        let id = self.packets.len();
        self.packets.push(PacketRecord {
            kind,
            len: payload.len(),
            sent_ns: now,
            delivered_ns: None,
        });
        let mut polls = Vec::new();
        if let ArrivalOutcome::Accepted { .. } =
            self.stages[0].handle_arrival(Timestamp::from_nanos(now), payload, id)
        {
            self.want_poll(0, now, &mut polls);
        }
        polls
    }

    /// Polls stage `stage` at `now` (a queued poll fired): forwards what it releases to the
    /// next crossing, or delivers it. Returns the deliveries and the stage polls to queue.
    pub(crate) fn poll(&mut self, stage: usize, now: i64) -> (Vec<Delivery>, Vec<(usize, i64)>) {
        if self.poll_at.get(stage).copied().flatten() == Some(now) {
            self.poll_at[stage] = None;
        }
        let mut deliveries = Vec::new();
        let mut polls = Vec::new();
        let last = self.stages.len() - 1;
        while let Some(out) = self.stages[stage].poll_release(Timestamp::from_nanos(now)) {
            let at = out.release.as_nanos().max(now);
            if stage < last {
                if let ArrivalOutcome::Accepted { .. } = self.stages[stage + 1].handle_arrival(
                    Timestamp::from_nanos(at),
                    out.payload,
                    out.meta,
                ) {
                    self.want_poll(stage + 1, at, &mut polls);
                }
            } else if let Some(delivery) = self.deliver(out.meta, out.payload, at) {
                deliveries.push(delivery);
            }
        }
        self.want_poll(stage, now, &mut polls);
        (deliveries, polls)
    }

    fn deliver(&mut self, id: usize, payload: Vec<u8>, at: i64) -> Option<Delivery> {
        let record = self.packets.get_mut(id)?;
        if record.delivered_ns.is_some() {
            self.duplicates += 1;
        } else {
            record.delivered_ns = Some(at);
            self.delivered += 1;
            self.delay.record(at - record.sent_ns);
            match self.newest_delivered {
                Some(newest) if id < newest => self.reordered += 1,
                _ => self.newest_delivered = Some(id),
            }
        }
        Some(Delivery { id, payload, at })
    }

    /// Queues a poll of `stage` at its next release time unless one is queued no later.
    fn want_poll(&mut self, stage: usize, now: i64, polls: &mut Vec<(usize, i64)>) {
        let Some(next) = self.stages[stage].next_release_time() else {
            return;
        };
        // A release time in the past means "now" (the engine never goes back in time).
        let at = next.as_nanos().max(now);
        if self.poll_at[stage].is_none_or(|queued| at < queued) {
            self.poll_at[stage] = Some(at);
            polls.push((stage, at));
        }
    }

    /// Every packet's ground truth, by id (send order).
    pub(crate) fn packets(&self) -> &[PacketRecord] {
        &self.packets
    }

    /// The statistics at the end of the run.
    pub(crate) fn report(&self) -> PathReport {
        let sent = self.packets.len() as u64;
        let in_flight = self.stages.iter().map(|s| s.held() as u64).sum::<u64>();
        // A held copy may be the duplicate of a delivered packet; count only undelivered ids
        // as in flight, bounded by the copies held.
        let undelivered = sent - self.delivered;
        let in_flight = in_flight.min(undelivered);
        let lost = undelivered - in_flight;
        let settled = sent - in_flight;
        PathReport {
            crossings: self.stages.len(),
            sent,
            delivered: self.delivered,
            lost,
            in_flight,
            loss_fraction: if settled == 0 {
                0.0
            } else {
                lost as f64 / settled as f64
            },
            duplicates_delivered: self.duplicates,
            reordered: self.reordered,
            delay: self.delay.clone(),
            crossing_stats: self.stages.iter().map(|s| s.stats().clone()).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path(toml: &str) -> Path {
        let config: PathConfig = toml::from_str(toml).unwrap();
        Path::new("uplink", &config, 3, 0).unwrap()
    }

    /// Runs the path's polls to completion; returns the deliveries.
    fn drain(path: &mut Path, mut polls: Vec<(usize, i64)>) -> Vec<Delivery> {
        let mut out = Vec::new();
        while let Some(i) = (0..polls.len()).min_by_key(|&i| (polls[i].1, i)) {
            let (stage, at) = polls.remove(i);
            let (d, p) = path.poll(stage, at);
            out.extend(d);
            polls.extend(p);
        }
        out
    }

    #[test]
    fn each_crossing_adds_its_own_delay() {
        let mut p = path("juggle = 3\n[profile.delay]\nbase = \"2ms\"\n");
        let polls = p.send(1_000, PacketKind::SensorSample, vec![1, 2, 3]);
        let out = drain(&mut p, polls);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].payload, [1, 2, 3]);
        assert_eq!(out[0].at, 1_000 + 4 * 2_000_000);
        let report = p.report();
        assert_eq!((report.sent, report.delivered, report.lost), (1, 1, 0));
        assert_eq!(report.crossings, 4);
    }

    #[test]
    fn loss_compounds_over_crossings() {
        let mut p =
            path("juggle = 4\n[profile.loss]\nmodel = \"bernoulli\"\nprobability = \"10%\"\n");
        let mut polls = Vec::new();
        for i in 0..2000 {
            polls.extend(p.send(i * 1_000_000, PacketKind::SensorSample, vec![0; 34]));
        }
        drain(&mut p, polls);
        let report = p.report();
        // 1 - 0.9^5 = 41 %.
        assert!(
            (report.loss_fraction - 0.41).abs() < 0.04,
            "{}",
            report.loss_fraction
        );
        assert_eq!(report.lost + report.delivered, 2000);
    }
}
