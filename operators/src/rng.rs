//! The xorshift64 generator (Marsaglia's 13/7/17 triple) that the kernels' seeded choices
//! (RANSAC draws, tour kicks, coverage samples) and the tests use: small, fast, and the same
//! sequence on every platform.

/// A xorshift64 state (never zero).
#[derive(Debug, Clone)]
pub struct XorShift(u64);

impl XorShift {
    /// The generator started at `seed` (zero is replaced by 1: a zero state stays zero).
    pub fn new(seed: u64) -> XorShift {
        XorShift(if seed == 0 { 1 } else { seed })
    }

    /// The next 64 bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// Uniform in [0, 1), from the top 53 bits.
    #[inline]
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// In 0..m (m > 0), by the remainder.
    #[inline]
    pub fn below(&mut self, m: usize) -> usize {
        (self.next_u64() % m as u64) as usize
    }
}
