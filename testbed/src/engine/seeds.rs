//! Independent random streams derived from the run's one seed.
//!
//! Every consumer of randomness (the plant's noise, each crossing of each network direction,
//! each node's clock-sync path) gets its own seed, a hash of the run seed and the consumer's
//! name. Adding a consumer, or one consumer drawing more numbers (a longer run, a lossier
//! profile), then never shifts what the others draw: a different seed changes only random
//! draws, and the same seed repeats every draw.

/// The seed of stream `label`/`index` of a run seeded `run_seed`: FNV-1a over the label and
/// index, mixed with the run seed by SplitMix64's finaliser (stable across platforms and
/// versions, unlike `std`'s hasher).
pub(crate) fn stream_seed(run_seed: u64, label: &str, index: u64) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for byte in label.bytes().chain(index.to_le_bytes()) {
        hash ^= u64::from(byte);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    splitmix(run_seed ^ splitmix(hash))
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_by_label_index_and_run_seed_and_repeat() {
        let a = stream_seed(1, "uplink", 0);
        assert_eq!(a, stream_seed(1, "uplink", 0));
        assert_ne!(a, stream_seed(1, "uplink", 1));
        assert_ne!(a, stream_seed(1, "downlink", 0));
        assert_ne!(a, stream_seed(2, "uplink", 0));
    }
}
