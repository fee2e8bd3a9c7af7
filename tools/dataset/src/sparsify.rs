//! The paper's LiDAR sparsity settings, implemented once for the whole project.
//!
//! - **Uniform N points** ([`uniform_points`]): N pixels drawn uniformly without
//!   replacement among the valid pixels of a disparity map. The paper subsamples KITTI's
//!   semi-dense ground truth this way (300, 1000, 3000 points, following S3); on synthetic
//!   frames the map is the dense ground truth, on a real KITTI frame without ground truth it
//!   can be the projected scan ([`project_scan`]).
//! - **N beams** ([`beam_subset`]): only the points of `n_beams` of the LiDAR's rings (4, 8,
//!   16), chosen by [`beam_rings`] among the rings that reach the camera's image, sampled
//!   more densely in the lower part of the scan (as Pseudo-LiDAR++ and the paper do).
//!
//! Samples come back as a [`SparseDisparity`]: a list of `(u, v, disparity)` at integer
//! pixels, with [`SparseDisparity::to_dense`] for a map where 0 means "no point".

use crate::frame::Frame;
use crate::raster::Raster;
use crate::rng::Rng;
use crate::scan::LidarScan;
use graft_schemas::{LidarPoint, StereoCalibration};
use std::fmt;
use std::ops::RangeInclusive;
use std::str::FromStr;

/// One sparse disparity sample at pixel `(u, v)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SparsePoint {
    /// Column in pixels, from the left (< the image width).
    pub u: u32,
    /// Row in pixels, from the top (< the image height).
    pub v: u32,
    /// Disparity in pixels (> 0).
    pub disparity: f32,
}

/// Sparse disparity samples for a `width`×`height` image, sorted by row then column, at
/// most one per pixel.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SparseDisparity {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The samples, sorted by `(v, u)`, at most one per pixel.
    pub points: Vec<SparsePoint>,
}

impl SparseDisparity {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when there is no sample.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The samples as a dense map, 0 where there is none (the form an initial-disparity
    /// pre-fill such as IP-Basic takes).
    pub fn to_dense(&self) -> Raster<f32> {
        let mut map = Raster::new(self.width, self.height);
        for p in &self.points {
            map.set(p.u, p.v, p.disparity);
        }
        map
    }

    /// Every valid (> 0) pixel of a map as a sample.
    pub fn from_dense(map: &Raster<f32>) -> Self {
        let w = map.width();
        let points = map
            .as_slice()
            .iter()
            .enumerate()
            .filter(|(_, &d)| d > 0.0)
            .map(|(i, &d)| SparsePoint { u: i as u32 % w, v: i as u32 / w, disparity: d })
            .collect();
        Self { width: w, height: map.height(), points }
    }
}

/// `n` pixels drawn uniformly without replacement among the valid (> 0) pixels of
/// `disparity`, deterministically from `seed`; all valid pixels when there are fewer.
///
/// ```
/// use graft_dataset::{uniform_points, Raster};
/// let map = Raster::from_vec(4, 2, vec![0.0, 1.0, 2.0, 0.0, 3.0, 0.0, 5.0, 6.0]).unwrap();
/// let s = uniform_points(&map, 3, 42);
/// assert_eq!(s.len(), 3);
/// assert!(s.points.iter().all(|p| map.get(p.u, p.v) == p.disparity));
/// assert_eq!(s, uniform_points(&map, 3, 42));
/// ```
pub fn uniform_points(disparity: &Raster<f32>, n: usize, seed: u64) -> SparseDisparity {
    let mut valid: Vec<u32> =
        disparity.as_slice().iter().enumerate().filter(|(_, &d)| d > 0.0).map(|(i, _)| i as u32).collect();
    let n = n.min(valid.len());
    // Partial Fisher–Yates: the first n entries become a uniform sample.
    let mut rng = Rng::new(seed, 0x756e_6966);
    for i in 0..n {
        let j = i + rng.below((valid.len() - i) as u64) as usize;
        valid.swap(i, j);
    }
    let mut chosen = valid[..n].to_vec();
    chosen.sort_unstable();
    let w = disparity.width();
    let data = disparity.as_slice();
    let points =
        chosen.iter().map(|&i| SparsePoint { u: i % w, v: i / w, disparity: data[i as usize] }).collect();
    SparseDisparity { width: w, height: disparity.height(), points }
}

/// Projects LiDAR points into the left image as disparities `f·b / depth` at the nearest
/// pixel (pixel centres at integer coordinates), keeping the nearest point per pixel:
/// KITTI's `velodyne_raw` convention. Points behind the camera or outside the image are
/// dropped.
pub fn project_scan(
    points: &[LidarPoint],
    calib: &StereoCalibration,
    width: u32,
    height: u32,
) -> SparseDisparity {
    let project = Projector::new(calib);
    let fb = calib.focal_baseline();
    let mut best = Raster::<f32>::new(width, height);
    for pt in points {
        let Some((u, v, z)) = project.pixel(pt) else { continue };
        let (u, v) = (u.round(), v.round());
        if u < 0.0 || v < 0.0 || u >= width as f64 || v >= height as f64 {
            continue;
        }
        let d = (fb / z) as f32;
        let (u, v) = (u as u32, v as u32);
        if d > best.get(u, v) {
            best.set(u, v, d);
        }
    }
    SparseDisparity::from_dense(&best)
}

/// LiDAR → left image with the matrix computed once (`velo_to_left_image()` per point is
/// slow in debug builds).
struct Projector {
    p: [[f64; 4]; 3],
}

impl Projector {
    fn new(calib: &StereoCalibration) -> Self {
        let m = calib.velo_to_left_image();
        Self { p: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])) }
    }

    /// `(u, v, depth)` of a point at least 0.1 m in front of the camera.
    #[inline]
    fn pixel(&self, pt: &LidarPoint) -> Option<(f64, f64, f64)> {
        let (x, y, z) = (pt.x as f64, pt.y as f64, pt.z as f64);
        let row = |r: &[f64; 4]| r[0] * x + r[1] * y + r[2] * z + r[3];
        let w = row(&self.p[2]);
        (w >= 0.1).then(|| (row(&self.p[0]) / w, row(&self.p[1]) / w, w))
    }
}

/// The rings of `scan` that reach a `width`×`height` image: from the first to the last
/// ring with at least 1% of its points (and at least 5 points) inside the image. `None`
/// when no ring does.
pub fn visible_rings(
    scan: &LidarScan,
    calib: &StereoCalibration,
    width: u32,
    height: u32,
) -> Option<RangeInclusive<u8>> {
    let n = scan.ring_count();
    let mut total = vec![0usize; n];
    let mut inside = vec![0usize; n];
    let project = Projector::new(calib);
    for (pt, &r) in scan.points.iter().zip(&scan.rings) {
        total[r as usize] += 1;
        if let Some((u, v, _)) = project.pixel(pt) {
            if (-0.5..width as f64 - 0.5).contains(&u) && (-0.5..height as f64 - 0.5).contains(&v) {
                inside[r as usize] += 1;
            }
        }
    }
    let seen = |r: usize| inside[r] >= 5 && inside[r] * 100 >= total[r];
    let first = (0..n).find(|&r| seen(r))?;
    let last = (0..n).rev().find(|&r| seen(r))?;
    Some(first as u8..=last as u8)
}

/// Which `n_beams` rings of the band `top..=bottom` (ring 0 = highest) to keep, denser
/// towards the bottom: with `t = i / (n - 1)`, the i-th ring is `bottom - round(S (t + t²) / 2)`
/// for a band of `S + 1` rings, so the gaps grow linearly from the bottom ring (always
/// kept) to the top ring (always kept); the top gap is 2-3 times the bottom one. All rings
/// when `n_beams` is at least the band's size; the bottom ring alone for one beam. Sorted
/// top to bottom.
///
/// ```
/// use graft_dataset::beam_rings;
/// assert_eq!(beam_rings(0..=48, 4), vec![0, 21, 37, 48]);
/// // The rings of KITTI's HDL-64E that reach its left image are 0..=44 or 0..=45.
/// assert_eq!(beam_rings(0..=44, 4), vec![0, 20, 34, 44]);
/// assert_eq!(beam_rings(10..=12, 8), vec![10, 11, 12]);
/// ```
pub fn beam_rings(band: RangeInclusive<u8>, n_beams: usize) -> Vec<u8> {
    let (top, bottom) = (*band.start(), *band.end());
    if n_beams == 0 || top > bottom {
        return Vec::new();
    }
    let span = (bottom - top) as usize;
    if n_beams > span {
        return band.collect();
    }
    if n_beams == 1 {
        return vec![bottom];
    }
    let mut rings = Vec::with_capacity(n_beams);
    let mut last: Option<usize> = None;
    for i in 0..n_beams {
        let t = i as f64 / (n_beams - 1) as f64;
        let mut off = (span as f64 * (t + t * t) / 2.0).round() as usize;
        // Rounding may collide near the dense end: keep the rings distinct.
        if let Some(prev) = last {
            off = off.max(prev + 1);
        }
        // Leave room for the rings still to come.
        off = off.min(span - (n_beams - 1 - i));
        last = Some(off);
        rings.push(bottom - off as u8);
    }
    rings.reverse();
    rings
}

/// The points of `n_beams` rings of `scan`, chosen by [`beam_rings`] within `band`
/// (typically [`visible_rings`]: the rings that reach the camera).
pub fn beam_subset(scan: &LidarScan, band: RangeInclusive<u8>, n_beams: usize) -> LidarScan {
    scan.with_rings(&beam_rings(band, n_beams))
}

/// A reproducible sampling seed for frame `name` of a dataset with seed `dataset_seed`
/// (what `graft-sim --guidance` uses for uniform sampling).
pub fn rng_seed(dataset_seed: u64, name: &str) -> u64 {
    name.bytes().fold(crate::rng::mix64(dataset_seed ^ 0x6775_6964), |h, b| crate::rng::mix64(h ^ b as u64))
}

/// A sparsity setting of the paper, for evaluation harnesses and demos.
///
/// Parses from and prints as `uniform:300`, `beams:4`, `full`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Sparsity {
    /// N points sampled uniformly from the ground truth (or, without ground truth, from the
    /// projected scan).
    Uniform(usize),
    /// The projected points of N rings.
    Beams(usize),
    /// The whole projected scan (64-beam).
    Full,
}

impl Sparsity {
    /// The six settings of the paper's main table: 300/1000/3000 points, 4/8/16 beams.
    pub const PAPER: [Sparsity; 6] = [
        Sparsity::Uniform(300),
        Sparsity::Uniform(1000),
        Sparsity::Uniform(3000),
        Sparsity::Beams(4),
        Sparsity::Beams(8),
        Sparsity::Beams(16),
    ];

    /// The guidance this setting gives for `frame`, deterministic in `seed` (only uniform
    /// sampling is random).
    pub fn sample(&self, frame: &Frame, seed: u64) -> SparseDisparity {
        let (w, h) = (frame.width(), frame.height());
        match *self {
            Sparsity::Uniform(n) => match &frame.truth {
                Some(gt) => uniform_points(&gt.disparity, n, seed),
                None => {
                    uniform_points(&project_scan(&frame.scan.points, &frame.calib, w, h).to_dense(), n, seed)
                }
            },
            Sparsity::Beams(n) => match visible_rings(&frame.scan, &frame.calib, w, h) {
                Some(band) => project_scan(&beam_subset(&frame.scan, band, n).points, &frame.calib, w, h),
                None => SparseDisparity { width: w, height: h, points: Vec::new() },
            },
            Sparsity::Full => project_scan(&frame.scan.points, &frame.calib, w, h),
        }
    }
}

impl Sparsity {
    /// Folder name for pre-computed guidance in a dataset: `sparse_uniform_300`,
    /// `sparse_beams_4`, `sparse_full`.
    pub fn dir_name(&self) -> String {
        match self {
            Sparsity::Uniform(n) => format!("sparse_uniform_{n}"),
            Sparsity::Beams(n) => format!("sparse_beams_{n}"),
            Sparsity::Full => "sparse_full".to_string(),
        }
    }
}

impl fmt::Display for Sparsity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Sparsity::Uniform(n) => write!(f, "uniform:{n}"),
            Sparsity::Beams(n) => write!(f, "beams:{n}"),
            Sparsity::Full => f.write_str("full"),
        }
    }
}

/// A [`Sparsity`] string that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is not a sparsity setting (expected uniform:N, beams:N or full)")]
pub struct ParseSparsityError(String);

impl FromStr for Sparsity {
    type Err = ParseSparsityError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = || ParseSparsityError(s.to_string());
        if s == "full" {
            return Ok(Sparsity::Full);
        }
        let (kind, n) = s.split_once(':').ok_or_else(err)?;
        let n: usize = n.parse().map_err(|_| err())?;
        match kind {
            "uniform" => Ok(Sparsity::Uniform(n)),
            "beams" if n > 0 => Ok(Sparsity::Beams(n)),
            _ => Err(err()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beam_rings_are_denser_at_the_bottom() {
        for n in [4usize, 8, 16] {
            let r = beam_rings(0..=47, n);
            assert_eq!(r.len(), n);
            assert_eq!((r[0], r[n - 1]), (0, 47));
            assert!(r.windows(2).all(|w| w[0] < w[1]));
            let gaps: Vec<u8> = r.windows(2).map(|w| w[1] - w[0]).collect();
            assert!(gaps.first() >= gaps.last(), "{n}: {gaps:?}");
            assert!(gaps[0] as f32 >= 1.8 * gaps[n - 2] as f32, "{n}: {gaps:?}");
        }
        assert_eq!(beam_rings(5..=5, 4), vec![5]);
        assert_eq!(beam_rings(0..=63, 1), vec![63]);
        assert!(beam_rings(0..=63, 0).is_empty());
    }

    #[test]
    fn uniform_sampling_is_uniform_and_without_replacement() {
        let map =
            Raster::from_vec(100, 100, (0..10_000).map(|i| if i % 2 == 0 { 1.0 } else { 0.0 }).collect())
                .unwrap();
        let s = uniform_points(&map, 3000, 1);
        assert_eq!(s.len(), 3000);
        let mut idx: Vec<u32> = s.points.iter().map(|p| p.v * 100 + p.u).collect();
        idx.dedup();
        assert_eq!(idx.len(), 3000, "distinct and sorted");
        assert!(s.points.iter().all(|p| p.u % 2 == 0));
        // Rows are hit evenly: top half vs bottom half.
        let top = s.points.iter().filter(|p| p.v < 50).count();
        assert!((1350..1650).contains(&top), "{top}");
        assert_ne!(uniform_points(&map, 300, 1), uniform_points(&map, 300, 2));
        assert_eq!(uniform_points(&map, 99_999, 1).len(), 5000);
    }

    #[test]
    fn sparsity_strings_round_trip() {
        for s in Sparsity::PAPER.iter().chain([Sparsity::Full].iter()) {
            assert_eq!(s.to_string().parse::<Sparsity>().unwrap(), *s);
        }
        assert_eq!(Sparsity::Uniform(300).dir_name(), "sparse_uniform_300");
        assert!("beams:0".parse::<Sparsity>().is_err());
        assert!("random".parse::<Sparsity>().is_err());
    }
}
