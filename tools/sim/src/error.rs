//! Error types of the library.

use graft_schemas::KittiCalibError;

/// Why a simulator could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Width or height out of range.
    #[error("image size {width}x{height} is outside 16x16 ..= {max_width}x{max_height}")]
    BadSize {
        /// The requested width in pixels.
        width: u32,
        /// The requested height in pixels.
        height: u32,
        /// The largest width allowed (`Limits::DEFAULT.max_width`).
        max_width: u32,
        /// The largest height allowed (`Limits::DEFAULT.max_height`).
        max_height: u32,
    },
    /// The calibration cannot be used (degenerate or non-invertible projection).
    #[error("calibration: {0}")]
    Calibration(#[from] KittiCalibError),
    /// Another configuration value is out of range.
    #[error("invalid configuration: {0}")]
    Config(String),
}
