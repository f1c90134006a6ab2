//! Random streams. Every environment (and every evaluation episode) owns one `Xoshiro256PlusPlus`
//! stream derived from (seed, index, domain) by one documented rule, so results never depend on
//! the batch size, the thread count or the order in which environments are stepped.
//!
//! Rule: `Xoshiro256PlusPlus::seed_from_u64(splitmix64(splitmix64(splitmix64(seed) ^ domain) ^ index))`,
//! where `splitmix64` is Vigna's finaliser and `domain` separates the uses of one seed (the
//! scenario stream, the random-action stream of baseline policies). Each input enters after
//! the previous ones were mixed, so no simple relation between two (seed, domain, index)
//! triples gives them one stream. (Until 2026-12-20 the rule was
//! `splitmix64(splitmix64(seed ^ domain) ^ index)`, under which stream (a, Scenario, i) was
//! stream (a ^ Scenario ^ Policy, Policy, i): the seed and the domain met in one xor.) There is
//! no global RNG and no clock seeding anywhere in coopmerge.

use rand::{Rng as _, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// The RNG type of every stream.
pub type Rng = Xoshiro256PlusPlus;

/// What a stream is used for; streams of different domains are independent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Domain {
    /// initial states and burn-in of a scenario
    Scenario = 0x5CE4_A510,
    /// actions of the built-in random policy
    Policy = 0x9011_C1E5,
    /// the reset seeds of the soak's jobs (`experiment::soak`)
    Soak = 0x50A4_5EED,
}

/// SplitMix64 finaliser (Vigna), a bijection on u64 with good avalanche.
#[inline]
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The 64-bit seed of stream `index` of `domain` under `seed`.
#[inline]
pub fn stream_seed(seed: u64, index: u64, domain: Domain) -> u64 {
    splitmix64(splitmix64(splitmix64(seed) ^ domain as u64) ^ index)
}

/// The stream `index` of `domain` under `seed`.
pub fn stream(seed: u64, index: u64, domain: Domain) -> Rng {
    Rng::seed_from_u64(stream_seed(seed, index, domain))
}

/// `rng.random_range(low..high)` for `usize` bounds below 2³², drawn exactly as rand draws it
/// (Canon's method on `u32`: the high word of one draw times the range, and a second draw only
/// when the low word falls in the biased tail; pinned by
/// `index_in_draws_what_rands_random_range_draws`), but always inlined: the scenario sampler's
/// shuffle takes one per car, and rand's out-of-line call, with the stream's state spilled to
/// memory around it, cost about 44 instructions a draw.
#[inline(always)]
pub(crate) fn index_in(rng: &mut Rng, low: usize, high: usize) -> usize {
    // Checked in release builds too: an empty or too wide range would draw out of range
    // silently. The callers' ranges are valid, so the branch is always predicted.
    assert!(
        low < high && high <= u32::MAX as usize,
        "index_in: empty or too wide range {low}..{high}"
    );
    let range = (high - low) as u32;
    let wide = u64::from(rng.next_u32()) * u64::from(range);
    let (mut result, lo) = ((wide >> 32) as u32, wide as u32);
    if lo > range.wrapping_neg() {
        let next_hi = ((u64::from(rng.next_u32()) * u64::from(range)) >> 32) as u32;
        result += u32::from(lo.checked_add(next_hi).is_none());
    }
    low + result as usize
}

/// The value of `values` whose cumulative `weights` first exceed `u` (uniform on [0, 1)): an
/// inverse-CDF draw; the last value when rounding left the weights' sum a hair below `u`.
/// Panics on empty `values`.
pub fn inverse_cdf(values: &[f64], weights: &[f64], u: f64) -> f64 {
    let mut acc = 0.0;
    for (v, w) in values.iter().zip(weights) {
        acc += w;
        if u < acc {
            return *v;
        }
    }
    *values.last().expect("at least one value")
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn index_in_draws_what_rands_random_range_draws() {
        // Small ranges (the sampler's shuffle), and ranges near 2³², where the second draw of
        // the biased tail is common.
        let big = u32::MAX as usize;
        let ranges = [
            (0, 1),
            (0, 2),
            (3, 14),
            (13, 14),
            (0, 14),
            (5, 100),
            (0, big),
            (7, big),
            (big / 2, big),
            (0, big / 3 * 2 + 1),
            (1, 1 << 31),
            (0, (1 << 31) + 1),
        ];
        for (low, high) in ranges {
            for seed in 0..64 {
                let mut ours = stream(seed, 3, Domain::Scenario);
                let mut rands = ours.clone();
                for draw in 0..200 {
                    let want = rands.random_range(low..high);
                    assert_eq!(
                        index_in(&mut ours, low, high),
                        want,
                        "{low}..{high} #{draw}"
                    );
                }
                assert_eq!(ours, rands, "{low}..{high}: the streams moved apart");
            }
        }
    }

    #[test]
    #[should_panic(expected = "index_in: empty or too wide range 5..5")]
    fn index_in_refuses_an_empty_range_in_every_build() {
        // An `assert!`, not a `debug_assert!`: in a release build an empty range returned
        // `low` silently, and a range wider than 2^32 was truncated to its low 32 bits.
        index_in(&mut stream(0, 0, Domain::Scenario), 5, 5);
    }

    #[test]
    fn a_seed_related_to_another_by_the_domains_xor_gives_another_stream() {
        // Under the old rule, splitmix64(splitmix64(seed ^ domain) ^ index), these were one
        // stream: the seed and the domain met in one xor.
        let related = 42 ^ Domain::Scenario as u64 ^ Domain::Policy as u64;
        for index in [0, 1, 7] {
            assert_ne!(
                stream_seed(42, index, Domain::Scenario),
                stream_seed(related, index, Domain::Policy)
            );
        }
        let old =
            |seed: u64, index: u64, d: Domain| splitmix64(splitmix64(seed ^ d as u64) ^ index);
        assert_eq!(
            old(42, 3, Domain::Scenario),
            old(related, 3, Domain::Policy)
        );
    }

    #[test]
    fn streams_are_distinct_across_seed_index_and_domain() {
        let a: u64 = stream(0, 1, Domain::Scenario).random();
        let b: u64 = stream(1, 0, Domain::Scenario).random();
        let c: u64 = stream(0, 1, Domain::Policy).random();
        let d: u64 = stream(0, 1, Domain::Scenario).random();
        assert_ne!(a, b);
        assert_ne!(a, c);
        assert_eq!(a, d);
    }
}
