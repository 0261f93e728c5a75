//! The attribute extractor: six attributes of each step response, from buffered response
//! history (thesis Ch. 7, the attribute extractor of Fig. 7.3).
//!
//! The supervisor sees the reference, the reference model's output and the plant's output at
//! the servo rate. The extractor detects each new step of the reference, buffers both
//! responses until the next step (or a maximum window), and then measures, for the model and
//! for the plant under the same input:
//!
//! | attribute | definition (thesis Ch. 7) |
//! |---|---|
//! | rise time `t_r` | first time the response reaches 95 % of its final value |
//! | settling time `t_s` | the time after which it stays within ±2 % of its final value |
//! | overshoot `M` | (first peak − final value) / final value |
//! | offset | (final value − desired) / desired |
//! | damped frequency `ω_d` | `π / t_p`, `t_p` the time of the first peak |
//! | damping ratio `ζ` | `−ln M / √(π² + ln² M)` |
//!
//! Not in the thesis, this project's choices:
//! * each window is normalised to a unit step, `y_n = (y − y₀)/(r − y₀)` with `y₀` the output
//!   at the step's first sample and `r` the new reference, so "desired" is 1 and the offset is
//!   `(y_∞ − r)/(r − y₀)` (a step to 0 mm would otherwise divide by zero);
//! * the final value `y_∞` is the mean of the last 5 % of the window;
//! * times are measured from the step's first sample, the rise and settling crossings
//!   interpolated linearly between samples, the peak time refined by the parabola through the
//!   peak sample and its neighbours;
//! * the first peak is the first local maximum above the final value (a wiggle below it, from
//!   noise, is not a peak); without one `M = 0`, `ζ = 1` and `ω_d = 0`;
//! * a response that never reaches 95 % has `t_r` = the window's length, one that ends outside
//!   the ±2 % band has `t_s` = the window's length;
//! * both streams go through the same first-order low-pass filter before the search (the
//!   thesis filters the feedback because noise disturbs the peak search).
//!
//! The ITAE between the two responses, `Σ t |y_m − y| T` over the window in the plant's units
//! (mm·s²), comes with each step: MRAFC scales its update by it.

use ncs_protocol::time::TimeDelta;

/// The six attributes, in the order of the thesis's indices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Attribute {
    /// Rise time `t_r` (RT).
    RiseTime,
    /// Settling time `t_s` (ST).
    SettlingTime,
    /// Maximum overshoot `M` (OS).
    Overshoot,
    /// Offset (OF).
    Offset,
    /// Damped natural frequency `ω_d` (WD).
    DampedFrequency,
    /// Damping ratio `ζ` (DR).
    DampingRatio,
}

impl Attribute {
    /// All six, in index order.
    pub const ALL: [Attribute; 6] = [
        Attribute::RiseTime,
        Attribute::SettlingTime,
        Attribute::Overshoot,
        Attribute::Offset,
        Attribute::DampedFrequency,
        Attribute::DampingRatio,
    ];

    /// The thesis's two-letter name: RT, ST, OS, OF, WD, DR.
    pub fn short_name(self) -> &'static str {
        match self {
            Attribute::RiseTime => "RT",
            Attribute::SettlingTime => "ST",
            Attribute::Overshoot => "OS",
            Attribute::Offset => "OF",
            Attribute::DampedFrequency => "WD",
            Attribute::DampingRatio => "DR",
        }
    }
}

/// The attributes of one normalised step response.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepAttributes {
    /// `t_r` (s).
    pub rise_time: f64,
    /// `t_s` (s).
    pub settling_time: f64,
    /// `M`, a fraction of the final value (0 without a peak).
    pub overshoot: f64,
    /// `(y_∞ − r)/(r − y₀)`, a fraction of the step.
    pub offset: f64,
    /// `ω_d = π / t_p` (rad/s; 0 without a peak).
    pub damped_frequency: f64,
    /// `ζ` from `M` (1 without a peak).
    pub damping_ratio: f64,
    /// `t_p` (s), when there is a peak.
    pub peak_time: Option<f64>,
    /// The normalised final value `y_∞`.
    pub final_value: f64,
}

impl StepAttributes {
    /// The six attributes as an array in [`Attribute::ALL`] order.
    pub fn as_array(&self) -> [f64; 6] {
        [
            self.rise_time,
            self.settling_time,
            self.overshoot,
            self.offset,
            self.damped_frequency,
            self.damping_ratio,
        ]
    }

    /// One attribute.
    pub fn get(&self, attribute: Attribute) -> f64 {
        match attribute {
            Attribute::RiseTime => self.rise_time,
            Attribute::SettlingTime => self.settling_time,
            Attribute::Overshoot => self.overshoot,
            Attribute::Offset => self.offset,
            Attribute::DampedFrequency => self.damped_frequency,
            Attribute::DampingRatio => self.damping_ratio,
        }
    }
}

/// Why a window gives no attributes.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ExtractError {
    /// Fewer than [`MIN_WINDOW`] samples.
    #[error("step window of {0} samples: expected at least {MIN_WINDOW}")]
    TooShort(usize),
    /// The step `r − y₀` is smaller than the detection threshold.
    #[error("step of {0} from the output to the reference is too small to normalise")]
    NoStep(f64),
    /// A sample is not finite.
    #[error("step window holds a non-finite sample")]
    NonFinite,
    /// The normalised final value is not positive: the response went the wrong way.
    #[error("normalised final value {0}: expected a positive value")]
    FinalValue(f64),
}

/// The fewest samples a window needs: the last 5 % and a rise before it.
pub const MIN_WINDOW: usize = 20;

/// The six attributes of one step response. `y[0]` is the output at the step's first sample
/// (the step instant, `t = 0`), `y[n]` the output `n` periods later; `target` is the new
/// reference.
pub fn extract(y: &[f64], target: f64, period: f64) -> Result<StepAttributes, ExtractError> {
    if y.len() < MIN_WINDOW {
        return Err(ExtractError::TooShort(y.len()));
    }
    if y.iter().any(|v| !v.is_finite()) || !target.is_finite() {
        return Err(ExtractError::NonFinite);
    }
    let y0 = y[0];
    let step = target - y0;
    if step.abs() < 1e-12 {
        return Err(ExtractError::NoStep(step));
    }
    let yn: Vec<f64> = y.iter().map(|v| (v - y0) / step).collect();
    let n = yn.len();
    let tail = (n / 20).max(1);
    let final_value = yn[n - tail..].iter().sum::<f64>() / tail as f64;
    if final_value <= 0.0 {
        return Err(ExtractError::FinalValue(final_value));
    }
    let window = (n - 1) as f64 * period;

    // Rise time: the first crossing of 95 % of the final value.
    let level = 0.95 * final_value;
    let rise_time = (1..n)
        .find(|&i| yn[i] >= level)
        .map_or(window, |i| crossing(i, &yn, level) * period);

    // Settling time: the crossing into the ±2 % band after the last sample outside it.
    let band = 0.02 * final_value;
    let settling_time = match (0..n).rev().find(|&i| (yn[i] - final_value).abs() > band) {
        None => 0.0,
        Some(i) if i == n - 1 => window,
        Some(i) => {
            let edge = if yn[i] > final_value {
                final_value + band
            } else {
                final_value - band
            };
            crossing(i + 1, &yn, edge) * period
        }
    };

    // The first local maximum above the final value.
    let peak = (1..n - 1).find(|&i| yn[i] > final_value && yn[i] > yn[i - 1] && yn[i + 1] <= yn[i]);
    let (overshoot, peak_time, damped_frequency, damping_ratio) = match peak {
        None => (0.0, None, 0.0, 1.0),
        Some(i) => {
            let m = (yn[i] - final_value) / final_value;
            // The vertex of the parabola through the three samples around the peak.
            let (a, b, c) = (yn[i - 1], yn[i], yn[i + 1]);
            let curvature = a - 2.0 * b + c;
            let shift = if curvature < 0.0 {
                (0.5 * (a - c) / curvature).clamp(-0.5, 0.5)
            } else {
                0.0
            };
            let tp = (i as f64 + shift) * period;
            let ln_m = m.ln();
            let zeta = -ln_m / (std::f64::consts::PI.powi(2) + ln_m * ln_m).sqrt();
            (m, Some(tp), std::f64::consts::PI / tp, zeta)
        }
    };
    Ok(StepAttributes {
        rise_time,
        settling_time,
        overshoot,
        offset: final_value - 1.0,
        damped_frequency,
        damping_ratio,
        peak_time,
        final_value,
    })
}

/// The fractional sample index where `y` crosses `level` between samples `i − 1` and `i`.
fn crossing(i: usize, y: &[f64], level: f64) -> f64 {
    let (a, b) = (y[i - 1], y[i]);
    if (b - a).abs() < f64::MIN_POSITIVE {
        return i as f64;
    }
    (i - 1) as f64 + ((level - a) / (b - a)).clamp(0.0, 1.0)
}

/// `Σ_n (nT) |y_m(n) − y(n)| T` over the common length of the two windows (units of `y`
/// times s²).
pub fn itae(model: &[f64], system: &[f64], period: f64) -> f64 {
    model
        .iter()
        .zip(system)
        .enumerate()
        .map(|(n, (m, s))| n as f64 * period * (m - s).abs() * period)
        .sum()
}

/// The extractor's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExtractorConfig {
    /// The smallest change of the reference between two samples that starts a new step (in
    /// the plant's units).
    pub step_threshold: f64,
    /// The time constant of the low-pass filter on both responses (s); 0 turns it off.
    pub filter_time_constant: f64,
    /// The longest window (s): a step with no next step within it is measured then.
    pub max_window: f64,
}

impl Default for ExtractorConfig {
    /// 0.1 mm steps, a 20 ms filter (four periods of the thesis's 200 Hz servo), 30 s windows.
    fn default() -> Self {
        ExtractorConfig {
            step_threshold: 0.1,
            filter_time_constant: 0.02,
            max_window: 30.0,
        }
    }
}

/// Why an extractor setting is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ExtractorConfigError {
    /// A setting is not positive (or, for the filter, negative) or not finite.
    #[error("extractor {name} = {value}: expected {expected}")]
    Value {
        /// The setting.
        name: &'static str,
        /// The refused value.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
    /// The period is not positive.
    #[error("extractor period = {0:?}: expected a positive period")]
    Period(TimeDelta),
}

/// One measured step: the model's and the plant's attributes under the same input.
#[derive(Clone, Debug, PartialEq)]
pub struct StepRecord {
    /// The sample index (counted from the extractor's first sample) where the step began.
    pub first_sample: u64,
    /// Samples in the window.
    pub samples: usize,
    /// The new reference.
    pub target: f64,
    /// The reference model's attributes.
    pub model: StepAttributes,
    /// The plant's attributes.
    pub system: StepAttributes,
    /// ITAE between the two responses (plant units times s²).
    pub itae: f64,
}

/// Counts of the extractor.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExtractorCounters {
    /// Steps detected.
    pub steps: u64,
    /// Windows measured.
    pub measured: u64,
    /// Windows dropped (too short, non-finite, no step, wrong way).
    pub dropped: u64,
}

/// The streaming extractor: detects steps of the reference, buffers the model's and the
/// plant's responses, and measures each window when it ends.
#[derive(Clone, Debug)]
pub struct AttributeExtractor {
    config: ExtractorConfig,
    period: f64,
    max_samples: usize,
    alpha: f64,
    /// Samples seen.
    k: u64,
    previous_reference: Option<f64>,
    filtered: Option<(f64, f64)>,
    window: Option<Window>,
    ready: Option<StepRecord>,
    counters: ExtractorCounters,
    last_error: Option<ExtractError>,
}

#[derive(Clone, Debug)]
struct Window {
    first_sample: u64,
    target: f64,
    model: Vec<f64>,
    system: Vec<f64>,
}

impl AttributeExtractor {
    /// An extractor stepped once per `period`.
    pub fn new(config: ExtractorConfig, period: TimeDelta) -> Result<Self, ExtractorConfigError> {
        let positive = "a positive finite value";
        for (name, value, ok, expected) in [
            (
                "step-threshold",
                config.step_threshold,
                config.step_threshold.is_finite() && config.step_threshold > 0.0,
                positive,
            ),
            (
                "filter-time-constant",
                config.filter_time_constant,
                config.filter_time_constant.is_finite() && config.filter_time_constant >= 0.0,
                "a finite value of 0 s or more",
            ),
            (
                "max-window",
                config.max_window,
                config.max_window.is_finite() && config.max_window > 0.0,
                positive,
            ),
        ] {
            if !ok {
                return Err(ExtractorConfigError::Value {
                    name,
                    value,
                    expected,
                });
            }
        }
        if period.as_nanos() <= 0 {
            return Err(ExtractorConfigError::Period(period));
        }
        let h = period.as_secs_f64();
        Ok(AttributeExtractor {
            config,
            period: h,
            max_samples: ((config.max_window / h).round() as usize).max(MIN_WINDOW),
            alpha: h / (config.filter_time_constant + h),
            k: 0,
            previous_reference: None,
            filtered: None,
            window: None,
            ready: None,
            counters: ExtractorCounters::default(),
            last_error: None,
        })
    }

    /// One servo period: the reference `r(k)`, the model's output `y_m(k)` and the plant's
    /// `y(k)`. Before the first sample the reference is taken equal to the plant's output, so
    /// a reference away from it at the first sample is a step.
    pub fn handle_sample(&mut self, r: f64, y_m: f64, y: f64) {
        let (fm, fs) = match self.filtered {
            Some((fm, fs)) if y_m.is_finite() && y.is_finite() => {
                (fm + self.alpha * (y_m - fm), fs + self.alpha * (y - fs))
            }
            _ => (y_m, y),
        };
        self.filtered = Some((fm, fs));
        let previous = self.previous_reference.unwrap_or(y);
        self.previous_reference = Some(r);
        if (r - previous).abs() > self.config.step_threshold {
            self.close_window();
            self.counters.steps += 1;
            self.window = Some(Window {
                first_sample: self.k,
                target: r,
                model: Vec::with_capacity(self.max_samples),
                system: Vec::with_capacity(self.max_samples),
            });
        }
        if let Some(w) = &mut self.window {
            w.model.push(fm);
            w.system.push(fs);
            if w.model.len() >= self.max_samples {
                self.close_window();
            }
        }
        self.k += 1;
    }

    /// The newest measured step, once; a step not taken before the next one is measured is
    /// replaced by it.
    pub fn poll_step(&mut self) -> Option<StepRecord> {
        self.ready.take()
    }

    /// Ends the open window now (the run ended) and measures it.
    pub fn handle_end(&mut self) {
        self.close_window();
    }

    /// The counts so far.
    pub fn counters(&self) -> ExtractorCounters {
        self.counters
    }

    /// Why the newest dropped window was dropped.
    pub fn last_error(&self) -> Option<&ExtractError> {
        self.last_error.as_ref()
    }

    fn close_window(&mut self) {
        let Some(w) = self.window.take() else {
            return;
        };
        let measured = extract(&w.model, w.target, self.period)
            .and_then(|m| extract(&w.system, w.target, self.period).map(|s| (m, s)));
        match measured {
            Ok((model, system)) => {
                self.counters.measured += 1;
                self.ready = Some(StepRecord {
                    first_sample: w.first_sample,
                    samples: w.model.len(),
                    target: w.target,
                    model,
                    system,
                    itae: itae(&w.model, &w.system, self.period),
                });
            }
            Err(e) => {
                self.counters.dropped += 1;
                self.last_error = Some(e);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference_model::ReferenceModel;

    const T: f64 = 0.005;

    /// The closed-form unit-step response of `ω_n²/(s² + 2ζω_n s + ω_n²)`, `ζ < 1`.
    fn step(omega_n: f64, zeta: f64, t: f64) -> f64 {
        let wd = omega_n * (1.0 - zeta * zeta).sqrt();
        1.0 - (-zeta * omega_n * t).exp() / (1.0 - zeta * zeta).sqrt()
            * (wd * t + zeta.acos()).sin()
    }

    /// Where the closed form first reaches `level`, by bisection on `[0, t_p]` (where it rises).
    fn first_reach(omega_n: f64, zeta: f64, level: f64) -> f64 {
        let tp = std::f64::consts::PI / (omega_n * (1.0 - zeta * zeta).sqrt());
        let (mut lo, mut hi) = (0.0, tp);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if step(omega_n, zeta, mid) < level {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }

    fn model_response(zeta: f64, from: f64, to: f64, samples: usize) -> Vec<f64> {
        let mut m = ReferenceModel::new(5.0, zeta, TimeDelta::from_millis(5)).unwrap();
        m.reset(from);
        (0..samples).map(|_| m.handle_reference(to)).collect()
    }

    #[test]
    fn the_thesis_reference_model_against_its_closed_form() {
        // ω_n = 5, ζ = 0.91, a 10 mm step from −5 to 5 mm over a 5 s half-cycle.
        let (wn, zeta) = (5.0_f64, 0.91_f64);
        let y = model_response(zeta, -5.0, 5.0, 1000);
        let a = extract(&y, 5.0, T).unwrap();
        let root = (1.0 - zeta * zeta).sqrt();
        let tp = std::f64::consts::PI / (wn * root);
        let m = (-zeta * std::f64::consts::PI / root).exp();
        // t_r = 0.8168 s, t_s = 0.9618 s (M < 2 %: the first reach of 98 %), M = 0.1013 %,
        // t_p = 1.5155 s, ω_d = 2.0730 rad/s.
        let tr = first_reach(wn, zeta, 0.95);
        let ts = first_reach(wn, zeta, 0.98);
        assert!((a.rise_time - tr).abs() < 1e-4, "{} vs {tr}", a.rise_time);
        assert!(
            (a.settling_time - ts).abs() < 1e-4,
            "{} vs {ts}",
            a.settling_time
        );
        assert!((a.overshoot - m).abs() < 1e-5, "{} vs {m}", a.overshoot);
        let peak = a.peak_time.unwrap();
        assert!((peak - tp).abs() < T, "{peak} vs {tp}");
        assert!((a.damped_frequency - wn * root).abs() < 0.01);
        assert!(
            (a.damping_ratio - zeta).abs() < 0.002,
            "{}",
            a.damping_ratio
        );
        assert!(a.offset.abs() < 1e-6);
        // The numbers the thesis's text would quote.
        assert!((tr - 0.8168).abs() < 1e-4 && (ts - 0.9618).abs() < 1e-4);
        assert!((tp - 1.5155).abs() < 1e-4 && (m - 0.001_013).abs() < 1e-6);
    }

    #[test]
    fn an_oscillatory_response_and_a_downward_step() {
        // ζ = 0.3: M = exp(−0.3π/√0.91) = 37.2 %, t_p = π/(5√0.91) = 0.6587 s; the 2 % band is
        // entered for good where the envelope e^{−ζω t}/√(1−ζ²) has fallen near 0.02.
        let zeta = 0.3_f64;
        // A 10 s window: the last 5 % (the final value) is settled to 1e−6.
        let y = model_response(zeta, 5.0, -5.0, 2000);
        let a = extract(&y, -5.0, T).unwrap();
        let m = (-zeta * std::f64::consts::PI / (1.0 - zeta * zeta).sqrt()).exp();
        assert!((a.overshoot - m).abs() < 1e-4, "{}", a.overshoot);
        let tp = std::f64::consts::PI / (5.0 * (1.0 - zeta * zeta).sqrt());
        assert!((a.peak_time.unwrap() - tp).abs() < T);
        assert!((a.damping_ratio - zeta).abs() < 1e-3);
        // The envelope bound: t_s ≤ ln(1/(0.02√(1−ζ²)))/(ζω_n) = 2.54 s, and the response is
        // outside the band at its second extremum, the undershoot at 2 t_p (M² = 13.8 %).
        let bound = (1.0 / (0.02 * (1.0 - zeta * zeta).sqrt())).ln() / (zeta * 5.0);
        assert!(
            a.settling_time <= bound && a.settling_time > 2.0 * tp,
            "{}",
            a.settling_time
        );
        assert!((a.rise_time - first_reach(5.0, zeta, 0.95)).abs() < 1e-4);
    }

    #[test]
    fn no_peak_and_no_rise() {
        // A first-order creep that reaches only 90 % in the window: no peak, no rise.
        let y: Vec<f64> = (0..200)
            .map(|n| 0.9 * (1.0 - (-(n as f64) / 20.0).exp()))
            .collect();
        let a = extract(&y, 1.0, T).unwrap();
        assert_eq!(
            (a.overshoot, a.peak_time, a.damped_frequency),
            (0.0, None, 0.0)
        );
        assert_eq!(a.damping_ratio, 1.0);
        // The final value is ~0.9 (the last 5 %), so 95 % of it is reached.
        assert!(a.rise_time < 199.0 * T);
        assert!((a.offset - (a.final_value - 1.0)).abs() < 1e-15 && a.offset < -0.09);
        assert_eq!(extract(&y[..10], 1.0, T), Err(ExtractError::TooShort(10)));
        assert!(matches!(extract(&y, 0.0, T), Err(ExtractError::NoStep(_))));
        let wrong: Vec<f64> = y.iter().map(|v| -v).collect();
        assert!(matches!(
            extract(&wrong, 1.0, T),
            Err(ExtractError::FinalValue(_))
        ));
    }

    #[test]
    fn itae_by_hand() {
        // |e| = 1, 2, 3 at t = 0, T, 2T: ITAE = (0·1 + 1·2 + 2·3) T² = 8 T².
        let v = itae(&[1.0, 2.0, 3.0], &[0.0, 0.0, 0.0], 0.1);
        assert!((v - 0.08).abs() < 1e-12);
    }

    #[test]
    fn streaming_detects_each_half_cycle_of_a_square_wave() {
        let h = TimeDelta::from_millis(5);
        let mut x = AttributeExtractor::new(
            ExtractorConfig {
                filter_time_constant: 0.0,
                ..ExtractorConfig::default()
            },
            h,
        )
        .unwrap();
        let mut model = ReferenceModel::new(5.0, 0.91, h).unwrap();
        let mut records = Vec::new();
        // Square wave ±5 mm, period 10 s, starting at +5 with everything at rest at 0. The
        // "plant" is the model itself delayed by 20 samples.
        let mut delayed = std::collections::VecDeque::from(vec![0.0; 20]);
        for k in 0..4000 {
            let r = if (k / 1000) % 2 == 0 { 5.0 } else { -5.0 };
            let ym = model.handle_reference(r);
            delayed.push_back(ym);
            let y = delayed.pop_front().unwrap_or(0.0);
            x.handle_sample(r, ym, y);
            if let Some(rec) = x.poll_step() {
                records.push((k, rec));
            }
        }
        x.handle_end();
        records.extend(x.poll_step().map(|r| (4000, r)));
        assert_eq!(x.counters().steps, 4);
        assert_eq!(records.len(), 4);
        // Each window is measured at the next step, and covers one half-cycle.
        assert_eq!(records[0].0, 1000);
        assert_eq!(records[1].1.first_sample, 1000);
        for (_, rec) in &records[1..] {
            assert_eq!(rec.samples, 1000);
            // The delayed copy rises 20 samples later; it starts from where the model is at the
            // step, which on a settled half-cycle is the same.
            let d = rec.system.rise_time - rec.model.rise_time;
            assert!((d - 0.1).abs() < 1e-6, "{d}");
            assert!((rec.model.overshoot - 0.001_013).abs() < 1e-5);
            assert!(rec.itae > 0.0);
        }
    }
}
