//! The one seeded random generator of the core: SplitMix64 (Steele, Lea & Flood, "Fast
//! splittable pseudorandom number generators", OOPSLA 2014).
//!
//! Why this generator: it is tiny (one 64-bit word of state), passes BigCrush, every seed is
//! valid (no all-zero trap), and seeding a new stream from a mix of several keys is one call,
//! which is what the explorer needs (one independent stream per (seed, n, sample), so results
//! do not depend on threads or chunking) and what the generic-rigidity test realizations need
//! (coordinates and the prime from two streams of one seed). It is not cryptographic and is not
//! meant to be: only reproducibility and good mixing matter here.
//!
//! Users: `explore.rs` (random formations) and `generic.rs` (random integer realizations and
//! primes). The sequence for a given seed is part of the documented behaviour (a case is
//! reproduced from its seed and sample index), so changing the algorithm changes results.

/// Golden-ratio increment of SplitMix64 (also used to spread a key before mixing).
const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64: state advanced by a constant, output the state through a 64-bit finaliser.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// The stream of `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// An independent stream for the key tuple (seed, keys[0], keys[1], ...): each key is spread
    /// by an odd multiplier and xored into the output of the previous stage, so nearby keys give
    /// unrelated streams.
    pub fn for_keys(seed: u64, keys: &[(u64, u64)]) -> Self {
        let mut state = seed;
        for &(key, multiplier) in keys {
            state = SplitMix64(state).next_u64() ^ key.wrapping_mul(multiplier);
        }
        SplitMix64(state)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(GOLDEN_GAMMA);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in 0..bound (bound >= 1), by rejection so there is no modulo bias.
    ///
    /// # Panics
    /// If `bound == 0` (callers validate their bounds).
    pub fn below(&mut self, bound: u64) -> u64 {
        assert!(bound >= 1, "SplitMix64::below needs a positive bound");
        let zone = u64::MAX - (u64::MAX % bound);
        loop {
            let v = self.next_u64();
            if v < zone {
                return v % bound;
            }
        }
    }

    /// Uniform in 1..=bound (bound >= 1).
    pub fn uniform_1_to(&mut self, bound: u64) -> u64 {
        self.below(bound) + 1
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_values_of_splitmix64() {
        // First outputs for seed 0 (the published SplitMix64 reference sequence).
        let mut r = SplitMix64::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(r.next_u64(), 0x06C4_5D18_8009_454F);
    }

    #[test]
    fn bounded_draws_stay_in_range_and_cover_it() {
        let mut r = SplitMix64::new(42);
        let mut seen = [0usize; 7];
        for _ in 0..7000 {
            seen[r.below(7) as usize] += 1;
        }
        // Each of 7 values expected 1000 times; 5 sigma is about 150.
        assert!(seen.iter().all(|&c| (850..1150).contains(&c)), "{seen:?}");
        assert!((0..1000).all(|_| (1..=3).contains(&r.uniform_1_to(3))));
        assert!((0..1000).map(|_| r.unit()).all(|u| (0.0..1.0).contains(&u)));
        assert_eq!(
            SplitMix64::new(5).below(u64::MAX),
            SplitMix64::new(5).below(u64::MAX)
        );
    }

    #[test]
    fn keyed_streams_are_deterministic_and_distinct() {
        let a = SplitMix64::for_keys(1, &[(4, 3), (7, 5)]);
        assert_eq!(a, SplitMix64::for_keys(1, &[(4, 3), (7, 5)]));
        assert_ne!(a, SplitMix64::for_keys(1, &[(4, 3), (8, 5)]));
        assert_ne!(a, SplitMix64::for_keys(2, &[(4, 3), (7, 5)]));
    }
}
