//! A small seeded generator (SplitMix64) and a stateless hash for per-pixel noise, so
//! campaigns are identical for a seed whatever the thread count.

/// SplitMix64: fast, seedable, good enough for scene layout and sensor noise.
#[derive(Debug, Clone)]
pub struct Rng(u64);

/// One SplitMix64 mixing step of `x`.
#[inline]
pub fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A uniform value in [0, 1) from a hash of `keys`.
#[inline]
pub fn hash_unit(keys: &[u64]) -> f64 {
    let mut h = 0x1234_5678_9ABC_DEF0u64;
    for k in keys {
        h = mix(h ^ k);
    }
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// A standard normal value from a hash of `keys` (Box-Muller).
#[inline]
pub fn hash_normal(keys: &[u64]) -> f64 {
    let mut k = keys.to_vec();
    let u1 = hash_unit(&k).max(1e-300);
    k.push(0xA5A5);
    let u2 = hash_unit(&k);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl Rng {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        Rng(mix(seed))
    }
    /// Next raw value.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.0)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Uniform integer in [lo, hi].
    pub fn int(&mut self, lo: usize, hi: usize) -> usize {
        lo + (self.next_u64() % (hi - lo + 1) as u64) as usize
    }
    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        let u1 = self.unit().max(1e-300);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}
