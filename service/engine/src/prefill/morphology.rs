//! Grey-scale dilation and erosion of `f32` maps with OpenCV's default border for
//! `cv2.dilate` / `cv2.erode` / `cv2.morphologyEx`: pixels outside the image never win
//! (OpenCV pads with `-FLT_MAX` for dilation and `+FLT_MAX` for erosion), so each output is the
//! extremum over the part of the structuring element that lies inside the image.
//!
//! Every kernel IP-Basic uses (full squares, crosses, diamonds) is a union of horizontal spans
//! centred on the anchor column, one per row offset. A filter therefore runs as a horizontal
//! running extremum per distinct span width, then an elementwise combination of shifted rows;
//! both are plain slice loops that the compiler vectorises. The results are exact (max/min
//! never round), so they match OpenCV bit for bit.

/// A structuring element, as in `depth_map_utils.py` (`FULL_KERNEL_n`, `CROSS_KERNEL_n`,
/// `DIAMOND_KERNEL_n`). Sizes are odd; the anchor is the centre.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kernel {
    /// `n` x `n` square.
    Full(usize),
    /// `n` x `n` plus sign: the centre row and the centre column.
    Cross(usize),
    /// `n` x `n` diamond: `|dy| + |dx| <= n / 2`.
    Diamond(usize),
}

impl Kernel {
    /// `DIAMOND_KERNEL_5`, `fill_in_fast`'s initial dilation.
    pub(crate) const DIAMOND_5: Kernel = Kernel::Diamond(5);

    fn size(self) -> usize {
        match self {
            Kernel::Full(n) | Kernel::Cross(n) | Kernel::Diamond(n) => n,
        }
    }

    /// Half the kernel's side.
    pub(crate) fn radius(self) -> usize {
        self.size() / 2
    }

    /// Half-width of the kernel's span in row offset `dy` (`|dy| <= radius`).
    fn half_width(self, dy: usize) -> usize {
        let r = self.radius();
        match self {
            Kernel::Full(_) => r,
            Kernel::Cross(_) => {
                if dy == 0 {
                    r
                } else {
                    0
                }
            }
            Kernel::Diamond(_) => r - dy,
        }
    }

    /// Whether the element is one of the supported shapes: odd size of at least 1.
    pub(crate) fn is_valid(self) -> bool {
        self.size() % 2 == 1
    }

    /// The element as a 0/1 matrix, row-major.
    #[cfg(test)]
    pub(crate) fn mask(self) -> Vec<u8> {
        let n = self.size();
        let r = self.radius() as isize;
        let mut out = vec![0; n * n];
        for y in 0..n as isize {
            let hw = self.half_width((y - r).unsigned_abs()) as isize;
            for x in (r - hw)..=(r + hw) {
                out[y as usize * n + x as usize] = 1;
            }
        }
        out
    }
}

/// Which extremum a filter takes.
pub(crate) trait Extremum {
    fn pick(a: f32, b: f32) -> f32;
}

/// Dilation.
pub(crate) struct Max;
/// Erosion.
pub(crate) struct Min;

impl Extremum for Max {
    #[inline(always)]
    fn pick(a: f32, b: f32) -> f32 {
        // Written as a comparison (not f32::max) so it lowers to a single maxps; maps hold
        // no NaN (projection drops non-finite points).
        if a > b {
            a
        } else {
            b
        }
    }
}

impl Extremum for Min {
    #[inline(always)]
    fn pick(a: f32, b: f32) -> f32 {
        if a < b {
            a
        } else {
            b
        }
    }
}

/// `dst[i] = pick over k of taps[k][i]`, all slices of `dst`'s length: one pass with every
/// tap, which the compiler unrolls over `N` and vectorises over `i`.
#[inline(always)]
fn combine_n<E: Extremum, const N: usize>(taps: [&[f32]; N], dst: &mut [f32]) {
    let n = dst.len();
    let taps = taps.map(|t| &t[..n]);
    for (i, d) in dst.iter_mut().enumerate() {
        let mut m = taps[0][i];
        for t in &taps[1..] {
            m = E::pick(m, t[i]);
        }
        *d = m;
    }
}

/// `dst = pick(dst, src)` elementwise: the fallback for radii without a fused form.
fn combine_into<E: Extremum>(dst: &mut [f32], src: &[f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = E::pick(*d, s);
    }
}

/// Horizontal extremum over `[x - R, x + R]` of one row, indices clamped to the row. For a
/// maximum or minimum, clamping (repeating the edge) gives the same result as leaving the
/// outside out, which is OpenCV's border for morphology.
fn row_const<E: Extremum, const R: usize, const N: usize>(s: &[f32], d: &mut [f32]) {
    let width = s.len();
    let clamped = |x: usize| {
        let lo = x.saturating_sub(R);
        let hi = (x + R).min(width - 1);
        s[lo..=hi].iter().copied().reduce(E::pick).unwrap_or(s[x])
    };
    if width <= 2 * R {
        for (x, v) in d.iter_mut().enumerate() {
            *v = clamped(x);
        }
        return;
    }
    let interior = width - 2 * R;
    combine_n::<E, N>(std::array::from_fn(|k| &s[k..k + interior]), &mut d[R..width - R]);
    for x in (0..R).chain(width - R..width) {
        d[x] = clamped(x);
    }
}

/// Horizontal extremum over `[x - r, x + r]`, row by row (OpenCV border).
pub(crate) fn filter_rows<E: Extremum>(src: &[f32], dst: &mut [f32], width: usize, r: usize) {
    for (s, d) in src.chunks_exact(width).zip(dst.chunks_exact_mut(width)) {
        match r {
            0 => d.copy_from_slice(s),
            1 => row_const::<E, 1, 3>(s, d),
            2 => row_const::<E, 2, 5>(s, d),
            3 => row_const::<E, 3, 7>(s, d),
            4 => row_const::<E, 4, 9>(s, d),
            _ => {
                d.copy_from_slice(s);
                for shift in 1..=r.min(width.saturating_sub(1)) {
                    combine_into::<E>(&mut d[..width - shift], &s[shift..]);
                    combine_into::<E>(&mut d[shift..], &s[..width - shift]);
                }
            }
        }
    }
}

/// Scratch for [`Morphology::apply`]: one plane per distinct span width a kernel needs.
#[derive(Debug, Default)]
pub(crate) struct Morphology {
    planes: Vec<Vec<f32>>,
    /// The intermediate map of a kernel applied as two smaller ones.
    half: Vec<f32>,
}

impl Morphology {
    /// `dst = dilate(src, kernel)` (with [`Max`]) or `erode` (with [`Min`]), OpenCV border.
    pub(crate) fn apply<E: Extremum>(&mut self, kernel: Kernel, src: &[f32], dst: &mut [f32], width: usize) {
        debug_assert!(kernel.is_valid() && src.len() == dst.len() && src.len().is_multiple_of(width));
        if kernel == Kernel::Diamond(5) {
            // The 5x5 diamond is the Minkowski sum of two 3x3 crosses, which are cheaper one
            // after the other. Same result with the border left out: a path to any pixel of
            // the diamond inside the image can step through the image.
            let mut half = std::mem::take(&mut self.half);
            half.resize(src.len(), 0.0);
            self.apply::<E>(Kernel::Cross(3), src, &mut half, width);
            self.apply::<E>(Kernel::Cross(3), &half, dst, width);
            self.half = half;
            return;
        }
        let height = src.len() / width;
        let r = kernel.radius();
        // Horizontal extrema for each span half-width > 0 the kernel uses (plane hw - 1).
        if self.planes.len() < r {
            self.planes.resize_with(r, Vec::new);
        }
        for hw in 1..=r {
            if (0..=r).any(|dy| kernel.half_width(dy) == hw) {
                let plane = &mut self.planes[hw - 1];
                plane.resize(src.len(), 0.0);
                filter_rows::<E>(src, plane, width, hw);
            }
        }
        // Then, per output row, the extremum of the 2r + 1 spans. Rows outside the image are
        // clamped to the edge: their spans are narrower than the edge row's own, so this
        // equals leaving them out.
        let planes = &self.planes;
        let row = |dy: usize, y: usize| -> &[f32] {
            let yy = (y + dy).saturating_sub(r).min(height - 1);
            let hw = kernel.half_width(dy.abs_diff(r));
            let plane = if hw == 0 { src } else { &planes[hw - 1][..] };
            &plane[yy * width..(yy + 1) * width]
        };
        for (y, d) in dst.chunks_exact_mut(width).enumerate() {
            match r {
                0 => d.copy_from_slice(row(0, y)),
                1 => combine_n::<E, 3>(std::array::from_fn(|dy| row(dy, y)), d),
                2 => combine_n::<E, 5>(std::array::from_fn(|dy| row(dy, y)), d),
                3 => combine_n::<E, 7>(std::array::from_fn(|dy| row(dy, y)), d),
                4 => combine_n::<E, 9>(std::array::from_fn(|dy| row(dy, y)), d),
                _ => {
                    d.copy_from_slice(row(0, y));
                    for dy in 1..=2 * r {
                        combine_into::<E>(d, row(dy, y));
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct definition: extremum over the in-image part of the element.
    fn brute<E: Extremum>(kernel: Kernel, src: &[f32], width: usize) -> Vec<f32> {
        let height = src.len() / width;
        let n = kernel.size() as isize;
        let r = kernel.radius() as isize;
        let mask = kernel.mask();
        let mut out = vec![0.0; src.len()];
        for y in 0..height as isize {
            for x in 0..width as isize {
                let mut acc = None;
                for ky in 0..n {
                    for kx in 0..n {
                        let (yy, xx) = (y + ky - r, x + kx - r);
                        let inside = yy >= 0 && xx >= 0 && yy < height as isize && xx < width as isize;
                        if mask[(ky * n + kx) as usize] == 1 && inside {
                            let v = src[yy as usize * width + xx as usize];
                            acc = Some(acc.map_or(v, |a| E::pick(a, v)));
                        }
                    }
                }
                out[y as usize * width + x as usize] = acc.unwrap();
            }
        }
        out
    }

    fn pseudo_random(len: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let v = ((s >> 40) % 1000) as f32 / 10.0 - 20.0;
                if (s >> 20).is_multiple_of(3) {
                    0.0
                } else {
                    v
                }
            })
            .collect()
    }

    #[test]
    fn kernels_match_the_reference_masks() {
        // DIAMOND_KERNEL_5 and CROSS_KERNEL_5 of depth_map_utils.py.
        #[rustfmt::skip]
        let diamond5 = [0, 0, 1, 0, 0,  0, 1, 1, 1, 0,  1, 1, 1, 1, 1,  0, 1, 1, 1, 0,  0, 0, 1, 0, 0];
        #[rustfmt::skip]
        let cross5 = [0, 0, 1, 0, 0,  0, 0, 1, 0, 0,  1, 1, 1, 1, 1,  0, 0, 1, 0, 0,  0, 0, 1, 0, 0];
        assert_eq!(Kernel::Diamond(5).mask(), diamond5);
        assert_eq!(Kernel::Cross(5).mask(), cross5);
        assert_eq!(Kernel::Cross(3).mask(), [0, 1, 0, 1, 1, 1, 0, 1, 0]);
        assert!(Kernel::Full(7).mask().iter().all(|&m| m == 1));
    }

    #[test]
    fn dilate_and_erode_match_the_definition_with_the_border_ignored() {
        let mut morph = Morphology::default();
        for (width, height) in [(1, 1), (1, 7), (9, 1), (13, 11), (4, 3)] {
            let src = pseudo_random(width * height, (width * 31 + height) as u64);
            for kernel in [
                Kernel::Full(3),
                Kernel::Full(5),
                Kernel::Full(7),
                Kernel::Full(31),
                Kernel::Cross(3),
                Kernel::Cross(5),
                Kernel::Cross(7),
                Kernel::Diamond(5),
                Kernel::Diamond(7),
            ] {
                let mut out = vec![0.0; src.len()];
                morph.apply::<Max>(kernel, &src, &mut out, width);
                assert_eq!(out, brute::<Max>(kernel, &src, width), "dilate {kernel:?} {width}x{height}");
                morph.apply::<Min>(kernel, &src, &mut out, width);
                assert_eq!(out, brute::<Min>(kernel, &src, width), "erode {kernel:?} {width}x{height}");
            }
        }
    }
}
