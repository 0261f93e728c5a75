//! Which profile is in force: fixed, every T, every N arrivals, or at listed times.
//!
//! Timed switches are applied by the engine at their exact time (the link is advanced to the
//! switch time under the old profile first), not at the next arrival, so a switch between a
//! 5 ms and a 50 ms profile every 2 s lands on the boundary whatever the traffic does.

use crate::profile::{ConfigError, ScheduleConfig};

#[derive(Debug, Clone)]
pub(crate) enum Scheduler {
    /// One profile (also after a live reconfiguration).
    Fixed,
    /// Take turns through `sequence` every `period_ns` from `origin`.
    Every {
        origin: i64,
        period_ns: i64,
        sequence: Vec<usize>,
        repeat: bool,
        done: u64,
    },
    /// Take turns every `n` arrivals.
    EveryPackets {
        n: u64,
        sequence: Vec<usize>,
        repeat: bool,
    },
    /// Listed `(absolute time, profile)` steps, `next` the first not yet applied.
    At {
        steps: Vec<(i64, usize)>,
        next: usize,
    },
}

impl Scheduler {
    /// The scheduler and the profile index in force at the origin.
    pub(crate) fn new(
        config: &ScheduleConfig,
        names: &[String],
        origin: i64,
    ) -> Result<(Self, usize), ConfigError> {
        let index = |name: &str| {
            names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| ConfigError::UnknownProfile {
                    name: name.to_owned(),
                    defined: names.join(", "),
                })
        };
        let sequence = config
            .sequence
            .iter()
            .map(|n| index(n))
            .collect::<Result<Vec<_>, _>>()?;
        if let Some(every) = config.every {
            let first = sequence.first().copied().unwrap_or(0);
            return Ok((
                Scheduler::Every {
                    origin,
                    period_ns: every.as_delta().as_nanos().max(1),
                    sequence,
                    repeat: config.repeat,
                    done: 0,
                },
                first,
            ));
        }
        if let Some(n) = config.every_packets {
            let first = sequence.first().copied().unwrap_or(0);
            return Ok((
                Scheduler::EveryPackets {
                    n: n.max(1),
                    sequence,
                    repeat: config.repeat,
                },
                first,
            ));
        }
        let steps = config
            .at
            .iter()
            .map(|s| {
                Ok((
                    origin.saturating_add(s.time.as_delta().as_nanos()),
                    index(&s.profile)?,
                ))
            })
            .collect::<Result<Vec<_>, ConfigError>>()?;
        // Steps at the origin apply from the start; the first step's profile also before it.
        let mut first = steps.first().map_or(0, |s| s.1);
        let mut next = 0;
        while next < steps.len() && steps[next].0 <= origin {
            first = steps[next].1;
            next += 1;
        }
        Ok((Scheduler::At { steps, next }, first))
    }

    /// Absolute time of the next timed switch.
    pub(crate) fn next_switch_time(&self) -> Option<i64> {
        match self {
            Scheduler::Every {
                origin,
                period_ns,
                sequence,
                repeat,
                done,
            } => {
                if !*repeat && *done + 1 >= sequence.len() as u64 {
                    return None;
                }
                let k = i64::try_from(*done + 1).unwrap_or(i64::MAX);
                Some(origin.saturating_add(period_ns.saturating_mul(k)))
            }
            Scheduler::At { steps, next } => steps.get(*next).map(|s| s.0),
            Scheduler::Fixed | Scheduler::EveryPackets { .. } => None,
        }
    }

    /// Skip periodic boundaries before `t` except the last one (which the caller then applies).
    pub(crate) fn fast_forward(&mut self, t: i64) {
        if let Scheduler::Every {
            origin,
            period_ns,
            repeat: true,
            done,
            ..
        } = self
            && t > *origin
        {
            let boundaries = ((t - *origin) / *period_ns) as u64;
            if boundaries > *done + 1 {
                *done = boundaries - 1;
            }
        }
    }

    /// Consume the timed switch at `next_switch_time()`; returns the profile to switch to.
    pub(crate) fn take_switch(&mut self) -> Option<usize> {
        match self {
            Scheduler::Every { sequence, done, .. } => {
                *done += 1;
                let i = (*done % sequence.len() as u64) as usize;
                sequence.get(i).copied()
            }
            Scheduler::At { steps, next } => {
                let profile = steps.get(*next).map(|s| s.1);
                *next += 1;
                profile
            }
            Scheduler::Fixed | Scheduler::EveryPackets { .. } => None,
        }
    }

    /// For arrival number `seq` (0-based): the profile to switch to before handling it.
    pub(crate) fn on_arrival(&self, seq: u64) -> Option<usize> {
        let Scheduler::EveryPackets {
            n,
            sequence,
            repeat,
        } = self
        else {
            return None;
        };
        if seq == 0 || !seq.is_multiple_of(*n) {
            return None;
        }
        let turn = seq / n;
        let len = sequence.len() as u64;
        let i = if *repeat {
            turn % len
        } else {
            turn.min(len - 1)
        };
        sequence.get(i as usize).copied()
    }
}
