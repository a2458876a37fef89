//! A counter-based random generator: every number is a pure function of a key and a counter, so any
//! frame, pixel or object can be regenerated alone, in any order, on any thread.

/// The splitmix64 finaliser (Steele, Lea & Flood 2014): a bijective 64-bit mixer.
#[inline]
pub(crate) fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Combines words into one key (order matters).
#[inline]
pub(crate) fn key(words: &[u64]) -> u64 {
    let mut h = 0x6A09_E667_F3BC_C908_u64;
    for &w in words {
        h = splitmix64(h ^ splitmix64(w));
    }
    h
}

/// The `counter`-th 64-bit draw of the stream `key`.
#[inline]
pub(crate) fn draw(key: u64, counter: u64) -> u64 {
    splitmix64(key ^ splitmix64(counter.wrapping_mul(0xD1B5_4A32_D192_ED03)))
}

/// A uniform in [0, 1) from the high 53 bits.
#[inline]
pub(crate) fn unit_f64(bits: u64) -> f64 {
    (bits >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A sequential view over one counter-based stream, for scene generation.
#[derive(Clone, Debug)]
pub(crate) struct Stream {
    key: u64,
    counter: u64,
}

impl Stream {
    pub(crate) fn new(key: u64) -> Self {
        Self { key, counter: 0 }
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        let v = draw(self.key, self.counter);
        self.counter += 1;
        v
    }

    /// Uniform in [0, 1).
    pub(crate) fn unit(&mut self) -> f64 {
        unit_f64(self.next_u64())
    }

    /// Uniform in [lo, hi).
    pub(crate) fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform integer in [lo, hi] (inclusive).
    pub(crate) fn int(&mut self, lo: u32, hi: u32) -> u32 {
        let span = (hi - lo) as u64 + 1;
        lo + ((self.next_u64() >> 11) % span) as u32
    }

    /// True with probability `p`.
    pub(crate) fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// An index drawn with the given (non-negative, not all zero) weights.
    pub(crate) fn weighted(&mut self, weights: &[f64]) -> usize {
        let total: f64 = weights.iter().sum();
        let mut x = self.unit() * total;
        for (i, &w) in weights.iter().enumerate() {
            if x < w {
                return i;
            }
            x -= w;
        }
        weights.len() - 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_pure_and_distinct() {
        let a: Vec<u64> = (0..8).map(|c| draw(key(&[1, 2]), c)).collect();
        let b: Vec<u64> = (0..8).map(|c| draw(key(&[1, 2]), c)).collect();
        let c: Vec<u64> = (0..8).map(|c| draw(key(&[2, 1]), c)).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let mut s = Stream::new(key(&[9]));
        let mean = (0..20_000).map(|_| s.unit()).sum::<f64>() / 20_000.0;
        assert!((mean - 0.5).abs() < 0.01, "mean {mean}");
    }
}
