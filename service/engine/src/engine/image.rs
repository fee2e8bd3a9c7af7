//! Input preparation: camera bytes → float32 planar RGB in 0..255, padded by edge replication
//! to the model's multiple (RAFT-Stereo's `InputPadder`, default "sintel" mode: the padding is
//! split evenly, the odd pixel going to the bottom / right).

use graft_schemas::{FrameLayout, PixelEncoding};

/// Padding of a frame to a multiple, as (left, right, top, bottom).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Padding {
    pub left: usize,
    pub right: usize,
    pub top: usize,
    pub bottom: usize,
    /// Frame size before padding.
    pub width: usize,
    pub height: usize,
}

impl Padding {
    /// RAFT-Stereo `InputPadder(dims, divis_by=multiple)` in its default mode.
    pub fn new(width: usize, height: usize, multiple: usize) -> Self {
        let pad = |n: usize| (n.div_ceil(multiple) * multiple) - n;
        let (pw, ph) = (pad(width), pad(height));
        Self { left: pw / 2, right: pw - pw / 2, top: ph / 2, bottom: ph - ph / 2, width, height }
    }

    pub fn padded_width(&self) -> usize {
        self.width + self.left + self.right
    }

    pub fn padded_height(&self) -> usize {
        self.height + self.top + self.bottom
    }

    /// Source row/column feeding padded row/column `p` (edge replication).
    #[inline]
    fn source(p: usize, before: usize, len: usize) -> usize {
        p.saturating_sub(before).min(len - 1)
    }

    /// Writes `src` (`height × width`, row-major) padded into `dst` (padded size), replicating edges.
    pub fn pad_plane(&self, src: &[f32], dst: &mut [f32]) {
        let (pw, ph) = (self.padded_width(), self.padded_height());
        assert_eq!(src.len(), self.width * self.height);
        assert_eq!(dst.len(), pw * ph);
        for y in 0..ph {
            let row = &src[Self::source(y, self.top, self.height) * self.width..][..self.width];
            let out = &mut dst[y * pw..(y + 1) * pw];
            out[..self.left].fill(row[0]);
            out[self.left..self.left + self.width].copy_from_slice(row);
            out[self.left + self.width..].fill(row[self.width - 1]);
        }
    }

    /// Writes `src` padded into `dst` with zeros around it (sparse maps: no points outside).
    pub fn pad_plane_with_zeros(&self, src: &[f32], dst: &mut [f32]) {
        let pw = self.padded_width();
        assert_eq!(src.len(), self.width * self.height);
        assert_eq!(dst.len(), pw * self.padded_height());
        dst.fill(0.0);
        for (y, row) in src.chunks_exact(self.width).enumerate() {
            dst[(y + self.top) * pw + self.left..][..self.width].copy_from_slice(row);
        }
    }

    /// Copies the unpadded window of `src` (padded size) into `dst` (`height × width`).
    pub fn unpad_plane(&self, src: &[f32], dst: &mut [f32]) {
        let pw = self.padded_width();
        assert_eq!(src.len(), pw * self.padded_height());
        assert_eq!(dst.len(), self.width * self.height);
        for y in 0..self.height {
            let row = &src[(y + self.top) * pw + self.left..][..self.width];
            dst[y * self.width..(y + 1) * self.width].copy_from_slice(row);
        }
    }
}

/// Converts one camera frame into a padded `[3, H', W']` RGB float tensor in 0..255.
/// MONO8 is replicated into the three channels.
pub fn camera_to_planar_rgb(layout: &FrameLayout, pixels: &[u8], padding: &Padding, out: &mut [f32]) {
    let (w, h) = (layout.width as usize, layout.height as usize);
    assert_eq!((w, h), (padding.width, padding.height), "padding was made for another size");
    let (pw, ph) = (padding.padded_width(), padding.padded_height());
    assert_eq!(out.len(), 3 * pw * ph);
    let stride = layout.row_stride as usize;
    let (order, bpp): ([usize; 3], usize) = match layout.encoding {
        PixelEncoding::Rgb8 => ([0, 1, 2], 3),
        PixelEncoding::Bgr8 => ([2, 1, 0], 3),
        PixelEncoding::Mono8 => ([0, 0, 0], 1),
    };
    let plane = pw * ph;
    for y in 0..ph {
        let sy = Padding::source(y, padding.top, h);
        let row = &pixels[sy * stride..sy * stride + w * bpp];
        for (c, &offset) in order.iter().enumerate() {
            let out_row = &mut out[c * plane + y * pw..c * plane + (y + 1) * pw];
            for (x, value) in out_row.iter_mut().enumerate() {
                let sx = Padding::source(x, padding.left, w);
                *value = row[sx * bpp + offset] as f32;
            }
        }
    }
}

/// The contract's initial-disparity rule (`known_block_mean`): each feature pixel gets the mean
/// of the known (> 0) frame pixels of its `block × block` cell, divided by `block` (frame px →
/// feature px); a cell with no known pixel gets 0 (RAFT-Stereo's zero initialisation).
/// `padded` is `ph × pw` with both multiples of `block`; `out` is `(ph/block) × (pw/block)`.
pub fn init_disparity_to_features(padded: &[f32], pw: usize, ph: usize, block: usize, out: &mut [f32]) {
    let (fw, fh) = (pw / block, ph / block);
    assert_eq!(padded.len(), pw * ph);
    assert_eq!(out.len(), fw * fh);
    out.fill(0.0);
    let block_mean = |fy: usize, fx: usize| {
        let (mut sum, mut count) = (0.0f64, 0u32);
        for y in fy * block..(fy + 1) * block {
            for &d in &padded[y * pw + fx * block..y * pw + (fx + 1) * block] {
                if d > 0.0 {
                    sum += d as f64;
                    count += 1;
                }
            }
        }
        if count > 0 {
            (sum / count as f64 / block as f64) as f32
        } else {
            0.0
        }
    };
    for fy in 0..fh {
        for fx in 0..fw {
            out[fy * fw + fx] = block_mean(fy, fx);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use graft_schemas::CameraId;

    #[test]
    fn padding_follows_raft_stereo_input_padder() {
        // 1242x375 to a multiple of 32: width +6 (3|3), height +9 (4|5).
        let p = Padding::new(1242, 375, 32);
        assert_eq!((p.left, p.right, p.top, p.bottom), (3, 3, 4, 5));
        assert_eq!((p.padded_width(), p.padded_height()), (1248, 384));
        let exact = Padding::new(64, 32, 32);
        assert_eq!((exact.left, exact.right, exact.top, exact.bottom), (0, 0, 0, 0));
    }

    #[test]
    fn planes_pad_by_replication_and_unpad_back() {
        let p = Padding::new(3, 2, 4);
        let src = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let mut padded = vec![0.0; 16];
        p.pad_plane(&src, &mut padded);
        // Width 3 -> 4 pads one column on the right; height 2 -> 4 one row above and below.
        assert_eq!((p.left, p.right, p.top, p.bottom), (0, 1, 1, 1));
        assert_eq!(&padded[..4], &[1.0, 2.0, 3.0, 3.0]);
        assert_eq!(&padded[4..8], &[1.0, 2.0, 3.0, 3.0]);
        assert_eq!(&padded[12..16], &[4.0, 5.0, 6.0, 6.0]);
        let mut back = [0.0; 6];
        p.unpad_plane(&padded, &mut back);
        assert_eq!(back, src);
    }

    #[test]
    fn bgr_and_strided_rows_convert_to_planar_rgb() {
        let layout = FrameLayout {
            camera: CameraId::Left,
            encoding: PixelEncoding::Bgr8,
            width: 2,
            height: 1,
            row_stride: 8,
        };
        let pixels = [3, 2, 1, 30, 20, 10, 99, 99];
        let p = Padding::new(2, 1, 1);
        let mut out = vec![0.0; 6];
        camera_to_planar_rgb(&layout, &pixels, &p, &mut out);
        assert_eq!(out, [1.0, 10.0, 2.0, 20.0, 3.0, 30.0]);
    }

    #[test]
    fn initial_disparity_is_the_known_block_mean_in_feature_pixels() {
        // 4x4 frame, block 2: cells hold {4,4,0,0}, {0,0,0,0}, {8,8,8,8}, {2,0,0,6}.
        #[rustfmt::skip]
        let d = [
            4.0, 4.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0,
            8.0, 8.0, 2.0, 0.0,
            8.0, 8.0, 0.0, 6.0,
        ];
        let mut out = [0.0; 4];
        init_disparity_to_features(&d, 4, 4, 2, &mut out);
        assert_eq!(out, [2.0, 0.0, 4.0, 2.0]);
    }
}
