//! graft: LiDAR-guided anytime stereo depth as a sidecar.
//!
//! This umbrella crate re-exports the workspace's crates and owns the end-to-end tests and
//! latency benchmarks. See `ARCHITECTURE.md` for what each crate does.

pub use graft_client as client;
pub use graft_dataset as dataset;
pub use graft_engine as engine;
pub use graft_schemas as schemas;
pub use graft_transport as transport;

pub mod harness;
pub mod rig;
pub mod slow_cpu;
