//! IP-Basic (Ku et al., "In Defense of Classical Image Processing: Fast Depth Completion on
//! the CPU", 2018): ports of kujason/ip_basic `depth_map_utils.fill_in_fast` and
//! `depth_map_utils.fill_in_multiscale`, step for step, with OpenCV's semantics for every
//! call (see [`super::morphology`] and [`super::filters`]).
//!
//! Both work on inverted depth (`max_depth - d` for valid pixels) so that a dilation, which
//! keeps the largest value, favours the nearest surface; both invert back at the end.

use super::filters::{gaussian5, Bilateral, Median5};
use super::morphology::{Kernel, Max, Min, Morphology};
use super::VALID_DEPTH;

/// Which edge-preserving blur ends the pipeline (`blur_type` in the reference).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Blur {
    /// `cv2.bilateralFilter` ("preserves local structure (recommended)").
    #[default]
    Bilateral,
    /// `cv2.GaussianBlur` 5x5 on valid pixels ("provides lower RMSE").
    Gaussian,
}

/// The reference functions' keyword arguments (their kernels are fixed to the defaults:
/// `DIAMOND_KERNEL_5` for `fill_in_fast`, crosses 3/5/7 for `fill_in_multiscale`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IpBasicOptions {
    /// Inversion constant, metres (`max_depth`, 100 in the reference). Depths at or beyond
    /// `max_depth - 0.1` invert to "empty" and are lost, as in the reference.
    pub max_depth: f32,
    /// Extend each column's top value to the top of the image (`extrapolate`).
    pub extrapolate: bool,
    /// Final blur (`blur_type`).
    pub blur: Blur,
}

impl Default for IpBasicOptions {
    fn default() -> Self {
        Self { max_depth: 100.0, extrapolate: false, blur: Blur::Bilateral }
    }
}

/// A depth bin of `fill_in_multiscale`: which input depths it holds, and its dilation kernel.
type Bin = (fn(f32) -> bool, Kernel);

/// Working planes for both pipelines, sized once for the image.
#[derive(Debug, Default)]
pub(crate) struct IpBasicScratch {
    a: Vec<f32>,
    b: Vec<f32>,
    c: Vec<f32>,
    inverted: Vec<f32>,
    mask: Vec<bool>,
    top: Vec<usize>,
    morph: Morphology,
    median: Median5,
    bilateral: Bilateral,
}

impl IpBasicScratch {
    pub(crate) fn reserve(&mut self, len: usize) {
        for plane in [&mut self.a, &mut self.b, &mut self.c, &mut self.inverted] {
            plane.resize(len, 0.0);
        }
        self.mask.resize(len, false);
    }
}

/// In place: `d -> max_depth - d` where `d > 0.1` (the reference's inversion, its own inverse).
fn invert(map: &mut [f32], max_depth: f32) {
    for v in map {
        // A select, not a branch, so that it vectorises.
        *v = if *v > VALID_DEPTH { max_depth - *v } else { *v };
    }
}

/// `map[empty] = from[empty]` with `empty = map < 0.1` (the reference's "fill empty spaces
/// with dilated values").
fn fill_empty(map: &mut [f32], from: &[f32]) {
    for (m, &f) in map.iter_mut().zip(from) {
        *m = if *m < VALID_DEPTH { f } else { *m };
    }
}

/// Per column, the first row with a valid value, 0 for a column without any (what
/// `np.argmax(map > 0.1, axis=0)` gives).
fn top_rows(map: &[f32], width: usize, top: &mut Vec<usize>) {
    top.clear();
    top.resize(width, usize::MAX);
    for (y, row) in map.chunks_exact(width).enumerate() {
        for (t, &v) in top.iter_mut().zip(row) {
            if *t == usize::MAX && v > VALID_DEPTH {
                *t = y;
            }
        }
    }
    for t in top.iter_mut() {
        if *t == usize::MAX {
            *t = 0;
        }
    }
}

/// In place: every pixel above its column's top valid value takes that value.
fn extend_to_top(map: &mut [f32], width: usize, top: &[usize]) {
    for (x, &t) in top.iter().enumerate() {
        let value = map[t * width + x];
        for y in 0..t {
            map[y * width + x] = value;
        }
    }
}

/// `depth_map_utils.fill_in_fast` with the default `DIAMOND_KERNEL_5`: `sparse` in, the
/// completed map (still depth, 0 where nothing reached) in `out`.
pub(crate) fn fill_in_fast(
    s: &mut IpBasicScratch,
    sparse: &[f32],
    out: &mut [f32],
    width: usize,
    options: &IpBasicOptions,
) {
    let IpBasicScratch { a, b, c, morph, median, bilateral, top, .. } = s;
    let len = sparse.len();
    let (a, b) = (&mut a[..len], &mut b[..len]);
    out.copy_from_slice(sparse);
    invert(out, options.max_depth);

    // Dilate, then close small holes.
    morph.apply::<Max>(Kernel::DIAMOND_5, out, a, width);
    morph.apply::<Max>(Kernel::Full(5), a, b, width);
    morph.apply::<Min>(Kernel::Full(5), b, a, width);

    // Fill empty spaces with dilated values.
    morph.apply::<Max>(Kernel::Full(7), a, b, width);
    fill_empty(a, b);

    if options.extrapolate {
        top_rows(a, width, top);
        extend_to_top(a, width, top);
        morph.apply::<Max>(Kernel::Full(31), a, b, width);
        fill_empty(a, b);
    }

    median.apply(a, b, width);

    match options.blur {
        // The whole map, empty pixels included, as the reference does.
        Blur::Bilateral => bilateral.apply(b, out, width, 1.5, 2.0),
        Blur::Gaussian => {
            gaussian5(b, a, &mut c[..len], width);
            for ((o, &blurred), &v) in out.iter_mut().zip(a.iter()).zip(b.iter()) {
                *o = if v > VALID_DEPTH { blurred } else { v };
            }
        }
    }
    invert(out, options.max_depth);
}

/// `depth_map_utils.fill_in_multiscale` with its default kernels (crosses 3/5/7 for the
/// far/med/near bins split at 15 and 30 m).
pub(crate) fn fill_in_multiscale(
    s: &mut IpBasicScratch,
    sparse: &[f32],
    out: &mut [f32],
    width: usize,
    options: &IpBasicOptions,
) {
    let IpBasicScratch { a, b, c, inverted, mask, top, morph, median, bilateral } = s;
    let len = sparse.len();
    let (a, b, c, inverted, mask) =
        (&mut a[..len], &mut b[..len], &mut c[..len], &mut inverted[..len], &mut mask[..len]);
    let max_depth = options.max_depth;

    inverted.copy_from_slice(sparse);
    invert(inverted, max_depth);

    // Each depth bin (decided on the input depths) dilated with its own kernel — nearer
    // objects are larger in the image — and combined far to near so that near values win.
    a.copy_from_slice(inverted);
    let bins: [Bin; 3] = [
        (|d| d > 30.0, Kernel::Cross(3)),
        (|d| d > 15.0 && d <= 30.0, Kernel::Cross(5)),
        (|d| d > VALID_DEPTH && d <= 15.0, Kernel::Cross(7)),
    ];
    for (in_bin, kernel) in bins {
        for ((m, &d), &inv) in b.iter_mut().zip(sparse).zip(inverted.iter()) {
            *m = if in_bin(d) { inv } else { 0.0 };
        }
        morph.apply::<Max>(kernel, b, c, width);
        for (v, &dilated) in a.iter_mut().zip(c.iter()) {
            if dilated > VALID_DEPTH {
                *v = dilated;
            }
        }
    }

    // Small hole closure: b = closed.
    morph.apply::<Max>(Kernel::Full(5), a, c, width);
    morph.apply::<Min>(Kernel::Full(5), c, b, width);

    // Median blur on valid pixels, to remove outliers: a = despeckled.
    median.apply(b, c, width);
    for ((o, &closed), &blurred) in a.iter_mut().zip(b.iter()).zip(c.iter()) {
        *o = if closed > VALID_DEPTH { blurred } else { closed };
    }

    // Hole fill below each column's top value from a 9x9 dilation: b = holes filled.
    top_rows(a, width, top);
    morph.apply::<Max>(Kernel::Full(9), a, c, width);
    for (i, ((o, &v), &dilated)) in b.iter_mut().zip(a.iter()).zip(c.iter()).enumerate() {
        let below_top = i / width >= top[i % width];
        *o = if v <= VALID_DEPTH && below_top { dilated } else { v }; // maps hold no NaN
    }

    // Extend to the top, or mask everything above each column's top value (the top mask
    // is `row >= top[column]`; extrapolation makes it all-true).
    top_rows(b, width, top);
    if options.extrapolate {
        extend_to_top(b, width, top);
        top.iter_mut().for_each(|t| *t = 0);
    }
    for (i, m) in mask.iter_mut().enumerate() {
        *m = i / width >= top[i % width];
    }

    // Large holes: six masked 5x5 dilations (b stays the working map).
    for _ in 0..6 {
        morph.apply::<Max>(Kernel::Full(5), b, c, width);
        for ((v, &dilated), &m) in b.iter_mut().zip(c.iter()).zip(mask.iter()) {
            if *v < VALID_DEPTH && m {
                *v = dilated;
            }
        }
    }

    // Median blur on valid, unmasked pixels; `mask` becomes that selection, which the
    // reference reuses for the bilateral blur.
    median.apply(b, c, width);
    for ((v, &blurred), m) in b.iter_mut().zip(c.iter()).zip(mask.iter_mut()) {
        *m = *v > VALID_DEPTH && *m;
        if *m {
            *v = blurred;
        }
    }

    match options.blur {
        Blur::Gaussian => {
            gaussian5(b, c, a, width);
            // The reference recomputes the selection here, on the median's output.
            for (i, (v, &blurred)) in b.iter_mut().zip(c.iter()).enumerate() {
                if *v > VALID_DEPTH && i / width >= top[i % width] {
                    *v = blurred;
                }
            }
        }
        Blur::Bilateral => {
            bilateral.apply(b, c, width, 0.5, 2.0);
            for ((v, &blurred), &m) in b.iter_mut().zip(c.iter()).zip(mask.iter()) {
                if m {
                    *v = blurred;
                }
            }
        }
    }

    out.copy_from_slice(b);
    invert(out, max_depth);
}
