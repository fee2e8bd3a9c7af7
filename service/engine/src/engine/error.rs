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
    Config(#[from] EngineConfigError),
    #[error(
        "neural guidance needs the neural pre-fill in {} (prefill.json, prefill.onnx; \
         models/export_prefill.py writes them)",
        dir.display()
    )]
    NoNeuralPrefill { dir: PathBuf },
    #[error(transparent)]
    Network(#[from] NetworkError),
    #[error(transparent)]
    Helper(#[from] HelperSpawnError),
    #[error("projection: {0}")]
    Projection(#[from] ProjectionError),
    #[error("pre-fill: {0}")]
    Prefill(#[from] PrefillError),
    #[error("early fusion: {0}")]
    Fusion(#[from] FusionError),
    #[error("left image is {left_width}x{left_height} but right is {right_width}x{right_height}")]
    SizeMismatch { left_width: u32, left_height: u32, right_width: u32, right_height: u32 },
    #[error("no frame loaded")]
    NoFrame,
    #[error("output buffer holds {found} values, the frame is {width}x{height}")]
    OutputSize { found: usize, width: usize, height: usize },
    #[error("sparse guidance holds {found} values, the frame is {width}x{height}")]
    SparseSize { found: usize, width: usize, height: usize },
}
