//! What to render: image size, seed, rig calibration, camera effects and LiDAR model.

use crate::error::SimError;
use graft_schemas::{Limits, StereoCalibration};
use nalgebra::Matrix3;

/// Image formation after ray casting (all per camera, drawn per frame from the seed).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraConfig {
    /// Gaussian lens blur σ in pixels, applied before noise; 0 turns it off.
    pub blur_sigma: f32,
    /// Read noise σ in 8-bit digital numbers (DN).
    pub read_noise_dn: f32,
    /// Shot noise: variance in DN² per DN of signal.
    pub shot_noise: f32,
    /// σ of the per-frame log-gain difference between the right and the left camera (and
    /// a fifth of it per colour channel), plus a black-level offset of the same order in DN.
    pub gain_jitter: f32,
    /// Relative fall-off of brightness at the image corners.
    pub vignetting: f32,
}

impl Default for CameraConfig {
    /// Realistic defaults: ~2 DN noise at mid-grey, ±5% gain difference, mild vignetting,
    /// no blur.
    fn default() -> Self {
        Self { blur_sigma: 0.0, read_noise_dn: 0.8, shot_noise: 0.03, gain_jitter: 0.05, vignetting: 0.12 }
    }
}

impl CameraConfig {
    /// No noise, no gain differences, no vignetting, no blur: both cameras see exactly the
    /// same radiance (useful to test photometric consistency).
    pub fn clean() -> Self {
        Self { blur_sigma: 0.0, read_noise_dn: 0.0, shot_noise: 0.0, gain_jitter: 0.0, vignetting: 0.0 }
    }
}

/// Everything that determines a synthetic dataset. Frame `i` of a dataset depends only on
/// this configuration and `i`.
///
/// ```
/// use graft_sim::{CameraConfig, SceneConfig};
/// let config = SceneConfig::default().with_size(621, 188).with_seed(7).with_camera(CameraConfig::clean());
/// assert_eq!((config.width, config.height), (621, 188));
/// assert!((config.calibration.focal_px() - 721.5377 / 2.0).abs() < 0.5);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    /// Image width in pixels (16 ..= `Limits::DEFAULT.max_width`).
    pub width: u32,
    /// Image height in pixels (16 ..= `Limits::DEFAULT.max_height`).
    pub height: u32,
    /// Dataset seed: with the frame index, it determines the scene, the noise and the scan.
    pub seed: u64,
    /// The rig; its `P2`/`P3` must match `width`×`height` (see [`SceneConfig::with_size`]).
    pub calibration: StereoCalibration,
    /// Height of the LiDAR above the ground (KITTI: 1.73 m).
    pub lidar_height_m: f32,
    /// Image formation effects of both cameras.
    pub camera: CameraConfig,
    /// The LiDAR's beams, resolution and error model.
    pub lidar: LidarConfig,
}

impl Default for SceneConfig {
    /// The KITTI rig at 1242x375 (f = 721.5377 px, baseline 0.5327 m), HDL-64E, seed 0.
    fn default() -> Self {
        Self {
            width: 1242,
            height: 375,
            seed: 0,
            calibration: StereoCalibration::kitti_default(),
            lidar_height_m: 1.73,
            camera: CameraConfig::default(),
            lidar: LidarConfig::hdl64e(),
        }
    }
}

impl SceneConfig {
    /// Sets the image size and rescales the cameras so that the field of view stays the
    /// same (focal lengths and principal points scale with the image; the baseline and the
    /// LiDAR mounting do not). Disparities scale with the width.
    pub fn with_size(mut self, width: u32, height: u32) -> Self {
        let (sx, sy) = (width as f64 / self.width as f64, height as f64 / self.height as f64);
        // Pixel centres sit at integers: u' + ½ = s (u + ½).
        let s = Matrix3::new(sx, 0.0, 0.5 * sx - 0.5, 0.0, sy, 0.5 * sy - 0.5, 0.0, 0.0, 1.0);
        self.calibration.p_left = s * self.calibration.p_left;
        self.calibration.p_right = s * self.calibration.p_right;
        self.width = width;
        self.height = height;
        self
    }

    /// Sets the dataset seed.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// Replaces the camera effects.
    pub fn with_camera(mut self, camera: CameraConfig) -> Self {
        self.camera = camera;
        self
    }

    /// Sets the lens blur σ (pixels).
    pub fn with_blur(mut self, sigma: f32) -> Self {
        self.camera.blur_sigma = sigma;
        self
    }

    /// Replaces the LiDAR model.
    pub fn with_lidar(mut self, lidar: LidarConfig) -> Self {
        self.lidar = lidar;
        self
    }

    /// Checks sizes and ranges.
    pub fn validate(&self) -> Result<(), SimError> {
        let limits = Limits::DEFAULT;
        if !(16..=limits.max_width).contains(&self.width) || !(16..=limits.max_height).contains(&self.height)
        {
            return Err(SimError::BadSize {
                width: self.width,
                height: self.height,
                max_width: limits.max_width,
                max_height: limits.max_height,
            });
        }
        self.calibration.check()?;
        let c = &self.camera;
        let finite_nonneg = [c.blur_sigma, c.read_noise_dn, c.shot_noise, c.gain_jitter, c.vignetting]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0);
        if !finite_nonneg || c.blur_sigma > 20.0 || c.vignetting >= 1.0 {
            return Err(SimError::Config(format!("camera effects out of range: {c:?}")));
        }
        if !(0.3..=5.0).contains(&self.lidar_height_m) {
            return Err(SimError::Config(format!("LiDAR height {} m", self.lidar_height_m)));
        }
        self.lidar.validate()
    }
}

/// Geometry and error model of a spinning multi-beam LiDAR.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarConfig {
    /// Elevation of each ring in degrees, ring 0 (top) first.
    pub elevations_deg: Vec<f32>,
    /// Azimuth steps per revolution.
    pub columns: u32,
    /// Returns closer than this (metres) are dropped.
    pub min_range_m: f32,
    /// Farthest return in metres (≤ 250); beams that hit nothing closer give no point.
    pub max_range_m: f32,
    /// σ of the Gaussian range noise, along the beam.
    pub range_noise_m: f32,
    /// Probability of a random missing return.
    pub dropout: f32,
    /// Returns fade out below this cosine of the incidence angle (grazing surfaces).
    pub grazing_cos: f32,
}

impl LidarConfig {
    /// Velodyne HDL-64E as mounted on KITTI's car: 64 rings from +2° to -24.8° (upper block
    /// of 32 at ~1/3° spacing down to -8.33°, lower block of 32 at ~1/2° from -8.83°),
    /// 0.1728° azimuth step (2083 columns, ~10 Hz), 120 m range, 2 cm range noise.
    pub fn hdl64e() -> Self {
        let upper = (0..32).map(|i| 2.0 - i as f32 * (10.33 / 31.0));
        let lower = (0..32).map(|i| -8.83 - i as f32 * (15.97 / 31.0));
        Self {
            elevations_deg: upper.chain(lower).collect(),
            columns: 2083,
            min_range_m: 2.0,
            max_range_m: 120.0,
            range_noise_m: 0.02,
            dropout: 0.02,
            grazing_cos: 0.12,
        }
    }

    /// The same sensor with a different azimuth resolution (fewer columns are cheaper).
    pub fn with_columns(mut self, columns: u32) -> Self {
        self.columns = columns;
        self
    }

    /// Ring whose elevation is nearest to `elevation_deg`.
    pub fn nearest_ring(&self, elevation_deg: f32) -> u8 {
        let mut best = (f32::INFINITY, 0u8);
        for (i, e) in self.elevations_deg.iter().enumerate() {
            let d = (e - elevation_deg).abs();
            if d < best.0 {
                best = (d, i as u8);
            }
        }
        best.1
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        let n = self.elevations_deg.len();
        let bad = |m: &str| Err(SimError::Config(format!("LiDAR: {m}")));
        if n == 0 || n > 256 {
            return bad("1 to 256 rings");
        }
        if self.elevations_deg.iter().any(|e| !e.is_finite() || e.abs() >= 60.0) {
            return bad("elevations must be within ±60°");
        }
        if !(16..=20_000).contains(&self.columns) {
            return bad("16 to 20000 columns");
        }
        if !(self.min_range_m >= 0.0 && self.max_range_m > self.min_range_m && self.max_range_m <= 250.0) {
            return bad("ranges must satisfy 0 <= min < max <= 250 m");
        }
        if !(self.range_noise_m >= 0.0
            && (0.0..1.0).contains(&self.dropout)
            && (0.0..1.0).contains(&self.grazing_cos))
        {
            return bad("noise >= 0, dropout and grazing_cos in [0, 1)");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rescaling_keeps_the_field_of_view() {
        let full = SceneConfig::default();
        let half = full.clone().with_size(621, 375);
        // The image's right edge maps to the same ray.
        let edge = |c: &SceneConfig| {
            let p = c.calibration.p_left;
            ((c.width as f64 - 0.5) - p[(0, 2)]) / p[(0, 0)]
        };
        assert!((edge(&full) - edge(&half)).abs() < 1e-9);
        assert!((half.calibration.baseline_m() - full.calibration.baseline_m()).abs() < 1e-6);
        assert!(half.validate().is_ok());
        assert!(matches!(full.clone().with_size(8, 8).validate(), Err(SimError::BadSize { .. })));
        assert!(full.with_blur(-1.0).validate().is_err());
    }
}
