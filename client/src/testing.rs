//! Test support: a private iceoryx2 domain per test, checked for leftovers when it ends.
//!
//! Tests that share service names cross-talk, so each gets its own iceoryx2 file prefix.
//! iceoryx2 keeps one persistent management segment per prefix (its node counter) by design;
//! [`ShmDomain::finish`] removes it once no process of the domain is alive and reports any
//! other file the test left in `/dev/shm` or `/tmp/iceoryx2`.

use iceoryx2::prelude::*;
use std::path::Path;

/// A unique iceoryx2 prefix for one test.
#[derive(Debug)]
pub struct ShmDomain {
    prefix: String,
}

impl ShmDomain {
    /// A prefix unique to this test and process: `graft_<name>_<pid>_`.
    pub fn new(name: &str) -> Self {
        let clean: String = name.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
        Self { prefix: format!("graft_{clean}_{}_", std::process::id()) }
    }

    /// The prefix to pass to [`crate::GraftNodeBuilder::shm_prefix`] (and to graftd's config).
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Removes the domain's management segment and returns every other file it left behind.
    /// Call only when no process using the domain is alive.
    #[allow(unsafe_code)] // iceoryx2's test-only segment removal
    pub fn finish(self) -> Vec<String> {
        if let Ok(config) = crate::node::iceoryx2_config(Some(&self.prefix)) {
            // SAFETY: the caller guarantees no process of this domain is still running.
            let _ = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) };
        }
        leftovers(&self.prefix)
    }
}

/// Paths under `/dev/shm` and `/tmp/iceoryx2` whose name contains `prefix`.
pub fn leftovers(prefix: &str) -> Vec<String> {
    let mut found = Vec::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        walk(Path::new(dir), &mut |path| {
            if path.file_name().is_some_and(|n| n.to_string_lossy().contains(prefix)) {
                found.push(path.display().to_string());
            }
        });
    }
    found
}

fn walk(dir: &Path, visit: &mut impl FnMut(&Path)) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let path = entry.path();
        visit(&path);
        if path.is_dir() {
            walk(&path, visit);
        }
    }
}
