//! The fixed census matching term, looked up beside the learned correlation:
//! models/graft_models/fine.py (`census_codes`, `fine_disparity`, `fine_lookup`), ported so
//! that every value is bit for bit what PyTorch computes (CONTRACT.md, "Fine matching terms").
//!
//! Once per frame, from the encoder's padded RGB inputs (0..255): the grey image is the sum of
//! R, G, B pooled over `stride × stride` frame pixels (integers: exact), and each fine pixel's
//! code has one bit per neighbour of its `window × window` square, in row-major order without
//! the centre, set when the neighbour is brighter (edges replicated). Per iteration, every fine
//! pixel `(y, x)` takes the GRU cell's disparity in fine pixels, `d = cells · D[y/cells, x/cells]`,
//! and for `k = -r..=r` samples `S(i) = 1 - 2 · popcount(cL(y, x) ^ cR(y, i)) / nbits` at
//! `p = x - d + k`, linearly between `floor(p)` and `floor(p) + 1` (0 outside the row). The taps
//! are folded onto the GRU grid by space-to-depth: channel `k · cells² + (y % cells) · cells +
//! x % cells` at `(y / cells, x / cells)`, after the pyramid's channels.

use super::helper::{join_on, PixelHelper};
use super::model::CensusSpec;

/// Codes fit one u32: windows up to 5 × 5 (24 bits).
pub const MAX_WINDOW: usize = 5;

/// One census term's codes for the prepared frame size, and its lookup.
#[derive(Debug, Clone)]
pub struct CensusTerm {
    spec: CensusSpec,
    /// The fine grid: the padded frame divided by `stride`.
    width: usize,
    height: usize,
    /// The grey images with `window / 2` replicated pixels around them (scratch, one per
    /// image so that both can be coded at once).
    grey: [Vec<f32>; 2],
    left: Vec<u32>,
    right: Vec<u32>,
    /// The factor the image planes it codes are already pooled by (the engine's pool,
    /// `input.downscale_by = "engine"`; 1: the padded frame itself).
    planes_pooled_by: usize,
}

impl CensusTerm {
    /// Buffers for a padded frame of `height × width` (multiples of the term's stride × cells,
    /// which the model's pad multiple guarantees) whose image planes come pooled by
    /// `planes_pooled_by` (a divisor of the stride). The codes are the same either way: the
    /// grey sums of a pooled plane are the frame's divided by a power of two, exactly.
    pub fn new(spec: CensusSpec, height: usize, width: usize, planes_pooled_by: usize) -> Self {
        assert!(
            planes_pooled_by > 0 && spec.stride.is_multiple_of(planes_pooled_by),
            "planes pooled by {planes_pooled_by} for a census stride of {}",
            spec.stride
        );
        let (w, h) = (width / spec.stride, height / spec.stride);
        let r = spec.window / 2;
        Self {
            spec,
            width: w,
            height: h,
            grey: [vec![0.0; (w + 2 * r) * (h + 2 * r)], vec![0.0; (w + 2 * r) * (h + 2 * r)]],
            left: vec![0; w * h],
            right: vec![0; w * h],
            planes_pooled_by,
        }
    }

    /// Taps this term adds per GRU cell (`(2r + 1) · cells²`).
    pub fn channels(&self) -> usize {
        self.spec.channels()
    }

    /// Both images' codes from the encoder's image inputs (`[3, H, W]` planes each, 0..255,
    /// or pooled by `planes_pooled_by`), the right image's on `helper`'s thread when there is one.
    pub fn compute_codes(&mut self, left_rgb: &[f32], right_rgb: &[f32], helper: Option<&PixelHelper>) {
        let stride = self.spec.stride / self.planes_pooled_by;
        let width = self.width * stride;
        let (window, w, h) = (self.spec.window, self.width, self.height);
        let code = |rgb: &[f32], grey: &mut Vec<f32>, codes: &mut Vec<u32>| {
            pooled_grey(rgb, width, stride, window / 2, w, h, grey);
            census(grey, window, w, h, codes);
        };
        let [grey_left, grey_right] = &mut self.grey;
        let (left, right) = (&mut self.left, &mut self.right);
        join_on(helper, || code(left_rgb, grey_left, left), || code(right_rgb, grey_right, right));
    }

    /// The left and right codes (`[H / stride, W / stride]`, row-major; tests).
    pub fn codes(&self) -> (&[u32], &[u32]) {
        (&self.left, &self.right)
    }

    /// The term's taps for the GRU-grid disparity `disparity` (`[hc, wc]`, GRU-grid pixels)
    /// into `out` (`[channels, hc, wc]`, overwritten).
    pub fn lookup(&self, disparity: &[f32], hc: usize, wc: usize, out: &mut [f32]) {
        assert_eq!(
            (hc * self.spec.cells, wc * self.spec.cells),
            (self.height, self.width),
            "GRU grid x cells is the fine grid"
        );
        assert_eq!(disparity.len(), hc * wc);
        assert_eq!(out.len(), self.channels() * hc * wc);
        let rows = Rows { spec: &self.spec, left: &self.left, right: &self.right, disparity, wc };
        // census2 in AVX2 where the CPU has it; the two probed shapes monomorphised
        // otherwise; any other shape takes the plain loop. All give the same bits.
        match (self.spec.radius, self.spec.cells) {
            #[cfg(target_arch = "x86_64")]
            (2, 8) if crate::simd::avx2() => avx2::lookup_r2_cells8(&rows, out),
            (2, 8) => lookup_cells::<5, 8, 8, 15>(&rows, out),
            (3, 4) => lookup_cells::<7, 10, 4, 13>(&rows, out),
            _ => lookup_plain(&rows, out),
        }
    }
}

/// What the lookups read.
struct Rows<'a> {
    spec: &'a CensusSpec,
    left: &'a [u32],
    right: &'a [u32],
    disparity: &'a [f32],
    wc: usize,
}

crate::simd::multiversioned! {
/// [`CensusTerm::lookup`], one GRU cell row (`CELLS` fine pixels sharing its disparity) at a
/// time, for `TAPS = 2r + 1` taps, `SCORES = TAPS + 3`, `WIN = CELLS + SCORES - 1`.
///
/// Tap k of fine pixel b samples at `p = fl(fl(x_b - d) + (k - r))`, rounded as PyTorch
/// rounds it. Rounding to nearest can lift a floor across an integer but never lower it, so
/// `floor(p)` is `floor(fl(x_0 - d) - r) + b + k` give or take one: the scores against the
/// `WIN` right codes from one before that hold every pair a tap can need, picked from without
/// a branch. The portable twin of [`avx2`] (the compiler keeps it scalar: ~2.3 ms per census2
/// step vs 1.0 ms); `floor` is one instruction from SSE4.1 on and `count_ones` one `popcnt`,
/// hence the dispatch.
fn lookup_cells<const TAPS: usize, const SCORES: usize, const CELLS: usize, const WIN: usize>(
    rows: &Rows<'_>,
    out: &mut [f32],
) {
    let CensusSpec { radius, window, cells, .. } = *rows.spec;
    assert_eq!((2 * radius + 1, cells, SCORES, WIN), (TAPS, CELLS, TAPS + 3, CELLS + TAPS + 2));
    let wc = rows.wc;
    let hc = rows.disparity.len() / wc;
    let (w, plane) = (wc * CELLS, hc * wc);
    let nbits = (window * window - 1) as i32;
    let scale = 1.0 / nbits as f32;
    let (radius, cells_f) = (radius as f32, CELLS as f32);
    for y in 0..hc * CELLS {
        let (cy, a) = (y / CELLS, y % CELLS);
        let (left, right) = (&rows.left[y * w..(y + 1) * w], &rows.right[y * w..(y + 1) * w]);
        let disparity = &rows.disparity[cy * wc..(cy + 1) * wc];
        for (cx, &d) in disparity.iter().enumerate() {
            let x0 = cx * CELLS;
            let mut base = [0.0f32; CELLS];
            for (b, v) in base.iter_mut().enumerate() {
                *v = (x0 + b) as f32 - d * cells_f;
            }
            let first = (base[0] - radius).floor();
            let below = (first as i32).saturating_sub(1);
            // Right codes from `below` on, and whether each is inside the row (the read is
            // clamped inside).
            let (mut window, mut inside) = ([0u32; WIN], [false; WIN]);
            for m in 0..WIN {
                let i = below.saturating_add(m as i32);
                window[m] = right[(i.max(0) as usize).min(w - 1)];
                inside[m] = i >= 0 && (i as usize) < w;
            }
            // scores[j][b] = S(below + b + j).
            let mut scores = [[0.0f32; CELLS]; SCORES];
            for (j, row) in scores.iter_mut().enumerate() {
                for b in 0..CELLS {
                    let ones = (left[x0 + b] ^ window[b + j]).count_ones() as i32;
                    let s = (nbits - 2 * ones) as f32 * scale;
                    row[b] = if inside[b + j] { s } else { 0.0 };
                }
            }
            for k in 0..TAPS {
                let mut tap = [0.0f32; CELLS];
                for (b, t) in tap.iter_mut().enumerate() {
                    let p = base[b] + (k as f32 - radius);
                    let floor = p.floor();
                    let frac = p - floor;
                    // -1, 0 or 1 (anything else only for a non-finite or huge disparity, whose
                    // taps are garbage either way).
                    let shift = floor - first - (b + k) as f32;
                    let (s0, s1) = if shift < -0.5 {
                        (scores[k][b], scores[k + 1][b])
                    } else if shift > 0.5 {
                        (scores[k + 2][b], scores[k + 3][b])
                    } else {
                        (scores[k + 1][b], scores[k + 2][b])
                    };
                    *t = (1.0 - frac) * s0 + frac * s1;
                }
                let at = (k * CELLS * CELLS + a * CELLS) * plane + cy * wc + cx;
                for (b, &t) in tap.iter().enumerate() {
                    out[at + b * plane] = t;
                }
            }
        }
    }
}
}

/// [`lookup_cells`] for radius 2 and 8 cells (census2) in AVX2: one GRU cell row (8 fine
/// pixels) per vector, bit for bit the same arithmetic (no FMA, floor as `roundps`).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)] // AVX2 loads and stores of fixed-size arrays; callers check the feature
mod avx2 {
    use super::{CensusSpec, Rows};
    use std::arch::x86_64::*;

    const CELLS: usize = 8;
    const TAPS: usize = 5;
    const SCORES: usize = TAPS + 3;
    const WIN: usize = CELLS + SCORES - 1;

    /// Popcount of each 32-bit lane: nibble table lookups, bytes summed per lane.
    #[target_feature(enable = "avx2")]
    fn popcount_epi32(v: __m256i) -> __m256i {
        let table = _mm256_setr_epi8(
            0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4, 0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4,
        );
        let nibble = _mm256_set1_epi8(0x0f);
        let low = _mm256_shuffle_epi8(table, _mm256_and_si256(v, nibble));
        let high = _mm256_shuffle_epi8(table, _mm256_and_si256(_mm256_srli_epi16::<4>(v), nibble));
        let bytes = _mm256_add_epi8(low, high);
        _mm256_madd_epi16(_mm256_maddubs_epi16(bytes, _mm256_set1_epi8(1)), _mm256_set1_epi16(1))
    }

    #[target_feature(enable = "avx2")]
    fn load_u32(values: &[u32; CELLS]) -> __m256i {
        // SAFETY: `values` is 8 initialised u32, the 32 bytes an unaligned load reads.
        unsafe { _mm256_loadu_si256(values.as_ptr().cast()) }
    }

    #[target_feature(enable = "avx2")]
    fn store_f32(v: __m256) -> [f32; CELLS] {
        let mut out = [0.0f32; CELLS];
        // SAFETY: `out` is 8 f32, the 32 bytes an unaligned store writes.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), v) };
        out
    }

    /// # Panics
    /// If the CPU lacks AVX2 (callers check), or on the shape asserts of the scalar twin.
    pub(super) fn lookup_r2_cells8(rows: &Rows<'_>, out: &mut [f32]) {
        assert!(crate::simd::avx2());
        // SAFETY: AVX2 is present (checked above); the function has no other precondition.
        unsafe { lookup(rows, out) }
    }

    #[target_feature(enable = "avx2")]
    fn lookup(rows: &Rows<'_>, out: &mut [f32]) {
        let CensusSpec { radius, window, cells, .. } = *rows.spec;
        assert_eq!((2 * radius + 1, cells), (TAPS, CELLS));
        let wc = rows.wc;
        let hc = rows.disparity.len() / wc;
        let (w, plane) = (wc * CELLS, hc * wc);
        let nbits = (window * window - 1) as i32;
        let (radius, scale) = (radius as f32, 1.0 / nbits as f32);
        let lane = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let (one, half) = (_mm256_set1_ps(1.0), _mm256_set1_ps(0.5));
        for y in 0..hc * CELLS {
            let (cy, a) = (y / CELLS, y % CELLS);
            let (left, right) = (&rows.left[y * w..(y + 1) * w], &rows.right[y * w..(y + 1) * w]);
            let disparity = &rows.disparity[cy * wc..(cy + 1) * wc];
            for (cx, &d) in disparity.iter().enumerate() {
                let x0 = cx * CELLS;
                let mut codes = [0u32; CELLS];
                codes.copy_from_slice(&left[x0..x0 + CELLS]);
                let codes = load_u32(&codes);
                // x_b - 8d, as the scalar (x0 + b is exact in f32).
                let base =
                    _mm256_sub_ps(_mm256_add_ps(_mm256_set1_ps(x0 as f32), lane), _mm256_set1_ps(d * 8.0));
                let first = ((x0 as f32 - d * 8.0) - radius).floor();
                let below = (first as i32).saturating_sub(1);
                // The WIN right codes from `below` on: straight from the row when all are
                // inside it (nearly always), else clamped reads with an inside mask.
                let (mut window, mut inside) = ([0u32; WIN + 1], [u32::MAX; WIN + 1]);
                let start = usize::try_from(below).ok().filter(|&s| s + WIN <= w);
                match start {
                    Some(s) => window[..WIN].copy_from_slice(&right[s..s + WIN]),
                    None => {
                        for m in 0..WIN {
                            let i = below.saturating_add(m as i32);
                            window[m] = right[(i.max(0) as usize).min(w - 1)];
                            inside[m] = if i >= 0 && (i as usize) < w { u32::MAX } else { 0 };
                        }
                    }
                }
                let mut scores = [_mm256_setzero_ps(); SCORES];
                for (j, score) in scores.iter_mut().enumerate() {
                    let other = load_u32(window[j..j + CELLS].try_into().expect("8 codes"));
                    let mask = load_u32(inside[j..j + CELLS].try_into().expect("8 flags"));
                    let ones = popcount_epi32(_mm256_xor_si256(codes, other));
                    let count = _mm256_sub_epi32(_mm256_set1_epi32(nbits), _mm256_add_epi32(ones, ones));
                    let s = _mm256_mul_ps(_mm256_cvtepi32_ps(count), _mm256_set1_ps(scale));
                    *score = _mm256_and_ps(s, _mm256_castsi256_ps(mask));
                }
                for k in 0..TAPS {
                    let p = _mm256_add_ps(base, _mm256_set1_ps(k as f32 - radius));
                    let floor = _mm256_floor_ps(p);
                    let frac = _mm256_sub_ps(p, floor);
                    let expected = _mm256_add_ps(lane, _mm256_set1_ps(k as f32));
                    let shift = _mm256_sub_ps(_mm256_sub_ps(floor, _mm256_set1_ps(first)), expected);
                    let low = _mm256_cmp_ps::<_CMP_LT_OQ>(shift, _mm256_set1_ps(-0.5));
                    let high = _mm256_cmp_ps::<_CMP_GT_OQ>(shift, half);
                    let pick = |m: usize| {
                        let middle = _mm256_blendv_ps(scores[m + 1], scores[m], low);
                        _mm256_blendv_ps(middle, scores[m + 2], high)
                    };
                    let tap = _mm256_add_ps(
                        _mm256_mul_ps(_mm256_sub_ps(one, frac), pick(k)),
                        _mm256_mul_ps(frac, pick(k + 1)),
                    );
                    let at = (k * CELLS * CELLS + a * CELLS) * plane + cy * wc + cx;
                    for (b, t) in store_f32(tap).into_iter().enumerate() {
                        out[at + b * plane] = t;
                    }
                }
            }
        }
    }
}

/// [`CensusTerm::lookup`] as the definition reads, for any radius and cell count.
fn lookup_plain(rows: &Rows<'_>, out: &mut [f32]) {
    let CensusSpec { radius, window, cells, .. } = *rows.spec;
    let wc = rows.wc;
    let hc = rows.disparity.len() / wc;
    let (w, plane) = (wc * cells, hc * wc);
    let nbits = (window * window - 1) as i32;
    let scale = 1.0 / nbits as f32;
    for y in 0..hc * cells {
        let (cy, a) = (y / cells, y % cells);
        let (left, right) = (&rows.left[y * w..(y + 1) * w], &rows.right[y * w..(y + 1) * w]);
        let score = |code: u32, i: f32| -> f32 {
            if i >= 0.0 && i < w as f32 {
                (nbits - 2 * (code ^ right[i as usize]).count_ones() as i32) as f32 * scale
            } else {
                0.0
            }
        };
        for (x, &code) in left.iter().enumerate() {
            let (cx, b) = (x / cells, x % cells);
            let base = x as f32 - rows.disparity[cy * wc + cx] * cells as f32;
            for k in 0..2 * radius + 1 {
                let p = base + (k as f32 - radius as f32);
                let floor = p.floor();
                let frac = p - floor;
                out[(k * cells * cells + a * cells + b) * plane + cy * wc + cx] =
                    (1.0 - frac) * score(code, floor) + frac * score(code, floor + 1.0);
            }
        }
    }
}

/// The largest search radius a model may ask for (model.json is checked against it).
pub const MAX_SEARCH_RADIUS: usize = 8;

crate::simd::multiversioned! {
/// Sum of R, G, B over `stride × stride` blocks of `[3, H, W]` planes into the interior of
/// `grey` (`(w + 2m) × (h + 2m)`), then `m` replicated pixels around it.
fn pooled_grey(rgb: &[f32], width: usize, stride: usize, m: usize, w: usize, h: usize, grey: &mut [f32]) {
    let plane = rgb.len() / 3;
    let gw = w + 2 * m;
    assert_eq!(grey.len(), gw * (h + 2 * m));
    assert_eq!(plane, w * stride * h * stride);
    let (red, rest) = rgb.split_at(plane);
    let (green, blue) = rest.split_at(plane);
    for y in 0..h {
        let row = &mut grey[(y + m) * gw + m..][..w];
        row.fill(0.0);
        for dy in 0..stride {
            let at = (y * stride + dy) * width;
            for channel in [red, green, blue] {
                let src = &channel[at..at + width];
                if stride == 2 {
                    for (g, pair) in row.iter_mut().zip(src.chunks_exact(2)) {
                        *g += pair[0] + pair[1];
                    }
                } else {
                    for (g, block) in row.iter_mut().zip(src.chunks_exact(stride)) {
                        *g += block.iter().sum::<f32>();
                    }
                }
            }
        }
    }
    // Replicate the edges: columns first, then whole rows.
    for y in m..m + h {
        let row = &mut grey[y * gw..(y + 1) * gw];
        let (first, last) = (row[m], row[m + w - 1]);
        row[..m].fill(first);
        row[m + w..].fill(last);
    }
    for y in 0..m {
        grey.copy_within(m * gw..(m + 1) * gw, y * gw);
        grey.copy_within((m + h - 1) * gw..(m + h) * gw, (m + h + y) * gw);
    }
}
}

crate::simd::multiversioned! {
/// Census codes of the padded grey image (`m = window / 2` pixels of margin).
fn census(grey: &[f32], window: usize, w: usize, h: usize, codes: &mut [u32]) {
    let m = window / 2;
    let gw = w + 2 * m;
    assert_eq!(codes.len(), w * h);
    for y in 0..h {
        let out = &mut codes[y * w..(y + 1) * w];
        out.fill(0);
        let centre = &grey[(y + m) * gw + m..][..w];
        let mut bit = 0;
        for dy in 0..window {
            for dx in 0..window {
                if dy == m && dx == m {
                    continue;
                }
                let neighbour = &grey[(y + dy) * gw + dx..][..w];
                for ((c, &n), &v) in out.iter_mut().zip(neighbour).zip(centre) {
                    *c |= u32::from(n > v) << bit;
                }
                bit += 1;
            }
        }
    }
}
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(stride: usize, radius: usize, cells: usize) -> CensusSpec {
        CensusSpec { stride, radius, window: 5, cells }
    }

    /// The definition, pixel by pixel.
    fn reference_codes(rgb: &[f32], width: usize, height: usize, stride: usize) -> Vec<u32> {
        let plane = width * height;
        let (w, h) = (width / stride, height / stride);
        let grey = |x: isize, y: isize| -> f32 {
            let (x, y) = (x.clamp(0, w as isize - 1) as usize, y.clamp(0, h as isize - 1) as usize);
            let mut sum = 0.0;
            for c in 0..3 {
                for dy in 0..stride {
                    for dx in 0..stride {
                        sum += rgb[c * plane + (y * stride + dy) * width + x * stride + dx];
                    }
                }
            }
            sum
        };
        let mut codes = vec![0; w * h];
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut bit = 0;
                for dy in -2..=2 {
                    for dx in -2..=2 {
                        if (dy, dx) != (0, 0) {
                            if grey(x + dx, y + dy) > grey(x, y) {
                                codes[y as usize * w + x as usize] |= 1 << bit;
                            }
                            bit += 1;
                        }
                    }
                }
            }
        }
        codes
    }

    fn image(width: usize, height: usize, seed: usize) -> Vec<f32> {
        (0..3 * width * height).map(|i| ((i * 37 + seed * 11) % 251 % 7) as f32 * 40.0).collect()
    }

    #[test]
    fn codes_follow_the_pixelwise_definition() {
        let (width, height) = (48, 32);
        for stride in [1, 2, 4] {
            let mut term = CensusTerm::new(spec(stride, 2, 16 / stride), height, width, 1);
            let (l, r) = (image(width, height, 1), image(width, height, 2));
            term.compute_codes(&l, &r, None);
            assert_eq!(term.codes().0, reference_codes(&l, width, height, stride), "stride {stride}");
            assert_eq!(term.codes().1, reference_codes(&r, width, height, stride), "stride {stride}");
            // The same codes when the helper thread makes one image's.
            let helper = PixelHelper::spawn().expect("helper thread");
            let mut shared = CensusTerm::new(spec(stride, 2, 16 / stride), height, width, 1);
            shared.compute_codes(&l, &r, Some(&helper));
            assert_eq!(shared.codes(), term.codes(), "stride {stride}");
        }
    }

    #[test]
    fn codes_of_planes_the_engine_pooled_are_the_frames_codes() {
        // Integer planes (camera bytes) and their 2 x 2 means, as the engine hands a model
        // with `input.downscale_by = "engine"` (image::camera_to_planar_rgb_pooled).
        let (width, height) = (64, 32);
        let frame = |seed: usize| -> Vec<f32> {
            (0..3 * width * height).map(|i| ((i * 37 + seed * 11) % 251) as f32).collect()
        };
        let pool = |full: &[f32]| -> Vec<f32> {
            let (w, h) = (width / 2, height / 2);
            let mut out = vec![0.0; 3 * w * h];
            for c in 0..3 {
                for y in 0..h {
                    for x in 0..w {
                        let at = |dy: usize, dx: usize| {
                            full[c * width * height + (2 * y + dy) * width + 2 * x + dx]
                        };
                        out[c * w * h + y * w + x] = (at(0, 0) + at(0, 1) + at(1, 0) + at(1, 1)) * 0.25;
                    }
                }
            }
            out
        };
        for stride in [2, 4] {
            let (l, r) = (frame(1), frame(2));
            let mut full = CensusTerm::new(spec(stride, 2, 16 / stride), height, width, 1);
            full.compute_codes(&l, &r, None);
            let mut pooled = CensusTerm::new(spec(stride, 2, 16 / stride), height, width, 2);
            pooled.compute_codes(&pool(&l), &pool(&r), None);
            assert_eq!(pooled.codes(), full.codes(), "stride {stride}");
            assert!(full.codes().0.iter().any(|&c| c != 0), "stride {stride}: codes with bits set");
        }
    }

    #[test]
    fn a_shifted_pair_peaks_at_its_shift() {
        // Right = left shifted by 6 frame px = 3 fine px at stride 2: the centre tap of a
        // disparity of 3 fine px (3/8 GRU px) scores 1 wherever the shifted pixel exists.
        let (width, height, stride, cells) = (64, 32, 2, 8);
        let left = image(width, height, 5);
        let mut right = vec![0.0; left.len()];
        let plane = width * height;
        for c in 0..3 {
            for y in 0..height {
                for x in 0..width {
                    right[c * plane + y * width + x] = left[c * plane + y * width + (x + 6).min(width - 1)];
                }
            }
        }
        let mut term = CensusTerm::new(spec(stride, 2, cells), height, width, 1);
        term.compute_codes(&left, &right, None);
        let (hc, wc) = (height / 16, width / 16);
        let disparity = vec![3.0 / cells as f32; hc * wc];
        let mut out = vec![0.0; term.channels() * hc * wc];
        term.lookup(&disparity, hc, wc, &mut out);
        let plane = hc * wc;
        // Centre tap (k = 0 is channel block 2) of fine pixels away from the borders.
        for y in 3..height / stride - 3 {
            for x in 6..width / stride - 6 {
                let ch = 2 * cells * cells + (y % cells) * cells + x % cells;
                assert_eq!(out[ch * plane + (y / cells) * wc + x / cells], 1.0, "({y}, {x})");
            }
        }
    }

    #[test]
    fn the_vector_lookup_is_the_plain_one_bit_for_bit() {
        // Both shipped shapes, with disparities in range, fractional near integers (the
        // rounding corner cases), across both ends, huge and non-finite.
        for (stride, radius, cells) in [(2, 2, 8), (4, 3, 4)] {
            let (width, height) = (256, 64);
            let mut term = CensusTerm::new(spec(stride, radius, cells), height, width, 1);
            term.compute_codes(&image(width, height, 7), &image(width, height, 8), None);
            let (hc, wc) = (height / 16, width / 16);
            let special =
                [0.0, -0.0, 1.0 - 1e-7, 2.999_999_8, -3.0e-8, 100.0, -100.0, 3.0e9, f32::NAN, f32::INFINITY];
            let disparity: Vec<f32> = (0..hc * wc)
                .map(|i| special.get(i % 23).copied().unwrap_or((i as f32 * 0.37).sin() * 6.0 + 3.0))
                .collect();
            let rows =
                Rows { spec: &term.spec, left: &term.left, right: &term.right, disparity: &disparity, wc };
            let n = term.channels() * hc * wc;
            let (mut dispatched, mut cells_loop, mut plain) = (vec![0.0; n], vec![2.0; n], vec![1.0; n]);
            term.lookup(&disparity, hc, wc, &mut dispatched); // AVX2 where the CPU has it
            match radius {
                2 => lookup_cells::<5, 8, 8, 15>(&rows, &mut cells_loop),
                _ => lookup_cells::<7, 10, 4, 13>(&rows, &mut cells_loop),
            }
            lookup_plain(&rows, &mut plain);
            for (i, ((f, c), p)) in dispatched.iter().zip(&cells_loop).zip(&plain).enumerate() {
                let d = disparity[i % (hc * wc)];
                let same = f.to_bits() == p.to_bits() && c.to_bits() == p.to_bits();
                assert!(same || !d.is_finite() || d.abs() > 1e6, "{i}: {f} / {c} vs {p} at d = {d}");
            }
        }
    }

    #[test]
    fn taps_interpolate_and_vanish_outside_the_row() {
        let (width, height) = (32, 16);
        let mut term = CensusTerm::new(spec(2, 2, 8), height, width, 1);
        term.compute_codes(&image(width, height, 3), &image(width, height, 4), None);
        let (hc, wc) = (1, 2);
        // Disparities putting taps inside, across the left end, beyond the right end (negative).
        let disparity = [0.3, -4.0];
        let mut out = vec![0.0; term.channels() * 2];
        term.lookup(&disparity, hc, wc, &mut out);
        let (lc, rc) = term.codes();
        let w = width / 2;
        let s = |y: usize, x: usize, i: i64| -> f32 {
            if i < 0 || i >= w as i64 {
                0.0
            } else {
                1.0 - 2.0 * (lc[y * w + x] ^ rc[y * w + i as usize]).count_ones() as f32 / 24.0
            }
        };
        for y in 0..height / 2 {
            for x in 0..w {
                let d = disparity[x / 8] * 8.0;
                for k in 0..5 {
                    let p = x as f32 - d + k as f32 - 2.0;
                    let (f, a) = (p.floor(), p - p.floor());
                    let expected = (1.0 - a) * s(y, x, f as i64) + a * s(y, x, f as i64 + 1);
                    let found = out[(k * 64 + (y % 8) * 8 + x % 8) * 2 + x / 8];
                    assert!((found - expected).abs() <= 1e-6, "({y}, {x}) tap {k}: {found} vs {expected}");
                }
            }
        }
    }
}
