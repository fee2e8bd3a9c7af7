//! `graft-engine`: one frame in, the anytime disparity out, with no transport attached.
//!
//! LiDAR projection ([`projection`]), the pre-fill ([`prefill`]: IP-Basic and
//! nearest-neighbour completion), early-fusion inputs ([`fusion`]), ONNX Runtime loading
//! ([`runtime`]) and the engine itself ([`engine`]: the network's three graphs, the
//! correlation lookup, the anytime policy). It knows nothing of iceoryx2, the daemon or the
//! eval tool: see `ARCHITECTURE.md` for the layering rule.

#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod engine;
pub mod fusion;
pub mod models;
pub mod prefill;
pub mod projection;
pub mod runtime;
mod simd;

/// The error of a config enum's `FromStr`: `what` `s` is not one of `names`.
fn not_one_of(what: &str, s: &str, names: &[&str]) -> String {
    format!("{what} `{s}` is not one of {}", names.join(", "))
}
