//! `model.json`: the versioned description of an exported model (models/CONTRACT.md), parsed
//! so the engine drives any member of the family without hard-coded tensor names or shapes.

use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The format this engine reads.
pub const FORMAT: &str = "graft-model";
/// The format version this engine reads.
pub const FORMAT_VERSION: u32 = 1;

/// Why a model directory could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ModelSpecError {
    #[error("cannot read {path}: {source}")]
    /// `model.json` could not be read.
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    #[error("{path} is not a valid model.json: {reason}")]
    /// `model.json` is not valid JSON of the expected shape.
    Parse {
        /// The file.
        path: String,
        /// The parser's message.
        reason: String,
    },
    #[error("{path} is format `{format}` v{version}; this graftd reads `{FORMAT}` v{FORMAT_VERSION}")]
    /// `model.json` is of another format or version.
    Version {
        /// The file.
        path: String,
        /// Its format.
        format: String,
        /// Its format version.
        version: u32,
    },
    #[error("model.json is inconsistent: {0}")]
    /// The fields of `model.json` contradict one another (the message says how).
    Inconsistent(String),
}

/// The parsed `model.json`.
#[derive(Debug, Clone, Deserialize)]
pub struct ModelSpec {
    /// The format name (`FORMAT`).
    pub format: String,
    /// The format version (`FORMAT_VERSION`).
    pub format_version: u32,
    /// The model's name.
    pub name: String,
    #[serde(default)]
    /// Where the weights came from (free text).
    pub source: String,
    /// What the graphs take as input.
    pub input: InputSpec,
    /// The network's shape.
    pub network: NetworkSpec,
    /// How the loop's initial disparity is made from the frame's.
    pub init_disparity: InitSpec,
    /// The exported graphs.
    pub graphs: Graphs,
    /// How far this model's anytime curve has been validated (absent: [`AnytimeSpec::default`]).
    #[serde(default)]
    pub anytime: AnytimeSpec,
    /// Directory the file was read from; graph files are relative to it.
    #[serde(skip)]
    pub dir: PathBuf,
}

/// `model.json`'s `anytime` section: what the model's evaluation supports (CONTRACT.md).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnytimeSpec {
    /// The most iterations the model's held-out curve supports (past it, the answer got worse):
    /// graftd's iteration cap when `engine.policy.max_iters` is not set.
    pub max_iters: u32,
    /// How the loop damps the steps past the ones the model improves in (absent: none).
    #[serde(default)]
    pub damping: Option<Damping>,
}

/// `anytime.damping` (CONTRACT.md §4): steps `0 .. after-1` add their whole increment, step
/// `after + k` adds `rate^(k+1)` of it, so that the disparity settles where the trained
/// model's increments would keep a bias that adds up (the drift past ~8 iterations).
/// Python: `graft_models.anytime.Damping`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Damping {
    /// Steps that add their whole increment.
    pub after: u32,
    /// The factor each later step's increment is damped by, compounded.
    pub rate: f64,
}

impl Damping {
    /// The share of step `step`'s (0-based) increment that is added; as Python computes it (in
    /// f64, rounded to f32 once).
    pub fn scale(&self, step: u32) -> f32 {
        match step.checked_sub(self.after) {
            None => 1.0,
            Some(k) => self.rate.powi(k.saturating_add(1).min(i32::MAX as u32) as i32) as f32,
        }
    }
}

impl AnytimeSpec {
    /// A model that does not say: the cap graftd has used since the first trained models
    /// (their curves drifted past ~8 iterations).
    pub const UNDECLARED_MAX_ITERS: u32 = 8;
}

impl Default for AnytimeSpec {
    fn default() -> Self {
        Self { max_iters: Self::UNDECLARED_MAX_ITERS, damping: None }
    }
}

#[derive(Debug, Clone, Deserialize)]
/// `model.json`'s `input`: what the graphs take.
pub struct InputSpec {
    /// The frame is padded to a multiple of this (both sides, edge replication, centred).
    pub pad_multiple: usize,
    /// Extra per-pixel channels per image (early fusion XYZ), 0 for RGB only.
    #[serde(default)]
    pub extra_channels: usize,
    /// Who average-pools the images by `network.input_downscale` (CONTRACT.md §1-2).
    #[serde(default)]
    pub downscale_by: DownscaleBy,
}

/// Who pools the camera images down to the network's input (`input.downscale_by`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DownscaleBy {
    /// The encoder graph: its image inputs are the padded frame (format_version 1's default).
    #[default]
    Graph,
    /// The engine, while it converts the camera bytes (2 × 2 only): the image inputs are
    /// `[1, 3, H/s, W/s]`; ONNX Runtime's pool cost ~6-11 % of the encoder.
    Engine,
}

#[derive(Debug, Clone, Deserialize)]
/// `model.json`'s `network`: the network's shape.
pub struct NetworkSpec {
    /// Frame pixels per feature pixel (`input_downscale × upsample_factor`).
    pub feature_stride: usize,
    /// The network runs on the pair average-pooled by this factor (1 or 2).
    pub input_downscale: usize,
    /// Convex upsampling factor, `2^n_downsample`.
    pub upsample_factor: usize,
    /// Levels of the correlation pyramid.
    pub corr_levels: usize,
    /// Taps `-radius..=radius` per correlation level.
    pub corr_radius: usize,
    /// Channels of the correlation features (all levels' taps).
    pub corr_channels: usize,
    /// GRU layers of the update block.
    pub n_gru_layers: usize,
    /// Hidden state channels per GRU layer.
    pub hidden_dims: Vec<usize>,
    /// Fixed matching terms the engine computes and looks up itself, their taps following
    /// the pyramid's in the update graph's `corr_taps` (CONTRACT.md, "Fine matching terms").
    #[serde(default)]
    pub fine: Vec<FineTermSpec>,
}

/// The kinds of fine matching term the engine implements.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FineKind {
    /// A census cost ([`super::census`]).
    Census,
}

/// One fine matching term of `model.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub struct FineTermSpec {
    /// Which term.
    pub kind: FineKind,
    /// Frame pixels per fine-grid pixel.
    pub stride: usize,
    /// Taps `-radius..=radius` around the current disparity, in fine pixels.
    pub radius: usize,
    /// Census window (odd, `window² - 1` bits).
    pub window: usize,
    /// Fine pixels per GRU cell and axis (`feature_stride / stride`).
    pub cells: usize,
    /// Taps the term adds per GRU cell: `(2 radius + 1) cells²`.
    pub channels: usize,
}

/// A census term's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CensusSpec {
    /// Frame pixels per fine-grid pixel.
    pub stride: usize,
    /// Taps `-radius..=radius` around the current disparity, in fine pixels.
    pub radius: usize,
    /// Census window (odd).
    pub window: usize,
    /// Fine pixels per GRU cell and axis.
    pub cells: usize,
}

impl CensusSpec {
    /// Taps per GRU cell.
    pub fn channels(&self) -> usize {
        (2 * self.radius + 1) * self.cells * self.cells
    }
}

impl FineTermSpec {
    /// The term's census parameters.
    pub fn census(&self) -> CensusSpec {
        let FineTermSpec { stride, radius, window, cells, .. } = *self;
        CensusSpec { stride, radius, window, cells }
    }
}

#[derive(Debug, Clone, Deserialize)]
/// `model.json`'s `init_disparity`: how the loop's start is made from the frame's disparity.
pub struct InitSpec {
    /// The rule (`known_block_mean`: the mean of the known values per block).
    pub rule: String,
    /// Block side in frame pixels (the feature stride).
    pub block: usize,
    /// What the block means are divided by (the feature stride: disparity in feature pixels).
    pub divide_by: usize,
}

#[derive(Debug, Clone, Deserialize)]
/// `model.json`'s `graphs`: the exported ONNX graphs.
pub struct Graphs {
    /// Features and correlation pyramid from the padded pair.
    pub encoder: GraphSpec,
    /// One update step.
    pub update: GraphSpec,
    /// The convex upsampling to frame resolution.
    pub upsample: GraphSpec,
    /// `upsample`'s mask head alone (CONTRACT.md §6): when present the engine does the
    /// convex upsampling itself.
    #[serde(default)]
    pub mask: Option<GraphSpec>,
}

#[derive(Debug, Clone, Deserialize)]
/// One exported graph: its file and its tensors.
pub struct GraphSpec {
    /// The `.onnx` file, relative to the model directory.
    pub file: String,
    /// Its inputs, in graph order.
    pub inputs: Vec<TensorSpec>,
    /// Its outputs, in graph order.
    pub outputs: Vec<TensorSpec>,
}

/// One graph input or output.
#[derive(Debug, Clone, Deserialize)]
pub struct TensorSpec {
    /// The tensor's name in the graph.
    pub name: String,
    /// Integers, or `"H"`, `"W"`, `"H/s"`, `"W/s"` (floor division of the padded frame size).
    pub shape: Vec<Dim>,
    /// What the engine binds it to (e.g. `corr`, `hidden`).
    pub role: String,
    #[serde(default)]
    /// Which level of its role (pyramids and GRU layers; absent: graph order).
    pub level: Option<usize>,
}

/// One dimension of a tensor shape.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum Dim {
    /// A fixed size.
    Fixed(usize),
    /// A size from the padded frame (`H`, `W`, `H/s`, `W/s`).
    Symbolic(String),
}

impl TensorSpec {
    /// The concrete shape for a padded frame of `height × width`.
    pub fn shape_for(&self, height: usize, width: usize) -> Result<Vec<usize>, ModelSpecError> {
        self.shape
            .iter()
            .map(|d| match d {
                Dim::Fixed(n) => Ok(*n),
                Dim::Symbolic(s) => {
                    let (base, div) = match s.split_once('/') {
                        Some((b, d)) => (b.trim(), d.trim().parse::<usize>().ok()),
                        None => (s.trim(), Some(1)),
                    };
                    let div = div.filter(|d| *d > 0).ok_or_else(|| bad_dim(&self.name, s))?;
                    match base {
                        "H" => Ok(height / div),
                        "W" => Ok(width / div),
                        _ => Err(bad_dim(&self.name, s)),
                    }
                }
            })
            .collect()
    }
}

fn bad_dim(name: &str, dim: &str) -> ModelSpecError {
    ModelSpecError::Inconsistent(format!("tensor `{name}` has an unknown dimension `{dim}`"))
}

impl GraphSpec {
    /// The graph's file in `dir`.
    pub fn path(&self, dir: &Path) -> PathBuf {
        dir.join(&self.file)
    }

    /// Inputs or outputs with `role`, in graph order.
    pub fn inputs_with_role<'a>(&'a self, role: &'a str) -> impl Iterator<Item = &'a TensorSpec> + 'a {
        self.inputs.iter().filter(move |t| t.role == role)
    }

    /// Outputs with `role`, in graph order.
    pub fn outputs_with_role<'a>(&'a self, role: &'a str) -> impl Iterator<Item = &'a TensorSpec> + 'a {
        self.outputs.iter().filter(move |t| t.role == role)
    }
}

impl ModelSpec {
    /// Reads `dir/model.json` and checks it describes a model this engine can drive.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self, ModelSpecError> {
        let dir = dir.as_ref();
        let path = dir.join("model.json");
        let text = std::fs::read_to_string(&path)
            .map_err(|source| ModelSpecError::Io { path: path.display().to_string(), source })?;
        let mut spec: ModelSpec = serde_json::from_str(&text)
            .map_err(|e| ModelSpecError::Parse { path: path.display().to_string(), reason: e.to_string() })?;
        if spec.format != FORMAT || spec.format_version != FORMAT_VERSION {
            return Err(ModelSpecError::Version {
                path: path.display().to_string(),
                format: spec.format,
                version: spec.format_version,
            });
        }
        spec.dir = dir.to_path_buf();
        spec.check()?;
        Ok(spec)
    }

    /// The factor the engine pools the camera images by before the encoder (1: the graph
    /// pools them, or nothing does).
    pub fn images_pooled_by(&self) -> usize {
        match self.input.downscale_by {
            DownscaleBy::Graph => 1,
            DownscaleBy::Engine => self.network.input_downscale,
        }
    }

    fn check(&self) -> Result<(), ModelSpecError> {
        let n = &self.network;
        let fail = |m: String| Err(ModelSpecError::Inconsistent(m));
        if let Some(d) = self.anytime.damping {
            if d.after == 0 || !(0.0..1.0).contains(&d.rate) {
                return fail(format!("anytime.damping needs after >= 1 and 0 <= rate < 1, got {d:?}"));
            }
        }
        if n.corr_levels == 0 || n.corr_levels > 8 {
            return fail(format!("corr_levels {} outside 1..=8", n.corr_levels));
        }
        if n.corr_channels != n.corr_levels * (2 * n.corr_radius + 1) {
            return fail(format!("corr_channels {} != levels x (2r+1)", n.corr_channels));
        }
        if self.init_disparity.rule != "known_block_mean"
            || self.init_disparity.block != n.feature_stride
            || self.init_disparity.divide_by != n.feature_stride
        {
            return fail(format!("unsupported init_disparity rule {:?}", self.init_disparity));
        }
        if n.input_downscale == 0
            || n.upsample_factor == 0
            || n.feature_stride != n.input_downscale * n.upsample_factor
        {
            return fail(format!(
                "feature_stride {} != input_downscale {} x upsample_factor {}",
                n.feature_stride, n.input_downscale, n.upsample_factor
            ));
        }
        if self.input.pad_multiple == 0 || !self.input.pad_multiple.is_multiple_of(n.feature_stride) {
            return fail("pad_multiple must be a multiple of feature_stride".into());
        }
        let s = match self.input.downscale_by {
            DownscaleBy::Graph => 1,
            DownscaleBy::Engine if matches!(n.input_downscale, 1 | 2) => n.input_downscale,
            DownscaleBy::Engine => {
                return fail(format!("the engine pools by 1 or 2, not input_downscale {}", n.input_downscale))
            }
        };
        let pm = self.input.pad_multiple;
        for image in self.graphs.encoder.inputs_with_role("image") {
            if image.shape_for(pm, 2 * pm)? != [1, 3, pm / s, 2 * pm / s] {
                return fail(format!(
                    "encoder input `{}` must be [1, 3, H/{s}, W/{s}] (input.downscale_by {:?})",
                    image.name, self.input.downscale_by
                ));
            }
        }
        let corr = self.graphs.encoder.outputs_with_role("corr_level").count();
        if corr != n.corr_levels {
            return fail(format!("encoder has {corr} corr_level outputs, network says {}", n.corr_levels));
        }
        for (i, term) in n.fine.iter().enumerate() {
            let census = term.census();
            if term.stride == 0 || term.cells * term.stride != n.feature_stride {
                return fail(format!(
                    "fine term {i}: cells {} x stride {} != feature_stride",
                    term.cells, term.stride
                ));
            }
            if term.channels != census.channels() {
                return fail(format!("fine term {i}: channels {} != (2r+1) x cells^2", term.channels));
            }
            if term.window % 2 == 0 || !(3..=super::census::MAX_WINDOW).contains(&term.window) {
                return fail(format!("fine term {i}: census window {} is not 3 or 5", term.window));
            }
            if term.radius > super::census::MAX_SEARCH_RADIUS {
                return fail(format!(
                    "fine term {i}: radius {} above {}",
                    term.radius,
                    super::census::MAX_SEARCH_RADIUS
                ));
            }
        }
        let taps = n.corr_channels + n.fine.iter().map(|t| t.channels).sum::<usize>();
        let declared =
            self.graphs.update.inputs_with_role("corr_taps").next().map(|t| t.shape.get(1).cloned());
        if !matches!(declared, Some(Some(Dim::Fixed(c))) if c == taps) {
            return fail(format!(
                "the update graph's corr_taps input must have {taps} channels (pyramid {} + fine terms)",
                n.corr_channels
            ));
        }
        let hidden = self.graphs.update.inputs_with_role("hidden").count();
        if hidden != n.n_gru_layers || self.graphs.update.outputs_with_role("hidden").count() != hidden {
            return fail("update graph's hidden inputs/outputs disagree with n_gru_layers".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `models/golden-census/model.json`, edited by `edit`, loaded from a scratch folder.
    fn load_edited(
        name: &str,
        edit: impl FnOnce(&mut serde_json::Value),
    ) -> Result<ModelSpec, ModelSpecError> {
        let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden-census/model.json");
        let mut json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(source).expect("golden-census model.json"))
                .expect("valid json");
        edit(&mut json);
        let dir = std::env::temp_dir().join(format!("graft-model-spec-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch dir");
        std::fs::write(dir.join("model.json"), json.to_string()).expect("write");
        let spec = ModelSpec::load(&dir);
        let _ = std::fs::remove_dir_all(&dir);
        spec
    }

    #[test]
    fn census_terms_are_read_and_checked() {
        let spec = load_edited("ok", |_| {}).expect("the golden census model loads");
        assert_eq!(spec.network.fine.len(), 1);
        assert_eq!(spec.network.fine[0].census().channels(), 320);
        let inconsistent = |name: &str, edit: fn(&mut serde_json::Value)| match load_edited(name, edit) {
            Err(ModelSpecError::Inconsistent(why)) => why,
            other => panic!("{name}: expected an inconsistency, got {other:?}"),
        };
        assert!(inconsistent("channels", |j| j["network"]["fine"][0]["channels"] = 300.into())
            .contains("channels"));
        assert!(inconsistent("cells", |j| j["network"]["fine"][0]["cells"] = 4.into()).contains("cells"));
        assert!(inconsistent("window", |j| j["network"]["fine"][0]["window"] = 7.into()).contains("window"));
        assert!(
            inconsistent("no-term", |j| j["network"]["fine"] = serde_json::json!([])).contains("corr_taps"),
            "taps sized for a term the model no longer lists"
        );
        match load_edited("kind", |j| j["network"]["fine"][0]["kind"] = "learned".into()) {
            Err(ModelSpecError::Parse { reason, .. }) => assert!(reason.contains("learned"), "{reason}"),
            other => panic!("an unknown kind must not parse: {other:?}"),
        }
    }

    #[test]
    fn who_pools_the_images_is_read_and_matched_with_the_encoders_inputs() {
        let graph = load_edited("graph-pools", |_| {}).expect("the golden census model loads");
        assert_eq!((graph.input.downscale_by, graph.images_pooled_by()), (DownscaleBy::Graph, 1));
        let pooled_inputs = |j: &mut serde_json::Value| {
            j["input"]["downscale_by"] = "engine".into();
            for i in 0..2 {
                j["graphs"]["encoder"]["inputs"][i]["shape"] = serde_json::json!([1, 3, "H/2", "W/2"]);
            }
        };
        let engine = load_edited("engine-pools", pooled_inputs).expect("an engine-pooled model loads");
        assert_eq!((engine.input.downscale_by, engine.images_pooled_by()), (DownscaleBy::Engine, 2));
        // Either without the other: the engine would hand the encoder the wrong size.
        for (name, edit) in [
            (
                "engine-full-inputs",
                (|j| j["input"]["downscale_by"] = "engine".into()) as fn(&mut serde_json::Value),
            ),
            ("graph-pooled-inputs", |j| {
                for i in 0..2 {
                    j["graphs"]["encoder"]["inputs"][i]["shape"] = serde_json::json!([1, 3, "H/2", "W/2"]);
                }
            }),
        ] {
            match load_edited(name, edit) {
                Err(ModelSpecError::Inconsistent(why)) => {
                    assert!(why.contains("downscale_by"), "{name}: {why}")
                }
                other => panic!("{name}: expected an inconsistency, got {other:?}"),
            }
        }
        match load_edited("pool-kind", |j| j["input"]["downscale_by"] = "driver".into()) {
            Err(ModelSpecError::Parse { reason, .. }) => assert!(reason.contains("driver"), "{reason}"),
            other => panic!("an unknown pooling must not parse: {other:?}"),
        }
    }
}
