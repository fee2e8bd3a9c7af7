//! The neural pre-fill: `prefill.onnx` completes the sparse LiDAR depth, guided by
//! the left image, into dense depth with a per-pixel confidence (`models/export_prefill.py`
//! writes it; `prefill.json` describes it).
//!
//! Like [`super::network`], every tensor is allocated and bound once per padded frame size,
//! and a run goes through the bound IoBinding without allocating.

use super::model::ModelSpecError;
use super::network::{run_bound, NetworkError};
use crate::runtime::{self, SessionOptions};
use ort::memory::Allocator;
use ort::session::{IoBinding, Session};
use ort::value::Tensor;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// `prefill.json`: what the engine needs of it.
#[derive(Debug, Clone, Deserialize)]
pub struct PrefillNetSpec {
    /// The format name.
    pub format: String,
    /// The format version.
    pub format_version: u32,
    #[serde(default)]
    /// The model's name.
    pub name: String,
    /// Padded frame sides must be multiples of this.
    pub pad_multiple: usize,
}

/// The expected `format` of `prefill.json`.
pub const FORMAT: &str = "graft-prefill";

/// The session and its bound tensors.
pub struct NeuralPrefill {
    spec: PrefillNetSpec,
    session: Session,
    bound: Option<Bound>,
}

struct Bound {
    height: usize,
    width: usize,
    image: Tensor<f32>,
    sparse: Tensor<f32>,
    depth: Tensor<f32>,
    confidence: Tensor<f32>,
    binding: IoBinding,
}

fn ort_err(source: ort::Error) -> NetworkError {
    NetworkError::Ort { graph: "prefill", source }
}

impl NeuralPrefill {
    /// Loads `dir/prefill.json` and `dir/prefill.onnx`.
    pub fn load(dir: &Path, options: SessionOptions) -> Result<Self, NetworkError> {
        let spec_path = dir.join("prefill.json");
        let path = spec_path.display().to_string();
        let text = std::fs::read_to_string(&spec_path)
            .map_err(|source| NetworkError::PrefillSpec(ModelSpecError::Io { path: path.clone(), source }))?;
        let spec: PrefillNetSpec = serde_json::from_str(&text).map_err(|e| {
            NetworkError::PrefillSpec(ModelSpecError::Parse { path: path.clone(), reason: e.to_string() })
        })?;
        if spec.format != FORMAT || spec.format_version != 1 {
            let (format, version) = (spec.format, spec.format_version);
            return Err(NetworkError::PrefillSpec(ModelSpecError::Version { path, format, version }));
        }
        if spec.pad_multiple == 0 {
            return Err(NetworkError::PrefillSpec(ModelSpecError::Inconsistent(format!(
                "{path}: pad_multiple 0"
            ))));
        }
        let session = runtime::load_session(&dir.join("prefill.onnx"), options)?;
        Ok(Self { spec, session, bound: None })
    }

    /// The loaded `prefill.json`.
    pub fn spec(&self) -> &PrefillNetSpec {
        &self.spec
    }

    /// Allocates and binds for a padded `height × width` frame (once per size).
    pub fn prepare(&mut self, height: usize, width: usize) -> Result<(), NetworkError> {
        let multiple = self.spec.pad_multiple;
        if height == 0 || width == 0 || !height.is_multiple_of(multiple) || !width.is_multiple_of(multiple) {
            return Err(NetworkError::Unpadded { height, width, multiple });
        }
        if self.bound.as_ref().is_some_and(|b| b.height == height && b.width == width) {
            return Ok(());
        }
        let allocator = Allocator::default();
        let (h, w) = (height as i64, width as i64);
        let tensor = |channels: i64| -> Result<Tensor<f32>, NetworkError> {
            let mut t = Tensor::<f32>::new(&allocator, [1, channels, h, w]).map_err(ort_err)?;
            t.extract_tensor_mut().1.fill(0.0);
            Ok(t)
        };
        let (image, sparse) = (tensor(3)?, tensor(1)?);
        let (mut depth, mut confidence) = (tensor(1)?, tensor(1)?);
        let mut binding = self.session.create_binding().map_err(ort_err)?;
        binding.bind_input("image", &image).map_err(ort_err)?;
        binding.bind_input("sparse_depth", &sparse).map_err(ort_err)?;
        binding.bind_output("depth", &mut depth).map_err(ort_err)?;
        binding.bind_output("confidence", &mut confidence).map_err(ort_err)?;
        self.bound = Some(Bound { height, width, image, sparse, depth, confidence, binding });
        Ok(())
    }

    /// The bound inputs: padded RGB `[3, H, W]` in 0..255 and sparse depth `[H, W]` (metres,
    /// 0 = none).
    pub fn inputs_mut(&mut self) -> Result<(&mut [f32], &mut [f32]), NetworkError> {
        let b = self.bound.as_mut().ok_or(NetworkError::NotPrepared("prefill"))?;
        Ok((b.image.extract_tensor_mut().1, b.sparse.extract_tensor_mut().1))
    }

    /// Runs the graph on the bound inputs: dense depth and confidence, both `[H, W]` padded.
    pub fn run(&mut self) -> Result<(&[f32], &[f32]), NetworkError> {
        let b = self.bound.as_mut().ok_or(NetworkError::NotPrepared("prefill"))?;
        run_bound(&mut self.session, &b.binding, None, "prefill")?;
        Ok((b.depth.extract_tensor().1, b.confidence.extract_tensor().1))
    }
}

/// `models/prefill`, the trained neural pre-fill, found as [`crate::models`] says.
pub fn default_dir() -> PathBuf {
    crate::models::find("prefill")
}
