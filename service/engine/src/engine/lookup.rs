//! Correlation lookup, done in Rust between update steps exactly as RAFT-Stereo samples its
//! pyramid (core/corr.py `CorrBlock1D.__call__` with `bilinear_sampler`, i.e. grid_sample with
//! align_corners=True and zero padding, along the width only).
//!
//! Level `i` of the pyramid holds, for every feature pixel `(y, x)`, a row of correlations
//! with the right image's columns pooled by `2^i`. With disparity `d` at `(y, x)`, level `i` is
//! sampled at `(x - d) / 2^i + k` for `k = -r..=r`, linearly interpolated, zero outside the row.
//! Output channel `level * (2r + 1) + (k + r)`, as the update graph expects.

/// One pyramid level: `[height, width, row_len]`, row-major (from the encoder's `corr{i}`).
#[derive(Debug, Clone, Copy)]
pub struct CorrLevel<'a> {
    /// The level's correlation volume.
    pub data: &'a [f32],
    /// Values per row of the volume (the last axis).
    pub row_len: usize,
}

/// Samples every level for every feature pixel.
///
/// - `levels`: the pyramid, level 0 first, each `height * width * row_len` values.
/// - `disparity`: `[height, width]` current disparity at feature resolution (feature px).
/// - `out`: `[levels * (2r+1), height, width]`, overwritten.
pub fn lookup(
    levels: &[CorrLevel<'_>],
    radius: usize,
    disparity: &[f32],
    height: usize,
    width: usize,
    out: &mut [f32],
) {
    let taps = 2 * radius + 1;
    let plane = height * width;
    assert_eq!(disparity.len(), plane, "disparity is height x width");
    assert_eq!(out.len(), levels.len() * taps * plane, "out is levels*(2r+1) x height x width");
    for (level, corr) in levels.iter().enumerate() {
        let row_len = corr.row_len;
        assert_eq!(corr.data.len(), plane * row_len, "level {level} is height x width x row_len");
        let scale = 1.0 / (1u32 << level) as f32;
        let out_level = &mut out[level * taps * plane..(level + 1) * taps * plane];
        for pixel in 0..plane {
            let x = (pixel % width) as f32;
            let row = &corr.data[pixel * row_len..(pixel + 1) * row_len];
            // The taps sit at integer steps from the first one, so they share its
            // interpolation weights: 2r + 2 reads instead of 2 per tap.
            let first = (x - disparity[pixel]) * scale - radius as f32;
            let x0 = first.floor();
            let i0 = x0 as isize;
            if i0 >= 0 && i0 as usize + taps < row_len {
                let (w1, window) = (first - x0, &row[i0 as usize..i0 as usize + taps + 1]);
                let w0 = 1.0 - w1;
                for (k, pair) in window.windows(2).enumerate() {
                    out_level[k * plane + pixel] = w0 * pair[0] + w1 * pair[1];
                }
            } else {
                for k in 0..taps {
                    out_level[k * plane + pixel] = sample_row(row, first + k as f32);
                }
            }
        }
    }
}

/// Linear interpolation of `row` at `p`, each neighbour contributing only when inside.
#[inline]
fn sample_row(row: &[f32], p: f32) -> f32 {
    let x0 = p.floor();
    let w1 = p - x0;
    let w0 = 1.0 - w1;
    let i0 = x0 as isize;
    let at = |i: isize| if i >= 0 && (i as usize) < row.len() { row[i as usize] } else { 0.0 };
    w0 * at(i0) + w1 * at(i0 + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_interpolate_linearly_and_vanish_outside() {
        let row = [10.0, 20.0, 30.0, 40.0];
        assert_eq!(sample_row(&row, 0.0), 10.0);
        assert_eq!(sample_row(&row, 1.25), 22.5);
        assert_eq!(sample_row(&row, 3.0), 40.0);
        // Half outside: only the inside neighbour contributes (zero padding).
        assert_eq!(sample_row(&row, -0.5), 5.0);
        assert_eq!(sample_row(&row, 3.5), 20.0);
        assert_eq!(sample_row(&row, -1.0), 0.0);
        assert_eq!(sample_row(&row, 4.0), 0.0);
    }

    #[test]
    fn shared_weights_match_sampling_each_tap() {
        // One row of 16 per pixel, disparities that put the taps inside, across either edge
        // and fully outside.
        let (height, width, row_len, radius) = (1, 6, 16, 4);
        let data: Vec<f32> = (0..width * row_len).map(|i| ((i * 37) % 23) as f32 - 11.0).collect();
        let levels = [CorrLevel { data: &data, row_len }];
        let disparity = [0.0, -3.3, 7.75, -20.0, 30.0, 2.5];
        let mut out = vec![0.0; (2 * radius + 1) * width];
        lookup(&levels, radius, &disparity, height, width, &mut out);
        for (pixel, d) in disparity.iter().enumerate() {
            let row = &data[pixel * row_len..(pixel + 1) * row_len];
            for k in 0..2 * radius + 1 {
                let p = pixel as f32 - d + k as f32 - radius as f32;
                let expected = sample_row(row, p);
                let found = out[k * width + pixel];
                assert!((found - expected).abs() <= 1e-5, "pixel {pixel} tap {k}: {found} vs {expected}");
            }
        }
    }

    #[test]
    fn levels_sample_at_x_minus_d_over_two_to_the_level() {
        // 1 x 2 feature grid, row of 8 at level 0 and 4 at level 1, values = column index.
        let l0: Vec<f32> = (0..2).flat_map(|_| (0..8).map(|c| c as f32)).collect();
        let l1: Vec<f32> = (0..2).flat_map(|_| (0..4).map(|c| c as f32)).collect();
        let levels = [CorrLevel { data: &l0, row_len: 8 }, CorrLevel { data: &l1, row_len: 4 }];
        let disparity = [0.5, 1.0];
        let mut out = vec![0.0; 2 * 3 * 2];
        lookup(&levels, 1, &disparity, 1, 2, &mut out);
        // pixel 0: x=0, d=0.5 -> level 0 centre -0.5: taps at -1.5, -0.5, 0.5
        // (zero-padded interpolation of column index c gives 0, 0*.5+0, 0.5*0+0.5*1).
        assert_eq!([out[0], out[2], out[4]], [0.0, 0.0, 0.5]);
        // pixel 1: x=1, d=1 -> centre 0: taps -1, 0, 1.
        assert_eq!([out[1], out[3], out[5]], [0.0, 0.0, 1.0]);
        // level 1, pixel 1: centre 0/2 = 0: taps -1, 0, 1.
        assert_eq!([out[7], out[9], out[11]], [0.0, 0.0, 1.0]);
        // level 1, pixel 0: centre -0.25: taps -1.25, -0.25, 0.75.
        assert_eq!([out[6], out[8], out[10]], [0.0, 0.0, 0.75]);
    }
}
