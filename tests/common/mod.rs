//! Shared helpers of the multi-process end-to-end tests: real `graftd` and `graft-rig`
//! processes on a private iceoryx2 domain per test.
#![allow(dead_code)]

use graft_client::testing::ShmDomain;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Frame size the tests run at: small, so debug builds keep up.
pub const WIDTH: u32 = 320;
pub const HEIGHT: u32 = 96;

/// A workspace member's binary, built beside this test by `cargo test --workspace`.
pub fn workspace_bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe.parent().unwrap().parent().unwrap().join(name);
    assert!(path.exists(), "{} missing: run the tests with `cargo test --workspace`", path.display());
    path
}

/// The graftd binary cargo built beside this test.
pub fn graftd_exe() -> PathBuf {
    workspace_bin("graftd")
}

/// The random-weight model of the golden vectors: real graphs, cheap, untrained.
pub fn test_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/golden")
}

/// A child process whose stderr (or stdout) lines are collected.
pub struct Proc {
    pub child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    name: &'static str,
}

impl Proc {
    pub fn spawn(name: &'static str, mut cmd: Command) -> Self {
        cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).env("RUST_LOG", "info").env("NO_COLOR", "1");
        let mut child = cmd.spawn().unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        let lines = Arc::new(Mutex::new(Vec::new()));
        for stream in [
            Box::new(child.stderr.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stdout.take().unwrap()),
        ] {
            let lines = lines.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    lines.lock().unwrap().push(line);
                }
            });
        }
        Self { child, lines, name }
    }

    pub fn lines(&self) -> Vec<String> {
        self.lines.lock().unwrap().clone()
    }

    pub fn log(&self) -> String {
        self.lines().join("\n")
    }

    /// Waits until a line contains `needle`.
    pub fn wait_for(&mut self, needle: &str, timeout: Duration) {
        let start = Instant::now();
        loop {
            if self.lines().iter().any(|l| l.contains(needle)) {
                return;
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("{} exited ({status}) before printing `{needle}`:\n{}", self.name, self.log());
            }
            assert!(
                start.elapsed() < timeout,
                "{} did not print `{needle}` within {timeout:?}:\n{}",
                self.name,
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    pub fn is_alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    #[allow(unsafe_code)] // libc::kill on our own child
    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.child.id() as i32, signal) };
    }

    /// SIGINT and wait for a clean exit.
    pub fn stop(mut self) -> (std::process::ExitStatus, String) {
        self.stop_in_place()
    }

    fn stop_in_place(&mut self) -> (std::process::ExitStatus, String) {
        self.signal(libc::SIGINT);
        let start = Instant::now();
        while self.is_alive() {
            if start.elapsed() > Duration::from_secs(20) {
                self.signal(libc::SIGKILL);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(50));
        let status = self.child.wait().unwrap();
        (status, self.log())
    }

    /// Waits for the process to exit by itself.
    pub fn wait_exit(mut self, timeout: Duration) -> (std::process::ExitStatus, String) {
        let start = Instant::now();
        while self.is_alive() {
            assert!(
                start.elapsed() < timeout,
                "{} still running after {timeout:?}:\n{}",
                self.name,
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(50));
        (self.child.wait().unwrap(), self.log())
    }

    /// SIGKILL and reap.
    pub fn kill(mut self) {
        self.signal(libc::SIGKILL);
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    /// A failing test must not leave its processes running.
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Writes a graftd.toml for this test and starts graftd on the domain.
pub fn start_graftd(domain: &ShmDomain, extra_toml: &str) -> Proc {
    let mut proc = spawn_graftd(domain, extra_toml);
    proc.wait_for("graftd ready", Duration::from_secs(60));
    proc
}

/// [`start_graftd`] without waiting for it to be ready.
pub fn spawn_graftd(domain: &ShmDomain, extra_toml: &str) -> Proc {
    let dir = std::env::temp_dir().join(format!("graft-test-{}", domain.prefix()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("graftd.toml");
    let toml = format!(
        "[service]\nshm_prefix = \"{}\"\n\n[engine]\nmodel_dir = \"{}\"\nintra_threads = 1\nwarm_up_size = [{WIDTH}, {HEIGHT}]\n\n\
         [engine.policy]\nmax_iters = 4\n\n[deadline]\nbudget_ms = 2000.0\n\n[stats]\ninterval_s = 1.0\n{extra_toml}",
        domain.prefix(),
        test_model().display()
    );
    std::fs::write(&config, toml).unwrap();
    let mut cmd = Command::new(graftd_exe());
    cmd.arg("run").arg("--config").arg(&config);
    Proc::spawn("graftd", cmd)
}

/// Starts a simulated rig publishing `frames` frames (0 = until stopped) at `rate_hz`.
pub fn start_rig(domain: &ShmDomain, frames: u64, rate_hz: f64, start_id: u64) -> Proc {
    start_rig_with(domain, frames, rate_hz, start_id, &[])
}

/// [`start_rig`] with more `graft-rig` arguments.
pub fn start_rig_with(domain: &ShmDomain, frames: u64, rate_hz: f64, start_id: u64, extra: &[&str]) -> Proc {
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
    .args(extra);
    let mut proc = Proc::spawn("graft-rig", cmd);
    proc.wait_for("graft-rig ready", Duration::from_secs(60));
    proc
}

/// Asserts the domain left nothing behind once every process is gone.
pub fn finish(domain: ShmDomain) {
    let left = domain.finish();
    assert!(left.is_empty(), "shared-memory files left behind: {left:?}");
}
