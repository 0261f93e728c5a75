//! The bottleneck link: FIFO serialisation at a rate behind a bounded queue, shared with
//! background cross traffic.
//!
//! This is the router queue of the thesis's intermediate nodes (2 KB buffers loaded with
//! file-sharing traffic): a packet entering at `t` is tail-dropped when the bytes or packets
//! still waiting (including the one on the wire) would exceed the limits, otherwise it leaves
//! at `max(t, link free) + (len + overhead) / rate`. Byte limits make the loss size-dependent:
//! under load a 270-byte control packet needs more free space than a 34-byte sensor packet,
//! which is what the thesis observed (larger C→A packets lost more often).
//!
//! The departure rule is netem's `rate` rule (`time_to_send = max(now + delay, last) +
//! packet_time`); netem has no byte limit, no sojourn limit and no cross traffic.
//!
//! The engine feeds the link in time order (packets by the time they leave the delay stage,
//! cross traffic by its own arrival times), so the queue state at each entry is exact, except
//! that a gap of more than 10 s with nothing to observe restarts the background process 10 s
//! before the next event ([`Link::skip_stale_cross`]).

use std::collections::VecDeque;

use crate::profile::{CrossArrivals, LinkConfig};
use crate::rng::{StageRng, open_unit};
use crate::stats::DropCause;

#[derive(Debug, Clone)]
struct CrossTraffic {
    mean_gap_ns: f64,
    wire_len: u64,
    poisson: bool,
    next_ns: Option<i64>,
    rng: StageRng,
}

impl CrossTraffic {
    fn gap(&mut self) -> i64 {
        let gap = if self.poisson {
            -open_unit(&mut self.rng).ln() * self.mean_gap_ns
        } else {
            self.mean_gap_ns
        };
        (gap.round() as i64).max(1)
    }
}

/// The link parameters in force.
#[derive(Debug, Clone)]
struct Params {
    ns_per_byte: f64,
    overhead: i64,
    limit_bytes: Option<u64>,
    limit_packets: Option<usize>,
    max_sojourn_ns: Option<i64>,
}

/// Link state that survives profile switches (the queue is physical).
#[derive(Debug, Clone, Default)]
pub(crate) struct Link {
    params: Option<Params>,
    cross: Option<CrossTraffic>,
    free_at: i64,
    backlog: VecDeque<(i64, u64)>,
    backlog_bytes: u64,
}

impl Link {
    /// Install the parameters of a (new) profile; `None` = no link. The queue content stays.
    pub(crate) fn configure(
        &mut self,
        config: Option<&LinkConfig>,
        rng: impl FnOnce() -> StageRng,
    ) {
        self.params = config.map(|c| Params {
            ns_per_byte: 1e9 / c.rate.bytes_per_sec(),
            overhead: i64::from(c.packet_overhead),
            limit_bytes: c.limit_bytes,
            limit_packets: c.limit_packets.map(|n| n as usize),
            max_sojourn_ns: c.max_sojourn.map(|s| s.as_delta().as_nanos()),
        });
        self.cross = config.and_then(|c| c.cross_traffic.as_ref()).map(|ct| {
            let wire_len = (i64::from(ct.packet_size)
                + i64::from(config.map_or(0, |c| c.packet_overhead)))
            .max(0) as u64;
            CrossTraffic {
                mean_gap_ns: f64::from(ct.packet_size) / ct.rate.bytes_per_sec() * 1e9,
                wire_len,
                poisson: ct.arrivals == CrossArrivals::Poisson,
                next_ns: None,
                rng: rng(),
            }
        });
    }

    /// True when a link is configured.
    pub(crate) fn is_active(&self) -> bool {
        self.params.is_some()
    }

    /// Start the cross traffic at `now` if it has not started yet.
    pub(crate) fn start_cross(&mut self, now: i64) {
        if let Some(ct) = &mut self.cross
            && ct.next_ns.is_none()
        {
            let gap = ct.gap();
            ct.next_ns = Some(now.saturating_add(gap));
        }
    }

    /// Time of the next cross-traffic arrival.
    pub(crate) fn next_cross(&self) -> Option<i64> {
        self.cross.as_ref().and_then(|c| c.next_ns)
    }

    /// When the next cross arrival is more than `memory_ns` before `horizon` and the link had
    /// drained by `horizon - memory_ns`, restart the background process there with an empty
    /// queue instead of simulating the whole gap. Exact for the Poisson process (memoryless);
    /// the queue forgets its past within a few `limit / rate` times, far below `memory_ns` for
    /// any bounded queue, so the state at `horizon` is statistically the same.
    pub(crate) fn skip_stale_cross(&mut self, horizon: i64, memory_ns: i64) {
        let restart = horizon.saturating_sub(memory_ns);
        let Some(ct) = &mut self.cross else { return };
        let Some(next) = ct.next_ns else { return };
        if next >= restart || self.free_at > restart {
            return;
        }
        self.backlog.clear();
        self.backlog_bytes = 0;
        let gap = ct.gap();
        ct.next_ns = Some(restart.saturating_add(gap));
    }

    /// Offer the next cross-traffic packet; returns true when it was tail-dropped.
    pub(crate) fn offer_cross(&mut self) -> bool {
        let Some(ct) = &mut self.cross else {
            return false;
        };
        let Some(t) = ct.next_ns else { return false };
        let gap = ct.gap();
        ct.next_ns = Some(t.saturating_add(gap));
        let wire = ct.wire_len;
        self.admit(t, wire).is_err()
    }

    /// Offer a packet of `len` payload bytes entering at `t`: its departure time, or why it
    /// was dropped. Without a link it departs at once.
    pub(crate) fn offer(&mut self, t: i64, len: usize) -> Result<i64, DropCause> {
        let Some(p) = &self.params else { return Ok(t) };
        let wire = (len as i64 + p.overhead).max(0) as u64;
        self.admit(t, wire)
    }

    fn admit(&mut self, t: i64, wire: u64) -> Result<i64, DropCause> {
        let Some(p) = &self.params else { return Ok(t) };
        while self.backlog.front().is_some_and(|&(depart, _)| depart <= t) {
            if let Some((_, bytes)) = self.backlog.pop_front() {
                self.backlog_bytes -= bytes;
            }
        }
        if p.limit_packets
            .is_some_and(|limit| self.backlog.len() + 1 > limit)
            || p.limit_bytes
                .is_some_and(|limit| self.backlog_bytes + wire > limit)
        {
            return Err(DropCause::QueueFull);
        }
        let start = t.max(self.free_at);
        if p.max_sojourn_ns.is_some_and(|max| start - t > max) {
            return Err(DropCause::Rate);
        }
        let depart = start.saturating_add((wire as f64 * p.ns_per_byte).round() as i64);
        self.free_at = depart;
        self.backlog.push_back((depart, wire));
        self.backlog_bytes += wire;
        Ok(depart)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};
    use crate::units::Rate;

    fn link(limit_bytes: Option<u64>, limit_packets: Option<u32>) -> Link {
        let mut l = Link::default();
        let config = LinkConfig {
            rate: Rate::from_bytes_per_sec(1e6).unwrap(), // 1 µs per byte
            packet_overhead: 0,
            limit_bytes,
            limit_packets,
            max_sojourn: None,
            cross_traffic: None,
        };
        l.configure(Some(&config), || stream(1, 0, Stream::CrossTraffic));
        l
    }

    #[test]
    fn back_to_back_packets_are_spaced_by_their_transmission_time() {
        let mut l = link(None, None);
        assert_eq!(l.offer(0, 100), Ok(100_000));
        assert_eq!(l.offer(0, 100), Ok(200_000));
        assert_eq!(l.offer(1_000_000, 50), Ok(1_050_000));
    }

    #[test]
    fn tail_drop_by_packets_and_by_bytes() {
        let mut l = link(None, Some(2));
        assert!(l.offer(0, 100).is_ok());
        assert!(l.offer(0, 100).is_ok());
        assert_eq!(l.offer(0, 100), Err(DropCause::QueueFull));
        // After the first departs there is room again.
        assert!(l.offer(100_000, 100).is_ok());

        let mut l = link(Some(250), None);
        assert!(l.offer(0, 200).is_ok());
        assert_eq!(
            l.offer(0, 100),
            Err(DropCause::QueueFull),
            "a large packet does not fit"
        );
        assert!(l.offer(0, 50).is_ok(), "a small one still does");
    }
}
