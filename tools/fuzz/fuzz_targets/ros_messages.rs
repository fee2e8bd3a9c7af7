//! One CDR payload decoded as each ROS 2 message graft-bag reads (Image, CompressedImage,
//! PointCloud2, CameraInfo, TFMessage, graft's Calibration) and converted as replay does.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    common::decode_as("", data);
});
