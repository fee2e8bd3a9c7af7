//! The KITTI calibration parsers (object `calib/*.txt`, raw `calib_cam_to_cam` +
//! `calib_velo_to_cam`) on arbitrary text.
#![no_main]

use graft_schemas::StereoCalibration;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(calib) = StereoCalibration::from_kitti_object_str(text) {
        assert!(calib.focal_px().is_finite() && calib.baseline_m().is_finite());
    }
    let middle = (0..=text.len() / 2).rev().find(|&i| text.is_char_boundary(i)).unwrap_or(0);
    let (cam_to_cam, velo_to_cam) = text.split_at(middle);
    let _ = StereoCalibration::from_kitti_raw_str(cam_to_cam, velo_to_cam);
});
