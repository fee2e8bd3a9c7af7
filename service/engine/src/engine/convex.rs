//! RAFT-Stereo's convex upsampling and the bilinear upscale, in Rust (CONTRACT.md §6),
//! written straight into the unpadded frame.
//!
//! The ONNX `upsample` graph does the same with reshapes, a softmax over a non-last axis,
//! DepthToSpace and Resize, which cost 12-16 ms per KITTI frame on these CPUs; the learned
//! part (the mask head) is a ~0.1 GMAC convolution. So the engine runs only the mask head
//! in ONNX Runtime (`mask.onnx`) and does the rest here: a 9-tap softmax-weighted sum per
//! network-resolution pixel, vectorised along rows, then the `×s` bilinear resize with
//! half-pixel centres, cropped to the frame's window as it is written (no padded
//! full-resolution intermediate, no separate unpad pass).
//!
//! Sources: `upsample_flow` in princeton-vl/RAFT-Stereo `core/raft_stereo.py` (here in
//! the 4-D form of `graft_models.geometry.convex_upsample`), and ONNX `Resize` linear /
//! `half_pixel` (PyTorch `interpolate(align_corners=False)`) for the upscale.

use super::image::Padding;

/// Preallocated scratch of the upsampler for one feature-grid size.
#[derive(Debug)]
pub struct ConvexUpsampler {
    /// Feature grid (rows, columns), convex factor `f`, network-input downscale `s`.
    fh: usize,
    fw: usize,
    factor: usize,
    downscale: usize,
    /// The 3x3 neighbours of the current row, `f · disp`, zero outside the grid: `[9][fw]`.
    neighbours: Vec<f32>,
    /// Per-column running max, sum of weights and weighted sum for one sub-pixel.
    max: Vec<f32>,
    sum: Vec<f32>,
    acc: Vec<f32>,
    /// One finished row at network resolution, `f·fw`.
    row: Vec<f32>,
    /// The convex result at network-input resolution, `(f·fh) × (f·fw)` (only when `s > 1`).
    up: Vec<f32>,
    /// The upscale's tables for the last frame window (built on the first frame: warm-up).
    resize: ResizeTables,
}

impl ConvexUpsampler {
    pub fn new(fh: usize, fw: usize, factor: usize, downscale: usize) -> Self {
        let up = if downscale > 1 { vec![0.0; fh * factor * fw * factor] } else { Vec::new() };
        Self {
            fh,
            fw,
            factor,
            downscale,
            neighbours: vec![0.0; 9 * fw],
            max: vec![0.0; fw],
            sum: vec![0.0; fw],
            acc: vec![0.0; fw],
            row: vec![0.0; fw * factor],
            up,
            resize: ResizeTables::default(),
        }
    }

    /// Convex-upsamples `disp` (`fh × fw`, feature px) with the mask logits `mask`
    /// (`[9·f², fh, fw]`, channel `k·f² + a·f + b`, `k = 3·dy + dx`), upscales by `s` when
    /// the network ran on a downscaled pair, and writes the frame window of `padding` into
    /// `out` (`padding.height × padding.width`, frame px).
    pub fn upsample(&mut self, disp: &[f32], mask: &[f32], padding: &Padding, out: &mut [f32]) {
        let (fh, fw, f, s) = (self.fh, self.fw, self.factor, self.downscale);
        let cells = fh * fw;
        assert_eq!(disp.len(), cells);
        assert_eq!(mask.len(), 9 * f * f * cells);
        assert_eq!(out.len(), padding.width * padding.height);
        assert_eq!((fh * f * s, fw * f * s), (padding.padded_height(), padding.padded_width()));
        let up_width = fw * f;
        if s == 1 {
            // Network resolution is the padded frame: write the window's rows directly.
            let window = Window { top: padding.top, left: padding.left, width: padding.width };
            let rows = padding.top..padding.top + padding.height;
            self.convex(disp, mask, |row, values| {
                if rows.contains(&row) {
                    let start = (row - window.top) * window.width;
                    let cols = window.left..window.left + window.width;
                    out[start..start + window.width].copy_from_slice(&values[cols]);
                }
            });
        } else {
            let mut up = std::mem::take(&mut self.up);
            self.convex(disp, mask, |row, values| {
                up[row * up_width..(row + 1) * up_width].copy_from_slice(values);
            });
            upscale_into(&up, fh * f, up_width, s, padding, out, &mut self.resize);
            self.up = up;
        }
    }

    /// Runs the convex combination row by row of the network-resolution result, handing
    /// each finished row (`f·fw` values) to `emit(row, values)`.
    fn convex(&mut self, disp: &[f32], mask: &[f32], mut emit: impl FnMut(usize, &[f32])) {
        let (fh, fw, f) = (self.fh, self.fw, self.factor);
        let cells = fh * fw;
        let scale = f as f32;
        for y in 0..fh {
            // f · disp[y + dy - 1][x + dx - 1], zero outside the grid (unfold's zero padding).
            for (k, nb) in self.neighbours.chunks_exact_mut(fw).enumerate() {
                let (dy, dx) = (k / 3, k % 3);
                nb.fill(0.0);
                let Some(sy) = (y + dy).checked_sub(1).filter(|&r| r < fh) else { continue };
                let src = &disp[sy * fw..(sy + 1) * fw];
                for (x, v) in nb.iter_mut().enumerate() {
                    if let Some(sx) = (x + dx).checked_sub(1).filter(|&c| c < fw) {
                        *v = scale * src[sx];
                    }
                }
            }
            for a in 0..f {
                for b in 0..f {
                    let sub = a * f + b;
                    let first = sub * cells + y * fw;
                    let (max, sum, acc) = (&mut self.max, &mut self.sum, &mut self.acc);
                    softmax_weighted_sum(mask, first, f * f * cells, &self.neighbours, max, sum, acc);
                    // Column x of this sub-pixel lands at network column x·f + b.
                    for ((out, &acc), &sum) in
                        self.row[b..].iter_mut().step_by(f).zip(&self.acc).zip(&self.sum)
                    {
                        *out = acc / sum;
                    }
                }
                emit(y * f + a, &self.row);
            }
        }
    }
}

/// For each column x of one sub-pixel row: the softmax over the 9 neighbours of the
/// logits `mask[first + k·stride + x]`, applied to `neighbours[k·fw + x]`; the weighted
/// sum goes to `acc`, the weights' sum to `sum` (divide for the result). Compiled for
/// AVX2+FMA and AVX-512 as well as the baseline, picked at run time (`multiversion`).
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl", "x86_64+avx2+fma"))]
fn softmax_weighted_sum(
    mask: &[f32],
    first: usize,
    stride: usize,
    neighbours: &[f32],
    max: &mut [f32],
    sum: &mut [f32],
    acc: &mut [f32],
) {
    let fw = max.len();
    let (sum, acc) = (&mut sum[..fw], &mut acc[..fw]);
    let logits = |k: usize| &mask[first + k * stride..][..fw];
    max.copy_from_slice(logits(0));
    for k in 1..9 {
        let l = logits(k);
        for x in 0..fw {
            max[x] = if l[x] > max[x] { l[x] } else { max[x] };
        }
    }
    sum.fill(0.0);
    acc.fill(0.0);
    for k in 0..9 {
        let (l, nb) = (logits(k), &neighbours[k * fw..(k + 1) * fw]);
        for x in 0..fw {
            let w = exp_nonpositive(l[x] - max[x]);
            sum[x] += w;
            acc[x] += w * nb[x];
        }
    }
}

/// The frame window of the padded grid.
struct Window {
    top: usize,
    left: usize,
    width: usize,
}

/// `e^x` for `x ≤ 0` (a softmax shifted by its max), to about 2 float32 ulps: Cody-Waite
/// range reduction and a degree-6 polynomial, branch-free so that it vectorises; below
/// -87 it returns 0 (float32's own exp underflows there too).
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Round to nearest by the 1.5 · 2^23 trick (SSE2 only: no floor instruction needed).
    const ROUND: f32 = 12_582_912.0;
    let x = if x > -87.0 { x } else { -87.0 }; // also maps NaN to -87 (weight ~0)
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // Taylor to degree 6 on |r| <= ln2 / 2: relative error below 1.2e-7.
    let p = 1.0
        + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // 2^n by the exponent bits, n in [-126, 0], read from the rounding trick's mantissa
    // (no float-to-int conversion: that keeps the loop vectorised).
    let n_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let two_n = f32::from_bits(n_bits.wrapping_add(127) << 23);
    p * two_n
}

/// Source taps of the bilinear `×s` resize with half-pixel centres for each output
/// coordinate of a frame window: `(i0, i1, weight of i1)` (ONNX `Resize` linear
/// `half_pixel`, PyTorch `align_corners=False`: source `(u + 0.5) / s - 0.5`, clamped).
fn resize_taps(start: usize, count: usize, source_len: usize, s: usize, taps: &mut Vec<(u32, u32, f32)>) {
    taps.clear();
    let inv = 1.0 / s as f32;
    for u in start..start + count {
        let c = ((u as f32 + 0.5) * inv - 0.5).clamp(0.0, (source_len - 1) as f32);
        let i0 = c as usize;
        let i1 = (i0 + 1).min(source_len - 1);
        taps.push((i0 as u32, i1 as u32, c - i0 as f32));
    }
}

/// Per-window tables and a row buffer for [`upscale_into`], rebuilt when the window changes.
#[derive(Debug, Default)]
struct ResizeTables {
    window: Option<(usize, usize, usize, usize)>,
    columns: Vec<(u32, u32, f32)>,
    rows: Vec<(u32, u32, f32)>,
    blended: Vec<f32>,
}

/// Bilinear `×s` resize of `up` (`uh × uw`, network px) with half-pixel centres, values
/// `×s`, written for the frame window of `padding` only: each output row blends its two
/// source rows once (vectorised), then gathers its columns through the tables.
fn upscale_into(
    up: &[f32],
    uh: usize,
    uw: usize,
    s: usize,
    padding: &Padding,
    out: &mut [f32],
    t: &mut ResizeTables,
) {
    let (w, h) = (padding.width, padding.height);
    let window = (padding.left, padding.top, w, h);
    if t.window != Some(window) {
        resize_taps(padding.left, w, uw, s, &mut t.columns);
        resize_taps(padding.top, h, uh, s, &mut t.rows);
        t.blended.resize(uw, 0.0);
        t.window = Some(window);
    }
    let gain = s as f32;
    for (out_row, &(y0, y1, wy)) in out.chunks_exact_mut(w).zip(&t.rows) {
        let (r0, r1) = (&up[y0 as usize * uw..][..uw], &up[y1 as usize * uw..][..uw]);
        for ((v, &a), &b) in t.blended.iter_mut().zip(r0).zip(r1) {
            *v = gain * (a + (b - a) * wy);
        }
        for (o, &(x0, x1, wx)) in out_row.iter_mut().zip(&t.columns) {
            let (a, b) = (t.blended[x0 as usize], t.blended[x1 as usize]);
            *o = a + (b - a) * wx;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_within_two_ulps_of_libm_where_a_softmax_needs_it() {
        let mut worst = 0.0f64;
        for i in 0..=200_000 {
            let x = -30.0 * i as f32 / 200_000.0;
            let (ours, libm) = (exp_nonpositive(x) as f64, (x as f64).exp());
            worst = worst.max((ours - libm).abs() / libm);
        }
        assert!(worst < 2.5e-7, "relative error {worst:e}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert!(exp_nonpositive(-1e30) >= 0.0 && exp_nonpositive(-1e30) < 1e-37);
        assert!(exp_nonpositive(f32::NEG_INFINITY) < 1e-37);
    }

    #[test]
    fn equal_logits_average_the_neighbours() {
        // One cell with a constant disparity: every sub-pixel is f · d (zeros outside the
        // grid pull the border cells down by their share).
        let (fh, fw, f) = (3, 3, 2);
        let disp = vec![1.5; fh * fw];
        let mask = vec![0.25; 9 * f * f * fh * fw];
        let padding = Padding::new(fw * f, fh * f, f);
        let mut out = vec![0.0; fh * f * fw * f];
        ConvexUpsampler::new(fh, fw, f, 1).upsample(&disp, &mask, &padding, &mut out);
        let centre = out[(f + 1) * fw * f + f + 1];
        assert!((centre - 3.0).abs() < 1e-6, "{centre}");
        let corner = out[0];
        assert!((corner - 3.0 * 4.0 / 9.0).abs() < 1e-6, "{corner}");
    }
}
