//! Procedural, tileable grey-level textures with mip-maps. One bank is built per process
//! (fixed seed, ~80 ms in release) and shared; scenes vary them per object through scale,
//! offset, rotation, colour pairs and a second detail layer.

use graft_dataset::rng::{hash3, unit};
use rayon::prelude::*;
use std::sync::OnceLock;

/// Texels along each side of level 0.
pub(crate) const TEX_SIZE: u32 = 1 << TEX_SHIFT;
const TEX_SHIFT: u32 = 8;
const TEX_SEED: u64 = 0x6772_6166_7454_6578;
/// Level-0 texel coordinates → level-k coordinates.
const LEVEL_SCALE: [f32; 9] = [1.0, 0.5, 0.25, 0.125, 0.0625, 0.031_25, 0.015_625, 0.007_812_5, 0.003_906_25];

/// The texture kinds in the bank (index = discriminant). Frequency content ranges from
/// nearly flat (`Smooth`) to texel-level grain, with strongly repetitive ones on purpose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, strum::VariantArray)]
pub(crate) enum Tex {
    /// Asphalt-like fine grain with stone speckles.
    Grain,
    /// Low-frequency stains and patches.
    Blotch,
    Bricks,
    /// A wall with a 2x2 grid of windows: repetitive.
    Windows,
    /// Horizontal clapboards.
    Siding,
    /// Square paving tiles with grout.
    Paving,
    /// High-contrast leafy blobs.
    Foliage,
    /// Almost uniform: textureless.
    Smooth,
    /// Anisotropic streaks (wood, brushed metal).
    Streaks,
    /// Large concrete panels with seams.
    Panels,
    /// A fine sinusoidal ridge pattern: repetitive high frequency.
    Corrugated,
    /// An 8x8 checkerboard.
    Checker,
    /// Blade-like anisotropic grain.
    Grass,
    /// Sky clouds.
    Clouds,
    /// Cellular cobblestones.
    Cobbles,
    /// Fine cellular gravel.
    Gravel,
}

impl Tex {
    /// Every kind, in discriminant order.
    pub(crate) const ALL: &'static [Tex] = <Self as strum::VariantArray>::VARIANTS;
}

/// A square power-of-two texture and its mip chain, values in [0, 1] (floats: measured a
/// little faster than bytes, whose conversions cost more than their cache savings).
#[derive(Debug, Clone)]
pub(crate) struct Texture {
    levels: Vec<Vec<f32>>,
    mean: f32,
}

impl Texture {
    fn from_fn(f: impl Fn(f32, f32) -> f32 + Sync) -> Self {
        let n = TEX_SIZE as usize;
        let mut base = vec![0f32; n * n];
        base.par_chunks_mut(n).enumerate().for_each(|(j, row)| {
            for (i, out) in row.iter_mut().enumerate() {
                let (x, y) = ((i as f32 + 0.5) / n as f32, (j as f32 + 0.5) / n as f32);
                *out = f(x, y).clamp(0.0, 1.0);
            }
        });
        let mut levels = vec![base];
        let mut size = n;
        while size > 1 {
            let prev = levels.last().expect("starts with one level");
            let half = size / 2;
            let mut next = vec![0f32; half * half];
            for y in 0..half {
                for x in 0..half {
                    let at = |dx: usize, dy: usize| prev[(2 * y + dy) * size + 2 * x + dx];
                    next[y * half + x] = 0.25 * (at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1));
                }
            }
            levels.push(next);
            size = half;
        }
        let mean = levels.last().expect("starts with one level")[0];
        Self { levels, mean }
    }

    /// Trilinear sample at level-0 texel coordinates `(u, v)` (wrapping) and level of detail
    /// `lod` (log2 of texels per pixel).
    #[inline]
    pub(crate) fn sample(&self, u: f32, v: f32, lod: f32) -> f32 {
        let lod = lod.clamp(0.0, TEX_SHIFT as f32);
        let l0 = fast_floor(lod) as usize;
        let frac = lod - l0 as f32;
        // Near whole levels one fetch does: the 10% blend step is invisible.
        if frac < 0.1 || l0 >= TEX_SHIFT as usize {
            return self.bilinear(l0, u, v);
        }
        if frac > 0.9 {
            return self.bilinear(l0 + 1, u, v);
        }
        let a = self.bilinear(l0, u, v);
        let b = self.bilinear(l0 + 1, u, v);
        a + (b - a) * frac
    }

    /// Bilinear sample at the nearest mip level (cheaper; for low-contrast layers whose
    /// level transitions cannot be seen).
    #[inline]
    pub(crate) fn sample_nearest_level(&self, u: f32, v: f32, lod: f32) -> f32 {
        let level = fast_round(lod.clamp(0.0, TEX_SHIFT as f32)) as usize;
        self.bilinear(level, u, v)
    }

    #[inline]
    fn bilinear(&self, level: usize, u: f32, v: f32) -> f32 {
        let shift = TEX_SHIFT - level as u32;
        let mask = (1i32 << shift) - 1;
        let (x, y) = (u * LEVEL_SCALE[level] - 0.5, v * LEVEL_SCALE[level] - 0.5);
        let (ix, iy) = (fast_floor(x), fast_floor(y));
        let (fx, fy) = (x - ix as f32, y - iy as f32);
        let (x0, x1) = (ix & mask, (ix + 1) & mask);
        let (r0, r1) = ((iy & mask) << shift, ((iy + 1) & mask) << shift);
        let data = &self.levels[level];
        let at = |i: i32| data[i as usize];
        let (a, b) = (at(r0 | x0), at(r0 | x1));
        let (c, d) = (at(r1 | x0), at(r1 | x1));
        let top = a + (b - a) * fx;
        let bottom = c + (d - c) * fx;
        top + (bottom - top) * fy
    }

    /// Mean value (the 1x1 mip level).
    pub(crate) fn mean(&self) -> f32 {
        self.mean
    }
}

/// The process-wide texture bank, indexed by [`Tex`].
pub(crate) fn bank() -> &'static [Texture] {
    static BANK: OnceLock<Vec<Texture>> = OnceLock::new();
    BANK.get_or_init(|| Tex::ALL.par_iter().map(|&t| Texture::from_fn(|x, y| texel(t, x, y))).collect())
}

/// `floor` as an integer for |x| < 2²², without a libm call or a saturating conversion:
/// adding 1.5·2²³ leaves round(x) in the low mantissa bits. Texel coordinates in this world
/// stay below ~2¹⁸.
#[inline]
pub(crate) fn fast_floor(x: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0;
    let r = ((x + MAGIC).to_bits() as i32) - (MAGIC.to_bits() as i32);
    r - ((r as f32) > x) as i32
}

/// `round(x)` (ties to even) for |x| < 2²², by the same trick as [`fast_floor`].
#[inline]
pub(crate) fn fast_round(x: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0;
    ((x + MAGIC).to_bits() as i32) - (MAGIC.to_bits() as i32)
}

/// log2 to about ±0.01, from the float's exponent and a quadratic in its mantissa: plenty
/// for choosing a mip level.
#[inline]
pub(crate) fn fast_log2(x: f32) -> f32 {
    let bits = x.max(1e-30).to_bits();
    // The quadratic approximates log2(m) + 1 for the mantissa m in [1, 2).
    let e = ((bits >> 23) & 0xff) as i32 - 128;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    e as f32 + (-0.344_848_43 * m + 2.024_665_8) * m - 0.674_877_6
}

fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Tileable value noise in [0, 1] with `px` × `py` lattice cells over the unit square.
fn value_noise(seed: u64, x: f32, y: f32, px: u32, py: u32) -> f32 {
    let (gx, gy) = (x * px as f32, y * py as f32);
    let (ix, iy) = (gx.floor() as i64, gy.floor() as i64);
    let (fx, fy) = (gx - ix as f32, gy - iy as f32);
    let fade = |t: f32| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (sx, sy) = (fade(fx), fade(fy));
    let at = |i: i64, j: i64| {
        let (i, j) = (i.rem_euclid(px as i64) as u64, j.rem_euclid(py as i64) as u64);
        unit(hash3(seed, i, j))
    };
    let top = at(ix, iy) + (at(ix + 1, iy) - at(ix, iy)) * sx;
    let bottom = at(ix, iy + 1) + (at(ix + 1, iy + 1) - at(ix, iy + 1)) * sx;
    top + (bottom - top) * sy
}

/// Fractal sum of value noise, normalised to [0, 1].
fn fbm(seed: u64, x: f32, y: f32, base: (u32, u32), octaves: u32, gain: f32) -> f32 {
    let (mut sum, mut amp, mut norm) = (0.0, 1.0, 0.0);
    for o in 0..octaves {
        sum += amp * value_noise(seed + o as u64 * 7919, x, y, base.0 << o, base.1 << o);
        norm += amp;
        amp *= gain;
    }
    sum / norm
}

/// Stretches fbm (which concentrates near 0.5) to use the full range.
fn contrast(v: f32, k: f32) -> f32 {
    0.5 + (v - 0.5) * k
}

/// Distances to the nearest and second-nearest jittered feature point on an `n`×`n` grid,
/// and the id of the nearest cell.
fn cellular(seed: u64, x: f32, y: f32, n: u32) -> (f32, f32, u64) {
    let (gx, gy) = (x * n as f32, y * n as f32);
    let (cx, cy) = (gx.floor() as i64, gy.floor() as i64);
    let (mut d1, mut d2, mut id) = (f32::MAX, f32::MAX, 0);
    for j in -1..=1 {
        for i in -1..=1 {
            let (ci, cj) = (cx + i, cy + j);
            let (wi, wj) = (ci.rem_euclid(n as i64) as u64, cj.rem_euclid(n as i64) as u64);
            let h = hash3(seed, wi, wj);
            let (px, py) =
                (ci as f32 + 0.15 + 0.7 * unit(h), cj as f32 + 0.15 + 0.7 * unit(h.rotate_left(24)));
            let d = ((px - gx).powi(2) + (py - gy).powi(2)).sqrt();
            if d < d1 {
                d2 = d1;
                d1 = d;
                id = h;
            } else if d < d2 {
                d2 = d;
            }
        }
    }
    (d1, d2, id)
}

fn texel(kind: Tex, x: f32, y: f32) -> f32 {
    let s = TEX_SEED + kind as u64 * 1_000_003;
    let texel_hash = |salt: u64| unit(hash3(s ^ salt, (x * 4096.0) as u64, (y * 4096.0) as u64));
    match kind {
        Tex::Grain => {
            let g = contrast(fbm(s, x, y, (32, 32), 3, 0.6), 2.2);
            let speck = texel_hash(1);
            let stone = if speck < 0.04 {
                0.35
            } else if speck > 0.97 {
                -0.3
            } else {
                0.0
            };
            0.15 + 0.6 * g + stone + 0.15 * (texel_hash(2) - 0.5)
        }
        Tex::Blotch => contrast(fbm(s, x, y, (4, 4), 5, 0.55), 2.2),
        Tex::Bricks => {
            let (rows, per_row) = (8.0, 4.0);
            let r = (y * rows).floor();
            let shift = if r as i64 % 2 == 0 { 0.0 } else { 0.5 };
            let bx = x * per_row + shift;
            let (fx, fy) = (bx - bx.floor(), y * rows - r);
            let brick_id = ((bx.floor() as i64).rem_euclid(per_row as i64) as u64, r as u64);
            let mortar = !(0.04..=0.96).contains(&fx) || !(0.08..=0.92).contains(&fy);
            if mortar {
                0.8 + 0.1 * texel_hash(3)
            } else {
                let tone = unit(hash3(s, brick_id.0, brick_id.1));
                0.25 + 0.35 * tone + 0.25 * fbm(s + 1, x, y, (64, 64), 2, 0.5)
            }
        }
        Tex::Windows => {
            let (cx, cy) = ((x * 2.0).fract(), (y * 2.0).fract());
            let wall = 0.6 + 0.15 * fbm(s, x, y, (16, 16), 3, 0.5);
            let inside = (0.25..0.75).contains(&cx) && (0.2..0.8).contains(&cy);
            let frame = (0.22..0.78).contains(&cx) && (0.17..0.83).contains(&cy);
            if inside {
                let cell = ((x * 2.0) as u64, (y * 2.0) as u64);
                let lit = unit(hash3(s, cell.0, cell.1));
                let mullion = (cx - 0.5).abs() < 0.012;
                if mullion {
                    0.85
                } else {
                    0.08 + 0.2 * lit + 0.15 * (cy - 0.2) + 0.1 * fbm(s + 2, x, y, (8, 8), 2, 0.5)
                }
            } else if frame {
                0.92
            } else {
                wall
            }
        }
        Tex::Siding => {
            let b = (y * 16.0).fract();
            0.4 + 0.35 * b + 0.15 * fbm(s, x, y, (2, 64), 3, 0.5)
        }
        Tex::Paving => {
            let (fx, fy) = ((x * 4.0).fract(), (y * 4.0).fract());
            if fx < 0.03 || fy < 0.03 {
                0.2
            } else {
                let id = unit(hash3(s, (x * 4.0) as u64, (y * 4.0) as u64));
                0.4 + 0.25 * id + 0.25 * (fbm(s + 1, x, y, (64, 64), 2, 0.5) - 0.5)
            }
        }
        Tex::Foliage => {
            let f = fbm(s, x, y, (16, 16), 4, 0.55);
            0.1 + 0.65 * smoothstep(0.42, 0.58, f) + 0.2 * (texel_hash(4) - 0.5)
        }
        Tex::Smooth => 0.5 + 0.12 * (fbm(s, x, y, (2, 2), 3, 0.5) - 0.5),
        Tex::Streaks => contrast(fbm(s, x, y, (2, 64), 4, 0.5), 2.0),
        Tex::Panels => {
            let (fx, fy) = ((x * 2.0).fract(), (y * 2.0).fract());
            if fx < 0.01 || fy < 0.01 {
                0.25
            } else {
                let id = unit(hash3(s, (x * 2.0) as u64, (y * 2.0) as u64));
                0.5 + 0.1 * id + 0.3 * (fbm(s + 1, x, y, (8, 8), 4, 0.5) - 0.5)
            }
        }
        Tex::Corrugated => 0.5 + 0.4 * (std::f32::consts::TAU * 32.0 * x).sin(),
        Tex::Checker => {
            let c = ((x * 8.0) as u32 + (y * 8.0) as u32) % 2;
            0.2 + 0.6 * c as f32 + 0.05 * (texel_hash(5) - 0.5)
        }
        Tex::Grass => {
            let blades = contrast(fbm(s, x, y, (64, 8), 3, 0.6), 2.5);
            0.5 * blades + 0.4 * fbm(s + 1, x, y, (4, 4), 3, 0.5)
        }
        Tex::Clouds => smoothstep(0.42, 0.78, fbm(s, x, y, (4, 4), 6, 0.55)),
        Tex::Cobbles => {
            let (d1, d2, id) = cellular(s, x, y, 12);
            0.15 + 0.35 * smoothstep(0.0, 0.25, d2 - d1) + 0.3 * unit(id) - 0.2 * d1
        }
        Tex::Gravel => {
            let (d1, _, id) = cellular(s, x, y, 48);
            0.3 + 0.5 * unit(id) - 0.3 * d1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_math_is_accurate() {
        for i in 0..1500 {
            let x = 1e-3 * 1.01f32.powi(i);
            assert!((fast_log2(x) - x.log2()).abs() < 0.011, "log2 {x}");
            assert_eq!(fast_floor(x * 37.0 - 500.0), (x * 37.0 - 500.0).floor() as i32, "floor {x}");
            assert_eq!(fast_round(x * 3.0), (x * 3.0).round_ties_even() as i32, "round {x}");
        }
        assert_eq!(fast_floor(-0.5), -1);
        assert_eq!(fast_floor(3.0), 3);
    }

    #[test]
    fn bank_is_deterministic_tileable_and_varied() {
        let b = bank();
        assert_eq!(b.len(), Tex::ALL.len());
        for (t, tex) in Tex::ALL.iter().zip(b) {
            let m = tex.mean();
            assert!((0.05..0.95).contains(&m), "{t:?} mean {m}");
            // Wraps: one period away gives the same value.
            let a = tex.sample(10.3, 77.7, 0.0);
            assert!((a - tex.sample(10.3 + TEX_SIZE as f32, 77.7 - TEX_SIZE as f32, 0.0)).abs() < 1e-4);
        }
        let var = |t: Tex| {
            let tex = &b[t as usize];
            let xs: Vec<f32> =
                (0..4096).map(|i| tex.sample((i % 64) as f32 * 4.0, (i / 64) as f32 * 4.0, 0.0)).collect();
            let m = xs.iter().sum::<f32>() / xs.len() as f32;
            xs.iter().map(|x| (x - m).powi(2)).sum::<f32>() / xs.len() as f32
        };
        assert!(var(Tex::Smooth) < 0.25 * var(Tex::Grain), "textureless must be much flatter than grain");
        assert!(var(Tex::Checker) > var(Tex::Smooth) * 10.0);
    }
}
