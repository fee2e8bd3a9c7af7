//! Pictures for people: colourised disparity, LiDAR overlays, a stacked preview.

use crate::error::DatasetError;
use crate::frame::Frame;
use crate::raster::Raster;
use crate::sparsify::{project_scan, SparseDisparity};
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{imageops, ExtendedColorType, ImageEncoder, Rgb, RgbImage};
use std::path::Path;

/// The "turbo" colour map (polynomial fit), `t` in [0, 1] from blue (far) to red (near).
pub fn turbo(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let poly = |c: [f32; 6]| c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
    let r = poly([0.135_721, 4.615_393, -42.660_32, 132.131_1, -152.942_4, 59.286_38]);
    let g = poly([0.091_402_6, 2.194_188, 4.842_967, -14.185_03, 4.277_299, 2.829_566]);
    let b = poly([0.106_673_3, 12.641_95, -60.582_05, 110.362_8, -89.903_11, 27.348_25]);
    [(r.clamp(0.0, 1.0) * 255.0) as u8, (g.clamp(0.0, 1.0) * 255.0) as u8, (b.clamp(0.0, 1.0) * 255.0) as u8]
}

/// A row-major disparity map (`width × height`) in colour: turbo on a square-root scale so
/// far structure stays visible, from blue (far) to red (near, at `max`); black where
/// invalid (≤ 0 or not finite). The workspace's one disparity colour map.
pub fn colorize_disparity(disparity: &[f32], width: u32, height: u32, max: f32) -> RgbImage {
    let mut img = RgbImage::new(width, height);
    for (p, &d) in img.pixels_mut().zip(disparity) {
        *p = if d > 0.0 && d.is_finite() { Rgb(turbo((d / max).sqrt())) } else { Rgb([0, 0, 0]) };
    }
    img
}

/// [`colorize_disparity`] of a raster; `max` defaults to its largest disparity.
pub fn colorize_raster(disparity: &Raster<f32>, max: Option<f32>) -> RgbImage {
    let max = max.unwrap_or_else(|| disparity.as_slice().iter().copied().fold(1.0, f32::max));
    colorize_disparity(disparity.as_slice(), disparity.width(), disparity.height(), max)
}

/// `image` in dark grey, with each sample drawn as a 2x2 dot coloured like
/// [`colorize_disparity`] with the same `max`.
pub fn overlay_points(image: &RgbImage, points: &SparseDisparity, max: f32) -> RgbImage {
    let mut img = image.clone();
    for p in img.pixels_mut() {
        let [r, g, b] = p.0.map(|c| c as u32);
        let grey = ((r + 2 * g + b) / 12) as u8;
        p.0 = [grey; 3];
    }
    let (w, h) = img.dimensions();
    for s in &points.points {
        let c = Rgb(turbo((s.disparity / max).sqrt()));
        for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let (u, v) = (s.u + du, s.v + dv);
            if u < w && v < h {
                img.put_pixel(u, v, c);
            }
        }
    }
    img
}

/// Left image, ground-truth disparity (when known) and LiDAR overlay stacked vertically,
/// resized to `width` pixels wide (`None`: full size).
pub fn preview(frame: &Frame, width: Option<u32>) -> RgbImage {
    let projected = project_scan(&frame.scan.points, &frame.calib, frame.width(), frame.height());
    let max = frame
        .truth
        .as_ref()
        .map(|t| t.disparity.as_slice().iter().copied().fold(1.0, f32::max))
        .unwrap_or_else(|| projected.points.iter().map(|p| p.disparity).fold(1.0, f32::max));
    let mut panels = vec![frame.left.clone()];
    if let Some(t) = &frame.truth {
        panels.push(colorize_raster(&t.disparity, Some(max)));
    }
    panels.push(overlay_points(&frame.left, &projected, max));
    let (w, h) = (frame.width(), frame.height());
    let mut out = RgbImage::new(w, h * panels.len() as u32);
    for (i, p) in panels.iter().enumerate() {
        imageops::replace(&mut out, p, 0, (i as u32 * h) as i64);
    }
    if let Some(target) = width.filter(|&t| t > 0 && t < w) {
        let height = (out.height() as u64 * target as u64 / w as u64) as u32;
        out = imageops::resize(&out, target, height, imageops::FilterType::Triangle);
    }
    out
}

/// Saves a picture as a small PNG (best compression: for documentation, not datasets).
pub fn save_png(path: &Path, img: &RgbImage) -> Result<(), DatasetError> {
    let file = std::fs::File::create(path).map_err(DatasetError::io(path))?;
    PngEncoder::new_with_quality(std::io::BufWriter::new(file), CompressionType::Best, FilterType::Adaptive)
        .write_image(img.as_raw(), img.width(), img.height(), ExtendedColorType::Rgb8)
        .map_err(DatasetError::image(path))
}
