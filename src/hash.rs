//! Deterministic hashes for the synthetic inputs: the built-in solver's seeding and reseeding
//! (`sim`) and the lattice jitter of `scene`. Integer arithmetic only, so
//! the numbers are the same on every build, platform and thread count.
//!
//! Two finalizers, because each one places the particles of existing scenes (changing either
//! would move them): SplitMix64's for the solver, MurmurHash3's `fmix64` for the scenes.
//!
//! The tests' pseudo-random data comes from [`TestRng`], the SplitMix64 generator built on the
//! same finalizer (test builds only).

/// SplitMix64's increment: 2^64 divided by the golden ratio.
const GOLDEN_GAMMA: u64 = 0x9e3779b97f4a7c15;

/// The SplitMix64 finalizer (of `x` plus the golden-ratio increment).
#[inline]
pub(crate) fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(GOLDEN_GAMMA);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d049bb133111eb);
    x ^ (x >> 31)
}

/// MurmurHash3's 64-bit finalizer `fmix64`.
#[inline]
pub(crate) fn fmix64(mut x: u64) -> u64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51afd7ed558ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ceb9fe1a85ec53);
    x ^= x >> 33;
    x
}

/// A hash of three words ([`splitmix64`], chained).
#[inline]
pub(crate) fn hash3(a: u64, b: u64, c: u64) -> u64 {
    splitmix64(a ^ splitmix64(b ^ splitmix64(c)))
}

/// The top 24 bits of a hash as a float in [0, 1) (exact: 24 bits fit an f32).
#[inline]
pub(crate) fn unit(h: u64) -> f32 {
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Deterministic pseudo-random numbers for test data: the SplitMix64 sequence of a seed. Built
/// only for tests (feature `test-hooks`); the program's and the integration tests reach it as
/// `upres::test_support::TestRng`.
#[cfg(any(test, feature = "test-hooks"))]
#[derive(Clone, Debug)]
pub struct TestRng(u64);

#[cfg(any(test, feature = "test-hooks"))]
impl TestRng {
    /// The sequence of `seed`.
    pub fn new(seed: u64) -> Self {
        TestRng(seed)
    }

    /// The next 64 random bits.
    pub fn u64(&mut self) -> u64 {
        let h = splitmix64(self.0);
        self.0 = self.0.wrapping_add(GOLDEN_GAMMA);
        h
    }

    /// The next number in [0, 1) (24 random bits, see [`unit`]).
    pub fn unit(&mut self) -> f32 {
        unit(self.u64())
    }

    /// The next number in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// The next integer in [0, n) (n > 0).
    pub fn below(&mut self, n: u64) -> u64 {
        self.u64() % n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference values (SplitMix64's first output for seed 0 is 0xe220a8397b1dcdaf).
    #[test]
    fn finalizers_give_their_reference_values() {
        assert_eq!(splitmix64(0), 0xe220a8397b1dcdaf);
        assert_eq!(fmix64(0), 0);
        assert_eq!(unit(u64::MAX), 1.0 - 1.0 / (1u64 << 24) as f32);
        assert_eq!(unit(0), 0.0);
    }

    /// SplitMix64's published sequence for seed 0 (the generator of Steele, Lea and Flood).
    #[test]
    fn test_rng_is_splitmix64() {
        let mut r = TestRng::new(0);
        assert_eq!(r.u64(), 0xe220a8397b1dcdaf);
        assert_eq!(r.u64(), 0x6e789e6aa1b965f4);
        assert_eq!(r.u64(), 0x06c45d188009454f);
        let x = r.range(-2.0, 3.0);
        assert!((-2.0..3.0).contains(&x));
        assert!(r.below(7) < 7);
    }
}
