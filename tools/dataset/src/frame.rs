//! One stereo + LiDAR frame, as rendered or as read from a KITTI-layout folder.

use crate::raster::Raster;
use crate::scan::LidarScan;
use graft_schemas::StereoCalibration;
use image::RgbImage;

/// Dense ground truth for the left (reference) camera, KITTI conventions.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// Disparity in pixels, `f·b / depth`; 0 where invalid (sky).
    pub disparity: Raster<f32>,
    /// Depth in metres along the left camera's optical axis (the third row of
    /// `velo_to_left_image()` applied to the surface point); 0 where invalid.
    pub depth: Raster<f32>,
    /// 1 where the left pixel's surface is not visible in the right image (occluded, or
    /// outside it), 0 elsewhere. `None` when unknown (a dataset without `disp_noc_0/`).
    pub occlusion: Option<Raster<u8>>,
}

impl GroundTruth {
    /// Disparity with occluded pixels removed (KITTI's `disp_noc`); equals the full
    /// disparity when the occlusion mask is unknown.
    pub fn disparity_noc(&self) -> Raster<f32> {
        let mut out = self.disparity.clone();
        if let Some(occ) = &self.occlusion {
            for (d, &o) in out.as_mut_slice().iter_mut().zip(occ.as_slice()) {
                if o != 0 {
                    *d = 0.0;
                }
            }
        }
        out
    }
}

/// A rectified stereo pair with its LiDAR scan and calibration, and ground truth when known
/// (always for rendered frames; for KITTI folders only with `disp_occ_0/` or `depth/`).
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Frame name in the dataset, e.g. `000042`.
    pub name: String,
    /// Left rectified colour image (`image_2`).
    pub left: RgbImage,
    /// Right rectified colour image (`image_3`).
    pub right: RgbImage,
    /// The rectified rig (KITTI `P2`, `P3`, `R0_rect`, `Tr_velo_to_cam`).
    pub calib: StereoCalibration,
    /// The full scan in the LiDAR frame.
    pub scan: LidarScan,
    /// Dense ground truth for the left camera; `None` when the dataset has none.
    pub truth: Option<GroundTruth>,
}

impl Frame {
    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.left.width()
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.left.height()
    }
}
