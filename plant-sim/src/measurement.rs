//! What the sensor makes of the true outputs: noise, then quantisation.
//!
//! The rig's magnetostrictive transducers resolve 0.025 mm through a 12-bit ADC
//! (thesis §2.4.1); set `quantisation = [0.025, 0.025]` for the
//! manipulator. Noise is Gaussian, drawn per step and output from the injected seeded RNG, so
//! a run is reproducible bit for bit. Noise is added before quantisation, as in a real ADC.
//! Both are off by default: the nominal plant then is exactly the identified model.

use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, non_negative};

/// The `[plant.measurement]` table. Each list is empty (off) or has one entry per output.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct MeasurementConfig {
    /// Standard deviation of additive white Gaussian noise per output, in the output's unit.
    #[serde(default)]
    pub noise_std: Vec<f64>,
    /// Quantisation step per output (0 = none), in the output's unit.
    #[serde(default)]
    pub quantisation: Vec<f64>,
}

/// A validated measurement chain.
#[derive(Clone, Debug)]
pub struct Measurement {
    noise: Vec<Option<Normal<f64>>>,
    quantisation: Vec<f64>,
}

impl Measurement {
    /// Validate `config` for a plant with `n_outputs` outputs.
    pub fn new(config: &MeasurementConfig, n_outputs: usize) -> Result<Self, ModelError> {
        let expand = |what: &'static str, v: &[f64]| -> Result<Vec<f64>, ModelError> {
            match v.len() {
                0 => Ok(vec![0.0; n_outputs]),
                n if n == n_outputs => v.iter().map(|&x| non_negative(what, x)).collect(),
                got => Err(ModelError::LengthMismatch {
                    what,
                    got,
                    expected: n_outputs,
                }),
            }
        };
        let std = expand("noise-std", &config.noise_std)?;
        let quantisation = expand("quantisation", &config.quantisation)?;
        let noise = std
            .iter()
            .map(|&s| {
                if s > 0.0 {
                    Normal::new(0.0, s).ok()
                } else {
                    None
                }
            })
            .collect();
        Ok(Measurement {
            noise,
            quantisation,
        })
    }

    /// Measure `truth` into `out` (same length), drawing noise from `rng`.
    pub fn measure<R: Rng + ?Sized>(&self, truth: &[f64], rng: &mut R, out: &mut [f64]) {
        for (i, (o, &t)) in out.iter_mut().zip(truth).enumerate() {
            let noisy = match self.noise.get(i).copied().flatten() {
                Some(n) => t + n.sample(rng),
                None => t,
            };
            *o = quantise(noisy, self.quantisation.get(i).copied().unwrap_or(0.0));
        }
    }
}

/// Round to the nearest multiple of `step` (mid-tread: 0 maps to 0); `step <= 0` is identity.
pub fn quantise(value: f64, step: f64) -> f64 {
    if step > 0.0 {
        (value / step).round() * step
    } else {
        value
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha20Rng;

    #[test]
    fn quantisation_rounds_to_the_resolution() {
        assert_eq!(quantise(0.0, 0.025), 0.0);
        assert!((quantise(0.0124, 0.025) - 0.0).abs() < 1e-15);
        assert!((quantise(0.0126, 0.025) - 0.025).abs() < 1e-15);
        assert!((quantise(-3.1374, 0.025) + 3.125).abs() < 1e-12);
        assert!((quantise(5.0, 0.025) - 5.0).abs() < 1e-12);
        assert_eq!(quantise(1.2345, 0.0), 1.2345);
    }

    #[test]
    fn noise_has_the_configured_statistics_and_is_reproducible() {
        let config = MeasurementConfig {
            noise_std: vec![0.05, 0.0],
            quantisation: Vec::new(),
        };
        let m = Measurement::new(&config, 2).unwrap();
        let mut rng = ChaCha20Rng::seed_from_u64(42);
        let n = 20_000;
        let (mut sum, mut sum2) = (0.0, 0.0);
        let mut first = Vec::new();
        let mut out = [0.0; 2];
        for i in 0..n {
            m.measure(&[1.0, 2.0], &mut rng, &mut out);
            assert_eq!(out[1], 2.0);
            let e = out[0] - 1.0;
            sum += e;
            sum2 += e * e;
            if i < 5 {
                first.push(out[0]);
            }
        }
        let mean = sum / n as f64;
        let std = (sum2 / n as f64 - mean * mean).sqrt();
        // 4-sigma bounds: mean within 4·0.05/√n, std within ~4·0.05/√(2n).
        assert!(mean.abs() < 4.0 * 0.05 / (n as f64).sqrt(), "mean {mean}");
        assert!(
            (std - 0.05).abs() < 4.0 * 0.05 / (2.0 * n as f64).sqrt(),
            "std {std}"
        );
        // Same seed, same sequence; another seed, another.
        let mut again = ChaCha20Rng::seed_from_u64(42);
        let mut other = ChaCha20Rng::seed_from_u64(43);
        let mut o2 = [0.0; 2];
        for &f in &first {
            m.measure(&[1.0, 2.0], &mut again, &mut out);
            m.measure(&[1.0, 2.0], &mut other, &mut o2);
            assert_eq!(out[0], f);
            assert_ne!(o2[0], f);
        }
    }

    #[test]
    fn wrong_lengths_and_negative_values_are_errors() {
        let c = MeasurementConfig {
            noise_std: vec![0.1],
            quantisation: Vec::new(),
        };
        assert!(matches!(
            Measurement::new(&c, 2),
            Err(ModelError::LengthMismatch {
                what: "noise-std",
                ..
            })
        ));
        let c = MeasurementConfig {
            noise_std: Vec::new(),
            quantisation: vec![-0.025, 0.025],
        };
        assert!(Measurement::new(&c, 2).is_err());
    }
}
