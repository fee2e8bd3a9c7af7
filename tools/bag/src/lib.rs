//! `graft-bag`: ROS 2 bags (MCAP, CDR) in and out of graftd.
//!
//! - [`read`]: a bag of standard `sensor_msgs` (left/right rectified `Image`, `CameraInfo`,
//!   `PointCloud2`) and `/tf_static` into graft input frames, every unusable message counted
//!   with its topic, index and reason;
//! - [`write`](mod@write): MCAP files of ROS 2 messages with their `ros2msg` schemas embedded;
//! - [`convert`]: graft's wire types to and from those messages (results as
//!   `stereo_msgs/DisparityImage`, depth and confidence `Image`s, a back-projected
//!   `PointCloud2` and `graft_msgs/Status`);
//! - [`msg`], [`schema`]: the message structs and definitions; [`cdr_decode`]: their CDR
//!   decoding, bounded by the payload (encoding through the `cdr` crate).
//!
//! The `graft-bag` binary drives them: `replay`, `from-kitti` and `record`.

#![warn(missing_docs)]
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod cdr_decode;
pub mod convert;
pub mod mcap_read;
pub mod msg;
pub mod read;
pub mod rectify;
pub mod schema;
pub mod storage;
pub mod write;

/// Topics graft-bag writes results to.
pub mod topics {
    /// `stereo_msgs/DisparityImage`: each result's disparity map.
    pub const DISPARITY: &str = "/graft/disparity";
    /// `sensor_msgs/PointCloud2`: each result back-projected into the left camera frame.
    pub const POINTS: &str = "/graft/points";
    /// `graft_msgs/Status`: each result's iterations, flags and stage timings.
    pub const STATUS: &str = "/graft/status";
    /// `sensor_msgs/Image` 32FC1: each result's depth in metres, NaN where the disparity is
    /// invalid (REP 118).
    pub const DEPTH: &str = "/graft/depth";
    /// `sensor_msgs/Image` 32FC1: each result's confidence, P(|error| <= 1 px) per pixel (0
    /// where the disparity is invalid), when graftd sends one.
    pub const CONFIDENCE: &str = "/graft/confidence";
}

/// Frame ids graft-bag gives the messages it creates (`from-kitti`, `record`).
pub mod frames {
    /// The left camera; in KITTI terms rectified camera 0's frame, the frame `P` projects from.
    pub const CAMERA_LEFT: &str = "camera_left";
    /// The right camera: the `frame_id` of the right image and its CameraInfo.
    pub const CAMERA_RIGHT: &str = "camera_right";
    /// The LiDAR's own frame, the one its scans are in.
    pub const LIDAR: &str = "lidar";
}
