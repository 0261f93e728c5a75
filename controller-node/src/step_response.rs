//! The performance attributes of each output's latest completed step of the reference, for
//! the live telemetry: thesis Ch. 7's attribute extractor ([`ncs_supervisor::attributes`]) run
//! on every tick's measurement and reference.
//!
//! The supervisor's extractor compares the plant with its reference model; the monitor shows
//! the plant alone, so each output's extractor is given the measurement as both streams and
//! its plant-side attributes are kept. A step is complete, and measured, when the next step
//! of that output's reference begins (or after the extractor's longest window): the page shows
//! the step before the one in progress. Sans-IO and fed from the telemetry thread's copy of the
//! tick, so the tick itself never runs it.

use std::collections::VecDeque;

use ncs_protocol::OutputAttributes;
use ncs_protocol::messages::limits::MAX_OUTPUTS;
use ncs_protocol::time::TimeDelta;
use ncs_supervisor::attributes::{AttributeExtractor, ExtractorConfig, ExtractorConfigError};

/// Steps remembered per output to map a measured window back to its first tick.
const STEP_STARTS: usize = 8;

/// One output's extractor.
#[derive(Debug)]
struct OutputSteps {
    extractor: AttributeExtractor,
    /// Samples handed to the extractor.
    samples: u64,
    /// Steps it had detected.
    steps: u64,
    /// `(extractor sample index, tick)` of the recent steps' first samples.
    starts: VecDeque<(u64, u64)>,
}

/// Each output's latest measured step.
#[derive(Debug)]
pub struct StepResponses {
    config: ExtractorConfig,
    period: TimeDelta,
    outputs: Vec<OutputSteps>,
    latest: Vec<OutputAttributes>,
    fresh: bool,
}

impl StepResponses {
    /// Extractors for a loop of period `period`, created for each output as it first appears.
    pub fn new(config: ExtractorConfig, period: TimeDelta) -> Result<Self, ExtractorConfigError> {
        // Checks the settings once, here.
        AttributeExtractor::new(config, period)?;
        Ok(StepResponses {
            config,
            period,
            outputs: Vec::new(),
            latest: Vec::new(),
            fresh: false,
        })
    }

    /// Tick `k`: the measurement `y` and the reference `r` (the outputs both have).
    pub fn push(&mut self, k: u64, y: &[f64], r: &[f64]) {
        let n = y.len().min(r.len()).min(MAX_OUTPUTS);
        while self.outputs.len() < n {
            let Ok(extractor) = AttributeExtractor::new(self.config, self.period) else {
                return;
            };
            self.outputs.push(OutputSteps {
                extractor,
                samples: 0,
                steps: 0,
                starts: VecDeque::with_capacity(STEP_STARTS),
            });
        }
        for (c, steps) in self.outputs.iter_mut().enumerate().take(n) {
            steps.extractor.handle_sample(r[c], y[c], y[c]);
            let detected = steps.extractor.counters().steps;
            if detected > steps.steps {
                steps.steps = detected;
                if steps.starts.len() == STEP_STARTS {
                    steps.starts.pop_front();
                }
                steps.starts.push_back((steps.samples, k));
            }
            steps.samples += 1;
            let Some(step) = steps.extractor.poll_step() else {
                continue;
            };
            let Some(&(_, step_k)) = steps.starts.iter().find(|(i, _)| *i == step.first_sample)
            else {
                continue;
            };
            let output = u8::try_from(c).unwrap_or(u8::MAX);
            let s = &step.system;
            let attributes = OutputAttributes {
                output,
                step_k,
                target: step.target,
                rise_time_s: s.rise_time,
                settling_time_s: s.settling_time,
                overshoot: s.overshoot,
                offset: s.offset,
                peak_time_s: s.peak_time,
            };
            match self.latest.iter_mut().find(|a| a.output == output) {
                Some(slot) => *slot = attributes,
                None => {
                    self.latest.push(attributes);
                    self.latest.sort_by_key(|a| a.output);
                }
            }
            self.fresh = true;
        }
    }

    /// Whether a step was measured since the last [`StepResponses::take_fresh`].
    pub fn take_fresh(&mut self) -> bool {
        std::mem::take(&mut self.fresh)
    }

    /// Each output's latest measured step, by output (outputs without one are absent).
    pub fn latest(&self) -> &[OutputAttributes] {
        &self.latest
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn a_step_with_a_ramp_and_one_overshooting_sample_has_the_attributes_computed_by_hand() {
        // 10 ms ticks, no filter. r steps 0 -> 1 at tick 100; y ramps 0.1 per tick from 0 at
        // tick 100 to 1 at tick 110, overshoots to 1.2 at tick 111, then stays at 1 until the
        // next step (r -> 0 at tick 200) completes the first.
        let config = ExtractorConfig {
            filter_time_constant: 0.0,
            ..ExtractorConfig::default()
        };
        let mut steps = StepResponses::new(config, TimeDelta::from_millis(10)).unwrap();
        let y = |k: u64| match k {
            0..=100 => 0.0,
            101..=110 => (k - 100) as f64 * 0.1,
            111 => 1.2,
            _ => 1.0,
        };
        for k in 0..200 {
            let r = if k < 100 { 0.0 } else { 1.0 };
            steps.push(k, &[y(k)], &[r]);
            assert!(
                steps.latest().is_empty(),
                "nothing measured before the next step"
            );
        }
        steps.push(200, &[1.0], &[0.0]);
        assert!(steps.take_fresh());
        assert!(!steps.take_fresh());
        let [a] = steps.latest() else {
            panic!("{:?}", steps.latest());
        };
        assert_eq!((a.output, a.step_k, a.target), (0, 100, 1.0));
        // 95 % is crossed halfway between 0.9 (tick 109) and 1.0 (tick 110): 9.5 ticks.
        assert!(close(a.rise_time_s, 0.095), "{a:?}");
        // Last outside ±2 %: 1.2 at tick 111; back to 1.02 at 90 % of the way to tick 112.
        assert!(close(a.settling_time_s, 0.119), "{a:?}");
        // Peak 1.2 over a final value of 1 (the mean of the window's last 5 %).
        assert!(close(a.overshoot, 0.2), "{a:?}");
        // The parabola through 1.0, 1.2, 1.0 peaks at the middle sample: 11 ticks.
        assert!(close(a.peak_time_s.unwrap(), 0.11), "{a:?}");
        assert!(close(a.offset, 0.0), "{a:?}");
    }

    #[test]
    fn each_output_keeps_its_own_latest_step_and_a_missing_reference_is_skipped() {
        let config = ExtractorConfig {
            filter_time_constant: 0.0,
            ..ExtractorConfig::default()
        };
        let mut steps = StepResponses::new(config, TimeDelta::from_millis(10)).unwrap();
        // Output 1 steps at 0 (from y = 0 to r = 2, a first-order response), output 0 never.
        for k in 0..300u64 {
            let r1 = if k < 150 { 2.0 } else { 0.0 };
            let y1 = if k < 150 {
                2.0 * (1.0 - (-(k as f64) / 10.0).exp())
            } else {
                2.0
            };
            steps.push(k, &[0.5, y1], &[0.5, r1]);
        }
        // An output without a reference is not measured.
        steps.push(300, &[0.5, 2.0, 7.0], &[0.5, 0.0]);
        let [a] = steps.latest() else {
            panic!("{:?}", steps.latest());
        };
        assert_eq!((a.output, a.step_k, a.target), (1, 0, 2.0));
        // First order: 95 % at 3 time constants (0.3 s), no overshoot, no peak.
        assert!((a.rise_time_s - 0.3).abs() < 0.01, "{a:?}");
        assert_eq!(a.overshoot, 0.0);
        assert_eq!(a.peak_time_s, None);
    }
}
