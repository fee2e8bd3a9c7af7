//! graftd as a library: the daemon around the engine and its configuration (`graftd.toml`).
//! The CLI is `main.rs`; the library exists so that the fuzz targets (tools/fuzz) and tests
//! reach the same parsers and checks the daemon runs.

pub mod daemon;
