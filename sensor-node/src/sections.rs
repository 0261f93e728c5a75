//! Second-order sections: how a designed filter is stored, evaluated and run.
//!
//! A high-order IIR filter written as one direct-form difference equation is numerically
//! fragile: its poles crowd near `z = 1` when the cutoff is low relative to the sample rate, and
//! rounding the five or more denominator coefficients moves them a lot (the classic result is that
//! pole sensitivity grows with the polynomial's order). Cascading first- and second-order sections
//! keeps each pole pair in its own well-conditioned quadratic, so the filter that actually runs is
//! a [`CascadeFilter`] in transposed direct form II. The direct-form [`TransferFunction`] is still
//! available, because that is what the thesis prints (its equation (2.14)) and what other tools
//! exchange.

use serde::{Deserialize, Serialize};

/// One section `(b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2)`.
///
/// A first-order section has `b2 = a2 = 0`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SecondOrderSection {
    /// Numerator `[b0, b1, b2]`.
    pub b: [f64; 3],
    /// Denominator `[a1, a2]`; `a0 = 1` is implied.
    pub a: [f64; 2],
}

impl SecondOrderSection {
    /// 1 for a first-order section (`b2 = a2 = 0`), 2 otherwise.
    pub fn order(&self) -> usize {
        if self.a[1] == 0.0 && self.b[2] == 0.0 {
            1
        } else {
            2
        }
    }

    /// Numerator and denominator as polynomials in `z^-1` of this section's order.
    fn polynomials(&self) -> (Vec<f64>, Vec<f64>) {
        let n = self.order() + 1;
        (
            self.b[..n].to_vec(),
            [1.0, self.a[0], self.a[1]][..n].to_vec(),
        )
    }

    /// Gain at zero frequency, `H(z = 1)`.
    pub fn dc_gain(&self) -> f64 {
        (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1])
    }

    /// The largest pole magnitude (the section is stable when it is below 1).
    pub fn max_pole_radius(&self) -> f64 {
        let [a1, a2] = self.a;
        if self.order() == 1 {
            return a1.abs();
        }
        // Poles are the roots of z^2 + a1 z + a2.
        let discriminant = a1 * a1 - 4.0 * a2;
        if discriminant < 0.0 {
            // Complex pair: |z|^2 = product of the roots = a2.
            a2.sqrt()
        } else {
            let root = discriminant.sqrt();
            ((-a1 + root) / 2.0).abs().max(((-a1 - root) / 2.0).abs())
        }
    }
}

/// A filter designed as a cascade of sections (the product of their transfer functions).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SectionCascade {
    /// The sections, applied in order.
    pub sections: Vec<SecondOrderSection>,
}

impl SectionCascade {
    /// The overall order (sum of the sections' orders).
    pub fn order(&self) -> usize {
        self.sections.iter().map(SecondOrderSection::order).sum()
    }

    /// The direct-form coefficients `b, a` (with `a[0] = 1`), by multiplying out the sections.
    ///
    /// Use this to compare against printed designs; run the cascade itself.
    pub fn transfer_function(&self) -> TransferFunction {
        let mut b = vec![1.0];
        let mut a = vec![1.0];
        for section in &self.sections {
            let (sb, sa) = section.polynomials();
            b = multiply(&b, &sb);
            a = multiply(&a, &sa);
        }
        TransferFunction { b, a }
    }

    /// Magnitude of the frequency response at `frequency_hz` for sample rate `sample_rate_hz`.
    pub fn magnitude_at(&self, frequency_hz: f64, sample_rate_hz: f64) -> f64 {
        let omega = 2.0 * core::f64::consts::PI * frequency_hz / sample_rate_hz;
        self.sections
            .iter()
            .map(|s| {
                let (b, a) = s.polynomials();
                polynomial_magnitude(&b, omega) / polynomial_magnitude(&a, omega)
            })
            .product()
    }

    /// Gain at zero frequency.
    pub fn dc_gain(&self) -> f64 {
        self.sections
            .iter()
            .map(SecondOrderSection::dc_gain)
            .product()
    }

    /// The largest pole magnitude over all sections.
    pub fn max_pole_radius(&self) -> f64 {
        self.sections
            .iter()
            .map(SecondOrderSection::max_pole_radius)
            .fold(0.0, f64::max)
    }
}

/// A direct-form transfer function `B(z^-1) / A(z^-1)` with `a[0] = 1`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransferFunction {
    /// Numerator coefficients `b0, b1, ...`.
    pub b: Vec<f64>,
    /// Denominator coefficients `1, a1, a2, ...`.
    pub a: Vec<f64>,
}

impl TransferFunction {
    /// Whether every root of `A` lies strictly inside the unit circle.
    ///
    /// Uses the Schur-Cohn (Levinson step-down) recursion on the coefficients, which needs no
    /// root finding: the polynomial is stable if and only if every reflection coefficient has
    /// magnitude below 1. This is an independent check of the section-wise design.
    pub fn is_stable(&self) -> bool {
        let mut poly: Vec<f64> = self.a.clone();
        while poly.last() == Some(&0.0) && poly.len() > 1 {
            poly.pop();
        }
        if poly.first().is_none_or(|&a0| a0 == 0.0) {
            return false;
        }
        while poly.len() > 1 {
            let n = poly.len() - 1;
            let k = poly[n] / poly[0];
            if !k.is_finite() || k.abs() >= 1.0 {
                return false;
            }
            let scale = 1.0 - k * k;
            poly = (0..n)
                .map(|i| (poly[i] - k * poly[n - i]) / scale)
                .collect();
        }
        true
    }

    /// Gain at zero frequency, `B(1) / A(1)`.
    pub fn dc_gain(&self) -> f64 {
        self.b.iter().sum::<f64>() / self.a.iter().sum::<f64>()
    }
}

/// The running state of a [`SectionCascade`]: one filter channel.
#[derive(Clone, Debug)]
pub struct CascadeFilter {
    sections: Vec<SecondOrderSection>,
    /// Transposed direct form II delay registers `[s1, s2]`, one pair per section.
    state: Vec<[f64; 2]>,
}

impl CascadeFilter {
    /// A filter at rest (zero state).
    pub fn new(cascade: &SectionCascade) -> Self {
        CascadeFilter {
            sections: cascade.sections.clone(),
            state: vec![[0.0; 2]; cascade.sections.len()],
        }
    }

    /// Set the state to the steady state for a constant input `x`, as if `x` had been applied
    /// forever (scipy's `sosfilt_zi` times `x`).
    ///
    /// Why: a position sensor that starts with a zero filter state would report a fake step
    /// from 0 to the true position through the filter's transient, and a controller would react
    /// to it. Priming with the first sample makes the filter start at the truth.
    pub fn prime(&mut self, x: f64) {
        let mut input = x;
        for (section, state) in self.sections.iter().zip(self.state.iter_mut()) {
            let [_, b1, b2] = section.b;
            let [a1, a2] = section.a;
            let output = section.dc_gain() * input;
            let s2 = b2 * input - a2 * output;
            let s1 = b1 * input - a1 * output + s2;
            *state = [s1, s2];
            input = output;
        }
    }

    /// Filter one sample.
    pub fn process(&mut self, x: f64) -> f64 {
        let mut input = x;
        for (section, state) in self.sections.iter().zip(self.state.iter_mut()) {
            let [b0, b1, b2] = section.b;
            let [a1, a2] = section.a;
            let output = b0 * input + state[0];
            state[0] = b1 * input - a1 * output + state[1];
            state[1] = b2 * input - a2 * output;
            input = output;
        }
        input
    }
}

/// Product of two polynomials given by their coefficients.
fn multiply(p: &[f64], q: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; p.len() + q.len() - 1];
    for (i, pi) in p.iter().enumerate() {
        for (j, qj) in q.iter().enumerate() {
            out[i + j] += pi * qj;
        }
    }
    out
}

/// `|c0 + c1 e^{-jw} + c2 e^{-2jw} + ...|`.
fn polynomial_magnitude(coefficients: &[f64], omega: f64) -> f64 {
    let (re, im) = coefficients
        .iter()
        .enumerate()
        .fold((0.0, 0.0), |(re, im), (n, c)| {
            let phase = omega * n as f64;
            (re + c * phase.cos(), im - c * phase.sin())
        });
    re.hypot(im)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> SectionCascade {
        SectionCascade {
            sections: vec![
                SecondOrderSection {
                    b: [0.25, 0.5, 0.25],
                    a: [-0.5, 0.25],
                },
                SecondOrderSection {
                    b: [0.3, 0.3, 0.0],
                    a: [-0.4, 0.0],
                },
            ],
        }
    }

    #[test]
    fn multiplying_out_gives_the_polynomial_product() {
        let tf = example().transfer_function();
        // (0.25 + 0.5x + 0.25x^2)(0.3 + 0.3x) and (1 - 0.5x + 0.25x^2)(1 - 0.4x)
        let b = [0.075, 0.225, 0.225, 0.075];
        let a = [1.0, -0.9, 0.45, -0.1];
        for (got, want) in tf.b.iter().zip(b) {
            assert!((got - want).abs() < 1e-15, "{:?}", tf.b);
        }
        for (got, want) in tf.a.iter().zip(a) {
            assert!((got - want).abs() < 1e-15, "{:?}", tf.a);
        }
        assert_eq!(example().order(), 3);
    }

    #[test]
    fn cascade_and_direct_form_give_the_same_response() {
        let cascade = example();
        let tf = cascade.transfer_function();
        let mut filter = CascadeFilter::new(&cascade);
        let input: Vec<f64> = (0..50).map(|n| ((n * 7919) % 13) as f64 - 6.0).collect();
        let mut y_direct = vec![0.0; input.len()];
        for n in 0..input.len() {
            let mut acc = 0.0;
            for (i, b) in tf.b.iter().enumerate() {
                if n >= i {
                    acc += b * input[n - i];
                }
            }
            for (i, a) in tf.a.iter().enumerate().skip(1) {
                if n >= i {
                    acc -= a * y_direct[n - i];
                }
            }
            y_direct[n] = acc;
        }
        for (x, want) in input.iter().zip(&y_direct) {
            let got = filter.process(*x);
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
    }

    #[test]
    fn priming_starts_in_steady_state() {
        let cascade = example();
        let mut filter = CascadeFilter::new(&cascade);
        filter.prime(3.0);
        let gain = cascade.dc_gain();
        for _ in 0..5 {
            assert!((filter.process(3.0) - 3.0 * gain).abs() < 1e-12);
        }
    }

    #[test]
    fn schur_cohn_separates_stable_and_unstable() {
        let stable = TransferFunction {
            b: vec![1.0],
            a: vec![1.0, -1.5620, 0.5885], // the thesis's X-axis ARX denominator
        };
        assert!(stable.is_stable());
        let unstable = TransferFunction {
            b: vec![1.0],
            a: vec![1.0, -2.1, 1.1], // roots 1.0... and 1.1
        };
        assert!(!unstable.is_stable());
        let marginal = TransferFunction {
            b: vec![1.0],
            a: vec![1.0, -1.0], // integrator
        };
        assert!(!marginal.is_stable());
        assert!(example().max_pole_radius() < 1.0);
    }
}
