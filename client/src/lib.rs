//! `graft-client`: what camera/LiDAR producers and disparity consumers link against.
//!
//! Every port here talks to `graftd` through iceoryx2 shared memory: producers loan a sample,
//! write the frame in place and send it (one copy at most, often none); consumers get a
//! zero-copy view of each result. Publishers notify an event service of the same name after
//! each send, so `graftd` sleeps until data arrives instead of polling.
//!
//! ```no_run
//! use graft_client::{CameraPublisher, GraftNode};
//! use graft_client::schemas::{CameraId, PixelEncoding};
//!
//! let node = GraftNode::builder().name("left-camera-driver").create()?;
//! let left = CameraPublisher::builder(CameraId::Left).max_size(1242, 375).create(&node)?;
//! let mut frame = left.loan(PixelEncoding::Rgb8, 1242, 375)?;
//! frame.pixels_mut().fill(128); // the driver writes the image here, in shared memory
//! frame.set_frame_id(42);
//! frame.send()?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

mod calibration;
mod camera;
mod disparity;
mod error;
mod lidar;
mod node;
pub mod testing;

pub use calibration::CalibrationPublisher;
pub use camera::{CameraFrameLoan, CameraPublisher, CameraPublisherBuilder};
pub use disparity::{
    colorize_disparity, save_kitti_disparity_png, DisparityResult, DisparitySubscriber,
    DisparitySubscriberBuilder,
};
pub use error::{ConnectError, PublishError, ReceiveError, SaveError};
pub use lidar::{LidarPublisher, LidarPublisherBuilder};
pub use node::{DeadNodeCleanup, GraftNode, GraftNodeBuilder};

pub use graft_schemas as schemas;
pub use graft_schemas::transport;
