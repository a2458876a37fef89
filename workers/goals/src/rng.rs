//! Counter-based random numbers: a value is a pure hash of its key, so no generator state exists.

/// Domain separator of the free-space goal stream ("goals_fs"), so these numbers never coincide with the
/// planner's streams for the same seed.
const GOALS_STREAM: u64 = 0x676f_616c_735f_6673;

/// SplitMix64's finaliser (Steele, Lea & Flood 2014): a bijective 64-bit mix.
#[inline]
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The 64-bit random value of try `k` of frame `frame_id` under `seed`.
#[inline]
pub fn goal_hash(seed: u64, frame_id: u64, k: u64) -> u64 {
    mix(mix(mix(seed ^ GOALS_STREAM) ^ frame_id) ^ k)
}

/// A uniform index in `0..n` from a 64-bit hash (Lemire's multiply-shift; `n` must be > 0).
#[inline]
pub fn uniform_index(hash: u64, n: usize) -> usize {
    ((hash as u128 * n as u128) >> 64) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_differ_and_indices_are_roughly_uniform() {
        assert_ne!(goal_hash(1, 2, 3), goal_hash(1, 2, 4));
        assert_ne!(goal_hash(1, 2, 3), goal_hash(1, 3, 3));
        assert_ne!(goal_hash(1, 2, 3), goal_hash(2, 2, 3));
        let mut counts = [0usize; 10];
        for k in 0..100_000u64 {
            counts[uniform_index(goal_hash(7, 11, k), 10)] += 1;
        }
        for c in counts {
            assert!((9_500..10_500).contains(&c), "{counts:?}");
        }
    }
}
