//! Why the engine refused a frame or its configuration.

use super::helper::HelperSpawnError;
use super::network::NetworkError;
use super::EngineConfigError;
use crate::fusion::FusionError;
use crate::prefill::PrefillError;
use crate::projection::ProjectionError;
use std::path::PathBuf;

/// Why a frame could not be processed.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error(transparent)]
    /// The configuration was refused.
    Config(#[from] EngineConfigError),
    #[error(
        "neural guidance needs the neural pre-fill in {} (prefill.json, prefill.onnx; \
         models/export_prefill.py writes them)",
        dir.display()
    )]
    /// Neural guidance was asked for, but the neural pre-fill is missing.
    NoNeuralPrefill {
        /// Where it was looked for.
        dir: PathBuf,
    },
    #[error("engine.confidence = \"on\", but {dir} has no confidence.json")]
    /// The confidence was asked for, but the model folder has no confidence model.
    NoConfidenceModel {
        /// The model folder.
        dir: PathBuf,
    },
    #[error(transparent)]
    /// The model's confidence.json could not be used.
    ConfidenceModel(#[from] super::confidence::ConfidenceModelError),
    #[error(transparent)]
    /// The network could not be loaded or run.
    Network(#[from] NetworkError),
    #[error(transparent)]
    /// The pixel helper thread could not be started.
    Helper(#[from] HelperSpawnError),
    #[error("projection: {0}")]
    /// The LiDAR projection failed.
    Projection(#[from] ProjectionError),
    #[error("pre-fill: {0}")]
    /// The pre-fill failed.
    Prefill(#[from] PrefillError),
    #[error("early fusion: {0}")]
    /// The early-fusion inputs could not be built.
    Fusion(#[from] FusionError),
    #[error("left image is {left_width}x{left_height} but right is {right_width}x{right_height}")]
    /// The two images differ in size.
    SizeMismatch {
        /// The left image's width (px).
        left_width: u32,
        /// The left image's height (px).
        left_height: u32,
        /// The right image's width (px).
        right_width: u32,
        /// The right image's height (px).
        right_height: u32,
    },
    #[error("no frame loaded")]
    /// A refinement was asked for before a frame was loaded.
    NoFrame,
    #[error("output buffer holds {found} values, the frame is {width}x{height}")]
    /// The output buffer does not hold one value per pixel.
    OutputSize {
        /// Values it holds.
        found: usize,
        /// The frame's width (px).
        width: usize,
        /// The frame's height (px).
        height: usize,
    },
    #[error("sparse guidance holds {found} values, the frame is {width}x{height}")]
    /// The sparse guidance map does not hold one value per pixel.
    SparseSize {
        /// Values it holds.
        found: usize,
        /// The frame's width (px).
        width: usize,
        /// The frame's height (px).
        height: usize,
    },
}
