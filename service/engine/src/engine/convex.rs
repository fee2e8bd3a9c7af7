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

use super::helper::{lock, share_on, PixelHelper, Worker};
use super::image::Padding;
use std::sync::Mutex;

/// Both phases (the convex rows, the upscale's output rows) are split into this many bands,
/// claimed by the pixel threads ([`PixelHelper::share`]).
const BANDS: usize = 4;

/// Preallocated scratch of the upsampler for one feature-grid size.
#[derive(Debug)]
pub struct ConvexUpsampler {
    /// Feature grid (rows, columns), convex factor `f`, network-input downscale `s`.
    fh: usize,
    fw: usize,
    factor: usize,
    downscale: usize,
    /// One per pixel thread (caller, helper).
    scratch: [RowScratch; 2],
    /// The convex result at network-input resolution, `(f·fh) × (f·fw)` (only when `s > 1`).
    up: Vec<f32>,
    /// The upscale's tables for the last frame window (built on the first frame: warm-up).
    resize: ResizeTables,
}

/// One thread's scratch for the convex rows and the upscale.
#[derive(Debug, Clone)]
struct RowScratch {
    /// The 3x3 neighbours of the current row, `f · disp`, zero outside the grid: `[9][fw]`.
    neighbours: Vec<f32>,
    /// Per-column running max, sum of weights and weighted sum for one sub-pixel.
    max: Vec<f32>,
    sum: Vec<f32>,
    acc: Vec<f32>,
    /// One finished row at network resolution, `f·fw`.
    row: Vec<f32>,
    /// The upscale's blend of two source rows, `f·fw`.
    blended: Vec<f32>,
}

impl ConvexUpsampler {
    /// Buffers for a `fh × fw` feature grid upsampled by `factor` (the network's resolution),
    /// then by `downscale` to the frame's (the network's input pooling; 1: none).
    pub fn new(fh: usize, fw: usize, factor: usize, downscale: usize) -> Self {
        let up = if downscale > 1 { vec![0.0; fh * factor * fw * factor] } else { Vec::new() };
        let scratch = RowScratch {
            neighbours: vec![0.0; 9 * fw],
            max: vec![0.0; fw],
            sum: vec![0.0; fw],
            acc: vec![0.0; fw],
            row: vec![0.0; fw * factor],
            blended: vec![0.0; fw * factor],
        };
        Self {
            fh,
            fw,
            factor,
            downscale,
            scratch: [scratch.clone(), scratch],
            up,
            resize: ResizeTables::default(),
        }
    }

    /// Convex-upsamples `disp` (`fh × fw`, feature px) with the mask logits `mask`
    /// (`[9·f², fh, fw]`, channel `k·f² + a·f + b`, `k = 3·dy + dx`), upscales by `s` when
    /// the network ran on a downscaled pair, and writes the frame window of `padding` into
    /// `out` (`padding.height × padding.width`, frame px). With a `helper`, both phases'
    /// rows are shared with its thread (the same bits).
    pub fn upsample(
        &mut self,
        disp: &[f32],
        mask: &[f32],
        padding: &Padding,
        out: &mut [f32],
        helper: Option<&PixelHelper>,
    ) {
        let (fh, fw, f, s) = (self.fh, self.fw, self.factor, self.downscale);
        let cells = fh * fw;
        assert_eq!(disp.len(), cells);
        assert_eq!(mask.len(), 9 * f * f * cells);
        assert_eq!(out.len(), padding.width * padding.height);
        assert_eq!((fh * f * s, fw * f * s), (padding.padded_height(), padding.padded_width()));
        let up_width = fw * f;
        let grid = Grid { fh, fw, factor: f, disp, mask };
        if s == 1 {
            // Network resolution is the padded frame: write the window's rows directly.
            let window = Window { top: padding.top, left: padding.left, width: padding.width };
            let rows = padding.top..padding.top + padding.height;
            grid.convex(&mut self.scratch[0], 0..fh, |row, values| {
                if rows.contains(&row) {
                    let start = (row - window.top) * window.width;
                    let cols = window.left..window.left + window.width;
                    out[start..start + window.width].copy_from_slice(&values[cols]);
                }
            });
            return;
        }
        let scratch: [Mutex<&mut RowScratch>; 2] = {
            let [a, b] = &mut self.scratch;
            [Mutex::new(a), Mutex::new(b)]
        };
        // The convex rows, a band of feature rows (f network rows each) per chunk.
        let band_rows = fh.div_ceil(BANDS);
        let mut bands = self.up.chunks_mut(band_rows * f * up_width);
        let ups: [Mutex<Option<&mut [f32]>>; BANDS] = std::array::from_fn(|_| Mutex::new(bands.next()));
        share_on(helper, BANDS, |worker, i| {
            let Some(up) = lock(&ups[i]).take() else { return };
            let first = i * band_rows;
            let rows = first..(first + band_rows).min(fh);
            grid.convex(&mut lock(&scratch[worker.index()]), rows, |row, values| {
                let at = (row - first * f) * up_width;
                up[at..at + up_width].copy_from_slice(values);
            });
        });
        // The upscale, a band of output rows per chunk.
        self.resize.prepare(padding, fh * f, up_width, s);
        let (resize, up) = (&self.resize, &self.up);
        let out_rows = padding.height.div_ceil(BANDS);
        let mut bands = out.chunks_mut(out_rows * padding.width);
        let outs: [Mutex<Option<&mut [f32]>>; BANDS] = std::array::from_fn(|_| Mutex::new(bands.next()));
        share_on(helper, BANDS, |worker: Worker, i| {
            let Some(out) = lock(&outs[i]).take() else { return };
            let blended = &mut lock(&scratch[worker.index()]).blended;
            resize.upscale_rows(up, up_width, s, i * out_rows, out, blended);
        });
    }
}

/// What the convex rows read.
struct Grid<'a> {
    fh: usize,
    fw: usize,
    factor: usize,
    disp: &'a [f32],
    mask: &'a [f32],
}

impl Grid<'_> {
    /// Runs the convex combination of feature rows `rows`, handing each finished
    /// network-resolution row (`f·fw` values) to `emit(row, values)`.
    fn convex(
        &self,
        scratch: &mut RowScratch,
        rows: std::ops::Range<usize>,
        mut emit: impl FnMut(usize, &[f32]),
    ) {
        let (fh, fw, f) = (self.fh, self.fw, self.factor);
        let (disp, mask) = (self.disp, self.mask);
        let cells = fh * fw;
        let scale = f as f32;
        for y in rows {
            // f · disp[y + dy - 1][x + dx - 1], zero outside the grid (unfold's zero padding).
            for (k, nb) in scratch.neighbours.chunks_exact_mut(fw).enumerate() {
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
                    let RowScratch { neighbours, max, sum, acc, row, .. } = &mut *scratch;
                    softmax_weighted_sum(mask, first, f * f * cells, neighbours, max, sum, acc);
                    // Column x of this sub-pixel lands at network column x·f + b.
                    for ((out, &acc), &sum) in row[b..].iter_mut().step_by(f).zip(acc.iter()).zip(sum.iter())
                    {
                        *out = acc / sum;
                    }
                }
                emit(y * f + a, &scratch.row);
            }
        }
    }
}

crate::simd::multiversioned! {
/// For each column x of one sub-pixel row: the softmax over the 9 neighbours of the
/// logits `mask[first + k·stride + x]`, applied to `neighbours[k·fw + x]`; the weighted
/// sum goes to `acc`, the weights' sum to `sum` (divide for the result). Compiled for
/// AVX2+FMA and AVX-512 as well as the baseline, picked at run time (`simd::multiversioned!`).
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

/// Per-window tables of the upscale, rebuilt when the window changes.
#[derive(Debug, Default)]
struct ResizeTables {
    window: Option<(usize, usize, usize, usize)>,
    width: usize,
    columns: Vec<(u32, u32, f32)>,
    rows: Vec<(u32, u32, f32)>,
}

impl ResizeTables {
    /// The tables for the frame window of `padding` over a `uh × uw` source (allocates on the
    /// first frame of a window only: warm-up).
    fn prepare(&mut self, padding: &Padding, uh: usize, uw: usize, s: usize) {
        let window = (padding.left, padding.top, padding.width, padding.height);
        if self.window != Some(window) {
            resize_taps(padding.left, padding.width, uw, s, &mut self.columns);
            resize_taps(padding.top, padding.height, uh, s, &mut self.rows);
            self.width = padding.width;
            self.window = Some(window);
        }
    }

    /// Bilinear `×s` resize of `up` (`uw` wide, network px) with half-pixel centres, values
    /// `×s`, for the window's output rows from `first_row` on (`out`, whole rows): each output
    /// row blends its two source rows once (vectorised), then gathers its columns through the
    /// tables.
    fn upscale_rows(
        &self,
        up: &[f32],
        uw: usize,
        s: usize,
        first_row: usize,
        out: &mut [f32],
        blended: &mut [f32],
    ) {
        let gain = s as f32;
        let blended = &mut blended[..uw];
        for (out_row, &(y0, y1, wy)) in out.chunks_exact_mut(self.width).zip(&self.rows[first_row..]) {
            let (r0, r1) = (&up[y0 as usize * uw..][..uw], &up[y1 as usize * uw..][..uw]);
            for ((v, &a), &b) in blended.iter_mut().zip(r0).zip(r1) {
                *v = gain * (a + (b - a) * wy);
            }
            for (o, &(x0, x1, wx)) in out_row.iter_mut().zip(&self.columns) {
                let (a, b) = (blended[x0 as usize], blended[x1 as usize]);
                *o = a + (b - a) * wx;
            }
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
    fn two_pixel_threads_give_the_bits_of_one() {
        // KITTI's 1242x375 at the default model's grid (1/16, convex x8, input downscale 2),
        // and a small odd window whose bands are uneven.
        let helper = PixelHelper::spawn().expect("helper thread");
        for (w, h, fh, fw) in [(1242, 375, 24, 78), (61, 45, 3, 4)] {
            let (f, s) = (8, 2);
            let padding = Padding::new(w, h, f * s);
            assert_eq!((padding.padded_height(), padding.padded_width()), (fh * f * s, fw * f * s));
            let disp: Vec<f32> = (0..fh * fw).map(|i| 1.0 + ((i * 7919) % 97) as f32 / 13.0).collect();
            let mask: Vec<f32> =
                (0..9 * f * f * fh * fw).map(|i| ((i * 104_729) % 1013) as f32 / 97.0 - 5.0).collect();
            let (mut one, mut two) = (vec![0.0; w * h], vec![0.0; w * h]);
            ConvexUpsampler::new(fh, fw, f, s).upsample(&disp, &mask, &padding, &mut one, None);
            let mut shared = ConvexUpsampler::new(fh, fw, f, s);
            for _ in 0..3 {
                shared.upsample(&disp, &mask, &padding, &mut two, Some(&helper));
                assert!(one.iter().zip(&two).all(|(a, b)| a.to_bits() == b.to_bits()), "{w}x{h}");
            }
            assert!(one.iter().all(|v| v.is_finite() && *v > 0.0));
        }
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
        ConvexUpsampler::new(fh, fw, f, 1).upsample(&disp, &mask, &padding, &mut out, None);
        let centre = out[(f + 1) * fw * f + f + 1];
        assert!((centre - 3.0).abs() < 1e-6, "{centre}");
        let corner = out[0];
        assert!((corner - 3.0 * 4.0 / 9.0).abs() < 1e-6, "{corner}");
    }
}
