//! Butterworth filter design by the bilinear transform with prewarping.
//!
//! The thesis conditions every raw signal with a 5th-order low-pass Butterworth at 80 Hz,
//! sampled at 1 kHz (its equation (2.14), thesis §2.4.2), and pretreats
//! identification data with a 5th-order high-pass at 0.5 Hz sampled at 100 Hz. Both are the
//! textbook design that `scipy.signal.butter` implements, and this module reproduces it for any
//! order, rate and cutoff:
//!
//! 1. analog prototype poles on the unit circle, `p_k = exp(j pi (2k + n + 1) / (2n))`;
//! 2. prewarping: the analog cutoff is `W = 2 fs tan(pi fc / fs)`, so that after the bilinear
//!    map the digital response is exactly 3 dB down at `fc` (without prewarping the corner would
//!    land below `fc`, by 2 % at the thesis's 80 Hz / 1 kHz);
//! 3. the bilinear map `s = 2 fs (1 - z^-1) / (1 + z^-1)`, one conjugate pole pair per
//!    second-order section (plus one first-order section for odd orders), zeros at `z = -1`
//!    (low-pass) or `z = 1` (high-pass), and each section scaled to unit gain in its pass band.
//!
//! With `K = tan(pi fc / fs)` and a prototype pole pair `sigma ± j omega` (`sigma < 0`, on the
//! unit circle) a section has the closed form `D = 1 - 2 K sigma + K^2`,
//! `a1 = 2 (K^2 - 1) / D`, `a2 = (1 + 2 K sigma + K^2) / D`, and numerator `K^2/D (1, 2, 1)`
//! (low-pass) or `1/D (1, -2, 1)` (high-pass). The pole set of a Butterworth prototype is closed
//! under `p -> 1/p`, so the high-pass poles are the same as the low-pass ones.
//!
//! **Check against the thesis.** Multiplied out ([`SectionCascade::transfer_function`]), the
//! 5th-order 80 Hz design at 1 kHz agrees with every printed digit of the thesis's `a1..a5` and
//! `b0..b5`, and so does the 0.5 Hz high-pass at 100 Hz (tests below). The thesis therefore used
//! the standard prewarped design with the cutoff defined as the -3 dB frequency; no different
//! prewarping or cutoff definition is involved. (The high-pass only matches at 100 Hz, which says
//! it was applied to the 10 ms identification data, not at 1 kHz.)

use serde::{Deserialize, Serialize};

use crate::sections::{SecondOrderSection, SectionCascade};

/// Which side of the cutoff passes.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Band {
    /// Pass below the cutoff (signal conditioning).
    #[default]
    LowPass,
    /// Pass above the cutoff (drift removal before identification).
    HighPass,
}

/// The specification of a Butterworth filter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ButterworthDesign {
    /// Filter order, at least 1.
    pub order: usize,
    /// Sample rate in Hz.
    pub sample_rate_hz: f64,
    /// The -3 dB frequency in Hz, strictly between 0 and the Nyquist frequency.
    pub cutoff_hz: f64,
    /// Low- or high-pass.
    pub band: Band,
}

/// Why a filter cannot be designed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DesignError {
    /// The order is zero or absurdly large.
    #[error("filter order must be between 1 and {max}, got {order}")]
    Order {
        /// The requested order.
        order: usize,
        /// The largest accepted order.
        max: usize,
    },
    /// The sample rate is not a positive finite number.
    #[error("sample rate must be a positive finite number of Hz, got {0}")]
    SampleRate(f64),
    /// The cutoff is not strictly between 0 and the Nyquist frequency.
    #[error(
        "cutoff must be strictly between 0 and the Nyquist frequency {nyquist_hz} Hz, got {cutoff_hz}"
    )]
    Cutoff {
        /// The requested cutoff.
        cutoff_hz: f64,
        /// Half the sample rate.
        nyquist_hz: f64,
    },
}

impl ButterworthDesign {
    /// The largest order accepted: beyond this the sections' poles sit so close together that
    /// the design says more about rounding than about filtering.
    pub const MAX_ORDER: usize = 32;

    /// The thesis's signal-conditioning filter: 5th order, 80 Hz, 1 kHz.
    pub const THESIS_LOW_PASS: ButterworthDesign = ButterworthDesign {
        order: 5,
        sample_rate_hz: 1000.0,
        cutoff_hz: 80.0,
        band: Band::LowPass,
    };

    /// A low-pass design.
    pub fn low_pass(order: usize, sample_rate_hz: f64, cutoff_hz: f64) -> Self {
        ButterworthDesign {
            order,
            sample_rate_hz,
            cutoff_hz,
            band: Band::LowPass,
        }
    }

    /// A high-pass design.
    pub fn high_pass(order: usize, sample_rate_hz: f64, cutoff_hz: f64) -> Self {
        ButterworthDesign {
            order,
            sample_rate_hz,
            cutoff_hz,
            band: Band::HighPass,
        }
    }

    /// Check the specification without designing.
    pub fn check(&self) -> Result<(), DesignError> {
        if self.order == 0 || self.order > Self::MAX_ORDER {
            return Err(DesignError::Order {
                order: self.order,
                max: Self::MAX_ORDER,
            });
        }
        if !(self.sample_rate_hz.is_finite() && self.sample_rate_hz > 0.0) {
            return Err(DesignError::SampleRate(self.sample_rate_hz));
        }
        let nyquist_hz = self.sample_rate_hz / 2.0;
        if !(self.cutoff_hz > 0.0 && self.cutoff_hz < nyquist_hz) {
            return Err(DesignError::Cutoff {
                cutoff_hz: self.cutoff_hz,
                nyquist_hz,
            });
        }
        Ok(())
    }

    /// Design the filter as a cascade of sections.
    pub fn design(&self) -> Result<SectionCascade, DesignError> {
        self.check()?;
        let n = self.order;
        // Prewarped analog cutoff, normalised by 2 fs: K = W / (2 fs) = tan(pi fc / fs).
        let k = (core::f64::consts::PI * self.cutoff_hz / self.sample_rate_hz).tan();
        let k2 = k * k;
        let mut sections = Vec::with_capacity(n.div_ceil(2));
        for pair in 0..n / 2 {
            // Prototype pole in the left half-plane: angle pi/2 + pi (2 pair + 1) / (2 n).
            let angle = core::f64::consts::FRAC_PI_2
                + core::f64::consts::PI * (2 * pair + 1) as f64 / (2 * n) as f64;
            let sigma = angle.cos();
            let d = 1.0 - 2.0 * k * sigma + k2;
            let a = [2.0 * (k2 - 1.0) / d, (1.0 + 2.0 * k * sigma + k2) / d];
            let b = match self.band {
                Band::LowPass => [k2 / d, 2.0 * k2 / d, k2 / d],
                Band::HighPass => [1.0 / d, -2.0 / d, 1.0 / d],
            };
            sections.push(SecondOrderSection { b, a });
        }
        if n % 2 == 1 {
            // The real prototype pole at s = -1 maps to z = (1 - K) / (1 + K).
            let a1 = (k - 1.0) / (k + 1.0);
            let b = match self.band {
                Band::LowPass => [k / (1.0 + k), k / (1.0 + k), 0.0],
                Band::HighPass => [1.0 / (1.0 + k), -1.0 / (1.0 + k), 0.0],
            };
            sections.push(SecondOrderSection { b, a: [a1, 0.0] });
        }
        Ok(SectionCascade { sections })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Compare with a printed value: it must round to the printed digits, i.e. be within half a
    /// unit of the last printed place.
    fn assert_printed(got: f64, printed: f64, last_place: f64, what: &str) {
        assert!(
            (got - printed).abs() <= 0.5 * last_place,
            "{what}: designed {got}, thesis prints {printed}"
        );
    }

    #[test]
    fn thesis_low_pass_matches_printed_coefficients() {
        // Thesis §2.4.2, equation (2.14).
        let tf = ButterworthDesign::THESIS_LOW_PASS
            .design()
            .unwrap()
            .transfer_function();
        assert_eq!(tf.a.len(), 6);
        assert_eq!(tf.b.len(), 6);
        assert_eq!(tf.a[0], 1.0);
        let printed_a = [-3.3780, 4.7518, -3.4397, 1.2740, -0.1924];
        for (i, printed) in printed_a.iter().enumerate() {
            assert_printed(tf.a[i + 1], *printed, 1e-4, &format!("a{}", i + 1));
        }
        let printed_b = [
            4.8944e-4, 2.4472e-3, 4.8944e-3, 4.8944e-3, 2.4472e-3, 4.8944e-4,
        ];
        let places = [1e-8, 1e-7, 1e-7, 1e-7, 1e-7, 1e-8];
        for (i, (printed, place)) in printed_b.iter().zip(places).enumerate() {
            assert_printed(tf.b[i], *printed, place, &format!("b{i}"));
        }
    }

    #[test]
    fn thesis_high_pass_matches_printed_coefficients_at_100_hz() {
        // The identification pretreatment filter of thesis §2.4.2: 5th order, 0.5 Hz, on 10 ms
        // data.
        let tf = ButterworthDesign::high_pass(5, 100.0, 0.5)
            .design()
            .unwrap()
            .transfer_function();
        let printed_a = [-4.8983, 9.5985, -9.4053, 4.6085, -0.9033];
        for (i, printed) in printed_a.iter().enumerate() {
            assert_printed(tf.a[i + 1], *printed, 1e-4, &format!("a{}", i + 1));
        }
        let printed_b = [0.9504, -4.7522, 9.5044, -9.5044, 4.7522, -0.9504];
        for (i, printed) in printed_b.iter().enumerate() {
            assert_printed(tf.b[i], *printed, 1e-4, &format!("b{i}"));
        }
    }

    #[test]
    fn without_prewarping_the_thesis_coefficients_would_not_match() {
        // Evidence for the module doc's claim: an unwarped design (K = pi fc / fs) misses the
        // printed a1 by far more than its rounding.
        let warped = ButterworthDesign::THESIS_LOW_PASS.design().unwrap();
        // Without prewarping K = pi fc / fs; designing (with prewarping) at the cutoff whose
        // tangent equals that K gives exactly the unwarped filter.
        let unwarped_k = core::f64::consts::PI * 80.0 / 1000.0;
        let equivalent_cutoff = unwarped_k.atan() * 1000.0 / core::f64::consts::PI;
        let unwarped = ButterworthDesign::low_pass(5, 1000.0, equivalent_cutoff)
            .design()
            .unwrap();
        let a1_warped = warped.transfer_function().a[1];
        let a1_unwarped = unwarped.transfer_function().a[1];
        assert!((a1_warped - -3.3780).abs() < 5e-5);
        assert!((a1_unwarped - -3.3780).abs() > 1e-2, "{a1_unwarped}");
        // The unwarped filter's -3 dB point lands below 80 Hz (about 78.4 Hz).
        assert!(equivalent_cutoff < 79.0 && equivalent_cutoff > 78.0);
    }

    #[test]
    fn unit_gain_in_the_pass_band_and_minus_3_db_at_cutoff() {
        let orders = [1, 2, 3, 4, 5, 8, 11];
        let specs = [
            (1000.0, 80.0),
            (1000.0, 5.0),
            (100.0, 30.0),
            (48_000.0, 1000.0),
        ];
        for order in orders {
            for (fs, fc) in specs {
                let low = ButterworthDesign::low_pass(order, fs, fc).design().unwrap();
                assert_eq!(low.order(), order);
                assert!(
                    (low.dc_gain() - 1.0).abs() < 1e-12,
                    "order {order} {fs}/{fc}"
                );
                if order <= 5 {
                    // Multiplied out, low orders are still accurate (see the next test for
                    // where the direct form breaks down).
                    let direct = low.transfer_function().dc_gain();
                    assert!((direct - 1.0).abs() < 1e-8, "order {order} {fs}/{fc}");
                }
                let at_cutoff = low.magnitude_at(fc, fs);
                assert!(
                    (at_cutoff - core::f64::consts::FRAC_1_SQRT_2).abs() < 1e-9,
                    "order {order} {fs}/{fc}: |H(fc)| = {at_cutoff}"
                );
                // Monotone roll-off: at twice the cutoff a Butterworth of order n is down by
                // about 6n dB (exactly 1/sqrt(1 + 2^2n) for the analog prototype; the bilinear
                // map only increases the attenuation).
                if 2.0 * fc < fs / 2.0 {
                    let bound = 1.0 / (1.0 + 4f64.powi(order as i32)).sqrt();
                    assert!(low.magnitude_at(2.0 * fc, fs) <= bound + 1e-12);
                }
                let high = ButterworthDesign::high_pass(order, fs, fc)
                    .design()
                    .unwrap();
                assert!(high.dc_gain().abs() < 1e-12);
                assert!((high.magnitude_at(fs / 2.0, fs) - 1.0).abs() < 1e-9);
                assert!(
                    (high.magnitude_at(fc, fs) - core::f64::consts::FRAC_1_SQRT_2).abs() < 1e-9
                );
            }
        }
    }

    #[test]
    fn sections_stay_exact_where_the_direct_form_fails() {
        // Why the filter runs as sections: an 11th-order 5 Hz design at 1 kHz multiplied out
        // has lost its DC gain to rounding (measured: off by about 100 %), the cascade has not.
        let cascade = ButterworthDesign::low_pass(11, 1000.0, 5.0)
            .design()
            .unwrap();
        assert!((cascade.dc_gain() - 1.0).abs() < 1e-12);
        assert!((cascade.transfer_function().dc_gain() - 1.0).abs() > 1e-2);
    }

    #[test]
    fn poles_are_inside_the_unit_circle() {
        for order in 1..=ButterworthDesign::MAX_ORDER {
            for (fs, fc) in [(1000.0, 80.0), (1000.0, 1.0), (1000.0, 450.0)] {
                let cascade = ButterworthDesign::low_pass(order, fs, fc).design().unwrap();
                assert!(cascade.max_pole_radius() < 1.0, "order {order} {fs}/{fc}");
            }
        }
        // The direct form agrees (Schur-Cohn) where it is still well conditioned.
        for order in 1..=8 {
            let tf = ButterworthDesign::low_pass(order, 1000.0, 80.0)
                .design()
                .unwrap()
                .transfer_function();
            assert!(tf.is_stable(), "order {order}");
        }
    }

    #[test]
    fn bad_specifications_are_typed_errors() {
        assert!(matches!(
            ButterworthDesign::low_pass(0, 1000.0, 80.0).design(),
            Err(DesignError::Order { .. })
        ));
        assert!(matches!(
            ButterworthDesign::low_pass(5, 1000.0, 500.0).design(),
            Err(DesignError::Cutoff { .. })
        ));
        assert!(matches!(
            ButterworthDesign::low_pass(5, f64::NAN, 80.0).design(),
            Err(DesignError::SampleRate(_))
        ));
        assert!(matches!(
            ButterworthDesign::low_pass(5, 1000.0, f64::NAN).design(),
            Err(DesignError::Cutoff { .. })
        ));
    }
}
