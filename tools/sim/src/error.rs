//! Error types of the library.

use graft_schemas::KittiCalibError;

/// Why a simulator could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Width or height out of range.
    #[error("image size {width}x{height} is outside 16x16 ..= {max_width}x{max_height}")]
    BadSize { width: u32, height: u32, max_width: u32, max_height: u32 },
    /// The calibration cannot be used (degenerate or non-invertible projection).
    #[error("calibration: {0}")]
    Calibration(#[from] KittiCalibError),
    /// Another configuration value is out of range.
    #[error("invalid configuration: {0}")]
    Config(String),
}
