//! Seeded randomness. [`step_key`] is the one source of per-step randomness (dropout masks,
//! DAgger's coin): the same seed, episode and step give the same decision online and in replay.
//! Everything else (weight init, minibatch order, bootstrap) draws from [`CoreRng`] seeded
//! explicitly, so training is a pure function of (data, config, seed).

use rand_pcg::rand_core::{Rng, SeedableRng};

/// The generator used everywhere in the core (PCG 128-bit MCG, 64-bit output).
pub type CoreRng = rand_pcg::Pcg64Mcg;

/// SplitMix64 finaliser: a bijective, well-mixing map on u64.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Combines a key with a salt (e.g. a stream label or a sample index) into a new key.
#[inline]
pub fn derive(key: u64, salt: u64) -> u64 {
    mix64(key ^ mix64(salt.wrapping_add(0x632B_E59B_D9B4_E019)))
}

/// The key of step `step` of episode `episode` under run seed `seed`.
#[inline]
pub fn step_key(seed: u64, episode: u32, step: u32) -> u64 {
    derive(mix64(seed), ((episode as u64) << 32) | step as u64)
}

/// A generator seeded from a key.
#[inline]
pub fn rng_from_key(key: u64) -> CoreRng {
    CoreRng::seed_from_u64(key)
}

/// Uniform in [0, 1) with 53 random bits.
#[inline]
pub fn uniform(rng: &mut CoreRng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
}

/// Standard normal (Box-Muller, one value per call).
pub fn normal(rng: &mut CoreRng) -> f64 {
    let u1 = 1.0 - uniform(rng); // (0, 1]
    let u2 = uniform(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Uniform integer in [0, n) (n > 0), unbiased (Lemire's method with rejection).
pub fn below(rng: &mut CoreRng, n: usize) -> usize {
    debug_assert!(n > 0);
    let n = n as u64;
    loop {
        let m = (rng.next_u64() as u128) * (n as u128);
        let lo = m as u64;
        if lo >= n.wrapping_neg() % n {
            return (m >> 64) as usize;
        }
    }
}

/// Fisher-Yates shuffle.
pub fn shuffle<T>(rng: &mut CoreRng, v: &mut [T]) {
    for i in (1..v.len()).rev() {
        let j = below(rng, i + 1);
        v.swap(i, j);
    }
}

/// Raw 64 random bits.
#[inline]
pub fn bits(rng: &mut CoreRng) -> u64 {
    rng.next_u64()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_keys_differ_and_repeat() {
        assert_eq!(step_key(1, 2, 3), step_key(1, 2, 3));
        assert_ne!(step_key(1, 2, 3), step_key(1, 3, 2));
        assert_ne!(step_key(1, 2, 3), step_key(2, 2, 3));
        assert_ne!(step_key(0, 0, 1), step_key(0, 1, 0));
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut r = rng_from_key(7);
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let z = normal(&mut r);
            s += z;
            s2 += z * z;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
        let mut counts = [0usize; 5];
        for _ in 0..50_000 {
            counts[below(&mut r, 5)] += 1;
        }
        for c in counts {
            assert!((c as f64 - 10_000.0).abs() < 400.0, "{counts:?}");
        }
    }
}
