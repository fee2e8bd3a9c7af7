//! Input preparation: camera bytes → float32 planar RGB in 0..255, padded by edge replication
//! to the model's multiple (RAFT-Stereo's `InputPadder`, default "sintel" mode: the padding is
//! split evenly, the odd pixel going to the bottom / right).

use graft_schemas::{FrameLayout, PixelEncoding};

/// Padding of a frame to a multiple, as (left, right, top, bottom).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Padding {
    /// Columns added on the left.
    pub left: usize,
    /// Columns added on the right.
    pub right: usize,
    /// Rows added on top.
    pub top: usize,
    /// Rows added at the bottom.
    pub bottom: usize,
    /// Frame size before padding.
    pub width: usize,
    /// Frame height before padding.
    pub height: usize,
}

impl Padding {
    /// RAFT-Stereo `InputPadder(dims, divis_by=multiple)` in its default mode.
    pub fn new(width: usize, height: usize, multiple: usize) -> Self {
        let pad = |n: usize| (n.div_ceil(multiple) * multiple) - n;
        let (pw, ph) = (pad(width), pad(height));
        Self { left: pw / 2, right: pw - pw / 2, top: ph / 2, bottom: ph - ph / 2, width, height }
    }

    /// Width after padding.
    pub fn padded_width(&self) -> usize {
        self.width + self.left + self.right
    }

    /// Height after padding.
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
///
/// One pass per row: the frame's pixels are de-interleaved straight into the three planes'
/// interior, the left/right pads are filled from the row's edge values, and each padding
/// row above and below is a copy of the nearest computed row (edge replication).
pub fn camera_to_planar_rgb(layout: &FrameLayout, pixels: &[u8], padding: &Padding, out: &mut [f32]) {
    let (w, h) = (layout.width as usize, layout.height as usize);
    assert_eq!((w, h), (padding.width, padding.height), "padding was made for another size");
    let (pw, ph) = (padding.padded_width(), padding.padded_height());
    assert_eq!(out.len(), 3 * pw * ph);
    let stride = layout.row_stride as usize;
    let plane = pw * ph;
    let (red, rest) = out.split_at_mut(plane);
    let (green, blue) = rest.split_at_mut(plane);
    let (left, top) = (padding.left, padding.top);
    for y in 0..h {
        let src = &pixels[y * stride..];
        let row = (top + y) * pw;
        let (r, g, b) = (&mut red[row..row + pw], &mut green[row..row + pw], &mut blue[row..row + pw]);
        let interior = left..left + w;
        let (ri, gi, bi) = (&mut r[interior.clone()], &mut g[interior.clone()], &mut b[interior]);
        match layout.encoding {
            PixelEncoding::Rgb8 | PixelEncoding::Bgr8 => {
                let (ri, bi) = if layout.encoding == PixelEncoding::Bgr8 { (bi, ri) } else { (ri, bi) };
                let planes = ri.iter_mut().zip(gi.iter_mut()).zip(bi.iter_mut());
                for (((r, g), b), px) in planes.zip(src[..3 * w].chunks_exact(3)) {
                    (*r, *g, *b) = (px[0] as f32, px[1] as f32, px[2] as f32);
                }
            }
            PixelEncoding::Mono8 => {
                for (((r, g), b), &v) in ri.iter_mut().zip(gi.iter_mut()).zip(bi.iter_mut()).zip(&src[..w]) {
                    let v = v as f32;
                    (*r, *g, *b) = (v, v, v);
                }
            }
        }
        for channel in [r, g, b] {
            let (first, last) = (channel[left], channel[left + w - 1]);
            channel[..left].fill(first);
            channel[left + w..].fill(last);
        }
    }
    for channel in [red, green, blue] {
        let (first, last) = (top * pw, (top + h - 1) * pw);
        for y in 0..top {
            channel.copy_within(first..first + pw, y * pw);
        }
        for y in top + h..ph {
            channel.copy_within(last..last + pw, y * pw);
        }
    }
}

/// [`camera_to_planar_rgb`] followed by a 2 × 2 average pool, in one pass: the padded
/// `[3, H'/2, W'/2]` planes of models whose engine pools the images (`input.downscale_by =
/// "engine"`, CONTRACT.md §1). Each value is the mean of four bytes, exact in f32 (a multiple
/// of 1/4 below 256), so it is bit for bit what the encoder graph's own pool made of the
/// full-resolution planes, with a quarter of the floats written.
pub fn camera_to_planar_rgb_pooled(layout: &FrameLayout, pixels: &[u8], padding: &Padding, out: &mut [f32]) {
    let (w, h) = (layout.width as usize, layout.height as usize);
    assert_eq!((w, h), (padding.width, padding.height), "padding was made for another size");
    let (pw, ph) = (padding.padded_width(), padding.padded_height());
    assert!(pw % 2 == 0 && ph % 2 == 0, "a 2 x 2 pool needs an even padded size, got {pw}x{ph}");
    let (qw, qh) = (pw / 2, ph / 2);
    assert_eq!(out.len(), 3 * qw * qh);
    let stride = layout.row_stride as usize;
    let (order, bpp): ([usize; 3], usize) = match layout.encoding {
        PixelEncoding::Rgb8 => ([0, 1, 2], 3),
        PixelEncoding::Bgr8 => ([2, 1, 0], 3),
        PixelEncoding::Mono8 => ([0, 0, 0], 1),
    };
    let plane = qw * qh;
    let (red, rest) = out.split_at_mut(plane);
    let (green, blue) = rest.split_at_mut(plane);
    // The interior: output columns whose two source columns are both inside the frame
    // (consecutive there); the columns of the left and right pads read clamped ones.
    let first = padding.left.div_ceil(2);
    let last = ((padding.left + w) / 2).max(first); // exclusive
    for oy in 0..qh {
        let rows =
            [2 * oy, 2 * oy + 1].map(|y| &pixels[Padding::source(y, padding.top, h) * stride..][..w * bpp]);
        let at = oy * qw;
        let (r, g, b) = (&mut red[at..at + qw], &mut green[at..at + qw], &mut blue[at..at + qw]);
        let mean = |x0: usize, x1: usize, c: usize| {
            let sum = rows[0][x0 * bpp + c] as u32
                + rows[0][x1 * bpp + c] as u32
                + rows[1][x0 * bpp + c] as u32
                + rows[1][x1 * bpp + c] as u32;
            sum as f32 * 0.25
        };
        let edge = |ox: usize| {
            (Padding::source(2 * ox, padding.left, w), Padding::source(2 * ox + 1, padding.left, w))
        };
        for ox in (0..first).chain(last..qw) {
            let (x0, x1) = edge(ox);
            (r[ox], g[ox], b[ox]) = (mean(x0, x1, order[0]), mean(x0, x1, order[1]), mean(x0, x1, order[2]));
        }
        let x0 = 2 * first - padding.left; // the interior's first source column
        let n = last - first;
        let (top, bottom) = (&rows[0][x0 * bpp..(x0 + 2 * n) * bpp], &rows[1][x0 * bpp..(x0 + 2 * n) * bpp]);
        let interior = (&mut r[first..last], &mut g[first..last], &mut b[first..last]);
        match layout.encoding {
            PixelEncoding::Rgb8 | PixelEncoding::Bgr8 => {
                let (ri, gi, bi) = interior;
                let (ri, bi) = if layout.encoding == PixelEncoding::Bgr8 { (bi, ri) } else { (ri, bi) };
                let planes = ri.iter_mut().zip(gi.iter_mut()).zip(bi.iter_mut());
                for (((r, g), b), (t, u)) in planes.zip(top.chunks_exact(6).zip(bottom.chunks_exact(6))) {
                    let sum = |c: usize| {
                        (t[c] as u32 + t[c + 3] as u32 + u[c] as u32 + u[c + 3] as u32) as f32 * 0.25
                    };
                    (*r, *g, *b) = (sum(0), sum(1), sum(2));
                }
            }
            PixelEncoding::Mono8 => {
                let (ri, gi, bi) = interior;
                let planes = ri.iter_mut().zip(gi.iter_mut()).zip(bi.iter_mut());
                for (((r, g), b), (t, u)) in planes.zip(top.chunks_exact(2).zip(bottom.chunks_exact(2))) {
                    let v = (t[0] as u32 + t[1] as u32 + u[0] as u32 + u[1] as u32) as f32 * 0.25;
                    (*r, *g, *b) = (v, v, v);
                }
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

    /// The definition, pixel by pixel: padded (x, y) reads source pixel (x - left, y - top)
    /// clamped into the frame.
    fn planar_reference(layout: &FrameLayout, pixels: &[u8], p: &Padding) -> Vec<f32> {
        let (pw, ph) = (p.padded_width(), p.padded_height());
        let (order, bpp): ([usize; 3], usize) = match layout.encoding {
            PixelEncoding::Rgb8 => ([0, 1, 2], 3),
            PixelEncoding::Bgr8 => ([2, 1, 0], 3),
            PixelEncoding::Mono8 => ([0, 0, 0], 1),
        };
        let mut out = vec![0.0; 3 * pw * ph];
        for (c, &offset) in order.iter().enumerate() {
            for y in 0..ph {
                for x in 0..pw {
                    let (sx, sy) = (Padding::source(x, p.left, p.width), Padding::source(y, p.top, p.height));
                    out[c * pw * ph + y * pw + x] =
                        pixels[sy * layout.row_stride as usize + sx * bpp + offset] as f32;
                }
            }
        }
        out
    }

    /// A `w × h` camera frame of `encoding` whose rows carry `row_pad` unused bytes.
    fn camera_frame(encoding: PixelEncoding, w: u32, h: u32, row_pad: u32) -> (FrameLayout, Vec<u8>) {
        let bpp = if encoding == PixelEncoding::Mono8 { 1 } else { 3 };
        let stride = w * bpp + row_pad;
        let layout =
            FrameLayout { camera: CameraId::Left, encoding, width: w, height: h, row_stride: stride };
        let pixels = (0..(stride * h) as usize).map(|i| (i * 37 % 251) as u8).collect();
        (layout, pixels)
    }

    #[test]
    fn every_encoding_and_padding_matches_the_pixelwise_definition() {
        for encoding in [PixelEncoding::Rgb8, PixelEncoding::Bgr8, PixelEncoding::Mono8] {
            for (w, h, multiple) in [(37, 11, 8), (32, 16, 16), (5, 3, 32), (1, 1, 4)] {
                let (layout, pixels) = camera_frame(encoding, w, h, 3);
                let p = Padding::new(w as usize, h as usize, multiple);
                let mut out = vec![-1.0; 3 * p.padded_width() * p.padded_height()];
                camera_to_planar_rgb(&layout, &pixels, &p, &mut out);
                assert_eq!(out, planar_reference(&layout, &pixels, &p), "{encoding:?} {w}x{h} /{multiple}");
            }
        }
    }

    /// 2 × 2 means of the full-resolution planes, the encoder graph's own pool.
    fn pooled_reference(full: &[f32], pw: usize, ph: usize) -> Vec<f32> {
        let (qw, qh) = (pw / 2, ph / 2);
        let mut out = vec![0.0; 3 * qw * qh];
        for c in 0..3 {
            for y in 0..qh {
                for x in 0..qw {
                    let at = |dy: usize, dx: usize| full[c * pw * ph + (2 * y + dy) * pw + 2 * x + dx];
                    out[c * qw * qh + y * qw + x] = (at(0, 0) + at(0, 1) + at(1, 0) + at(1, 1)) / 4.0;
                }
            }
        }
        out
    }

    #[test]
    fn the_pooled_conversion_is_the_pool_of_the_full_one_bit_for_bit() {
        // Odd and even left/top pads (KITTI's 1242x375 pads 3 | 3 and 4 | 5), frames narrower
        // than their pads, and one pixel.
        for encoding in [PixelEncoding::Rgb8, PixelEncoding::Bgr8, PixelEncoding::Mono8] {
            for (w, h, multiple) in
                [(1242, 375, 32), (37, 11, 8), (38, 12, 8), (32, 16, 16), (5, 3, 32), (1, 1, 4)]
            {
                let (layout, pixels) = camera_frame(encoding, w, h, 5);
                let p = Padding::new(w as usize, h as usize, multiple);
                let (pw, ph) = (p.padded_width(), p.padded_height());
                let mut full = vec![-1.0; 3 * pw * ph];
                camera_to_planar_rgb(&layout, &pixels, &p, &mut full);
                let mut pooled = vec![-1.0; 3 * pw * ph / 4];
                camera_to_planar_rgb_pooled(&layout, &pixels, &p, &mut pooled);
                let reference = pooled_reference(&full, pw, ph);
                assert!(
                    pooled.iter().zip(&reference).all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{encoding:?} {w}x{h} /{multiple}"
                );
            }
        }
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
