//! `graftd`'s library: the inference engine and the daemon around it.
//!
//! See `ARCHITECTURE.md` at the repository root for the map of modules and the data path.

pub mod daemon;
pub mod engine;
pub mod eval;
pub mod fusion;
pub mod prefill;
pub mod projection;
pub mod runtime;
