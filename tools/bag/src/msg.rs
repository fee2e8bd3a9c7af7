//! The ROS 2 messages graft reads and writes, as serde structs in ROS 2's field order, and
//! their CDR encoding.
//!
//! ROS 2 serialises messages as classic OMG CDR behind a 4-byte encapsulation header
//! (`00 01 00 00`: CDR, little endian). The kept `cdr` crate does exactly that: the header,
//! alignment of each primitive to its size counted from the end of the header, strings as
//! `u32` length including a NUL terminator, sequences as `u32` count + elements, fixed arrays
//! (`float64[9]`) with no count. Decoding is [`crate::cdr_decode`]'s, which bounds every
//! length by the bytes left (the crate allocates a declared length first) and reads either
//! endianness. (Checked against Python `mcap-ros2-support` both ways by the tests.)

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the epoch of the bag's clock (saturating at i32 seconds).
    pub fn from_ns(ns: u64) -> Self {
        let sec = (ns / 1_000_000_000).min(i32::MAX as u64) as i32;
        Self { sec, nanosec: (ns % 1_000_000_000) as u32 }
    }

    /// Nanoseconds since the epoch (negative times clamp to 0).
    pub fn as_ns(self) -> u64 {
        (self.sec.max(0) as u64) * 1_000_000_000 + u64::from(self.nanosec)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/CompressedImage` (image_transport's `compressed`: `format` names the
/// codec, e.g. `jpeg`, `png` or `bgr8; jpeg compressed bgr8`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

/// `sensor_msgs/msg/PointField`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

impl PointField {
    pub const INT8: u8 = 1;
    pub const UINT8: u8 = 2;
    pub const INT16: u8 = 3;
    pub const UINT16: u8 = 4;
    pub const INT32: u8 = 5;
    pub const UINT32: u8 = 6;
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;

    /// A single float32 field.
    pub fn float32(name: &str, offset: u32) -> Self {
        Self { name: name.into(), offset, datatype: Self::FLOAT32, count: 1 }
    }
}

/// `sensor_msgs/msg/PointCloud2`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PointCloud2 {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
    pub is_dense: bool,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in `header.frame_id`
/// (it maps points from the child frame into the parent frame).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// `stereo_msgs/msg/DisparityImage`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DisparityImage {
    pub header: Header,
    pub image: Image,
    pub f: f32,
    pub t: f32,
    pub valid_window: RegionOfInterest,
    pub min_disparity: f32,
    pub max_disparity: f32,
    pub delta_d: f32,
}

/// `graft_msgs/msg/Status`: graft's own per-result message (schema text in
/// [`crate::schema::GRAFT_STATUS`], which documents every field).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Status {
    pub header: Header,
    pub frame_id: u64,
    pub iterations: u32,
    pub status_bits: u32,
    pub status_flags: Vec<String>,
    pub deadline_held: bool,
    pub guidance: String,
    pub lidar_points_used: u32,
    pub preprocess_us: u32,
    pub projection_us: u32,
    pub prefill_us: u32,
    pub encoder_us: u32,
    pub iterations_us: u32,
    pub upsample_us: u32,
    pub publish_us: u32,
    pub total_us: u32,
    pub latency_us: u32,
}

/// `graft_msgs/msg/Calibration`: graft's calibration exactly as graftd receives it (KITTI
/// conventions, row-major), so a recorded calibration replays bit for bit.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Calibration {
    pub header: Header,
    pub p_left: [f64; 12],
    pub p_right: [f64; 12],
    pub r0_rect: [f64; 9],
    pub velo_to_cam: [f64; 12],
}

/// A message that failed to serialise.
#[derive(Debug, thiserror::Error)]
#[error("CDR: {0}")]
pub struct CdrError(#[from] cdr::Error);

/// Serialises `msg` as ROS 2 does: encapsulation header (CDR, little endian), then the body.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, CdrError> {
    Ok(cdr::serialize::<_, _, cdr::CdrLe>(msg, cdr::Infinite)?)
}

/// Deserialises a ROS 2 CDR payload (either endianness). A payload shorter than the message
/// is an error, not zeros, and no length field can make it allocate more than the payload.
pub fn decode<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<T, DecodeError> {
    crate::cdr_decode::decode(bytes)
}

pub use crate::cdr_decode::DecodeError;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_strings_carry_a_nul_and_doubles_align_to_8() {
        let info = CameraInfo {
            header: Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "cam".into() },
            width: 3,
            k: [1.0; 9],
            ..Default::default()
        };
        let bytes = encode(&info).unwrap();
        assert_eq!(&bytes[..4], &[0, 1, 0, 0], "CDR little-endian encapsulation");
        // sec, nanosec, then "cam\0" with its length 4.
        assert_eq!(&bytes[4..12], &[1, 0, 0, 0, 2, 0, 0, 0]);
        assert_eq!(&bytes[12..20], &[4, 0, 0, 0, b'c', b'a', b'm', 0]);
        let back: CameraInfo = decode(&bytes).unwrap();
        assert_eq!(back, info);
        assert!(decode::<CameraInfo>(&bytes[..bytes.len() - 3]).is_err(), "truncated");
    }

    #[test]
    fn images_round_trip() {
        let img = Image {
            encoding: "rgb8".into(),
            width: 2,
            height: 1,
            step: 6,
            data: vec![7; 6],
            ..Default::default()
        };
        let back: Image = decode(&encode(&img).unwrap()).unwrap();
        assert_eq!(back, img);
    }
}
