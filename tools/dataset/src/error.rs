//! Why a dataset could not be read or written.

use graft_schemas::KittiCalibError;
use std::path::PathBuf;

/// Why a dataset could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file or folder could not be opened, read, created or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder concerned.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// An image (PNG) could not be decoded or encoded.
    #[error("{path}: {source}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The codec's error.
        source: image::ImageError,
    },
    /// A KITTI `calib/*.txt` file is malformed or lacks a matrix.
    #[error("{path}: {source}")]
    Calibration {
        /// The calibration file.
        path: PathBuf,
        /// What is wrong with it.
        source: KittiCalibError,
    },
    /// A file was read but its content is not what the layout expects (sizes, bit depth,
    /// a truncated point cloud, ...).
    #[error("{path}: {reason}")]
    Format {
        /// The offending file.
        path: PathBuf,
        /// What is wrong with it, for people.
        reason: String,
    },
    /// The requested frame is not in the dataset.
    #[error("no frame named `{0}` (looked for image_2/{0}.png)")]
    NoSuchFrame(String),
}

impl DatasetError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, source }
    }

    pub(crate) fn image(path: impl Into<PathBuf>) -> impl FnOnce(image::ImageError) -> Self {
        let path = path.into();
        move |source| Self::Image { path, source }
    }

    pub(crate) fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::Format { path: path.into(), reason: reason.into() }
    }
}
