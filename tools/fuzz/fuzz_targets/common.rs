//! Decoding and converting one ROS 2 message as graft-bag's replay does.

use graft_bag::convert;
use graft_bag::msg::{self, CameraInfo, CompressedImage, Image, PointCloud2, TfMessage};
use graft_bag::rectify::RectifyMap;

/// Decodes `payload` as `type_name` (or, for an unknown type, as each type in turn) and
/// runs the conversions replay applies to it.
pub fn decode_as(type_name: &str, payload: &[u8]) {
    let all = !type_name.starts_with("sensor_msgs") && !type_name.starts_with("tf2_msgs");
    if all || type_name.ends_with("/Image") {
        if let Ok(img) = msg::decode::<Image>(payload) {
            let _ = convert::camera_image(&img);
        }
    }
    if all || type_name.ends_with("/CompressedImage") {
        if let Ok(img) = msg::decode::<CompressedImage>(payload) {
            let _ = convert::compressed_image(&img);
        }
    }
    if all || type_name.ends_with("/PointCloud2") {
        if let Ok(cloud) = msg::decode::<PointCloud2>(payload) {
            let _ = convert::lidar_points(&cloud);
        }
    }
    if all || type_name.ends_with("/CameraInfo") {
        if let Ok(info) = msg::decode::<CameraInfo>(payload) {
            let _ = RectifyMap::new(&info);
        }
    }
    if all || type_name.ends_with("/TFMessage") {
        if let Ok(tf) = msg::decode::<TfMessage>(payload) {
            if let (Some(first), Some(last)) = (tf.transforms.first(), tf.transforms.last()) {
                let _ = convert::lookup_transform(&tf.transforms, &first.child_frame_id, &last.header.frame_id);
            }
        }
    }
    if all {
        if let Ok(cal) = msg::decode::<msg::Calibration>(payload) {
            let _ = convert::calibration_from_msg(&cal).check();
        }
    }
}
