//! `graft-dataset`: KITTI's file formats and the data types every graft tool shares.
//!
//! - [`kitti`]: the KITTI object-benchmark layout, read and written with the same code for
//!   real and synthetic frames (`image_2`, `image_3`, `velodyne`, `calib`, uint16 PNG
//!   disparity/depth); the one KITTI PNG encoder of the workspace ([`write_png16_values`]).
//! - [`Frame`], [`GroundTruth`], [`Raster`], [`LidarScan`]: what a frame holds.
//! - [`sparsify`]: the paper's sparsity settings (N uniform points, N beams).
//! - [`viz`]: pictures for people, with the one disparity colour map of the workspace.
//! - [`rng`]: the deterministic hashing and random numbers the sparsifiers (and the
//!   renderer in `graft-sim`) draw from.
//!
//! `graft-sim` renders into these types; `graftd` and `graft-eval` read real and synthetic
//! data through them without linking the renderer.

#![warn(missing_docs)]
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod error;
pub mod frame;
pub mod kitti;
pub mod raster;
pub mod rng;
pub mod scan;
pub mod sparsify;
pub mod viz;

pub use error::DatasetError;
pub use frame::{Frame, GroundTruth};
pub use kitti::{read_png16, read_velodyne, write_png16, write_png16_values, KittiDataset, KittiWriter};
pub use raster::Raster;
pub use scan::{estimate_rings, LidarScan};
pub use sparsify::{
    beam_rings, beam_subset, project_scan, rng_seed, uniform_points, visible_rings, SparseDisparity,
    SparsePoint, Sparsity,
};
