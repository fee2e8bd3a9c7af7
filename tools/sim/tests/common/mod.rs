//! Helpers shared by the integration tests.
#![allow(dead_code)]

use graft_sim::{LidarConfig, SceneConfig};
use std::path::PathBuf;

/// A third of KITTI's resolution and a coarser LiDAR sweep: fast in debug builds.
pub fn small_config(seed: u64) -> SceneConfig {
    SceneConfig::default()
        .with_size(414, 125)
        .with_seed(seed)
        .with_lidar(LidarConfig::hdl64e().with_columns(1024))
}

/// A fresh, empty temporary folder for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("graft-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
