//! Seeded random streams, one per decision.
//!
//! Every stage draws from its own ChaCha stream derived from the one `u64` seed, so adding
//! duplication to a profile does not shift the loss sequence, and a run is reproduced exactly
//! from its seed. ChaCha8 is used for speed; its statistical quality is far beyond what a
//! network emulator can resolve.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The generator type of every stage.
pub(crate) type StageRng = ChaCha8Rng;

/// Which decision a stream serves (its stream number within a profile).
#[derive(Debug, Clone, Copy)]
#[repr(u64)]
pub(crate) enum Stream {
    Duplicate = 1,
    Loss = 2,
    Corrupt = 3,
    Reorder = 5,
    Delay = 6,
    StepFifo = 7,
    CrossTraffic = 8,
}

/// The stream for `stream` of profile number `profile` (profiles of a schedule get their own).
pub(crate) fn stream(seed: u64, profile: usize, stream: Stream) -> StageRng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream((profile as u64) << 8 | stream as u64);
    rng
}

/// A uniform draw in the open interval (0, 1), safe for `ln` and quantile functions.
pub(crate) fn open_unit(rng: &mut StageRng) -> f64 {
    // 53 random bits, shifted by half a step away from 0 and 1.
    let bits = rng.random::<u64>() >> 11;
    (bits as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}
