//! Rectifying `image_raw` with its CameraInfo (D, K, R, P), as stereo_image_proc does: maps
//! built once per calibration, then one bilinear remap per frame.
//!
//! The maps follow OpenCV's `initUndistortRectifyMap` (plumb_bob / rational_polynomial) and
//! `fisheye::initUndistortRectifyMap` (equidistant): for each rectified pixel, back through
//! P's 3x3 and R into the camera's normalised plane, through the distortion model, and out
//! through K. Computed in f64 and stored as f32, as OpenCV's CV_32FC1 maps are; the remap is
//! OpenCV's bilinear one (positions in 1/32 px, a constant 0 border).

use crate::convert::CameraImage;
use crate::msg::CameraInfo;
use nalgebra::{Matrix3, Vector3};

/// The largest image rectified, in pixels (a 16 MP camera; its two maps take 128 MiB): a
/// CameraInfo beyond it is refused rather than allocated.
pub const MAX_PIXELS: u64 = 1 << 24;

/// A lens distortion model of `sensor_msgs/CameraInfo`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Distortion {
    /// Brown-Conrady: k1, k2, p1, p2, k3, and with 8 coefficients the rational k4, k5, k6
    /// (`plumb_bob`, `rational_polynomial`).
    PlumbBob {
        /// Radial k1, k2, k3, then the rational denominator's k4, k5, k6 (0 when D has fewer).
        k: [f64; 6],
        /// Tangential p1, p2.
        p: [f64; 2],
    },
    /// Kannala-Brandt as OpenCV's fisheye model: θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)
    /// (`equidistant`).
    Equidistant {
        /// k1, k2, k3, k4.
        k: [f64; 4],
    },
}

/// Why a CameraInfo cannot rectify its camera's images.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RectifyError {
    /// `distortion_model` is none of the three graft rectifies; carries it.
    #[error(
        "distortion model `{0}` is not one graft rectifies (plumb_bob, rational_polynomial, equidistant)"
    )]
    UnknownModel(String),
    /// D has a coefficient count its model does not take.
    #[error("{model} takes {expected} coefficients, D has {found}")]
    Coefficients {
        /// The `distortion_model` (empty: plumb_bob's rules).
        model: String,
        /// The counts the model takes, e.g. `4, 5 or 8`.
        expected: &'static str,
        /// The coefficients D has.
        found: usize,
    },
    /// K, R or P cannot rectify (P·R singular, fx or fy not positive, an entry not finite);
    /// carries which.
    #[error("{0}")]
    Degenerate(String),
}

impl Distortion {
    /// The model and coefficients of `info` (an empty model with an all-zero D: none).
    pub fn of(info: &CameraInfo) -> Result<Self, RectifyError> {
        let d = &info.d;
        let count = |expected: &'static str| RectifyError::Coefficients {
            model: info.distortion_model.clone(),
            expected,
            found: d.len(),
        };
        let at = |i: usize| d.get(i).copied().unwrap_or(0.0);
        match info.distortion_model.as_str() {
            "plumb_bob" | "rational_polynomial" | "" => {
                if !matches!(d.len(), 0 | 4 | 5 | 8) {
                    return Err(count("4, 5 or 8"));
                }
                Ok(Self::PlumbBob { k: [at(0), at(1), at(4), at(5), at(6), at(7)], p: [at(2), at(3)] })
            }
            "equidistant" => {
                if d.len() != 4 {
                    return Err(count("4"));
                }
                Ok(Self::Equidistant { k: [at(0), at(1), at(2), at(3)] })
            }
            other => Err(RectifyError::UnknownModel(other.into())),
        }
    }

    /// A point of the normalised (undistorted) camera plane, distorted.
    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        match *self {
            Self::PlumbBob { k, p } => {
                let r2 = x * x + y * y;
                let radial = (1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2])))
                    / (1.0 + r2 * (k[3] + r2 * (k[4] + r2 * k[5])));
                let xd = x * radial + 2.0 * p[0] * x * y + p[1] * (r2 + 2.0 * x * x);
                let yd = y * radial + p[0] * (r2 + 2.0 * y * y) + 2.0 * p[1] * x * y;
                (xd, yd)
            }
            Self::Equidistant { k } => {
                let r = (x * x + y * y).sqrt();
                let theta = r.atan();
                let t2 = theta * theta;
                let theta_d = theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))));
                let scale = if r > 1e-8 { theta_d / r } else { 1.0 };
                (x * scale, y * scale)
            }
        }
    }
}

/// Where each rectified pixel samples its raw image (x and y, row-major, the CameraInfo's
/// width x height).
#[derive(Debug, Clone, PartialEq)]
pub struct RectifyMap {
    /// Columns of the rectified image, in pixels (CameraInfo `width`).
    pub width: u32,
    /// Rows of the rectified image, in pixels (CameraInfo `height`).
    pub height: u32,
    /// Per rectified pixel, the raw image column it samples (sub-pixel; outside the image:
    /// the border).
    pub map_x: Vec<f32>,
    /// Per rectified pixel, the raw image row it samples (sub-pixel; outside the image: the
    /// border).
    pub map_y: Vec<f32>,
}

impl RectifyMap {
    /// The maps of `info` (OpenCV's `initUndistortRectifyMap(K, D, R, P)`).
    pub fn new(info: &CameraInfo) -> Result<Self, RectifyError> {
        let distortion = Distortion::of(info)?;
        let k = Matrix3::from_row_slice(&info.k);
        let r = if info.r.iter().all(|&v| v == 0.0) {
            Matrix3::identity()
        } else {
            Matrix3::from_row_slice(&info.r)
        };
        let p = Matrix3::new(
            info.p[0], info.p[1], info.p[2], info.p[4], info.p[5], info.p[6], info.p[8], info.p[9],
            info.p[10],
        );
        // OpenCV: iR = (P[:, :3] R)^-1 takes a rectified pixel back to the camera's plane.
        let inverse = (p * r)
            .try_inverse()
            .ok_or_else(|| RectifyError::Degenerate("P·R is singular: no rectification".into()))?;
        if !(k[(0, 0)] > 0.0 && k[(1, 1)] > 0.0) || [k, p, r].iter().any(|m| m.iter().any(|v| !v.is_finite()))
        {
            return Err(RectifyError::Degenerate("K needs fx, fy > 0 and every entry finite".into()));
        }
        let (width, height) = (info.width, info.height);
        // The size is the sender's: bounded before two maps of it are allocated.
        if width == 0 || height == 0 || u64::from(width) * u64::from(height) > MAX_PIXELS {
            return Err(RectifyError::Degenerate(format!(
                "camera_info is {width}x{height}: 1 to {MAX_PIXELS} pixels can be rectified"
            )));
        }
        let n = width as usize * height as usize;
        let (mut map_x, mut map_y) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for v in 0..height {
            for u in 0..width {
                let ray = inverse * Vector3::new(u as f64, v as f64, 1.0);
                let (x, y) = if ray.z != 0.0 {
                    (ray.x / ray.z, ray.y / ray.z)
                } else {
                    (f64::INFINITY, f64::INFINITY)
                };
                let (xd, yd) = distortion.distort(x, y);
                // OpenCV uses fx, fy, cx, cy only (no skew term).
                map_x.push((k[(0, 0)] * xd + k[(0, 2)]) as f32);
                map_y.push((k[(1, 1)] * yd + k[(1, 2)]) as f32);
            }
        }
        Ok(Self { width, height, map_x, map_y })
    }

    /// `raw` remapped into the rectified image (bilinear; outside the raw image: 0, as
    /// OpenCV's BORDER_CONSTANT), into `out`'s pixels (resized to the map's size).
    pub fn remap(&self, raw: &CameraImage, out: &mut CameraImage) {
        let channels = raw.encoding.bytes_per_pixel() as usize;
        let (rw, rh) = (raw.width as usize, raw.height as usize);
        out.encoding = raw.encoding;
        (out.width, out.height) = (self.width, self.height);
        out.pixels.clear();
        out.pixels.resize(self.map_x.len() * channels, 0);
        let sample = |x: isize, y: isize, c: usize| -> f32 {
            if x < 0 || y < 0 || x as usize >= rw || y as usize >= rh {
                0.0
            } else {
                raw.pixels[(y as usize * rw + x as usize) * channels + c] as f32
            }
        };
        for (i, (&mx, &my)) in self.map_x.iter().zip(&self.map_y).enumerate() {
            if !(mx.is_finite() && my.is_finite())
                || mx < -1.0
                || my < -1.0
                || mx > rw as f32
                || my > rh as f32
            {
                continue; // wholly outside: 0
            }
            // OpenCV's remap quantises the position to 1/32 px (INTER_TAB_SIZE) before
            // weighting; done the same way, the result stays within a grey level of it even
            // at the image's edge, where the constant border makes the weights matter most.
            let (qx, qy) = ((mx * 32.0).round_ties_even() as i32, (my * 32.0).round_ties_even() as i32);
            let (x0, y0) = ((qx >> 5) as isize, (qy >> 5) as isize);
            let (fx, fy) = ((qx & 31) as f32 / 32.0, (qy & 31) as f32 / 32.0);
            for c in 0..channels {
                let top = sample(x0, y0, c) * (1.0 - fx) + sample(x0 + 1, y0, c) * fx;
                let bottom = sample(x0, y0 + 1, c) * (1.0 - fx) + sample(x0 + 1, y0 + 1, c) * fx;
                out.pixels[i * channels + c] =
                    (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}
