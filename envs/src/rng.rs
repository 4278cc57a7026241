//! A small, seedable, serialisable random number generator.
//!
//! tailsafe owns its generator instead of using `rand::rngs::StdRng` for two reasons:
//! `StdRng`'s algorithm may change between `rand` releases (which would silently change every
//! seeded result), and its state cannot be written into a checkpoint. [`Rng`] is
//! xoshiro256++ (Blackman & Vigna, <https://prng.di.unimi.it/>) seeded through SplitMix64, as the
//! authors recommend. It implements [`rand::TryRng`] with `Error = Infallible`, so every
//! `rand_distr` distribution can sample from it.

use core::convert::Infallible;
use serde::{Deserialize, Serialize};

/// xoshiro256++: fast, 256 bits of state, period 2^256 − 1, and `Serialize` for checkpoints.
///
/// ```
/// use tailsafe_envs::Rng;
/// use rand_distr::{Distribution, StandardNormal};
/// let mut a = Rng::seed_from(7);
/// let mut b = Rng::seed_from(7);
/// let x: f64 = StandardNormal.sample(&mut a);
/// let y: f64 = StandardNormal.sample(&mut b);
/// assert_eq!(x, y);
/// ```
///
/// Deserialising refuses the all-zero state, the one state xoshiro never leaves (it would
/// return 0 forever: a checkpoint holding it would make every rejection-sampling loop spin).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "RngState")]
pub struct Rng {
    state: [u64; 4],
}

/// The serialised form of [`Rng`], checked on the way in.
#[derive(Deserialize)]
struct RngState {
    state: [u64; 4],
}

impl TryFrom<RngState> for Rng {
    type Error = String;

    fn try_from(s: RngState) -> Result<Self, String> {
        if s.state == [0; 4] {
            return Err("generator state [0, 0, 0, 0] is invalid (xoshiro256++ would return 0 forever)".into());
        }
        Ok(Self { state: s.state })
    }
}

impl Rng {
    /// A generator whose whole state is derived from `seed` by SplitMix64.
    pub fn seed_from(seed: u64) -> Self {
        let mut sm = seed;
        let mut next = || {
            sm = sm.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = sm;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        let state = [next(), next(), next(), next()];
        Self { state }
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.state;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// A uniform `f64` in [0, 1) with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform `f64` in [low, high).
    #[inline]
    pub fn uniform_range(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.uniform()
    }

    /// A child generator with an independent stream, for handing to a component
    /// (an environment, a sampler) without sharing state. Deterministic given `self`.
    pub fn fork(&mut self) -> Self {
        Self::seed_from(self.next_u64())
    }
}

impl rand::TryRng for Rng {
    type Error = Infallible;

    #[inline]
    fn try_next_u32(&mut self) -> Result<u32, Infallible> {
        Ok((self.next_u64() >> 32) as u32)
    }

    #[inline]
    fn try_next_u64(&mut self) -> Result<u64, Infallible> {
        Ok(self.next_u64())
    }

    fn try_fill_bytes(&mut self, dst: &mut [u8]) -> Result<(), Infallible> {
        for chunk in dst.chunks_mut(8) {
            let bytes = self.next_u64().to_le_bytes();
            chunk.copy_from_slice(&bytes[..chunk.len()]);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xoshiro256plusplus_matches_reference_output() {
        // Reference: the C code at https://prng.di.unimi.it/xoshiro256plusplus.c with
        // s = {1, 2, 3, 4}; first outputs 41943041, 58720359, 3588806011781223.
        let mut rng = Rng { state: [1, 2, 3, 4] };
        assert_eq!(rng.next_u64(), 41_943_041);
        assert_eq!(rng.next_u64(), 58_720_359);
        assert_eq!(rng.next_u64(), 3_588_806_011_781_223);
    }

    #[test]
    fn uniform_stays_in_unit_interval_and_state_round_trips() {
        let mut rng = Rng::seed_from(3);
        for _ in 0..10_000 {
            let u = rng.uniform();
            assert!((0.0..1.0).contains(&u));
        }
        let json = serde_json::to_string(&rng).expect("serialise");
        let mut back: Rng = serde_json::from_str(&json).expect("deserialise");
        assert_eq!(back.next_u64(), rng.next_u64());
    }

    #[test]
    fn an_all_zero_rng_state_is_refused_on_deserialisation() {
        let err = serde_json::from_str::<Rng>(r#"{"state":[0,0,0,0]}"#).expect_err("all zero");
        assert!(err.to_string().contains("[0, 0, 0, 0]"), "{err}");
        assert!(serde_json::from_str::<Rng>(r#"{"state":[0,0,0,1]}"#).is_ok());
    }
}
