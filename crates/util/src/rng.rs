//! The one seeded generator of the crate (SplitMix64, Steele, Lea & Flood 2014): variant
//! sampling, every draw of training (candle's CPU RNG cannot be seeded), randomised APS and
//! synthetic bench data, without a `rand` dependency. Not for cryptography.
//!
//! The stream, Box-Muller and the shuffle are shared; which bits-to-float mapping a user
//! takes is its own (`variants::Rng`: 53-bit mid-points, `seg::rng::Rng`: [0, 1), the methods
//! here: 52-bit open), kept as written because changing one would change that kind's cached
//! outputs for the same seed.

/// SplitMix64's output function: a bijective 64-bit mix, also usable as a counter-based hash.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Maps 64 random bits to a uniform double in the open interval (0, 1): 52-bit mid-points, so
/// neither 0 nor 1 can come out (53 bits would round the top one to 1.0).
pub fn unit_open(bits: u64) -> f64 {
    ((bits >> 12) as f64 + 0.5) * (1.0 / (1u64 << 52) as f64)
}

/// Maps 64 random bits to a uniform double in [0, 1): the top 53 bits.
pub fn unit_half_open(bits: u64) -> f64 {
    (bits >> 11) as f64 / (1u64 << 53) as f64
}

/// Box-Muller: a standard normal from two uniforms (`u1` in (0, 1]; the pair's sine half is
/// dropped, simplicity over speed).
pub fn box_muller(u1: f64, u2: f64) -> f64 {
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Fisher-Yates shuffle, drawing each index with `below(n)` (uniform in `0..n`).
pub fn shuffle_by<T>(v: &mut [T], mut below: impl FnMut(usize) -> usize) {
    for i in (1..v.len()).rev() {
        let j = below(i + 1);
        v.swap(i, j);
    }
}

/// A sequential SplitMix64 stream.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix64(self.state)
    }

    /// Uniform in (0, 1).
    pub fn next_f64(&mut self) -> f64 {
        unit_open(self.next_u64())
    }

    /// Uniform in `0..n` (`n` > 0; 0 when `n` is 0). Multiply-shift: the bias is below 2^-32
    /// for any `n` under 2^32, irrelevant for its uses here.
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.next_f64(), self.next_f64());
        box_muller(u, v)
    }

    /// Fisher-Yates shuffle.
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        shuffle_by(v, |n| self.below(n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_is_open_and_roughly_uniform() {
        assert!(unit_open(0) > 0.0 && unit_open(u64::MAX) < 1.0);
        let mut r = SplitMix64::new(7);
        let n = 100_000;
        let mean: f64 = (0..n).map(|_| r.next_f64()).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        let mut counts = [0usize; 4];
        for _ in 0..n {
            counts[r.below(4)] += 1;
        }
        assert!(counts.iter().all(|&c| (c as f64 - n as f64 / 4.0).abs() < 1000.0), "{counts:?}");
    }

    #[test]
    fn same_seed_same_stream() {
        let a: Vec<u64> = (0..5).scan(SplitMix64::new(3), |r, _| Some(r.next_u64())).collect();
        let b: Vec<u64> = (0..5).scan(SplitMix64::new(3), |r, _| Some(r.next_u64())).collect();
        assert_eq!(a, b);
    }
}
