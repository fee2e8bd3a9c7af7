//! Early-fusion inputs of the full GRAFT-Stereo model: 3-D points written into the XYZ
//! channels of both images (models/CONTRACT.md, "Early fusion").
//!
//! A point's X, Y, Z are metres in KITTI's rectified camera frame (`R0_rect · Tr_velo_to_cam`
//! of a LiDAR point); the point is projected with `P2` into the left and with `P3` into the
//! right image and written, the same three values in both, at the pixel whose centre is
//! nearest (as [`crate::projection`] does); 0 elsewhere. Where two points land in one pixel
//! the nearer wins. Two sources are combined, as in the paper: the LiDAR points themselves,
//! and the top-K most confident pixels of a completed depth map (the neural pre-fill),
//! back-projected through `P2` at their pixel centres.
//!
//! [`XyzChannels`] owns both images' planes for one frame size and allocates nothing after
//! construction; clearing touches only the pixels the last frame wrote.

use graft_schemas::{KittiCalibError, LidarPoint, StereoCalibration};
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3, Vector4};

/// Why the XYZ channels cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum FusionError {
    #[error("calibration: {0}")]
    /// The calibration is unusable.
    Calibration(#[from] KittiCalibError),
    #[error("the left projection P2 is not invertible")]
    /// The left projection P2 is not invertible.
    SingularProjection,
    #[error("image size {width}x{height} is not supported")]
    /// The image size is not supported.
    BadImageSize {
        /// The width (px).
        width: usize,
        /// The height (px).
        height: usize,
    },
    #[error("{what} has {found} values, expected {expected} ({width}x{height})")]
    /// A buffer does not hold `width * height` values.
    BufferSize {
        /// Which buffer.
        what: &'static str,
        /// Values it holds.
        found: usize,
        /// Values it should hold.
        expected: usize,
        /// The frame's width (px).
        width: usize,
        /// The frame's height (px).
        height: usize,
    },
}

/// One image's three planes (X, Y, Z) and the pixels written since the last clear.
#[derive(Debug)]
struct Planes {
    xyz: Vec<f32>,
    written: Vec<u32>,
}

impl Planes {
    fn new(pixels: usize) -> Self {
        Self { xyz: vec![0.0; 3 * pixels], written: Vec::with_capacity(pixels) }
    }

    fn clear(&mut self) {
        let plane = self.xyz.len() / 3;
        for &p in &self.written {
            for c in 0..3 {
                self.xyz[c * plane + p as usize] = 0.0;
            }
        }
        self.written.clear();
    }

    /// Writes `point` at `pixel` unless a nearer point holds it.
    fn write(&mut self, pixel: usize, point: &Vector3<f64>) -> bool {
        let plane = self.xyz.len() / 3;
        let held = self.xyz[2 * plane + pixel];
        let z = point.z as f32;
        if held != 0.0 && held <= z {
            return false;
        }
        if held == 0.0 {
            self.written.push(pixel as u32);
        }
        for c in 0..3 {
            self.xyz[c * plane + pixel] = point[c] as f32;
        }
        true
    }
}

/// What [`XyzChannels`] wrote for one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FusionStats {
    /// LiDAR points that landed in the left image.
    pub lidar_points: usize,
    /// Top-K points selected from the completed depth.
    pub top_k_points: usize,
    /// Pixels holding a point in the left / right image.
    pub left_pixels: usize,
    /// Pixels holding a point in the right image.
    pub right_pixels: usize,
}

/// The XYZ input channels of both images at one frame size.
#[derive(Debug)]
pub struct XyzChannels {
    width: usize,
    height: usize,
    velo_to_rect: Matrix4<f64>,
    p_left: Matrix3x4<f64>,
    p_right: Matrix3x4<f64>,
    /// Inverse of `P2`'s left 3x3 block and its last column, for back-projection.
    left_inverse: Matrix3<f64>,
    left_offset: Vector3<f64>,
    left: Planes,
    right: Planes,
    /// Candidate pixels of the top-K selection (scratch).
    order: Vec<u32>,
    stats: FusionStats,
}

impl XyzChannels {
    /// Channels for `width` x `height` frames of the rig `calib`.
    pub fn new(calib: &StereoCalibration, width: usize, height: usize) -> Result<Self, FusionError> {
        calib.check()?;
        if width == 0 || height == 0 || width.checked_mul(height).is_none_or(|n| n > u32::MAX as usize) {
            return Err(FusionError::BadImageSize { width, height });
        }
        let block = calib.p_left.fixed_view::<3, 3>(0, 0).into_owned();
        let left_inverse = block.try_inverse().ok_or(FusionError::SingularProjection)?;
        let pixels = width * height;
        Ok(Self {
            width,
            height,
            velo_to_rect: calib.velo_to_rect(),
            p_left: calib.p_left,
            p_right: calib.p_right,
            left_inverse,
            left_offset: calib.p_left.column(3).into_owned(),
            left: Planes::new(pixels),
            right: Planes::new(pixels),
            order: Vec::with_capacity(pixels),
            stats: FusionStats::default(),
        })
    }

    /// The frame width (px).
    pub fn width(&self) -> usize {
        self.width
    }

    /// The frame height (px).
    pub fn height(&self) -> usize {
        self.height
    }

    /// Empties both images (only the pixels written since the last clear are touched).
    pub fn clear(&mut self) {
        self.left.clear();
        self.right.clear();
        self.stats = FusionStats::default();
    }

    /// The nearest pixel to `(u, v)`, if inside the image.
    fn pixel(&self, projected: Vector3<f64>) -> Option<usize> {
        if projected.z <= 0.0 {
            return None;
        }
        let (col, row) =
            ((projected.x / projected.z + 0.5).floor(), (projected.y / projected.z + 0.5).floor());
        (col >= 0.0 && col < self.width as f64 && row >= 0.0 && row < self.height as f64)
            .then(|| row as usize * self.width + col as usize)
    }

    /// Writes one point (rectified frame) into both images; returns whether it landed in the
    /// left one.
    pub fn add_rect_point(&mut self, point: Vector3<f64>) -> bool {
        if !(point.iter().all(|v| v.is_finite()) && point.z > 0.0) {
            return false;
        }
        let h = point.push(1.0);
        let Some(left) = self.pixel(self.p_left * h) else { return false };
        self.left.write(left, &point);
        if let Some(right) = self.pixel(self.p_right * h) {
            self.right.write(right, &point);
        }
        true
    }

    /// Writes LiDAR points (LiDAR frame); non-finite points and points outside the left image
    /// are skipped. Returns how many landed.
    pub fn add_lidar_points(&mut self, points: &[LidarPoint]) -> usize {
        let mut landed = 0;
        for p in points.iter().filter(|p| p.is_finite()) {
            let rect = self.velo_to_rect * Vector4::new(p.x as f64, p.y as f64, p.z as f64, 1.0);
            landed += usize::from(self.add_rect_point(rect.xyz()));
        }
        self.stats.lidar_points += landed;
        self.refresh_counts();
        landed
    }

    /// The point that `P2` projects to the centre of `pixel` at projective depth `depth`
    /// (the third row of `P2 · X`, which is what the projection and the pre-fill call depth).
    pub fn back_project(&self, pixel: usize, depth: f64) -> Vector3<f64> {
        let (u, v) = ((pixel % self.width) as f64, (pixel / self.width) as f64);
        self.left_inverse * (Vector3::new(u * depth, v * depth, depth) - self.left_offset)
    }

    /// Writes every pixel of a sparse depth map (metres, > 0.1 m = a point) back-projected at
    /// its pixel centre: the LiDAR points as the pre-fill saw them (graft's training does the
    /// same). Returns how many landed.
    pub fn add_sparse_depth(&mut self, sparse: &[f32]) -> Result<usize, FusionError> {
        self.check("sparse depth", sparse.len())?;
        let mut landed = 0;
        for (pixel, &z) in sparse.iter().enumerate() {
            if z > crate::prefill::VALID_DEPTH {
                landed += usize::from(self.add_rect_point(self.back_project(pixel, z as f64)));
            }
        }
        self.stats.lidar_points += landed;
        self.refresh_counts();
        Ok(landed)
    }

    fn check(&self, what: &'static str, len: usize) -> Result<(), FusionError> {
        let expected = self.width * self.height;
        if len == expected {
            return Ok(());
        }
        Err(FusionError::BufferSize { what, found: len, expected, width: self.width, height: self.height })
    }

    /// Selects the `k` pixels of `confidence` with the highest values among those with a valid
    /// depth (> 0.1 m, finite confidence) that hold no point in `exclude` (the LiDAR points,
    /// written on their own), back-projects them with their depth and writes them. Ties go to
    /// the lower pixel index. Returns how many were selected (fewer than `k` when fewer
    /// pixels qualify).
    pub fn add_top_k(
        &mut self,
        depth: &[f32],
        confidence: &[f32],
        exclude: &[f32],
        k: usize,
    ) -> Result<usize, FusionError> {
        for (what, len) in
            [("depth", depth.len()), ("confidence", confidence.len()), ("exclude", exclude.len())]
        {
            self.check(what, len)?;
        }
        let expected = self.width * self.height;
        let mut order = std::mem::take(&mut self.order);
        order.clear();
        let valid = crate::prefill::VALID_DEPTH;
        order.extend((0..expected as u32).filter(|&i| {
            let i = i as usize;
            depth[i] > valid && confidence[i].is_finite() && exclude[i] <= valid
        }));
        let k = k.min(order.len());
        if k > 0 && k < order.len() {
            // Highest confidence first; ties to the lower pixel index, so the choice is stable.
            order.select_nth_unstable_by(k - 1, |&a, &b| {
                confidence[b as usize].total_cmp(&confidence[a as usize]).then(a.cmp(&b))
            });
        }
        for &pixel in &order[..k] {
            let point = self.back_project(pixel as usize, depth[pixel as usize] as f64);
            self.add_rect_point(point);
        }
        self.order = order;
        self.stats.top_k_points += k;
        self.refresh_counts();
        Ok(k)
    }

    fn refresh_counts(&mut self) {
        self.stats.left_pixels = self.left.written.len();
        self.stats.right_pixels = self.right.written.len();
    }

    /// What the frame's channels hold.
    pub fn stats(&self) -> FusionStats {
        self.stats
    }

    /// The left image's channels, `[3, height, width]` (X, Y, Z planes).
    pub fn left(&self) -> &[f32] {
        &self.left.xyz
    }

    /// The right image's channels, `[3, height, width]`.
    pub fn right(&self) -> &[f32] {
        &self.right.xyz
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn channels(width: usize, height: usize) -> XyzChannels {
        XyzChannels::new(&StereoCalibration::kitti_default(), width, height).unwrap()
    }

    fn at(planes: &[f32], pixel: usize) -> [f32; 3] {
        let n = planes.len() / 3;
        [planes[pixel], planes[n + pixel], planes[2 * n + pixel]]
    }

    #[test]
    fn a_point_lands_in_both_images_a_disparity_apart() {
        let calib = StereoCalibration::kitti_default();
        let (w, h) = (1242, 375);
        let mut xyz = channels(w, h);
        let point = Vector3::new(1.0, 0.5, 20.0);
        assert!(xyz.add_rect_point(point));
        let left = calib.p_left * point.push(1.0);
        let (ul, vl) = (left.x / left.z, left.y / left.z);
        let d = calib.focal_baseline() / left.z;
        let pl = (vl + 0.5).floor() as usize * w + (ul + 0.5).floor() as usize;
        let pr = (vl + 0.5).floor() as usize * w + (ul - d + 0.5).floor() as usize;
        assert_eq!(at(xyz.left(), pl), [1.0, 0.5, 20.0]);
        assert_eq!(at(xyz.right(), pr), [1.0, 0.5, 20.0]);
        assert_eq!((xyz.left.written.len(), xyz.right.written.len()), (1, 1));
    }

    #[test]
    fn the_nearer_point_wins_a_pixel_and_clear_empties_it() {
        let mut xyz = channels(1242, 375);
        let pixel = 200 * 1242 + 600;
        let (far, near) = (xyz.back_project(pixel, 40.0), xyz.back_project(pixel, 20.0));
        xyz.add_rect_point(far);
        xyz.add_rect_point(near);
        xyz.add_rect_point(far);
        assert_eq!(xyz.left.written, [pixel as u32]);
        assert_eq!(at(xyz.left(), pixel), [near.x as f32, near.y as f32, near.z as f32]);
        xyz.clear();
        assert!(xyz.left().iter().chain(xyz.right()).all(|&v| v == 0.0));
        assert!(!xyz.add_rect_point(Vector3::new(0.0, 0.0, -5.0)), "behind the camera");
        assert!(!xyz.add_rect_point(Vector3::new(f64::NAN, 0.0, 5.0)));
        assert!(!xyz.add_rect_point(Vector3::new(500.0, 0.0, 5.0)), "outside the image");
    }

    #[test]
    fn a_sparse_depth_map_is_back_projected_at_its_pixels() {
        let (w, h) = (80, 40);
        let mut xyz = channels(w, h);
        let mut sparse = vec![0.0f32; w * h];
        sparse[10 * w + 30] = 12.5;
        sparse[3 * w + 70] = 40.0;
        assert_eq!(xyz.add_sparse_depth(&sparse).unwrap(), 2);
        let calib = StereoCalibration::kitti_default();
        for pixel in [10 * w + 30, 3 * w + 70] {
            let [x, y, z] = at(xyz.left(), pixel);
            let p = calib.p_left * Vector4::new(x as f64, y as f64, z as f64, 1.0);
            assert!((p.z - sparse[pixel] as f64).abs() < 1e-4);
            assert!(
                (p.x / p.z - (pixel % w) as f64).abs() < 1e-3
                    && (p.y / p.z - (pixel / w) as f64).abs() < 1e-3
            );
        }
        assert!(xyz.add_sparse_depth(&sparse[1..]).is_err());
    }

    #[test]
    fn lidar_points_carry_their_rectified_coordinates() {
        let calib = StereoCalibration::kitti_default();
        let mut xyz = channels(1242, 375);
        let p = LidarPoint { x: 15.0, y: -1.0, z: -0.8, intensity: 0.3 };
        let behind = LidarPoint { x: -15.0, y: 0.0, z: 0.0, intensity: 0.0 };
        let nan = LidarPoint { x: f32::NAN, y: 0.0, z: 0.0, intensity: 0.0 };
        assert_eq!(xyz.add_lidar_points(&[p, behind, nan]), 1);
        let rect = calib.velo_to_rect() * Vector4::new(15.0, -1.0, -0.8, 1.0);
        let pixel = xyz.left.written[0] as usize;
        let found = at(xyz.left(), pixel);
        for c in 0..3 {
            assert!((found[c] as f64 - rect[c]).abs() < 1e-5, "{found:?} vs {rect:?}");
        }
        assert_eq!(xyz.stats().lidar_points, 1);
    }

    #[test]
    fn top_k_takes_the_most_confident_valid_pixels_and_reprojects_them_in_place() {
        let (w, h) = (64, 32);
        let calib = StereoCalibration::kitti_default();
        let mut xyz = channels(w, h);
        let depth: Vec<f32> =
            (0..w * h).map(|i| if i % 7 == 0 { 0.0 } else { 10.0 + (i % 13) as f32 }).collect();
        let confidence: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 101) as f32).collect();
        let k = 25;
        // The LiDAR points (here every 11th pixel) are excluded: they are written on their own.
        let lidar: Vec<f32> = (0..w * h).map(|i| if i % 11 == 0 { 5.0 } else { 0.0 }).collect();
        assert_eq!(xyz.add_top_k(&depth, &confidence, &lidar, k).unwrap(), k);
        // The chosen pixels are the k most confident among those with depth and no point.
        let mut valid: Vec<usize> = (0..w * h).filter(|&i| depth[i] > 0.1 && lidar[i] == 0.0).collect();
        valid.sort_by(|&a, &b| confidence[b].total_cmp(&confidence[a]).then(a.cmp(&b)));
        let mut expected = valid[..k].to_vec();
        let mut written: Vec<usize> = xyz.left.written.iter().map(|&p| p as usize).collect();
        expected.sort_unstable();
        written.sort_unstable();
        assert_eq!(written, expected);
        // Each back-projected point projects to its own pixel with its own depth.
        for &pixel in &written {
            let [x, y, z] = at(xyz.left(), pixel);
            let p = calib.p_left * Vector4::new(x as f64, y as f64, z as f64, 1.0);
            assert!((p.z - depth[pixel] as f64).abs() < 1e-3);
            assert!((p.x / p.z - (pixel % w) as f64).abs() < 1e-3);
            assert!((p.y / p.z - (pixel / w) as f64).abs() < 1e-3);
        }
        // Asking for more than qualifies takes them all; wrong sizes are refused.
        xyz.clear();
        assert_eq!(xyz.add_top_k(&depth, &confidence, &lidar, 10 * w * h).unwrap(), valid.len());
        assert!(matches!(
            xyz.add_top_k(&depth[1..], &confidence, &lidar, 5),
            Err(FusionError::BufferSize { what: "depth", .. })
        ));
    }
}
