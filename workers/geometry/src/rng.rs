//! A counter-based random stream (splitmix64): value `i` of stream `key` is a pure function of both, so
//! RANSAC is reproducible from the caller's seed without any RNG state or crate.

/// The splitmix64 finaliser: a bijective 64-bit mix with full avalanche.
#[inline]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A stream of 64-bit values keyed by a seed and a purpose tag.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Stream {
    key: u64,
    counter: u64,
}

impl Stream {
    pub(crate) fn new(seed: u64, tag: u64) -> Self {
        Self {
            key: mix64(seed ^ mix64(tag.wrapping_add(0x9E37_79B9_7F4A_7C15))),
            counter: 0,
        }
    }

    #[inline]
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.counter = self.counter.wrapping_add(1);
        mix64(
            self.key
                .wrapping_add(self.counter.wrapping_mul(0x9E37_79B9_7F4A_7C15)),
        )
    }

    /// Uniform in `0..n` (`n > 0`), by the multiply-shift reduction (bias < n / 2^64).
    #[inline]
    pub(crate) fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// Uniform in `[0, 1)`.
    #[inline]
    pub(crate) fn unit_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..8)
            .scan(Stream::new(7, 1), |s, _| Some(s.next_u64()))
            .collect();
        let b: Vec<u64> = (0..8)
            .scan(Stream::new(7, 1), |s, _| Some(s.next_u64()))
            .collect();
        let c: Vec<u64> = (0..8)
            .scan(Stream::new(8, 1), |s, _| Some(s.next_u64()))
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let mut s = Stream::new(3, 2);
        let mut hist = [0usize; 10];
        for _ in 0..10_000 {
            hist[s.below(10)] += 1;
        }
        assert!(hist.iter().all(|&h| (800..1200).contains(&h)), "{hist:?}");
    }
}
