//! LiDAR points → the rectified left image: the sparse depth and disparity that the pre-fill
//! and the network start from.
//!
//! A point `X` (LiDAR frame) projects with the rig's combined matrix
//! `P2 · R0_rect · Tr_velo_to_cam` ([`StereoCalibration::velo_to_left_image`]) to
//! `(u, v) = (p.x / p.z, p.y / p.z)` at depth `Z = p.z`, and lands in the pixel whose centre is
//! nearest: column `⌊u + 0.5⌋`, row `⌊v + 0.5⌋` (pixel centres at integer coordinates, as in
//! KITTI's projection matrices). Dropped, and counted in [`ProjectionStats`]: non-finite
//! points, points behind or too close to the camera (`Z ≤ min_depth_m`), beyond the depth
//! limit (`Z > max_depth_m`), outside the image, and points hidden behind a nearer one in the
//! same pixel (a z-buffer: the nearest point wins; on equal depth the earlier one).
//!
//! Outputs go to a [`SparseScan`] allocated once per image size: the projector writes the
//! kept points and the full-resolution maps into it without allocating, and clears only
//! the pixels the previous scan wrote.

use graft_schemas::{KittiCalibError, LidarPoint, StereoCalibration};
use nalgebra::Matrix3x4;

/// What the projection keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectionConfig {
    /// Points with depth `Z` at or below this are dropped as behind the camera (metres). The
    /// default 0.1 m is also where IP-Basic starts to read a depth as "empty".
    pub min_depth_m: f64,
    /// Points with depth `Z` beyond this are dropped (metres). The default 80 m is KITTI's
    /// evaluation range and stays below IP-Basic's 100 m inversion constant, beyond which
    /// depths would be lost.
    pub max_depth_m: f64,
}

impl Default for ProjectionConfig {
    fn default() -> Self {
        Self { min_depth_m: 0.1, max_depth_m: 80.0 }
    }
}

/// Why a projector or a projection could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum ProjectionError {
    /// The image has no pixel, or more than `u32` can index.
    #[error("image size {width}x{height} is not supported")]
    BadImageSize { width: usize, height: usize },
    /// The depth limits are not `0 <= min < max`, finite.
    #[error("depth limits must satisfy 0 <= min < max (finite), got min {min} m, max {max} m")]
    BadDepthLimits { min: f64, max: f64 },
    /// The calibration is degenerate.
    #[error("calibration: {0}")]
    Calibration(#[from] KittiCalibError),
    /// A [`SparseScan`] made for another image size.
    #[error("scan buffer is {found_width}x{found_height}, the projector is {width}x{height}")]
    ScanSize { found_width: usize, found_height: usize, width: usize, height: usize },
    /// A reduction factor of zero, or an output buffer of the wrong size.
    #[error("cannot reduce by {factor} into {found} values (expected {expected})")]
    BadReduction { factor: usize, found: usize, expected: usize },
}

/// A point that made it into the maps.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ProjectedPoint {
    /// Image column, sub-pixel.
    pub u: f32,
    /// Image row, sub-pixel.
    pub v: f32,
    /// Depth along the left camera's optical axis, metres.
    pub depth: f32,
    /// Disparity `f·b / depth`, pixels.
    pub disparity: f32,
    /// The pixel it landed in, `row * width + column`.
    pub pixel: u32,
    /// Its index in the scan.
    pub index: u32,
}

/// Why points were dropped, for the daemon's per-frame log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ProjectionStats {
    /// Points in the scan.
    pub input: usize,
    /// Points kept: one per pixel written.
    pub kept: usize,
    /// NaN or infinite coordinates.
    pub non_finite: usize,
    /// Depth at or below `min_depth_m` (behind or too close to the camera).
    pub behind: usize,
    /// Depth beyond `max_depth_m`.
    pub beyond_range: usize,
    /// Projected outside the image.
    pub outside_image: usize,
    /// Lost the z-buffer to a nearer point in the same pixel.
    pub occluded: usize,
}

/// Projects scans for one rig and image size.
#[derive(Debug, Clone)]
pub struct Projector {
    matrix: Matrix3x4<f64>,
    focal_baseline: f64,
    width: usize,
    height: usize,
    config: ProjectionConfig,
}

impl Projector {
    /// A projector into the `width` x `height` rectified left image of `calib`.
    pub fn new(
        calib: &StereoCalibration,
        width: usize,
        height: usize,
        config: ProjectionConfig,
    ) -> Result<Self, ProjectionError> {
        calib.check()?;
        if width == 0 || height == 0 || width.checked_mul(height).is_none_or(|n| n > u32::MAX as usize) {
            return Err(ProjectionError::BadImageSize { width, height });
        }
        let (min, max) = (config.min_depth_m, config.max_depth_m);
        if !(min.is_finite() && max.is_finite() && min >= 0.0 && min < max) {
            return Err(ProjectionError::BadDepthLimits { min, max });
        }
        Ok(Self {
            matrix: calib.velo_to_left_image(),
            focal_baseline: calib.focal_baseline(),
            width,
            height,
            config,
        })
    }

    /// Image width.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.height
    }

    /// `f·b` of the rig (disparity = this / depth).
    pub fn focal_baseline(&self) -> f64 {
        self.focal_baseline
    }

    /// A scan buffer for this projector, with room for `points` kept points before it grows.
    pub fn scan_buffer(&self, points: usize) -> SparseScan {
        SparseScan::new(self.width, self.height, points)
    }

    /// Projects `points` into `out`, replacing what it held.
    pub fn project(
        &self,
        points: &[LidarPoint],
        out: &mut SparseScan,
    ) -> Result<ProjectionStats, ProjectionError> {
        if (out.width, out.height) != (self.width, self.height) {
            return Err(ProjectionError::ScanSize {
                found_width: out.width,
                found_height: out.height,
                width: self.width,
                height: self.height,
            });
        }
        out.clear();
        let mut stats = ProjectionStats { input: points.len(), ..Default::default() };
        let m = &self.matrix;
        let (w, h) = (self.width as f64, self.height as f64);
        for (index, point) in points.iter().enumerate() {
            if !point.is_finite() {
                stats.non_finite += 1;
                continue;
            }
            let (x, y, z) = (point.x as f64, point.y as f64, point.z as f64);
            let depth = m[(2, 0)] * x + m[(2, 1)] * y + m[(2, 2)] * z + m[(2, 3)];
            if depth <= self.config.min_depth_m {
                stats.behind += 1;
                continue;
            }
            if depth > self.config.max_depth_m {
                stats.beyond_range += 1;
                continue;
            }
            let u = (m[(0, 0)] * x + m[(0, 1)] * y + m[(0, 2)] * z + m[(0, 3)]) / depth;
            let v = (m[(1, 0)] * x + m[(1, 1)] * y + m[(1, 2)] * z + m[(1, 3)]) / depth;
            let (col, row) = ((u + 0.5).floor(), (v + 0.5).floor());
            // Compared as floats: a far-off u must not wrap when cast.
            if !(col >= 0.0 && col < w && row >= 0.0 && row < h) {
                stats.outside_image += 1;
                continue;
            }
            let pixel = row as usize * self.width + col as usize;
            let projected = ProjectedPoint {
                u: u as f32,
                v: v as f32,
                depth: depth as f32,
                disparity: (self.focal_baseline / depth) as f32,
                pixel: pixel as u32,
                index: index as u32,
            };
            let slot = out.owner[pixel];
            if slot == NO_POINT {
                out.owner[pixel] = out.points.len() as u32;
                out.points.push(projected);
            } else {
                stats.occluded += 1;
                let held = &mut out.points[slot as usize];
                if projected.depth < held.depth {
                    *held = projected;
                } else {
                    continue;
                }
            }
            out.depth[pixel] = projected.depth;
            out.disparity[pixel] = projected.disparity;
        }
        stats.kept = out.points.len();
        Ok(stats)
    }
}

const NO_POINT: u32 = u32::MAX;

/// The projection of one scan: kept points and full-resolution sparse maps (0 = no point).
#[derive(Debug, Clone)]
pub struct SparseScan {
    width: usize,
    height: usize,
    points: Vec<ProjectedPoint>,
    depth: Vec<f32>,
    disparity: Vec<f32>,
    /// Per pixel, the index in `points` of the point that holds it.
    owner: Vec<u32>,
}

impl SparseScan {
    /// Empty maps of `width` x `height`, with room for `points` kept points before growing.
    pub fn new(width: usize, height: usize, points: usize) -> Self {
        let len = width * height;
        Self {
            width,
            height,
            points: Vec::with_capacity(points.min(len)),
            depth: vec![0.0; len],
            disparity: vec![0.0; len],
            owner: vec![NO_POINT; len],
        }
    }

    /// Image width.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The kept points, one per written pixel, in the order their pixels were first hit.
    pub fn points(&self) -> &[ProjectedPoint] {
        &self.points
    }

    /// Sparse depth, metres, row-major (0 = no point): the pre-fill's input.
    pub fn depth(&self) -> &[f32] {
        &self.depth
    }

    /// Sparse disparity, pixels, row-major (0 = no point).
    pub fn disparity(&self) -> &[f32] {
        &self.disparity
    }

    /// Forgets the scan, touching only the pixels it wrote.
    pub fn clear(&mut self) {
        for p in &self.points {
            let i = p.pixel as usize;
            self.depth[i] = 0.0;
            self.disparity[i] = 0.0;
            self.owner[i] = NO_POINT;
        }
        self.points.clear();
    }

    /// Size of the map [`reduce_disparity`](Self::reduce_disparity) writes:
    /// `(⌈width / factor⌉, ⌈height / factor⌉)`.
    pub fn reduced_size(&self, factor: usize) -> (usize, usize) {
        (self.width.div_ceil(factor.max(1)), self.height.div_ceil(factor.max(1)))
    }

    /// The sparse disparity at `1/factor` resolution (e.g. RAFT-Stereo's feature resolution
    /// 1/2^n_downsample): each coarse cell takes its nearest point (largest disparity, as the
    /// z-buffer), expressed in coarse pixels (`disparity / factor`); 0 where the cell holds
    /// no point. Returns the number of cells written.
    pub fn reduce_disparity(&self, factor: usize, out: &mut [f32]) -> Result<usize, ProjectionError> {
        let (cw, ch) = self.reduced_size(factor);
        if factor == 0 || out.len() != cw * ch {
            return Err(ProjectionError::BadReduction { factor, found: out.len(), expected: cw * ch });
        }
        out.fill(0.0);
        let mut cells = 0;
        for p in &self.points {
            let (row, col) = (p.pixel as usize / self.width, p.pixel as usize % self.width);
            let cell = &mut out[(row / factor) * cw + col / factor];
            let d = p.disparity / factor as f32;
            if *cell == 0.0 {
                cells += 1;
            }
            if d > *cell {
                *cell = d;
            }
        }
        Ok(cells)
    }
}

/// `n` points of `points` that land in the `width × height` left image, chosen uniformly at
/// random (deterministic in `seed`): a cheap, sparse LiDAR made from a dense scan, as the
/// demo, the tests and `graftd infer --points` use it. `n = 0` keeps every point.
pub fn sample_visible_points(
    points: &[LidarPoint],
    calib: &StereoCalibration,
    width: usize,
    height: usize,
    n: usize,
    seed: u64,
) -> Vec<LidarPoint> {
    if n == 0 {
        return points.to_vec();
    }
    let p = calib.velo_to_left_image();
    let (w, h) = (width as f64, height as f64);
    let mut visible: Vec<LidarPoint> = points
        .iter()
        .copied()
        .filter(|pt| {
            let q = p * nalgebra::Vector4::new(pt.x as f64, pt.y as f64, pt.z as f64, 1.0);
            q.z > ProjectionConfig::default().min_depth_m
                && (0.0..w).contains(&(q.x / q.z))
                && (0.0..h).contains(&(q.y / q.z))
        })
        .collect();
    // Partial Fisher-Yates driven by splitmix64: the first n are a uniform sample.
    let mut state = seed;
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let n = n.min(visible.len());
    for i in 0..n {
        let j = i + (next() % (visible.len() - i) as u64) as usize;
        visible.swap(i, j);
    }
    visible.truncate(n);
    visible
}
