//! What to render: image size, seed, rig calibration, camera effects and LiDAR model.

use crate::error::SimError;
use crate::lidar::LidarConfig;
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
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    /// The rig; its `P2`/`P3` must match `width`×`height` (see [`SceneConfig::with_size`]).
    pub calibration: StereoCalibration,
    /// Height of the LiDAR above the ground (KITTI: 1.73 m).
    pub lidar_height_m: f32,
    pub camera: CameraConfig,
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
