//! The delay stage: a constant plus jitter, an empirical histogram, or a replayed trace.

use std::sync::Arc;

use rand::Rng;

use crate::jitter::Jitter;
use crate::profile::{ConfigError, DelayConfig, TraceEnd};
use crate::rng::StageRng;
#[cfg(test)]
use crate::trace_csv::TraceUnit;
pub use crate::trace_csv::parse_trace_csv;

/// What the delay stage says about one packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum DelaySample {
    /// Delay in nanoseconds (never negative).
    Delay(i64),
    /// The trace recorded this packet as lost.
    Lost,
}

#[derive(Debug, Clone)]
enum Variable {
    Constant,
    Jitter(Jitter),
    Histogram {
        edges_ns: Vec<f64>,
        cumulative: Vec<f64>,
        rng: StageRng,
    },
    Trace {
        values: Arc<Vec<Option<u64>>>,
        position: usize,
        at_end: TraceEnd,
    },
}

/// A running delay model.
#[derive(Debug, Clone)]
pub(crate) struct DelayModel {
    base_ns: f64,
    variable: Variable,
}

impl DelayModel {
    pub(crate) fn new(config: &DelayConfig, rng: StageRng) -> Result<Self, ConfigError> {
        let variable = if let Some(h) = &config.histogram {
            let total: f64 = h.weights.iter().sum();
            let mut acc = 0.0;
            let cumulative = h
                .weights
                .iter()
                .map(|w| {
                    acc += w / total;
                    acc
                })
                .collect();
            Variable::Histogram {
                edges_ns: h.edges.iter().map(|e| e.as_nanos_f64()).collect(),
                cumulative,
                rng,
            }
        } else if let Some(t) = &config.trace {
            let values = match (&t.loaded, &t.samples) {
                (Some(loaded), _) => Arc::clone(loaded),
                (None, Some(samples)) => {
                    Arc::new(samples.iter().map(|s| Some(s.as_nanos())).collect())
                }
                (None, None) => {
                    return Err(ConfigError::Trace {
                        file: t.file.clone().unwrap_or_default(),
                        reason: "not loaded: call Profile::load_traces before building the engine"
                            .into(),
                    });
                }
            };
            if values.is_empty() {
                return Err(ConfigError::Trace {
                    file: t.file.clone().unwrap_or_default(),
                    reason: "the trace has no values".into(),
                });
            }
            Variable::Trace {
                values,
                position: 0,
                at_end: t.at_end,
            }
        } else if !config.jitter.is_zero() {
            Variable::Jitter(Jitter::new(
                config.distribution,
                config.jitter.as_nanos_f64(),
                config.correlation.fraction(),
                rng,
            ))
        } else {
            Variable::Constant
        };
        Ok(DelayModel {
            base_ns: config.base.as_nanos_f64(),
            variable,
        })
    }

    /// The next packet's delay.
    pub(crate) fn sample(&mut self) -> DelaySample {
        let extra = match &mut self.variable {
            Variable::Constant => 0.0,
            Variable::Jitter(j) => j.next_ns(),
            Variable::Histogram {
                edges_ns,
                cumulative,
                rng,
            } => {
                let u: f64 = rng.random();
                let bin = cumulative
                    .partition_point(|&c| c <= u)
                    .min(cumulative.len() - 1);
                let (lo, hi) = (edges_ns[bin], edges_ns[bin + 1]);
                lo + (hi - lo) * rng.random::<f64>()
            }
            Variable::Trace {
                values,
                position,
                at_end,
            } => {
                let value = values[*position];
                if *position + 1 < values.len() {
                    *position += 1;
                } else if *at_end == TraceEnd::Loop {
                    *position = 0;
                }
                match value {
                    Some(ns) => ns as f64,
                    None => return DelaySample::Lost,
                }
            }
        };
        // Normal jitter larger than the base would give negative delays; like netem (a send
        // time in the past goes out at once) they become zero, which raises the mean a little.
        DelaySample::Delay((self.base_ns + extra).round().max(0.0) as i64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::profile::{HistogramConfig, TraceConfig};
    use crate::rng::{Stream, stream};
    use crate::units::Span;

    #[test]
    fn trace_replays_in_order_then_loops_or_holds() {
        let mut config = DelayConfig {
            base: Span::from_millis(1),
            trace: Some(TraceConfig {
                file: None,
                samples: Some(vec![Span::from_millis(1), Span::from_millis(2)]),
                column: None,
                unit: TraceUnit::Ms,
                at_end: TraceEnd::Loop,
                loaded: None,
            }),
            ..Default::default()
        };
        let mut m = DelayModel::new(&config, stream(1, 0, Stream::Delay)).unwrap();
        let got: Vec<_> = (0..4).map(|_| m.sample()).collect();
        let ms = |n: i64| DelaySample::Delay(n * 1_000_000);
        assert_eq!(got, [ms(2), ms(3), ms(2), ms(3)]);
        if let Some(t) = &mut config.trace {
            t.at_end = TraceEnd::Hold;
        }
        let mut m = DelayModel::new(&config, stream(1, 0, Stream::Delay)).unwrap();
        let got: Vec<_> = (0..4).map(|_| m.sample()).collect();
        assert_eq!(got, [ms(2), ms(3), ms(3), ms(3)]);
    }

    #[test]
    fn histogram_samples_follow_the_weights() {
        let config = DelayConfig {
            histogram: Some(HistogramConfig {
                edges: vec![
                    Span::from_millis(1),
                    Span::from_millis(2),
                    Span::from_millis(4),
                ],
                weights: vec![3.0, 1.0],
            }),
            ..Default::default()
        };
        let mut m = DelayModel::new(&config, stream(1, 0, Stream::Delay)).unwrap();
        let n = 100_000;
        let mut low = 0;
        for _ in 0..n {
            let DelaySample::Delay(d) = m.sample() else {
                panic!()
            };
            assert!((1_000_000..=4_000_000).contains(&d));
            if d < 2_000_000 {
                low += 1;
            }
        }
        let share = low as f64 / n as f64;
        assert!((share - 0.75).abs() < 0.01, "{share}");
    }
}
