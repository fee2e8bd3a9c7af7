//! `graft-engine`: one frame in, the anytime disparity out, with no transport attached.
//!
//! LiDAR projection ([`projection`]), the pre-fill ([`prefill`]: IP-Basic and
//! nearest-neighbour completion), early-fusion inputs ([`fusion`]), ONNX Runtime loading
//! ([`runtime`]) and the engine itself ([`engine`]: the network's three graphs, the
//! correlation lookup, the anytime policy). It knows nothing of iceoryx2, the daemon or the
//! eval tool: see `ARCHITECTURE.md` for the layering rule.
//!
//! The types a caller names are re-exported here ([`Engine`], [`EngineConfig`], [`EngineError`],
//! [`Refinement`], ...); the modules hold the stages themselves.

#![warn(missing_docs)]
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod engine;
pub mod fusion;
pub mod models;
pub mod prefill;
pub mod projection;
pub mod registration;
pub mod runtime;
mod simd;

// The front door: what a caller of the engine names. The modules stay public for the benches
// and tools that drive one stage alone (the network, the lookup, the upsampling).
pub use engine::anytime::{SkipReason, StopPolicy, StopReason};
pub use engine::confidence::{ConfidenceModel, Weights as ConfidenceWeights};
pub use engine::local_match::{
    Arbitration, LidarVerdict, LocalMatchConfig, LocalMatchMethod, LocalMatchStats, RestConfig,
    SemiGlobalConfig,
};
pub use engine::model::ModelSpec;
pub use engine::{
    Checkpoint, ConfidenceMode, Engine, EngineConfig, EngineConfigError, EngineError, FrameLoad, NetworkFit,
    NetworkInit, Refinement, SparseGuidance,
};
pub use prefill::{PrefillConfig, PrefillMethod};
pub use projection::{ProjectionConfig, ProjectionError, ProjectionStats, Projector, SparseScan};
pub use runtime::SessionOptions;

/// The error of a config enum's `FromStr`: `what` `s` is not one of `names`.
fn not_one_of(what: &str, s: &str, names: &[&str]) -> String {
    format!("{what} `{s}` is not one of {}", names.join(", "))
}
