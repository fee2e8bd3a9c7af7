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
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds past `sec`, in 0..1_000_000_000.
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
    /// Acquisition time of the data.
    pub stamp: Time,
    /// The coordinate frame the data is in, e.g. `camera_left`.
    pub frame_id: String,
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Image {
    /// Capture time and the camera's optical frame.
    pub header: Header,
    /// Rows, in pixels.
    pub height: u32,
    /// Columns, in pixels.
    pub width: u32,
    /// Pixel encoding, e.g. `rgb8`, `mono8` or `32FC1` (`sensor_msgs/image_encodings`).
    pub encoding: String,
    /// 1 when multi-byte pixel values are big endian, else 0.
    pub is_bigendian: u8,
    /// Row length in bytes (ROS `step`): at least `width` × bytes per pixel.
    pub step: u32,
    /// The pixels, row after row: `step * height` bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/CompressedImage` (image_transport's `compressed`: `format` names the
/// codec, e.g. `jpeg`, `png` or `bgr8; jpeg compressed bgr8`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Capture time and the camera's optical frame.
    pub header: Header,
    /// The codec and, optionally, the raw encoding it compresses (see above).
    pub format: String,
    /// The compressed image, e.g. a whole JPEG or PNG file.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Leftmost column of the region, in pixels.
    pub x_offset: u32,
    /// Topmost row of the region, in pixels.
    pub y_offset: u32,
    /// Rows in the region (0 with `width` 0: the full image).
    pub height: u32,
    /// Columns in the region (0 with `height` 0: the full image).
    pub width: u32,
    /// True when the region is to be taken from the rectified image.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Stamp and optical frame of the image this describes.
    pub header: Header,
    /// Image rows the camera was calibrated at, in pixels.
    pub height: u32,
    /// Image columns the camera was calibrated at, in pixels.
    pub width: u32,
    /// Model of `d`: `plumb_bob`, `rational_polynomial` or `equidistant`.
    pub distortion_model: String,
    /// Distortion coefficients of the raw image, in `distortion_model`'s order (`plumb_bob`:
    /// k1, k2, t1, t2, k3).
    pub d: Vec<f64>,
    /// Intrinsic matrix of the raw image, 3×3 row-major (fx, fy, cx, cy in pixels).
    pub k: [f64; 9],
    /// Rectification rotation, 3×3 row-major: the camera frame to the rectified frame.
    pub r: [f64; 9],
    /// Projection matrix of the rectified image, 3×4 row-major; for the right camera
    /// `p[3] = -fx * baseline`.
    pub p: [f64; 12],
    /// Horizontal binning (0 or 1: none).
    pub binning_x: u32,
    /// Vertical binning (0 or 1: none).
    pub binning_y: u32,
    /// The sub-window the image was captured at (all zeros: the full image).
    pub roi: RegionOfInterest,
}

/// `sensor_msgs/msg/PointField`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct PointField {
    /// Field name, e.g. `x`, `y`, `z` or `intensity`.
    pub name: String,
    /// Byte offset of the field from the start of a point.
    pub offset: u32,
    /// Element type: one of the constants below ([`PointField::FLOAT32`], ...).
    pub datatype: u8,
    /// Elements in the field (1 for a scalar).
    pub count: u32,
}

impl PointField {
    /// `datatype` of an `int8` field.
    pub const INT8: u8 = 1;
    /// `datatype` of a `uint8` field.
    pub const UINT8: u8 = 2;
    /// `datatype` of an `int16` field.
    pub const INT16: u8 = 3;
    /// `datatype` of a `uint16` field.
    pub const UINT16: u8 = 4;
    /// `datatype` of an `int32` field.
    pub const INT32: u8 = 5;
    /// `datatype` of a `uint32` field.
    pub const UINT32: u8 = 6;
    /// `datatype` of a `float32` field.
    pub const FLOAT32: u8 = 7;
    /// `datatype` of a `float64` field.
    pub const FLOAT64: u8 = 8;

    /// A single float32 field.
    pub fn float32(name: &str, offset: u32) -> Self {
        Self { name: name.into(), offset, datatype: Self::FLOAT32, count: 1 }
    }
}

/// `sensor_msgs/msg/PointCloud2`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PointCloud2 {
    /// Scan time and the frame the points are in.
    pub header: Header,
    /// Rows of points (1 for an unordered cloud).
    pub height: u32,
    /// Points per row (the point count for an unordered cloud).
    pub width: u32,
    /// Layout of one point.
    pub fields: Vec<PointField>,
    /// True when field values are big endian.
    pub is_bigendian: bool,
    /// Length of one point in bytes.
    pub point_step: u32,
    /// Length of one row in bytes (`point_step * width` when packed).
    pub row_step: u32,
    /// The points: `row_step * height` bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
    /// True when no point is invalid (NaN or Inf).
    pub is_dense: bool,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    /// X component (metres for a translation).
    pub x: f64,
    /// Y component (metres for a translation).
    pub y: f64,
    /// Z component (metres for a translation).
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Quaternion {
    /// X of the vector part.
    pub x: f64,
    /// Y of the vector part.
    pub y: f64,
    /// Z of the vector part.
    pub z: f64,
    /// Scalar part (1 with x, y, z 0: no rotation).
    pub w: f64,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    /// The child frame's origin in the parent frame, in metres.
    pub translation: Vector3,
    /// The child frame's orientation in the parent frame (unit quaternion).
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in `header.frame_id`
/// (it maps points from the child frame into the parent frame).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp, and in `frame_id` the parent frame.
    pub header: Header,
    /// The frame whose pose this is.
    pub child_frame_id: String,
    /// The child's pose in the parent frame.
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms, each between one parent and one child frame.
    pub transforms: Vec<TransformStamped>,
}

/// `stereo_msgs/msg/DisparityImage`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DisparityImage {
    /// The left image's stamp and frame.
    pub header: Header,
    /// The disparity, one `32FC1` value in pixels per pixel of the left image.
    pub image: Image,
    /// Focal length of the rectified left camera, in pixels.
    pub f: f32,
    /// Stereo baseline, in metres: depth = `f * t / disparity`.
    pub t: f32,
    /// The sub-window where the disparity is valid.
    pub valid_window: RegionOfInterest,
    /// Smallest disparity the matcher can report, in pixels.
    pub min_disparity: f32,
    /// Largest disparity searched, in pixels.
    pub max_disparity: f32,
    /// Smallest resolvable disparity step, in pixels (0: a continuous estimate).
    pub delta_d: f32,
}

/// `graft_msgs/msg/Status`: graft's own per-result message (schema text in
/// [`crate::schema::GRAFT_STATUS`], which documents every field).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Status {
    /// The left image's stamp and frame, as on `/graft/disparity`.
    pub header: Header,
    /// graft's frame id: the sequence number the producer gave the frame.
    pub frame_id: u64,
    /// Refinement iterations the anytime loop ran.
    pub iterations: u32,
    /// `graft_schemas::ResultStatus` bits (the schema's `uint32` constants).
    pub status_bits: u32,
    /// Names of the set bits, lower case (e.g. `deadline_reached`).
    pub status_flags: Vec<String>,
    /// True when the result was published before its deadline.
    pub deadline_held: bool,
    /// LiDAR guidance used: `none`, `naive`, `ipbasic` or `neural` (`unknown` if graftd's value
    /// is not one graft-bag knows).
    pub guidance: String,
    /// LiDAR points that landed in the image and guided the result.
    pub lidar_points_used: u32,
    /// Converting and padding the images, in microseconds.
    pub preprocess_us: u32,
    /// Projecting the LiDAR scan into the left camera, in microseconds.
    pub projection_us: u32,
    /// Densifying the sparse disparity (the pre-fill), in microseconds.
    pub prefill_us: u32,
    /// Running the encoder, in microseconds.
    pub encoder_us: u32,
    /// All refinement iterations together, in microseconds.
    pub iterations_us: u32,
    /// Upsampling to full resolution (and the local match after it), in microseconds.
    pub upsample_us: u32,
    /// Writing and sending the result, in microseconds.
    pub publish_us: u32,
    /// From the complete input set to the result sent, in microseconds.
    pub total_us: u32,
    /// From the frame's publication by graft-bag to the result's arrival, in microseconds
    /// (0 when recorded live).
    pub latency_us: u32,
    /// graftd's registration verdict (`graft_schemas::RegistrationVerdict`'s name, `unknown`
    /// if graft-bag does not know graftd's value).
    pub registration: String,
    /// The calibration's registration score (share of agreeing textured LiDAR points).
    pub registration_score: f32,
    /// The best alternative reading's score.
    pub registration_alternative_score: f32,
    /// With `shift_better`, the image shift (columns) that agrees better.
    pub registration_shift_x_px: f32,
    /// With `shift_better`, the image shift (rows) that agrees better.
    pub registration_shift_y_px: f32,
}

/// `graft_msgs/msg/Calibration`: graft's calibration exactly as graftd receives it (KITTI
/// conventions, row-major), so a recorded calibration replays bit for bit.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Calibration {
    /// Stamp and frame of the calibration.
    pub header: Header,
    /// Left rectified projection `P`, 3×4 row-major, in pixels.
    pub p_left: [f64; 12],
    /// Right rectified projection `P`, 3×4 row-major, in pixels.
    pub p_right: [f64; 12],
    /// Rectifying rotation, 3×3 row-major (KITTI `R0_rect`).
    pub r0_rect: [f64; 9],
    /// LiDAR frame to the camera frame before `r0_rect`, 3×4 row-major `[R | t]` with `t` in
    /// metres (KITTI `Tr_velo_to_cam`).
    pub velo_to_cam: [f64; 12],
}

/// A message that failed to serialise.
#[derive(Debug, thiserror::Error)]
#[error("CDR: {0}")]
pub struct CdrError(
    /// The `cdr` crate's error.
    #[from]
    cdr::Error,
);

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
