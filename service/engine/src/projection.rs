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
//!
//! Cost: most of a 360° scan is behind the camera or outside its field of view. A
//! branch-free f32 pre-filter (AVX2 / AVX-512 when the CPU has them) settles those points
//! with a margin wider than its rounding, and only the rest take the exact f64 path above,
//! so results are those of the plain per-point projection (tested against it). Full
//! 64-beam KITTI scan, 120k points, one core of the developers' 2-vCPU Xeon VM, noisy:
//! 0.88 → 0.50-0.52 ms (`cargo bench --bench micro -- lidar_projection`).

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
    BadImageSize {
        /// The width (px).
        width: usize,
        /// The height (px).
        height: usize,
    },
    /// The depth limits are not `0 <= min < max`, finite.
    #[error("depth limits must satisfy 0 <= min < max (finite), got min {min} m, max {max} m")]
    BadDepthLimits {
        /// The nearest depth (m).
        min: f64,
        /// The farthest depth (m).
        max: f64,
    },
    /// The calibration is degenerate.
    #[error("calibration: {0}")]
    Calibration(#[from] KittiCalibError),
    /// A [`SparseScan`] made for another image size.
    #[error("scan buffer is {found_width}x{found_height}, the projector is {width}x{height}")]
    ScanSize {
        /// The scan's width (px).
        found_width: usize,
        /// The scan's height (px).
        found_height: usize,
        /// The projector's width (px).
        width: usize,
        /// The projector's height (px).
        height: usize,
    },
    /// A reduction factor of zero, or an output buffer of the wrong size.
    #[error("cannot reduce by {factor} into {found} values (expected {expected})")]
    BadReduction {
        /// The reduction factor.
        factor: usize,
        /// Values the output holds.
        found: usize,
        /// Values it should hold.
        expected: usize,
    },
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
        // Not `check_for_image`: a crop of a rig's image may hold its principal point outside,
        // and nothing here breaks if so (points just land outside).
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
        let prefilter = Prefilter::new(m, self.width, self.height, &self.config);
        let mut candidates = [false; CHUNK];
        for (first, chunk) in points.chunks(CHUNK).enumerate().map(|(c, p)| (c * CHUNK, p)) {
            prefilter.classify(chunk, &mut candidates, &mut stats);
            for (i, (point, &candidate)) in chunk.iter().zip(&candidates).enumerate() {
                if !candidate {
                    continue;
                }
                // The exact test, in f64, for what the pre-filter could not decide.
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
                let nu = m[(0, 0)] * x + m[(0, 1)] * y + m[(0, 2)] * z + m[(0, 3)];
                let nv = m[(1, 0)] * x + m[(1, 1)] * y + m[(1, 2)] * z + m[(1, 3)];
                let (u, v) = (nu / depth, nv / depth);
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
                    index: (first + i) as u32,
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
            }
        }
        stats.kept = out.points.len();
        Ok(stats)
    }
}

const NO_POINT: u32 = u32::MAX;

/// Points classified per pre-filter pass.
const CHUNK: usize = 64;

/// A branch-free f32 pass that settles most points of a scan (behind the camera or outside
/// its field of view) so that only the ~1/6 near or in the image take the exact f64 path.
/// Each decision holds with a margin larger than the f32 rounding error, bounded per row
/// by `ROUNDING · max|m_j| · (|x| + |y| + |z| + 1)`: the pre-filter never changes a
/// result, it only skips work.
struct Prefilter {
    rows: [[f32; 4]; 3],
    /// Per row, `ROUNDING · max_j |m_j|`.
    bound: [f32; 3],
    /// `(min, max)` depth and `(width + 1, height + 1)` as f32.
    depth: (f32, f32),
    size: (f32, f32),
}

/// Relative bound of the f32 evaluation's error (a few roundings of 2^-24 each, with a wide margin).
const ROUNDING: f32 = 1e-5;

impl Prefilter {
    fn new(m: &Matrix3x4<f64>, width: usize, height: usize, config: &ProjectionConfig) -> Self {
        let row = |r: usize| [0, 1, 2, 3].map(|c| m[(r, c)] as f32);
        let bound = |r: usize| ROUNDING * (0..4).map(|c| m[(r, c)].abs() as f32).fold(0.0, f32::max);
        Self {
            rows: [row(0), row(1), row(2)],
            bound: [bound(0), bound(1), bound(2)],
            depth: (config.min_depth_m as f32, config.max_depth_m as f32),
            size: ((width + 1) as f32, (height + 1) as f32),
        }
    }

    /// Classifies up to [`CHUNK`] points into `candidate` (true: the exact test decides) and
    /// counts the others into `stats`. Branch-free over fixed-size arrays, so it vectorises.
    fn classify(&self, points: &[LidarPoint], candidate: &mut [bool; CHUNK], stats: &mut ProjectionStats) {
        classify(self, points, candidate, stats);
    }
}

crate::simd::multiversioned! {
/// [`Prefilter::classify`], for AVX2 and AVX-512 as well as the baseline (`simd::multiversioned!`).
fn classify(
    prefilter: &Prefilter,
    points: &[LidarPoint],
    candidate: &mut [bool; CHUNK],
    stats: &mut ProjectionStats,
) {
    {
        let (mut xs, mut ys, mut zs) = ([0.0f32; CHUNK], [0.0f32; CHUNK], [0.0f32; CHUNK]);
        for (i, p) in points.iter().enumerate() {
            (xs[i], ys[i], zs[i]) = (p.x, p.y, p.z);
        }
        let [r0, r1, r2] = &prefilter.rows;
        let bound = prefilter.bound;
        let (min, max) = prefilter.depth;
        let (w1, h1) = prefilter.size;
        let (mut behind, mut beyond, mut outside) = ([false; CHUNK], [false; CHUNK], [false; CHUNK]);
        for i in 0..CHUNK {
            let (x, y, z) = (xs[i], ys[i], zs[i]);
            // |Σ m_j x_j| error <= ROUNDING · max|m_j| · (|x| + |y| + |z| + 1), per row.
            let magnitude = x.abs() + y.abs() + z.abs() + 1.0;
            let eval = |r: &[f32; 4]| r[0] * x + r[1] * y + r[2] * z + r[3];
            let (d, nu, nv) = (eval(r2), eval(r0), eval(r1));
            let (ed, eu, ev) = (bound[2] * magnitude, bound[0] * magnitude, bound[1] * magnitude);
            let (lo, hi) = (d - ed, d + ed);
            // In pixels: u < -1 is nu < -depth; u > width + 1 is nu > (width + 1) depth.
            let off = (nu + eu < -hi) | (nu - eu > w1 * hi) | (nv + ev < -hi) | (nv - ev > h1 * hi);
            // NaN and infinities fail every comparison and stay candidates.
            behind[i] = hi <= min;
            beyond[i] = lo > max;
            outside[i] = (lo > min) & (hi <= max) & off;
            candidate[i] = !(behind[i] | beyond[i] | outside[i]);
        }
        let n = points.len();
        let count = |flags: &[bool; CHUNK]| flags[..n].iter().map(|&f| usize::from(f)).sum::<usize>();
        stats.behind += count(&behind);
        stats.beyond_range += count(&beyond);
        stats.outside_image += count(&outside);
    }
}
}

/// The projection of one scan: kept points and the full-resolution sparse depth (0 = no point).
#[derive(Debug, Clone)]
pub struct SparseScan {
    width: usize,
    height: usize,
    points: Vec<ProjectedPoint>,
    depth: Vec<f32>,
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

    /// Writes the sparse disparity (px, row-major, 0 = no point) into `out` (`width × height`):
    /// built from the kept points on demand, as only naive guidance needs the map (keeping it
    /// up to date cost every projection ~8 %).
    pub fn write_disparity(&self, out: &mut [f32]) {
        assert_eq!(out.len(), self.width * self.height, "disparity map size");
        out.fill(0.0);
        for p in &self.points {
            out[p.pixel as usize] = p.disparity;
        }
    }

    /// Forgets the scan, touching only the pixels it wrote.
    pub fn clear(&mut self) {
        for p in &self.points {
            let i = p.pixel as usize;
            self.depth[i] = 0.0;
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
