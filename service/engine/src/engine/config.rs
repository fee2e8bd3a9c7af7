//! The engine's settings (the `[engine]` table of `graftd.toml`) and their check.

use super::anytime::StopPolicy;
use super::local_match::{LocalMatchConfig, LocalMatchConfigError};
use super::neural;
use crate::prefill::PrefillMethod;
use crate::projection::ProjectionConfig;
use graft_schemas::Guidance;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Where the loop's initial disparity (one value per feature block) comes from under
/// `ipbasic` guidance. Either way the published t = 0 answer is the configured full-resolution
/// pre-fill; [`NetworkInit::FeatureGrid`] only computes it when it is published.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::VariantNames,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case", parse_err_ty = String, parse_err_fn = unknown_network_init)]
pub enum NetworkInit {
    /// Nearest-neighbour fill of the points at 1/2 of the frame, averaged per block
    /// ([`GridPrefill`](crate::prefill::GridPrefill)): ~0.6 ms instead of the 7-19 ms
    /// full-resolution pre-fill.
    #[default]
    FeatureGrid,
    /// Block means of the full-resolution pre-fill, as training computes the start.
    FramePrefill,
}

impl NetworkInit {
    /// Its name in `graftd.toml` and on command lines (its serde name; `FromStr` parses it).
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// `FromStr`'s error: the names it knows.
fn unknown_network_init(s: &str) -> String {
    crate::not_one_of("network init", s, <NetworkInit as strum::VariantNames>::VARIANTS)
}

/// Whether the engine computes a confidence map beside each answer
/// ([`super::confidence`]).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::VariantNames,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case", parse_err_ty = String, parse_err_fn = unknown_confidence)]
pub enum ConfidenceMode {
    /// When the model folder has a `confidence.json` (the shipped models do).
    #[default]
    Auto,
    /// Always: a model folder without `confidence.json` is refused at start.
    On,
    /// Never: results carry no confidence.
    Off,
}

impl ConfidenceMode {
    /// Its name in `graftd.toml` and on command lines.
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// `FromStr`'s error: the names it knows.
fn unknown_confidence(s: &str) -> String {
    crate::not_one_of("confidence", s, <ConfidenceMode as strum::VariantNames>::VARIANTS)
}

/// Engine settings (the `[engine]` table of `graftd.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EngineConfig {
    /// Directory holding `model.json` and the graphs (default: `models/default`, found as
    /// [`crate::models`] says: `$GRAFT_MODEL_DIR`, next to the binary, the repository).
    pub model_dir: PathBuf,
    /// ONNX Runtime intra-op threads per graph (inter-op is always 1).
    pub intra_threads: usize,
    /// Threads for the Rust pixel stages between the graphs (1 or 2): with 2, the census codes,
    /// the convex upsampling and the local match split their work over a second, persistent
    /// thread ([`helper`](super::helper)), on the core ONNX Runtime's second thread uses while a graph runs.
    pub pixel_threads: usize,
    /// Initial disparity: `"none"`, `"naive"` (sparse points), `"ipbasic"` (pre-filled) or
    /// `"neural"` (the neural pre-fill in `prefill_model`).
    pub guidance: Guidance,
    /// Directory holding the neural pre-fill (`prefill.json`, `prefill.onnx`); loaded only
    /// for `guidance = "neural"`.
    pub prefill_model: PathBuf,
    /// Pre-fill pipeline: `fast`, `multiscale`, `nearest`, `fast_nearest`, `multiscale_nearest`.
    pub prefill: PrefillMethod,
    /// Where the loop starts from under `ipbasic` guidance.
    pub network_init: NetworkInit,
    /// LiDAR points farther than this are ignored (metres).
    pub max_depth_m: f64,
    /// Early fusion (models with extra input channels): how many of the neural pre-fill's
    /// most confident pixels join the LiDAR points in the XYZ inputs (the paper's 1000).
    pub top_k: usize,
    /// When to stop iterating.
    pub policy: StopPolicy,
    /// The full-resolution census match around the network's answer ([`local_match`](super::local_match)).
    pub local_match: LocalMatchConfig,
    /// Prior guesses for the first frame, before costs are measured (milliseconds).
    pub encoder_prior_ms: f64,
    /// Prior guess for one update step (milliseconds).
    pub step_prior_ms: f64,
    /// Prior guess for the upsampling (milliseconds).
    pub finish_prior_ms: f64,
    /// Prior guess for the local match (milliseconds).
    pub local_match_prior_ms: f64,
    /// The per-pixel confidence beside each answer (`auto`: when the model has one).
    pub confidence: ConfidenceMode,
    /// Frame size to allocate and measure at start-up, so the first frame is not late;
    /// `[0, 0]` skips it (the first frame of each size warms up instead).
    pub warm_up_size: [u32; 2],
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            model_dir: crate::models::find("default"),
            intra_threads: 2,
            // 2: the semi-global match splits its two phases over both threads (about half its
            // time); end to end that is as fast or faster, idle and with the other core busy,
            // and on the real frames at tight budgets more accurate.
            pixel_threads: 2,
            guidance: Guidance::IpBasic,
            prefill_model: neural::default_dir(),
            prefill: PrefillMethod::default(),
            network_init: NetworkInit::default(),
            max_depth_m: ProjectionConfig::default().max_depth_m,
            top_k: 1000,
            policy: StopPolicy::default(),
            local_match: LocalMatchConfig::default(),
            encoder_prior_ms: 40.0,
            step_prior_ms: 7.0,
            finish_prior_ms: 8.0,
            local_match_prior_ms: 8.0,
            confidence: ConfidenceMode::Auto,
            warm_up_size: [1242, 375],
        }
    }
}

/// Why an [`EngineConfig`] was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EngineConfigError {
    #[error("engine.intra_threads must be at least 1")]
    /// `intra_threads` is 0.
    NoThreads,
    #[error("engine.pixel_threads must be 1 or 2, got {0}")]
    /// `pixel_threads` is neither 1 nor 2.
    PixelThreads(usize),
    #[error("engine.max_depth_m must be positive, got {0}")]
    /// `max_depth_m` is not a positive, finite number.
    MaxDepth(f64),
    #[error("engine.{name} must be within 0..={max}, got {value}")]
    /// A cost prior or a policy number is not finite or outside its range.
    OutOfRange {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The largest value allowed.
        max: f64,
    },
    #[error(transparent)]
    /// The `[engine.local_match]` table was refused.
    LocalMatch(#[from] LocalMatchConfigError),
}

impl EngineConfig {
    /// Checks every setting; the first that is refused is the error.
    pub fn check(&self) -> Result<(), EngineConfigError> {
        if self.intra_threads == 0 {
            return Err(EngineConfigError::NoThreads);
        }
        if !(1..=2).contains(&self.pixel_threads) {
            return Err(EngineConfigError::PixelThreads(self.pixel_threads));
        }
        if !self.max_depth_m.is_finite() || self.max_depth_m <= 0.0 {
            return Err(EngineConfigError::MaxDepth(self.max_depth_m));
        }
        // Each becomes a Duration or scales one: finite and bounded, or a hostile config
        // would overflow the planner's arithmetic.
        let p = &self.policy;
        let bounded = |name: &'static str, value: f64, max: f64| {
            if value.is_finite() && (0.0..=max).contains(&value) {
                Ok(())
            } else {
                Err(EngineConfigError::OutOfRange { name, value, max })
            }
        };
        bounded("policy.margin_sigmas", f64::from(p.margin_sigmas), 100.0)?;
        bounded("policy.reserve_ms", f64::from(p.reserve_ms), 60_000.0)?;
        bounded("policy.relax_rate", f64::from(p.relax_rate), 1.0)?;
        bounded("policy.converge_threshold", f64::from(p.converge_threshold), 1e6)?;
        bounded("encoder_prior_ms", self.encoder_prior_ms, 60_000.0)?;
        bounded("step_prior_ms", self.step_prior_ms, 60_000.0)?;
        bounded("finish_prior_ms", self.finish_prior_ms, 60_000.0)?;
        bounded("local_match_prior_ms", self.local_match_prior_ms, 60_000.0)?;
        self.local_match.check()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn network_init_names_parse_and_match_serde() {
        use strum::VariantArray;
        let names: Vec<&str> = NetworkInit::VARIANTS.iter().map(|i| i.name()).collect();
        assert_eq!(names, ["feature_grid", "frame_prefill"]);
        for &i in NetworkInit::VARIANTS {
            assert_eq!(i.name().parse::<NetworkInit>(), Ok(i));
            assert_eq!(serde_json::to_string(&i).unwrap(), format!("\"{}\"", i.name()));
        }
        assert_eq!(
            "zero".parse::<NetworkInit>(),
            Err("network init `zero` is not one of feature_grid, frame_prefill".into())
        );
    }
}
