//! netem's "correlated" uniform draws, kept for compatibility.
//!
//! netem (`get_crandom` in `sch_netem.c`) correlates successive random numbers by mixing each
//! fresh uniform `u` with the previous output: `x = (1 - ρ) u + ρ x_prev`. That is not a
//! correlated *uniform*: the output's variance shrinks by `(1 - ρ)/(1 + ρ)` and piles up around
//! 0.5, so a probability test `x < p` with `p < 0.5` fires far *less* often than `p`: the mixing
//! rule applied to `loss 10% 25%` loses about 1.8 % (measured in `docs/netem-relay.md`), which is
//! why netem's man page calls loss correlation deprecated. We reproduce it for the loss, duplication, corruption and
//! reorder knobs so that a profile means what it means in the kernel; the delay correlation is a
//! real AR(1) instead (see [`crate::jitter`]), and Gilbert-Elliott is the right tool for bursts.

use crate::rng::{StageRng, open_unit};

/// A probability test with netem's correlation.
#[derive(Debug, Clone)]
pub(crate) struct CorrelatedChance {
    probability: f64,
    rho: f64,
    last: f64,
    rng: StageRng,
}

impl CorrelatedChance {
    pub(crate) fn new(probability: f64, rho: f64, mut rng: StageRng) -> Self {
        // netem seeds `last` with a fresh uniform too.
        let last = open_unit(&mut rng);
        CorrelatedChance {
            probability,
            rho,
            last,
            rng,
        }
    }

    /// True with (netem's idea of) the configured probability.
    pub(crate) fn happens(&mut self) -> bool {
        if self.probability <= 0.0 {
            return false;
        }
        let u = open_unit(&mut self.rng);
        let x = if self.rho == 0.0 {
            u
        } else {
            let x = (1.0 - self.rho) * u + self.rho * self.last;
            self.last = x;
            x
        };
        x < self.probability
    }

    /// The generator, for follow-up draws tied to this decision (e.g. which bit to flip).
    pub(crate) fn rng(&mut self) -> &mut StageRng {
        &mut self.rng
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};

    fn rate(p: f64, rho: f64) -> f64 {
        let mut c = CorrelatedChance::new(p, rho, stream(7, 0, Stream::Loss));
        let n = 200_000;
        (0..n).filter(|_| c.happens()).count() as f64 / n as f64
    }

    #[test]
    fn uncorrelated_rate_is_the_probability() {
        assert!((rate(0.1, 0.0) - 0.1).abs() < 0.003);
    }

    #[test]
    fn netem_correlation_lowers_small_probabilities() {
        // The known netem artefact, reproduced on purpose.
        let r = rate(0.1, 0.25);
        assert!(r < 0.09, "netem-style correlated 10% gave {r}");
    }
}
