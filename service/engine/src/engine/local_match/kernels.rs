//! The local match's pixel kernels: the grey image, the 5x5 census codes and the texture mask
//! of the camera bytes; each row's candidate costs, their box sums and the choice. Each has its
//! portable definition, compiled per CPU tier ([`multiversioned!`]); the census, the 8-lane
//! costs and the choice also have AVX2 intrinsics ([`avx2`]), which the tests compare with the
//! definitions.

use super::{LocalMatchMethod, LocalMatchStats, NBITS, OFFSET_ONE, WINDOW};
use crate::simd::multiversioned;
use graft_schemas::{FrameLayout, PixelEncoding};

multiversioned! {
/// One row's raw costs `[width][L]`: lane c is disparity round(D) + c - radius, i.e. right
/// pixel x - round(D) - c + radius (right pixels outside the row cost NBITS); the last lane
/// is the rounding offset `round(D) - D + 1/2` in OFFSET_ONE fixed point, so that the box sums
/// carry it too. No disparity (or a hostile one) is matched around 0 and kept at the end anyway.
/// The float work runs first over the whole row (`first`: each pixel's right index for lane
/// 0), so that it vectorises apart from the per-pixel windows.
pub(super) fn row_costs<const L: usize>(
    source: &[f32],
    left: &[u32],
    right: &[u32],
    radius: usize,
    first: &mut [i32],
    raw: &mut [u16],
) {
    #[cfg(target_arch = "x86_64")]
    if L == 8 && crate::simd::avx2() {
        avx2::row_starts8(source, radius, first, raw);
        avx2::window_costs8(left, right, first, radius, raw);
        return;
    }
    row_starts::<L>(source, 0, radius, first, raw);
    window_costs::<L>(left, right, first, radius, raw);
}
}

/// [`row_costs`]' float work from pixel `from` on: each pixel's right index for lane 0
/// (`first`) and its rounding offset (the last lane of `raw`).
#[inline(always)]
pub(super) fn row_starts<const L: usize>(
    source: &[f32],
    from: usize,
    radius: usize,
    first: &mut [i32],
    raw: &mut [u16],
) {
    let w = source.len();
    let pixels = first.iter_mut().zip(raw.chunks_exact_mut(L)).zip(source).enumerate().skip(from);
    for (x, ((f, costs), &d0)) in pixels {
        let usable = d0 > 0.0 && d0 < w as f32;
        // round half up of a positive value, without libm's roundf
        let base = if usable { (d0 + 0.5) as i32 } else { 0 };
        let offset = if usable { base as f32 - d0 + 0.5 } else { 0.5 };
        *f = (x + radius) as i32 - base;
        costs[L - 1] = (offset * OFFSET_ONE + 0.5) as u16;
    }
}

multiversioned! {
/// The census costs of [`row_costs`] (all lanes but the last) from each pixel's `first`
/// right index: the definition, for CPUs without AVX2 and 16-lane searches
/// ([`avx2::window_costs8`] does the 8-lane ones).
pub(super) fn window_costs<const L: usize>(left: &[u32], right: &[u32], first: &[i32], radius: usize, raw: &mut [u16]) {
    let w = left.len();
    let k = 2 * radius + 1;
    for ((costs, &code), &start) in raw.chunks_exact_mut(L).zip(left).zip(first.iter()) {
        let start = start as isize;
        if start + 1 >= L as isize && start < w as isize {
            // All but the last lane from one contiguous window of right codes: a few vector
            // instructions (lanes past the candidates are overwritten below).
            let mut window = [0u32; L];
            window.copy_from_slice(&right[(start as usize + 1 - L)..=start as usize]);
            let mut counts = [0u32; L];
            for (n, &r) in counts.iter_mut().zip(&window) {
                *n = (code ^ r).count_ones();
            }
            for (c, cost) in costs[..L - 1].iter_mut().enumerate() {
                *cost = counts[L - 1 - c] as u16;
            }
        } else {
            edge_costs(code, start, right, k, costs);
        }
        costs[k..L - 1].fill(NBITS);
    }
}
}

/// The `k` candidates' costs of a pixel whose window of right codes leaves the row (those
/// outside it cost NBITS).
#[inline(always)]
pub(super) fn edge_costs(code: u32, start: isize, right: &[u32], k: usize, costs: &mut [u16]) {
    let w = right.len() as isize;
    for (c, cost) in costs[..k].iter_mut().enumerate() {
        let xr = start - c as isize;
        *cost = if (0..w).contains(&xr) { (code ^ right[xr as usize]).count_ones() as u16 } else { NBITS };
    }
}

multiversioned! {
/// One output row from the window's sums: the first best candidate, the parabola through it
/// and its neighbours, the rounding offsets' mean. Sixteen pixels at a time, transposed so that
/// each candidate is one vector, and without a branch (which pixels keep their answer is data,
/// not a pattern to predict). Lanes past the candidates hold the worst possible sum, so a
/// strict `<` over all `L - 1` cost lanes never picks one.
pub(super) fn choose_row<const L: usize>(
    source: &[f32],
    column: &[u16],
    textured: &[bool],
    radius: usize,
    aggregation: usize,
    out: &mut [f32],
) -> LocalMatchStats {
    const B: usize = 16;
    let w = source.len();
    let mut matched = 0;
    let blocks = w / B * B;
    #[cfg(target_arch = "x86_64")]
    let vector_blocks = if L == 8 && crate::simd::avx2() {
        matched += avx2::choose_blocks8(source, column, textured, radius, aggregation, out);
        blocks
    } else {
        0
    };
    #[cfg(not(target_arch = "x86_64"))]
    let vector_blocks = 0;
    for x0 in (vector_blocks..blocks).step_by(B) {
        let mut planes = [[0u16; B]; L];
        let pixels = &column[x0 * L..(x0 + B) * L];
        for (i, pixel) in pixels.chunks_exact(L).enumerate() {
            for (c, &v) in pixel.iter().enumerate() {
                planes[c][i] = v;
            }
        }
        let mut d0 = [0f32; B];
        d0.copy_from_slice(&source[x0..x0 + B]);
        let mut texture = [false; B];
        texture.copy_from_slice(&textured[x0..x0 + B]);
        let mut d = [0f32; B];
        matched += choose_pixels::<L, B>(&planes, &d0, &texture, w, radius, aggregation, &mut d);
        out[x0..x0 + B].copy_from_slice(&d);
    }
    for x in blocks..w {
        let mut planes = [[0u16; 1]; L];
        for (c, plane) in planes.iter_mut().enumerate() {
            plane[0] = column[x * L + c];
        }
        let mut d = [0f32; 1];
        matched += choose_pixels::<L, 1>(&planes, &[source[x]], &[textured[x]], w, radius, aggregation, &mut d);
        out[x] = d[0];
    }
    LocalMatchStats { matched, kept: w - matched, complete: true, lidar: None, method: LocalMatchMethod::Census }
}
}

/// [`choose_row`] of `B` pixels (`planes[c][i]`: candidate c's sum at pixel i; the last plane
/// the offsets'): writes each one's answer (matched or kept) into `out`, returns how many
/// matched.
#[inline(always)]
pub(super) fn choose_pixels<const L: usize, const B: usize>(
    planes: &[[u16; B]; L],
    d0: &[f32; B],
    textured: &[bool; B],
    width: usize,
    radius: usize,
    aggregation: usize,
    out: &mut [f32; B],
) -> usize {
    let k = 2 * radius + 1;
    let width = width as f32;
    let (mut best, mut best_cost) = ([0u16; B], planes[0]);
    let (mut before, mut after) = ([0u16; B], [0u16; B]);
    let mut last = planes[0];
    let mut pending = [u16::MAX; B]; // all ones: the best was at the previous candidate
    for (c, plane) in planes.iter().enumerate().take(L - 1).skip(1) {
        for i in 0..B {
            let v = plane[i];
            after[i] = (v & pending[i]) | (after[i] & !pending[i]);
            // Sums are at most NBITS · MAX_AGGREGATION² = 4056: the i16 compare is the
            // unsigned one, and AVX2 has only signed u16-lane compares (unsigned costs more).
            let better = if (v as i16) < (best_cost[i] as i16) { u16::MAX } else { 0 };
            best_cost[i] = (v & better) | (best_cost[i] & !better);
            best[i] = (c as u16 & better) | (best[i] & !better);
            before[i] = (last[i] & better) | (before[i] & !better);
            pending[i] = better;
            last[i] = v;
        }
    }
    let area = (aggregation * aggregation) as f32;
    let mut matched = 0;
    for i in 0..B {
        let (c0, c1, c2) = (f32::from(before[i]), f32::from(best_cost[i]), f32::from(after[i]));
        let curvature = c0 - 2.0 * c1 + c2;
        let sub = 0.5 * (c0 - c2) / curvature.max(f32::MIN_POSITIVE);
        let sub = if curvature > 0.0 { sub } else { 0.0 };
        let offset = f32::from(planes[L - 1][i]) / (OFFSET_ONE * area) - 0.5;
        let d = d0[i] + (f32::from(best[i]) - radius as f32) + sub + offset;
        let inner = best[i] > 0 && usize::from(best[i]) < k - 1;
        let usable = d0[i] > 0.0 && d0[i] < width;
        let ok = usable && textured[i] && inner && d > 0.0 && d.is_finite();
        out[i] = if ok { d } else { d0[i] };
        matched += usize::from(ok);
    }
    matched
}

multiversioned! {
/// `column += entering - leaving`, lane by lane (wrapping: the window's sum never overflows).
pub(super) fn slide_sums(column: &mut [u16], entering: &[u16], leaving: Option<&[u16]>) {
    match leaving {
        None => column.iter_mut().zip(entering).for_each(|(c, &e)| *c = c.wrapping_add(e)),
        Some(leaving) => {
            for ((c, &e), &l) in column.iter_mut().zip(entering).zip(leaving) {
                *c = c.wrapping_add(e).wrapping_sub(l);
            }
        }
    }
}
}

multiversioned! {
/// Horizontal box sums of a row of `[u16; L]` pixels, edges replicated:
/// `out[x] = Σ_{j=-half..=half} row[clamp(x + j)]`, lane by lane (wrapping: no sum overflows,
/// see MAX_AGGREGATION), as a running sum of whole pixels.
pub(super) fn box_row<const L: usize>(row: &[u16], half: usize, out: &mut [u16]) {
    let w = row.len() / L;
    let pixel = |x: isize| -> &[u16] {
        let x = x.clamp(0, w as isize - 1) as usize;
        &row[x * L..(x + 1) * L]
    };
    let mut sum = [0u16; L];
    for j in -(half as isize)..=half as isize {
        sum.iter_mut().zip(pixel(j)).for_each(|(s, &v)| *s = s.wrapping_add(v));
    }
    out[..L].copy_from_slice(&sum);
    for (x, o) in out.chunks_exact_mut(L).enumerate().skip(1) {
        let (enter, leave) = (pixel(x as isize + half as isize), pixel(x as isize - half as isize - 1));
        for ((s, &e), &l) in sum.iter_mut().zip(enter).zip(leave) {
            *s = s.wrapping_add(e).wrapping_sub(l);
        }
        o.copy_from_slice(&sum);
    }
}
}

multiversioned! {
/// The grey image (R + G + B in 0..765; MONO8 counts its value three times, the same scale)
/// of a camera frame, with WINDOW / 2 replicated pixels around it.
pub(super) fn camera_grey(layout: &FrameLayout, pixels: &[u8], w: usize, h: usize, grey: &mut [u16]) {
    assert_eq!((layout.width as usize, layout.height as usize), (w, h), "the matcher was made for another size");
    let r = WINDOW / 2;
    let gw = w + 2 * r;
    let stride = layout.row_stride as usize;
    for y in 0..h {
        let src = &pixels[y * stride..];
        let row = &mut grey[(y + r) * gw..(y + r + 1) * gw];
        let interior = &mut row[r..r + w];
        match layout.encoding {
            PixelEncoding::Rgb8 | PixelEncoding::Bgr8 => {
                for (g, px) in interior.iter_mut().zip(src[..3 * w].chunks_exact(3)) {
                    *g = u16::from(px[0]) + u16::from(px[1]) + u16::from(px[2]);
                }
            }
            PixelEncoding::Mono8 => {
                for (g, &v) in interior.iter_mut().zip(&src[..w]) {
                    *g = 3 * u16::from(v);
                }
            }
        }
        let (first, last) = (row[r], row[r + w - 1]);
        row[..r].fill(first);
        row[r + w..].fill(last);
    }
    // Rows above and below: copies of the first and last.
    let (top, rest) = grey.split_at_mut(r * gw);
    let first = &rest[..gw];
    top.chunks_exact_mut(gw).for_each(|row| row.copy_from_slice(first));
    let (body, bottom) = grey.split_at_mut((h + r) * gw);
    let last = &body[(h + r - 1) * gw..];
    bottom.chunks_exact_mut(gw).for_each(|row| row.copy_from_slice(last));
}
}

multiversioned! {
/// `textured[p]`: the `(2·half + 1)²` window around `p` sums at least `least` of
/// `min(|grey(x + 1) - grey(x)|, 255)` (edges replicated; the last column's step is 0).
/// Separable: each row's horizontal window sums into `rows`, then the vertical sums of
/// `2·half + 1` rows, each pass adding shifted slices (vector adds).
#[allow(clippy::too_many_arguments)]
pub(super) fn texture_mask(
    grey: &[u16],
    w: usize,
    h: usize,
    half: usize,
    least: u16,
    step: &mut [u16],
    rows: &mut [u16],
    textured: &mut [bool],
) {
    let r = WINDOW / 2;
    let gw = w + 2 * r;
    for y in 0..h {
        let g = &grey[(y + r) * gw + r..(y + r) * gw + r + w];
        let steps = &mut step[half..half + w];
        for (s, pair) in steps.iter_mut().zip(g.windows(2)) {
            *s = pair[0].abs_diff(pair[1]).min(255);
        }
        steps[w - 1] = 0;
        let (first, last) = (step[half], step[half + w - 1]);
        step[..half].fill(first);
        step[half + w..].fill(last);
        let out = &mut rows[y * w..(y + 1) * w];
        out.copy_from_slice(&step[..w]);
        for j in 1..=2 * half {
            out.iter_mut().zip(&step[j..j + w]).for_each(|(o, &s)| *o += s);
        }
    }
    let sum = &mut step[..w];
    for y in 0..h {
        let row = |j: usize| {
            let r = (y + j).saturating_sub(half).min(h - 1);
            &rows[r * w..(r + 1) * w]
        };
        sum.copy_from_slice(row(0));
        for j in 1..=2 * half {
            sum.iter_mut().zip(row(j)).for_each(|(s, &v)| *s += v);
        }
        let out = &mut textured[y * w..(y + 1) * w];
        out.iter_mut().zip(sum.iter()).for_each(|(o, &s)| *o = s >= least);
    }
}
}

multiversioned! {
/// 5x5 census codes: bit `i` (neighbours in row-major order, centre skipped) set when the
/// neighbour is brighter than the centre. Sixteen pixels at a time, all 24 comparisons in
/// registers (one write per code).
pub(super) fn census(grey: &[u16], w: usize, h: usize, codes: &mut [u32]) {
    const N: usize = 16;
    let r = WINDOW / 2;
    let gw = w + 2 * r;
    #[cfg(target_arch = "x86_64")]
    let has_avx2 = crate::simd::avx2();
    for y in 0..h {
        let rows: [&[u16]; WINDOW] = std::array::from_fn(|dy| &grey[(y + dy) * gw..(y + dy + 1) * gw]);
        let out = &mut codes[y * w..(y + 1) * w];
        #[cfg(target_arch = "x86_64")]
        let done = if has_avx2 { avx2::census_row(&rows, w, out) } else { 0 };
        #[cfg(not(target_arch = "x86_64"))]
        let done = 0;
        let chunks = done + (w - done) / N * N;
        for x0 in (done..chunks).step_by(N) {
            census_pixels::<N>(&rows, x0, &mut out[x0..x0 + N]);
        }
        for x in chunks..w {
            census_pixels::<1>(&rows, x, &mut out[x..x + 1]);
        }
    }
}
}

/// Codes of `N` pixels from `x0` on (the `rows` of the padded grey around their row): the
/// definition, kept for the tails and CPUs without AVX2 ([`avx2::census_row`] does the rest).
#[inline(always)]
pub(super) fn census_pixels<const N: usize>(rows: &[&[u16]; WINDOW], x0: usize, out: &mut [u32]) {
    let r = WINDOW / 2;
    let mut centre = [0u16; N];
    centre.copy_from_slice(&rows[r][x0 + r..x0 + r + N]);
    let mut code = [0u32; N];
    let mut bit = 0;
    for (dy, row) in rows.iter().enumerate() {
        for dx in 0..WINDOW {
            if dy == r && dx == r {
                continue;
            }
            let mut neighbour = [0u16; N];
            neighbour.copy_from_slice(&row[x0 + dx..x0 + dx + N]);
            for i in 0..N {
                code[i] |= u32::from(neighbour[i] > centre[i]) << bit;
            }
            bit += 1;
        }
    }
    out.copy_from_slice(&code);
}

/// The 5x5 census in AVX2 intrinsics: the compiler vectorises [`census_pixels`] well for
/// AVX-512 (unsigned lane compares into mask registers) but poorly for AVX2, where it was 3x
/// slower than this (6 ms for both frames on an AVX2-only EPYC). Sixteen pixels per step: one
/// u16-lane compare per neighbour, its bit ORed into a low or a high u16 half, the halves
/// interleaved into u32 codes once at the end.
///
/// The 8-lane search (radius <= 3, the default) in AVX2 as well: per pixel, the census costs
/// of its 8 right codes in one vector (a nibble-table popcount: AVX2 has no vector popcount,
/// and the scalar one per candidate was a third of the search), and the choice's 16 x 8 u16
/// transpose in unpacks (the compiler had made it scalar moves).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)] // AVX2 intrinsics; every load and store reads a bounds-checked array
mod avx2 {
    use super::{edge_costs, NBITS, WINDOW};
    use std::arch::x86_64::*;

    const LANES: usize = 16;

    /// [`super::row_starts`] for `L = 8`, the same result.
    /// # Panics
    /// If the CPU lacks AVX2 (callers check) or the slices' lengths disagree.
    pub(super) fn row_starts8(source: &[f32], radius: usize, first: &mut [i32], raw: &mut [u16]) {
        assert!(crate::simd::avx2());
        assert!(first.len() >= source.len() && raw.len() >= 8 * source.len());
        // SAFETY: AVX2 is present (checked above); the function has no other precondition.
        unsafe { row_starts8_avx2(source, radius, first, raw) }
    }

    #[target_feature(enable = "avx2")]
    fn row_starts8_avx2(source: &[f32], radius: usize, first: &mut [i32], raw: &mut [u16]) {
        let w = source.len();
        let chunks = w / 8 * 8;
        let (zero, half, width) = (_mm256_setzero_ps(), _mm256_set1_ps(0.5), _mm256_set1_ps(w as f32));
        let one = _mm256_set1_ps(super::OFFSET_ONE);
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        for x0 in (0..chunks).step_by(8) {
            // SAFETY: 8 f32 inside `source`, the 32 bytes an unaligned load reads.
            let d0 = unsafe { _mm256_loadu_ps(source[x0..x0 + 8].as_ptr()) };
            let usable =
                _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(d0, zero), _mm256_cmp_ps::<_CMP_LT_OQ>(d0, width));
            // truncation of a positive value: `as i32`
            let base =
                _mm256_and_si256(_mm256_cvttps_epi32(_mm256_add_ps(d0, half)), _mm256_castps_si256(usable));
            let offset = _mm256_blendv_ps(
                half,
                _mm256_add_ps(_mm256_sub_ps(_mm256_cvtepi32_ps(base), d0), half),
                usable,
            );
            let starts =
                _mm256_sub_epi32(_mm256_add_epi32(_mm256_set1_epi32((x0 + radius) as i32), lane), base);
            let codes = _mm256_cvttps_epi32(_mm256_add_ps(_mm256_mul_ps(offset, one), half));
            let f: &mut [i32; 8] = (&mut first[x0..x0 + 8]).try_into().expect("8 pixels");
            // SAFETY: 8 i32, the 32 bytes an unaligned store writes.
            unsafe { _mm256_storeu_si256(f.as_mut_ptr().cast(), starts) };
            let mut offsets = [0i32; 8];
            // SAFETY: 8 i32, the 32 bytes an unaligned store writes.
            unsafe { _mm256_storeu_si256(offsets.as_mut_ptr().cast(), codes) };
            for (i, &o) in offsets.iter().enumerate() {
                raw[(x0 + i) * 8 + 7] = o as u16;
            }
        }
        super::row_starts::<8>(source, chunks, radius, first, raw);
    }

    /// [`super::window_costs`] for `L = 8`, the same result.
    /// # Panics
    /// If the CPU lacks AVX2 (callers check) or the slices' lengths disagree.
    pub(super) fn window_costs8(left: &[u32], right: &[u32], first: &[i32], radius: usize, raw: &mut [u16]) {
        assert!(crate::simd::avx2());
        assert!(right.len() == left.len() && first.len() >= left.len() && raw.len() >= 8 * left.len());
        assert!(2 * radius + 1 < 8, "the 8-lane search has at most 7 candidates");
        // SAFETY: AVX2 is present (checked above); the function has no other precondition.
        unsafe { window_costs8_avx2(left, right, first, radius, raw) }
    }

    #[target_feature(enable = "avx2")]
    fn window_costs8_avx2(left: &[u32], right: &[u32], first: &[i32], radius: usize, raw: &mut [u16]) {
        const L: usize = 8;
        let w = left.len();
        let k = 2 * radius + 1;
        // popcount of each nibble
        let table = _mm256_setr_epi8(
            0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4, 0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4,
        );
        let nibble = _mm256_set1_epi8(0x0f);
        // right code `start - c` is window lane 7 - c: reversed, candidate c lands in lane c
        let reverse = _mm256_setr_epi32(7, 6, 5, 4, 3, 2, 1, 0);
        for ((costs, &code), &start) in raw.chunks_exact_mut(L).zip(left).zip(first) {
            let start = start as isize;
            if start + 1 >= L as isize && start < w as isize {
                let window: &[u32; L] =
                    right[start as usize + 1 - L..=start as usize].try_into().expect("8 codes");
                // SAFETY: `window` is 8 u32, the 32 bytes an unaligned load reads.
                let codes = unsafe { _mm256_loadu_si256(window.as_ptr().cast()) };
                let x = _mm256_xor_si256(codes, _mm256_set1_epi32(code as i32));
                let low = _mm256_shuffle_epi8(table, _mm256_and_si256(x, nibble));
                let high = _mm256_shuffle_epi8(table, _mm256_and_si256(_mm256_srli_epi16::<4>(x), nibble));
                let bytes = _mm256_add_epi8(low, high);
                // bytes -> u16 pairs -> u32 counts
                let pairs = _mm256_maddubs_epi16(bytes, _mm256_set1_epi8(1));
                let counts = _mm256_madd_epi16(pairs, _mm256_set1_epi16(1));
                let counts = _mm256_permutevar8x32_epi32(counts, reverse);
                // u32 -> u16 (counts <= 32): per 128-bit lane, then the two lanes' low halves
                let packed = _mm256_permute4x64_epi64::<0b1000>(_mm256_packus_epi32(counts, counts));
                let offset = costs[L - 1];
                let costs8: &mut [u16; L] = (&mut *costs).try_into().expect("8 lanes");
                // SAFETY: `costs8` is 8 u16, the 16 bytes an unaligned store writes.
                unsafe { _mm_storeu_si128(costs8.as_mut_ptr().cast(), _mm256_castsi256_si128(packed)) };
                costs8[L - 1] = offset;
            } else {
                edge_costs(code, start, right, k, costs);
            }
            costs[k..L - 1].fill(NBITS);
        }
    }

    /// [`super::choose_row`]'s 16-pixel blocks for `L = 8` (the tail `w % 16` is left to it);
    /// returns how many matched.
    /// # Panics
    /// If the CPU lacks AVX2 (callers check) or the slices' lengths disagree.
    pub(super) fn choose_blocks8(
        source: &[f32],
        column: &[u16],
        textured: &[bool],
        radius: usize,
        aggregation: usize,
        out: &mut [f32],
    ) -> usize {
        assert!(crate::simd::avx2());
        let w = source.len();
        assert!(column.len() >= 8 * w && textured.len() >= w && out.len() >= w);
        // SAFETY: AVX2 is present (checked above); the function has no other precondition.
        unsafe { choose_blocks8_avx2(source, column, textured, radius, aggregation, out) }
    }

    #[target_feature(enable = "avx2")]
    fn choose_blocks8_avx2(
        source: &[f32],
        column: &[u16],
        textured: &[bool],
        radius: usize,
        aggregation: usize,
        out: &mut [f32],
    ) -> usize {
        const L: usize = 8;
        const B: usize = 16;
        let w = source.len();
        let mut matched = 0;
        for x0 in (0..w / B * B).step_by(B) {
            let pixels: &[u16; B * L] = column[x0 * L..(x0 + B) * L].try_into().expect("16 pixels");
            // Register p holds pixel p (low 128 bits) and pixel p + 8 (high): an 8 x 8 u16
            // transpose per 128-bit lane then gives candidate c's 16 sums in register c.
            let rows: [__m256i; 8] = std::array::from_fn(|p| {
                // SAFETY: pixels p and p + 8 are 8 u16 each inside `pixels`, 16 bytes per load.
                unsafe {
                    _mm256_loadu2_m128i(
                        pixels[(p + 8) * L..].as_ptr().cast(),
                        pixels[p * L..].as_ptr().cast(),
                    )
                }
            });
            let a: [__m256i; 8] = std::array::from_fn(|i| {
                let (x, y) = (rows[2 * (i / 2)], rows[2 * (i / 2) + 1]);
                if i % 2 == 0 {
                    _mm256_unpacklo_epi16(x, y)
                } else {
                    _mm256_unpackhi_epi16(x, y)
                }
            });
            // a[0] = p0p1 lanes 0-3, a[1] = p0p1 4-7, a[2] = p2p3 0-3, ...
            let b: [__m256i; 8] = std::array::from_fn(|i| {
                let (pair, half) = (i / 4, (i / 2) % 2);
                let (x, y) = (a[4 * pair + half], a[4 * pair + 2 + half]);
                if i % 2 == 0 {
                    _mm256_unpacklo_epi32(x, y)
                } else {
                    _mm256_unpackhi_epi32(x, y)
                }
            });
            // b[0] = p0-3 lanes 0-1, b[1] = p0-3 lanes 2-3, b[2] = p0-3 4-5, b[3] = p0-3 6-7,
            // b[4..8] the same for p4-7
            let mut planes = [[0u16; B]; L];
            for (c, plane) in planes.iter_mut().enumerate() {
                let (x, y) = (b[c / 2], b[4 + c / 2]);
                let v = if c % 2 == 0 { _mm256_unpacklo_epi64(x, y) } else { _mm256_unpackhi_epi64(x, y) };
                // SAFETY: `plane` is 16 u16, the 32 bytes an unaligned store writes.
                unsafe { _mm256_storeu_si256(plane.as_mut_ptr().cast(), v) };
            }
            let d0: &[f32; B] = source[x0..x0 + B].try_into().expect("16 pixels");
            let texture: &[bool; B] = textured[x0..x0 + B].try_into().expect("16 pixels");
            let d: &mut [f32; B] = (&mut out[x0..x0 + B]).try_into().expect("16 pixels");
            matched += choose16(&planes, d0, texture, w, radius, aggregation, d);
        }
        matched
    }

    /// [`choose_pixels`] for `L = 8`, `B = 16`, with its float part in vectors too (the
    /// compiler kept it scalar, with a branch and a division per pixel): the same operations
    /// in the same order, so the same bits.
    #[target_feature(enable = "avx2")]
    fn choose16(
        planes: &[[u16; 16]; 8],
        d0: &[f32; 16],
        textured: &[bool; 16],
        width: usize,
        radius: usize,
        aggregation: usize,
        out: &mut [f32; 16],
    ) -> usize {
        let load16 = |v: &[u16; 16]| -> __m256i {
            // SAFETY: 16 u16, the 32 bytes an unaligned load reads.
            unsafe { _mm256_loadu_si256(v.as_ptr().cast()) }
        };
        // the candidates' scan, as choose_pixels (u16 lanes; sums <= 4056, so signed compares)
        let mut best = _mm256_setzero_si256();
        let mut best_cost = load16(&planes[0]);
        let (mut before, mut after) = (_mm256_setzero_si256(), _mm256_setzero_si256());
        let mut last = best_cost;
        let mut pending = _mm256_set1_epi16(-1);
        // a plain range: the iterator adapters were a call per candidate here
        #[allow(clippy::needless_range_loop)]
        for c in 1..7 {
            let v = load16(&planes[c]);
            after = _mm256_blendv_epi8(after, v, pending);
            let better = _mm256_cmpgt_epi16(best_cost, v);
            best_cost = _mm256_blendv_epi8(best_cost, v, better);
            best = _mm256_blendv_epi8(best, _mm256_set1_epi16(c as i16), better);
            before = _mm256_blendv_epi8(before, last, better);
            pending = better;
            last = v;
        }
        let k = (2 * radius + 1) as i16;
        let inner16 = _mm256_and_si256(
            _mm256_cmpgt_epi16(best, _mm256_setzero_si256()),
            _mm256_cmpgt_epi16(_mm256_set1_epi16(k - 1), best),
        );
        let offsets = load16(&planes[7]);
        let mut textured_bytes = [0u8; 16];
        for (b, &t) in textured_bytes.iter_mut().zip(textured) {
            *b = u8::from(t);
        }
        // SAFETY: 16 bytes, what an unaligned 128-bit load reads.
        let textured16 = unsafe { _mm_loadu_si128(textured_bytes.as_ptr().cast()) };
        let area = (aggregation * aggregation) as f32;
        let offset_scale = _mm256_set1_ps(super::OFFSET_ONE * area);
        let (half, zero) = (_mm256_set1_ps(0.5), _mm256_setzero_ps());
        let (radius_f, width_f) = (_mm256_set1_ps(radius as f32), _mm256_set1_ps(width as f32));
        let abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
        let mut matched = 0;
        // pixels 0-7 and 8-15: widen each u16 half to f32
        let halves = |v: __m256i| [_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v)];
        let to_f32 = |v: __m128i| _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(v));
        let (b0, b1, b2) = (halves(before), halves(best_cost), halves(after));
        let (bi, off, inn) = (halves(best), halves(offsets), halves(inner16));
        for h in 0..2 {
            let (c0, c1, c2) = (to_f32(b0[h]), to_f32(b1[h]), to_f32(b2[h]));
            let curvature = _mm256_add_ps(_mm256_sub_ps(c0, _mm256_add_ps(c1, c1)), c2);
            let sub = _mm256_div_ps(
                _mm256_mul_ps(half, _mm256_sub_ps(c0, c2)),
                _mm256_max_ps(curvature, _mm256_set1_ps(f32::MIN_POSITIVE)),
            );
            let sub = _mm256_and_ps(sub, _mm256_cmp_ps::<_CMP_GT_OQ>(curvature, zero));
            let offset = _mm256_sub_ps(_mm256_div_ps(to_f32(off[h]), offset_scale), half);
            // SAFETY: 8 f32 of the 16, the 32 bytes an unaligned load reads.
            let start = unsafe { _mm256_loadu_ps(d0[8 * h..].as_ptr()) };
            let shift = _mm256_sub_ps(to_f32(bi[h]), radius_f);
            let d = _mm256_add_ps(_mm256_add_ps(_mm256_add_ps(start, shift), sub), offset);
            let inner = _mm256_castsi256_ps(_mm256_cvtepi16_epi32(inn[h]));
            let usable = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(start, zero),
                _mm256_cmp_ps::<_CMP_LT_OQ>(start, width_f),
            );
            let texture = _mm256_castsi256_ps(_mm256_cmpgt_epi32(
                _mm256_cvtepu8_epi32(if h == 0 { textured16 } else { _mm_srli_si128::<8>(textured16) }),
                _mm256_setzero_si256(),
            ));
            let finite_positive = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GT_OQ>(d, zero),
                _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(d, abs_mask), _mm256_set1_ps(f32::INFINITY)),
            );
            let ok = _mm256_and_ps(_mm256_and_ps(usable, texture), _mm256_and_ps(inner, finite_positive));
            let result = _mm256_blendv_ps(start, d, ok);
            // SAFETY: 8 f32 of the 16, the 32 bytes an unaligned store writes.
            unsafe { _mm256_storeu_ps(out[8 * h..].as_mut_ptr(), result) };
            matched += _mm256_movemask_ps(ok).count_ones() as usize;
        }
        matched
    }

    /// Codes of the row's first `w / 16 · 16` pixels into `out`; returns that count.
    /// # Panics
    /// If the CPU lacks AVX2 (callers check) or the rows are shorter than `w + 4`.
    pub(super) fn census_row(rows: &[&[u16]; WINDOW], w: usize, out: &mut [u32]) -> usize {
        assert!(crate::simd::avx2());
        assert!(rows.iter().all(|r| r.len() >= w + WINDOW - 1) && out.len() >= w);
        // SAFETY: AVX2 is present (checked above); the function has no other precondition.
        unsafe { row(rows, w, out) }
    }

    #[target_feature(enable = "avx2")]
    fn load(values: &[u16; LANES]) -> __m256i {
        // SAFETY: `values` is 16 initialised u16, the 32 bytes an unaligned load reads.
        unsafe { _mm256_loadu_si256(values.as_ptr().cast()) }
    }

    #[target_feature(enable = "avx2")]
    fn store(v: __m256i, out: &mut [u32; 8]) {
        // SAFETY: `out` is 8 u32, the 32 bytes an unaligned store writes.
        unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), v) }
    }

    #[target_feature(enable = "avx2")]
    fn row(rows: &[&[u16]; WINDOW], w: usize, out: &mut [u32]) -> usize {
        const { assert!(WINDOW == 5, "the bit order below is the 5x5 window's") };
        let chunks = w / LANES * LANES;
        let at =
            |dy: usize, x: usize| -> &[u16; LANES] { rows[dy][x..x + LANES].try_into().expect("16 pixels") };
        for x0 in (0..chunks).step_by(LANES) {
            // Grey values are at most 765: the signed compare (AVX2 has no unsigned one)
            // orders them as unsigned.
            let centre = load(at(2, x0 + 2));
            let (mut low, mut high) = (_mm256_setzero_si256(), _mm256_setzero_si256());
            macro_rules! bits {
                ($($half:ident $shift:literal: $dy:literal $dx:literal),* $(,)?) => {$(
                    let brighter = _mm256_cmpgt_epi16(load(at($dy, x0 + $dx)), centre);
                    $half = _mm256_or_si256($half, _mm256_and_si256(brighter, _mm256_set1_epi16(1 << $shift)));
                )*};
            }
            // row-major with the centre (2, 2) skipped: bit i = neighbour i, bits 16.. high
            bits!(
                low 0: 0 0, low 1: 0 1, low 2: 0 2, low 3: 0 3, low 4: 0 4,
                low 5: 1 0, low 6: 1 1, low 7: 1 2, low 8: 1 3, low 9: 1 4,
                low 10: 2 0, low 11: 2 1, low 12: 2 3, low 13: 2 4,
                low 14: 3 0, low 15: 3 1, high 0: 3 2, high 1: 3 3, high 2: 3 4,
                high 3: 4 0, high 4: 4 1, high 5: 4 2, high 6: 4 3, high 7: 4 4,
            );
            // Per 128-bit lane the unpacks give pixels 0-3 | 8-11 and 4-7 | 12-15.
            let (a, b) = (_mm256_unpacklo_epi16(low, high), _mm256_unpackhi_epi16(low, high));
            let (first, second) = out[x0..x0 + LANES].split_at_mut(8);
            store(_mm256_permute2x128_si256::<0x20>(a, b), first.try_into().expect("8 codes"));
            store(_mm256_permute2x128_si256::<0x31>(a, b), second.try_into().expect("8 codes"));
        }
        chunks
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{census_config, matcher};
    use super::*;

    /// A reproducible stream of values (xorshift), for the vector paths' equivalence tests.
    fn noise(seed: u64) -> impl FnMut() -> u32 {
        let mut x = seed | 1;
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 16) as u32
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_window_costs_are_the_definitions() {
        if !crate::simd::avx2() {
            eprintln!("no AVX2 on this CPU: its path is not run here");
            return;
        }
        // 12 vector blocks and a tail; every radius of the 8-lane search; answers anywhere in
        // the row (so windows at both edges), hostile ones included
        let w = 203;
        let mut next = noise(7);
        let left: Vec<u32> = (0..w).map(|_| next() & 0xff_ffff).collect();
        let right: Vec<u32> = (0..w).map(|_| next() & 0xff_ffff).collect();
        let hostile = [0.0, -2.0, f32::NAN, f32::INFINITY, w as f32, 1e30];
        let source: Vec<f32> = (0..w)
            .map(|x| if x % 9 == 0 { hostile[x / 9 % hostile.len()] } else { (next() % 4000) as f32 / 16.0 })
            .collect();
        for radius in 1..=3 {
            let (mut first, mut raw) = (vec![0i32; w], vec![0u16; 8 * w]);
            row_costs::<8>(&source, &left, &right, radius, &mut first, &mut raw);
            let (mut first_reference, mut reference) = (vec![0i32; w], vec![0u16; 8 * w]);
            row_starts::<8>(&source, 0, radius, &mut first_reference, &mut reference);
            window_costs::<8>(&left, &right, &first_reference, radius, &mut reference);
            assert_eq!(first, first_reference, "radius {radius}");
            assert_eq!(raw, reference, "radius {radius}");
            // and the definition itself, wherever the window is inside the row
            let k = 2 * radius + 1;
            let inside: Vec<usize> =
                (0..w).filter(|&x| first[x] >= k as i32 && first[x] < w as i32).collect();
            assert!(inside.len() > w / 4);
            for x in inside {
                for c in 0..k {
                    let xr = first[x] as usize - c;
                    assert_eq!(
                        u32::from(raw[8 * x + c]),
                        (left[x] ^ right[xr]).count_ones(),
                        "radius {radius}"
                    );
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_choice_is_the_per_pixel_one() {
        if !crate::simd::avx2() {
            eprintln!("no AVX2 on this CPU: its path is not run here");
            return;
        }
        let (w, aggregation) = (64 + 5, 9);
        let area = (aggregation * aggregation) as u32;
        let mut next = noise(11);
        // sums within their bounds; ties and edge minima come up often with few distinct values
        let column: Vec<u16> = (0..8 * w)
            .map(|i| if i % 8 == 7 { (next() % (64 * area)) as u16 } else { (next() % 24 * area / 3) as u16 })
            .collect();
        let source: Vec<f32> = (0..w).map(|x| if x % 13 == 0 { 0.0 } else { 3.0 + x as f32 * 0.7 }).collect();
        let textured: Vec<bool> = (0..w).map(|x| x % 5 != 0).collect();
        for radius in 1..=3 {
            let mut out = vec![0f32; w];
            let matched = choose_row::<8>(&source, &column, &textured, radius, aggregation, &mut out).matched;
            let mut expected = 0;
            for x in 0..w {
                let planes: [[u16; 1]; 8] = std::array::from_fn(|c| [column[8 * x + c]]);
                let mut d = [0f32];
                expected += choose_pixels::<8, 1>(
                    &planes,
                    &[source[x]],
                    &[textured[x]],
                    w,
                    radius,
                    aggregation,
                    &mut d,
                );
                assert_eq!(out[x].to_bits(), d[0].to_bits(), "radius {radius}, pixel {x}");
            }
            assert_eq!(matched, expected);
            assert!(expected > 0 && expected < w, "the data should match some pixels, not all: {expected}");
        }
    }

    #[test]
    fn census_codes_follow_their_definition() {
        // two 16-pixel vector steps and a tail; grey (MONO8 x 3) up to 765
        let (w, h) = (41, 7);
        let grey: Vec<u8> = (0..w * h).map(|i| ((i * 37 + i / w * 11) % 256) as u8).collect();
        let m = matcher(census_config(), w, h, &grey, &grey);
        let at = |x: isize, y: isize| {
            let (x, y) = (x.clamp(0, w as isize - 1) as usize, y.clamp(0, h as isize - 1) as usize);
            grey[y * w + x]
        };
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut code = 0u32;
                let mut bit = 0;
                for dy in -2..=2 {
                    for dx in -2..=2 {
                        if dy == 0 && dx == 0 {
                            continue;
                        }
                        code |= u32::from(at(x + dx, y + dy) > at(x, y)) << bit;
                        bit += 1;
                    }
                }
                assert_eq!(m.codes().0[y as usize * w + x as usize], code, "({x}, {y})");
            }
        }
    }
}
