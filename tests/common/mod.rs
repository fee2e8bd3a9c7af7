//! Shared parts of the multi-process end-to-end tests: real `graftd` and `graft-rig`
//! processes (through `graft-harness`) on a private iceoryx2 domain per test, set up and torn
//! down by [`Deployment`].
#![allow(dead_code)]

use graft_client::{DisparitySubscriber, GraftNode};
pub use graft_harness::{assert_no_leftovers, GraftdCommand, Proc, ShmDomain};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// Frame size the tests run at: small, so debug builds keep up.
pub const WIDTH: u32 = 320;
pub const HEIGHT: u32 = 96;

/// A workspace member's binary, built beside this test by `cargo test --workspace`.
pub fn workspace_bin(name: &str) -> PathBuf {
    graft_harness::workspace_bin(name).unwrap()
}

/// The random-weight model of the golden vectors: real graphs, cheap, untrained.
pub fn test_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/golden")
}

/// This test's scratch folder for graftd.toml and the like.
pub fn scratch(domain: &ShmDomain) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("graft-test-{}", domain.prefix()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `graftd run --config <toml written to the test's scratch folder>`, logging at info.
pub fn graftd_with_config(domain: &ShmDomain, toml: &str) -> GraftdCommand {
    let config = scratch(domain).join("graftd.toml");
    std::fs::write(&config, toml).unwrap();
    GraftdCommand::new().config(&config).env("RUST_LOG", "info")
}

/// The tests' graftd: the golden model on one thread at the test frame size, at most 4
/// iterations, a 2 s budget, stats every second; then `extra_toml`.
pub fn graftd(domain: &ShmDomain, extra_toml: &str) -> GraftdCommand {
    let toml = format!(
        "[service]\nshm_prefix = \"{}\"\n\n[engine]\nmodel_dir = \"{}\"\nintra_threads = 1\nwarm_up_size = [{WIDTH}, {HEIGHT}]\n\n\
         [engine.policy]\nmax_iters = 4\n\n[deadline]\nbudget_ms = 2000.0\n\n[stats]\ninterval_s = 1.0\n{extra_toml}",
        domain.prefix(),
        test_model().display()
    );
    graftd_with_config(domain, &toml)
}

/// A simulated rig process publishing `frames` frames (0 = until stopped) at `rate_hz` from
/// frame id `start_id`, with more `graft-rig` arguments; ready.
pub fn start_rig(domain: &ShmDomain, frames: u64, rate_hz: f64, start_id: u64, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(workspace_bin("graft-rig"));
    cmd.args([
        "--shm-prefix",
        domain.prefix(),
        "--width",
        &WIDTH.to_string(),
        "--height",
        &HEIGHT.to_string(),
    ])
    .args(["--frames", &frames.to_string(), "--rate-hz", &rate_hz.to_string(), "--scenes", "2"])
    .args(["--start-id", &start_id.to_string()])
    .args(extra)
    .env("RUST_LOG", "info");
    let mut rig = Proc::spawn("graft-rig", cmd).unwrap();
    rig.wait_for("graft-rig ready", Duration::from_secs(60)).unwrap();
    rig
}

/// One test's deployment: its iceoryx2 domain and the graftd serving it (rigs and
/// subscribers are the test's own). [`Deployment::finish`] stops graftd, asserts it exited
/// cleanly and that nothing is left in shared memory.
pub struct Deployment {
    pub domain: ShmDomain,
    graftd: Option<Proc>,
}

impl Deployment {
    /// The domain alone; graftd comes with [`Deployment::start_graftd`].
    pub fn new(name: &str) -> Self {
        Self { domain: ShmDomain::new(name), graftd: None }
    }

    /// The domain and a ready graftd with the tests' config plus `extra_toml`.
    pub fn start(name: &str, extra_toml: &str) -> Self {
        let mut deployment = Self::new(name);
        deployment.start_graftd(extra_toml);
        deployment
    }

    /// Starts a graftd with the tests' config plus `extra_toml` and waits until it is ready;
    /// the previous one, if any, is killed first.
    pub fn start_graftd(&mut self, extra_toml: &str) {
        drop(self.graftd.take());
        self.graftd = Some(graftd(&self.domain, extra_toml).start().unwrap());
    }

    /// The running graftd.
    pub fn graftd(&mut self) -> &mut Proc {
        self.graftd.as_mut().expect("graftd started")
    }

    /// graftd's log so far.
    pub fn log(&self) -> String {
        self.graftd.as_ref().expect("graftd started").log()
    }

    /// Waits until graftd has logged `needle`.
    pub fn wait_for(&mut self, needle: &str, timeout: Duration) {
        self.graftd().wait_for(needle, timeout).unwrap();
    }

    /// A node on the domain and a disparity subscriber of it.
    pub fn connect(&self) -> (GraftNode, DisparitySubscriber) {
        let node = GraftNode::builder().shm_prefix(self.domain.prefix()).create().unwrap();
        let subscriber = DisparitySubscriber::builder().create(&node).unwrap();
        (node, subscriber)
    }

    /// A rig process on the domain (see [`start_rig`]).
    pub fn rig(&self, frames: u64, rate_hz: f64, start_id: u64) -> Proc {
        start_rig(&self.domain, frames, rate_hz, start_id, &[])
    }

    /// Stops graftd (SIGINT) and asserts it exited cleanly, then that the domain left nothing
    /// behind; graftd's whole log. Drop the test's nodes and ports first.
    pub fn finish(self) -> String {
        let log = match self.graftd {
            Some(mut graftd) => {
                let (status, log) = graftd.stop().unwrap();
                assert!(status.success(), "graftd exit: {status}\n{log}");
                log
            }
            None => String::new(),
        };
        assert_no_leftovers(self.domain);
        log
    }
}
