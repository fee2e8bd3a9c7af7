//! Child processes as the end-to-end tests, the benches and the tools run them: `graftd` (or
//! any other binary) started with its stderr and stdout lines collected, a readiness line
//! awaited with a timeout, signalled (SIGINT / SIGTERM / SIGKILL), its exit awaited with a
//! timeout, and killed when dropped ([`Proc`], [`GraftdCommand`]); the workspace's binaries
//! located beside the running executable ([`workspace_bin`]); and a private iceoryx2 domain
//! per test, checked for files left behind ([`ShmDomain`], [`assert_no_leftovers`]).
//!
//! The errors' `Debug` is their `Display` (the child's log included), so that a test's
//! `unwrap()` reads as a sentence.

#![warn(missing_docs)]
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

mod domain;
mod graftd;
mod proc;

pub use domain::{assert_no_leftovers, ShmDomain};
pub use graftd::{GraftdCommand, StartError, GRAFTD_READY};
pub use proc::{Proc, SpawnError, WaitError};

use std::path::{Path, PathBuf};

/// A workspace binary that is not where [`workspace_bin`] looked.
#[derive(thiserror::Error)]
#[error("{} missing: build it first (`cargo build --workspace`; the tests: `cargo test --workspace`)", .0.display())]
pub struct MissingBinary(pub PathBuf);

/// The workspace binary `name`, built by cargo into the same target folder as the running
/// executable: beside it (a binary in `target/<profile>/`) or one level up (a test or bench
/// in `target/<profile>/deps/`).
pub fn workspace_bin(name: &str) -> Result<PathBuf, MissingBinary> {
    let exe = std::env::current_exe().map_err(|_| MissingBinary(PathBuf::from(name)))?;
    let dir = exe.parent().unwrap_or(Path::new("."));
    let here = dir.join(name);
    if here.is_file() {
        return Ok(here);
    }
    match dir.parent().map(|up| up.join(name)) {
        Some(up) if up.is_file() => Ok(up),
        Some(up) => Err(MissingBinary(up)),
        None => Err(MissingBinary(here)),
    }
}

/// `Debug` as `Display`: an `unwrap()` of these errors prints the message and the log.
macro_rules! debug_as_display {
    ($($t:ty),*) => {$(
        impl std::fmt::Debug for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                std::fmt::Display::fmt(self, f)
            }
        }
    )*};
}
pub(crate) use debug_as_display;

debug_as_display!(MissingBinary);
