//! The rig as the ROS graph describes it: camera_infos and transforms into graft's
//! calibration, and the rectification of raw images.

use anyhow::Result;
use graft_bag::convert::{self, CameraFrame};
use graft_bag::msg::{CameraInfo, TransformStamped};
use graft_bag::rectify::RectifyMap;
use graft_client::schemas::{CameraId, StereoCalibration};

/// The camera_infos and transforms seen so far, and the calibration made from them.
#[derive(Default)]
pub(crate) struct Rig {
    pub(crate) left: Option<CameraInfo>,
    pub(crate) right: Option<CameraInfo>,
    pub(crate) transforms: Vec<TransformStamped>,
    pub(crate) lidar_frame: Option<String>,
    pub(crate) changed: bool,
    pub(crate) calibration: Option<StereoCalibration>,
    /// The rectification maps of `left` and `right` (raw images only; None after a change).
    pub(crate) maps: Option<(RectifyMap, RectifyMap)>,
}

impl Rig {
    /// Takes `camera`'s newest camera_info; one that differs (header aside) from the last
    /// invalidates the calibration and the rectification maps.
    pub(crate) fn set_info(&mut self, camera: CameraId, info: CameraInfo) {
        let slot = match camera {
            CameraId::Left => &mut self.left,
            CameraId::Right => &mut self.right,
        };
        if !slot.as_ref().is_some_and(|old| same_but_header(old, &info)) {
            self.changed = true;
            self.maps = None;
        }
        *slot = Some(info);
    }

    /// Both cameras' rectification maps for the camera_infos at hand (built once per change).
    pub(crate) fn maps(&mut self) -> Result<&(RectifyMap, RectifyMap), String> {
        let (Some(left), Some(right)) = (&self.left, &self.right) else {
            return Err("raw image pair before both camera_infos (dropped)".into());
        };
        if self.maps.is_none() {
            let l = RectifyMap::new(left).map_err(|e| format!("left camera_info cannot rectify: {e}"))?;
            let r = RectifyMap::new(right).map_err(|e| format!("right camera_info cannot rectify: {e}"))?;
            self.maps = Some((l, r));
        }
        Ok(self.maps.as_ref().expect("built above"))
    }

    /// The calibration when something it depends on changed and it can be made; logs why not.
    pub(crate) fn update(&mut self, frame: CameraFrame) -> Option<&StereoCalibration> {
        if !std::mem::take(&mut self.changed) {
            return None;
        }
        let (Some(left), Some(right)) = (&self.left, &self.right) else { return None };
        let camera = left.header.frame_id.clone();
        let lidar_to_camera = match &self.lidar_frame {
            Some(lidar) => match convert::lookup_transform(&self.transforms, lidar, &camera) {
                Ok(iso) => iso,
                Err(e) => {
                    tracing::warn!("no LiDAR transform yet ({e}); frames run unguided until it comes");
                    self.changed = !self.transforms.is_empty() || self.changed;
                    nalgebra::Isometry3::identity()
                }
            },
            None => nalgebra::Isometry3::identity(),
        };
        match convert::calibration_from_ros(left, right, &lidar_to_camera, frame) {
            Ok(c) if self.calibration.as_ref() == Some(&c) => None,
            Ok(c) => {
                if self.calibration.as_ref().is_some_and(|old| old.baseline_m() != c.baseline_m()) {
                    tracing::warn!(
                        "camera_info changed: baseline {:.4} m from the next frame",
                        c.baseline_m()
                    );
                }
                self.calibration = Some(c);
                self.calibration.as_ref()
            }
            Err(e) => {
                tracing::warn!("cannot make a calibration from camera_info and tf: {e}");
                None
            }
        }
    }
}

/// Both raw images rectified with their camera_info's maps (stereo_image_proc's job for
/// `image_raw`; graft-bag's maps, checked against OpenCV there).
pub(crate) fn rectify_pair(
    rig: &mut Rig,
    l: convert::CameraImage,
    r: convert::CameraImage,
) -> Result<(convert::CameraImage, convert::CameraImage), String> {
    let (left_map, right_map) = rig.maps()?;
    let mut out = [l.clone_header(), r.clone_header()];
    for ((raw, map), out) in [(&l, left_map), (&r, right_map)].into_iter().zip(&mut out) {
        if (raw.width, raw.height) != (map.width, map.height) {
            return Err(format!(
                "a raw image of {}x{} with a camera_info of {}x{} (dropped)",
                raw.width, raw.height, map.width, map.height
            ));
        }
        map.remap(raw, out);
    }
    let [l, r] = out;
    Ok((l, r))
}

/// Whether two camera_infos describe the same camera (everything but the header).
fn same_but_header(a: &CameraInfo, b: &CameraInfo) -> bool {
    (a.height, a.width, &a.distortion_model, &a.d, a.k, a.r, a.p, a.binning_x, a.binning_y, &a.roi)
        == (b.height, b.width, &b.distortion_model, &b.d, b.k, b.r, b.p, b.binning_x, b.binning_y, &b.roi)
}
