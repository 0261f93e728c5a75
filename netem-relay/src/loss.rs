//! Loss models with netem's semantics.
//!
//! * Bernoulli: independent loss, with netem's (deprecated) correlation, see [`crate::correlated`].
//! * Gilbert-Elliott (`sch_netem.c` `loss_gilb_ell`): the packet's fate is drawn with the loss
//!   probability of the state the chain is in *before* this packet's transition (`1-k` in good,
//!   `1-h` in bad); then the chain moves (good → bad with `p`, bad → good with `r`).
//! * 4-state (`loss_4state`): the chain moves first and the packet is lost when the *new* state
//!   is 3 (burst loss) or 4 (isolated loss). From state 2 the only exit is to 3 (`p23`), from 4
//!   always back to 1, exactly as the kernel implements the GI model.
//! * Pattern: a repeating string, `1` = drop. Deterministic, so a test or a reproduction of the
//!   paper's `011011…` dropouts sees the exact sequence.

use rand::Rng;

use crate::correlated::CorrelatedChance;
use crate::profile::{ConfigError, FourStateParams, GilbertElliottParams, LossConfig};
use crate::rng::StageRng;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum FourState {
    GoodReception = 1,
    BurstReception = 2,
    BurstLoss = 3,
    IsolatedLoss = 4,
}

/// A running loss model.
#[derive(Debug, Clone)]
pub(crate) enum LossModel {
    None,
    Bernoulli(CorrelatedChance),
    GilbertElliott {
        params: GilbertElliottParams,
        bad: bool,
        rng: StageRng,
    },
    FourState {
        params: FourStateParams,
        state: FourState,
        rng: StageRng,
    },
    Pattern {
        drops: Vec<bool>,
        position: usize,
    },
}

impl LossModel {
    pub(crate) fn new(config: &LossConfig, rng: StageRng) -> Result<Self, ConfigError> {
        Ok(match config {
            LossConfig::None => LossModel::None,
            LossConfig::Bernoulli(b) => LossModel::Bernoulli(CorrelatedChance::new(
                b.probability.fraction(),
                b.correlation.fraction(),
                rng,
            )),
            LossConfig::GilbertElliott(ge) => LossModel::GilbertElliott {
                params: ge.params()?,
                bad: false,
                rng,
            },
            LossConfig::FourState(fs) => LossModel::FourState {
                params: fs.params(),
                state: FourState::GoodReception,
                rng,
            },
            LossConfig::Pattern(p) => LossModel::Pattern {
                drops: p.pattern.chars().map(|c| c == '1').collect(),
                position: 0,
            },
        })
    }

    /// Decide the fate of the next packet: true = lost.
    pub(crate) fn is_lost(&mut self) -> bool {
        match self {
            LossModel::None => false,
            LossModel::Bernoulli(chance) => chance.happens(),
            LossModel::GilbertElliott { params, bad, rng } => {
                let (leave, loss) = if *bad {
                    (params.r, params.loss_in_bad)
                } else {
                    (params.p, params.loss_in_good)
                };
                if rng.random::<f64>() < leave {
                    *bad = !*bad;
                }
                rng.random::<f64>() < loss
            }
            LossModel::FourState { params, state, rng } => {
                let u = rng.random::<f64>();
                *state = match *state {
                    FourState::GoodReception => {
                        if u < params.p14 {
                            FourState::IsolatedLoss
                        } else if u < params.p14 + params.p13 {
                            FourState::BurstLoss
                        } else {
                            FourState::GoodReception
                        }
                    }
                    FourState::BurstReception => {
                        if u < params.p23 {
                            FourState::BurstLoss
                        } else {
                            FourState::BurstReception
                        }
                    }
                    FourState::BurstLoss => {
                        if u < params.p32 {
                            FourState::BurstReception
                        } else if u < params.p32 + params.p31 {
                            FourState::GoodReception
                        } else {
                            FourState::BurstLoss
                        }
                    }
                    FourState::IsolatedLoss => FourState::GoodReception,
                };
                matches!(*state, FourState::BurstLoss | FourState::IsolatedLoss)
            }
            LossModel::Pattern { drops, position } => {
                let lost = drops.get(*position).copied().unwrap_or(false);
                *position = (*position + 1) % drops.len().max(1);
                lost
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::profile::{FourStateConfig, GilbertElliottConfig, PatternConfig};
    use crate::rng::{Stream, stream};
    use crate::units::Probability;

    fn run(config: &LossConfig, n: usize) -> Vec<bool> {
        let mut m = LossModel::new(config, stream(11, 0, Stream::Loss)).unwrap();
        (0..n).map(|_| m.is_lost()).collect()
    }

    fn bursts(fates: &[bool]) -> Vec<usize> {
        let mut out = Vec::new();
        let mut run = 0;
        for &lost in fates {
            if lost {
                run += 1;
            } else if run > 0 {
                out.push(run);
                run = 0;
            }
        }
        out
    }

    #[test]
    fn pattern_is_exact() {
        let fates = run(
            &LossConfig::Pattern(PatternConfig {
                pattern: "011".into(),
            }),
            9,
        );
        assert_eq!(
            fates,
            [false, true, true, false, true, true, false, true, true]
        );
    }

    #[test]
    fn gilbert_elliott_by_mean_loss_and_burst() {
        let config = LossConfig::GilbertElliott(GilbertElliottConfig {
            mean_loss: Probability::new(0.05),
            mean_burst: Some(4.0),
            ..Default::default()
        });
        let fates = run(&config, 400_000);
        let loss = fates.iter().filter(|&&l| l).count() as f64 / fates.len() as f64;
        let b = bursts(&fates);
        let mean_burst = b.iter().sum::<usize>() as f64 / b.len() as f64;
        assert!((loss - 0.05).abs() < 0.003, "loss {loss}");
        assert!((mean_burst - 4.0).abs() < 0.15, "burst {mean_burst}");
    }

    #[test]
    fn four_state_matches_its_stationary_loss() {
        let config = FourStateConfig {
            p13: Probability::new(0.02).unwrap(),
            p31: Probability::new(0.3),
            p32: Probability::new(0.4).unwrap(),
            p23: Probability::new(0.5),
            p14: Probability::new(0.01).unwrap(),
        };
        let expected = config.params().stationary_loss();
        let fates = run(&LossConfig::FourState(config), 400_000);
        let loss = fates.iter().filter(|&&l| l).count() as f64 / fates.len() as f64;
        assert!((loss - expected).abs() < 0.004, "loss {loss} vs {expected}");
        assert!(expected > 0.05, "a non-trivial case: {expected}");
    }
}
