//! Deterministic randomness: a small sequential generator for scene layout and stateless
//! hashes for per-pixel and per-ray noise, so that results never depend on thread order.

/// SplitMix64's finaliser: a good 64-bit mixer.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hash of three words (seed, stream, counter).
#[inline]
pub fn hash3(a: u64, b: u64, c: u64) -> u64 {
    mix64(mix64(mix64(a ^ 0x9e37_79b9_7f4a_7c15).wrapping_add(b)).wrapping_add(c))
}

/// Uniform in [0, 1) from the top 24 bits of a hash.
#[inline]
pub fn unit(h: u64) -> f32 {
    (h >> 40) as f32 * (1.0 / 16_777_216.0)
}

/// Standard normal from one hash (Box–Muller on its two halves).
#[inline]
pub fn normal(h: u64) -> f32 {
    let u1 = ((h >> 40) as f32 + 0.5) * (1.0 / 16_777_216.0);
    let u2 = ((h & 0xff_ffff) as f32) * (1.0 / 16_777_216.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Approximately standard normal from one hash: the sum of four 16-bit uniforms
/// (Irwin–Hall), rescaled. Tails end at ±3.46σ; cheap enough for per-pixel noise.
#[inline]
pub fn fast_normal(h: u64) -> f32 {
    let s = (h & 0xffff) + ((h >> 16) & 0xffff) + ((h >> 32) & 0xffff) + (h >> 48);
    (s as f32 * (1.0 / 65536.0) - 2.0) * 1.732_050_8
}

/// Standard normal quantiles at 4096 evenly spaced probabilities, for noise that needs
/// only 12 random bits per sample.
pub struct NormalTable {
    table: Vec<f32>,
}

impl NormalTable {
    /// The process-wide table.
    pub fn get() -> &'static Self {
        static TABLE: std::sync::OnceLock<NormalTable> = std::sync::OnceLock::new();
        TABLE.get_or_init(Self::new)
    }

    fn new() -> Self {
        // Quantiles by bisection on the CDF (erf via its Abramowitz–Stegun approximation).
        let cdf = |x: f64| {
            let t = 1.0 / (1.0 + 0.327_591_1 * x.abs() / std::f64::consts::SQRT_2);
            let poly = t
                * (0.254_829_592
                    + t * (-0.284_496_736 + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
            let erf = 1.0 - poly * (-(x * x) / 2.0).exp();
            0.5 * (1.0 + erf.copysign(x))
        };
        let table = (0..4096)
            .map(|i| {
                let p = (i as f64 + 0.5) / 4096.0;
                let (mut lo, mut hi) = (-6.0f64, 6.0f64);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if cdf(mid) < p {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                (0.5 * (lo + hi)) as f32
            })
            .collect();
        Self { table }
    }

    /// A standard normal sample from the low 12 bits of `bits`.
    #[inline]
    pub fn sample(&self, bits: u64) -> f32 {
        self.table[(bits & 0xfff) as usize]
    }
}

/// Sequential generator (SplitMix64 stream) for scene generation and sampling.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// A generator for `seed`; different `stream`s give independent sequences from one seed.
    pub fn new(seed: u64, stream: u64) -> Self {
        Self { state: hash3(seed, stream, 0x5eed) }
    }

    /// The next 64 uniformly distributed bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix64(self.state)
    }

    /// Uniform in [0, 1).
    pub fn f32(&mut self) -> f32 {
        unit(self.next_u64())
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }

    /// Uniform integer in [0, n) (n > 0).
    pub fn below(&mut self, n: u64) -> u64 {
        // Lemire's multiply-shift; the tiny bias is irrelevant here.
        ((self.next_u64() as u128 * n as u128) >> 64) as u64
    }

    /// Uniform integer in [lo, hi); `lo` when `hi <= lo + 1`.
    pub fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + self.below((hi - lo).max(1) as u64) as i64
    }

    /// True with probability `p` (never for `p <= 0`, always for `p >= 1`).
    pub fn chance(&mut self, p: f32) -> bool {
        self.f32() < p
    }

    /// A standard normal sample (mean 0, standard deviation 1).
    pub fn normal(&mut self) -> f32 {
        normal(self.next_u64())
    }

    /// A uniformly chosen element of `items`, which must not be empty.
    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len() as u64) as usize]
    }

    /// Index drawn with the given (unnormalised) weights.
    pub fn weighted(&mut self, weights: &[f32]) -> usize {
        let total: f32 = weights.iter().sum();
        let mut x = self.f32() * total;
        for (i, w) in weights.iter().enumerate() {
            if x < *w {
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
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| Rng::new(1, 2).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(Rng::new(1, 2).next_u64(), Rng::new(1, 3).next_u64());
    }

    #[test]
    fn normal_has_unit_variance() {
        let n = 20_000;
        let xs: Vec<f32> = (0..n).map(|i| normal(hash3(7, 0, i))).collect();
        let mean = xs.iter().sum::<f32>() / n as f32;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / n as f32;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "{mean} {var}");
        let table = NormalTable::new();
        let xs: Vec<f32> = (0..n).map(|i| table.sample(hash3(7, 2, i))).collect();
        let mean = xs.iter().sum::<f32>() / n as f32;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / n as f32;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "{mean} {var}");
        let xs: Vec<f32> = (0..n).map(|i| fast_normal(hash3(7, 1, i))).collect();
        let mean = xs.iter().sum::<f32>() / n as f32;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / n as f32;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "{mean} {var}");
    }
}
