//! `graft-sim`: a synthetic stereo + LiDAR rig with exact ground truth, in KITTI's formats.
//!
//! Driving-like scenes (road with markings, facades, cars, poles, trees, fences, wires,
//! slanted panels, far background, sky) are generated from a seed and ray cast from both
//! rectified cameras of a KITTI-like rig and from an HDL-64E-like LiDAR, so occlusions are
//! real and all three sensors agree exactly. Ground truth follows KITTI: disparity
//! `f·b / Z` for the left camera (`image_2`, `P2`), depth `Z` from the third row of
//! `velo_to_left_image()`, 0 for the sky.
//!
//! ```no_run
//! use graft_dataset::{KittiWriter, Sparsity};
//! use graft_sim::{SceneConfig, Simulator};
//! let sim = Simulator::new(SceneConfig::default().with_seed(1))?;
//! let frame = sim.render(0);
//! let guide = Sparsity::Uniform(300).sample(&frame, 0); // 300 (u, v, disparity) samples
//! KittiWriter::create("out/sim")?.write(&frame)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! Modules: [`config`] (what to render), `scene` (procedural layout), `geometry`, `view`
//! and `render` (ray casting, shading, image formation), [`lidar`] (the scan). A rendered
//! frame is a `graft_dataset::Frame`: the KITTI formats, the sparsifiers and the pictures
//! live in `graft-dataset`, which graftd and the eval tool read data with, without the
//! renderer.

#![warn(missing_docs)]
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod config;
pub mod error;
mod geometry;
pub mod lidar;
mod material;
mod render;
mod scene;
mod sim;
mod texture;
mod view;

pub use config::LidarConfig;
pub use config::{CameraConfig, SceneConfig};
pub use error::SimError;
pub use sim::{render_frame, Simulator};
// What the renderer produces: frames of graft-dataset's types.
pub use graft_dataset::{Frame, GroundTruth, LidarScan, Raster};
