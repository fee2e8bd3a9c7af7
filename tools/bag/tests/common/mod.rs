//! Helpers of graft-bag's multi-process tests: real graftd, graft-rig and graft-bag
//! processes on a private iceoryx2 domain per test, and the Python reference readers.
#![allow(dead_code)]

use graft_client::testing::ShmDomain;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub const WIDTH: u32 = 320;
pub const HEIGHT: u32 = 96;
/// Refinement iterations of every test graftd and `graftd infer` (fixed: deterministic).
pub const ITERS: u32 = 3;

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A binary of another workspace member, built beside this test by `cargo test --workspace`.
pub fn workspace_bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe.parent().unwrap().parent().unwrap().join(name);
    assert!(path.exists(), "{} missing: run the tests with `cargo test --workspace`", path.display());
    path
}

pub fn graft_bag() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_graft-bag"))
}

/// The venv's Python with the MCAP readers; a missing reader fails the test (never skips it).
pub fn python() -> PathBuf {
    let python = repo().join("models/.venv/bin/python");
    assert!(python.exists(), "{} missing: run models/setup-venv.sh (scripts/test.sh does)", python.display());
    let check = Command::new(&python)
        .args(["-c", "import mcap, mcap_ros2.decoder, mcap_ros2.writer"])
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "the Python MCAP readers are missing (models/requirements.txt; run models/setup-venv.sh): {}",
        String::from_utf8_lossy(&check.stderr)
    );
    python
}

pub fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py").join(name)
}

/// A fresh scratch folder for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("graft-bag-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `frames` graft-sim frames written as a KITTI-layout folder (what `graft-sim --out` writes).
pub fn sim_dataset(dir: &Path, frames: u64) -> PathBuf {
    let root = dir.join("kitti");
    let config = graft_sim::SceneConfig::default().with_size(WIDTH, HEIGHT).with_seed(7);
    let sim = graft_sim::Simulator::new(config).unwrap();
    let writer = graft_dataset::KittiWriter::create(&root).unwrap();
    for i in 0..frames {
        writer.write(&sim.render(i)).unwrap();
    }
    root
}

/// A graftd.toml for the domain: the golden model, one thread, exactly ITERS iterations.
pub fn graftd_config(domain: &ShmDomain, dir: &Path) -> PathBuf {
    let path = dir.join("graftd.toml");
    let toml = format!(
        "[service]\nshm_prefix = \"{}\"\n\n[engine]\nmodel_dir = \"{}\"\nintra_threads = 1\nwarm_up_size = [{WIDTH}, {HEIGHT}]\n\n\
         [engine.policy]\nmax_iters = {ITERS}\n\n[deadline]\nbudget_ms = 60000.0\n\n[sync]\nmax_age_ms = 60000.0\n",
        domain.prefix(),
        repo().join("models/golden").display()
    );
    std::fs::write(&path, toml).unwrap();
    path
}

/// Runs `cmd` to its end; panics with its output unless it succeeded.
pub fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Decodes every message of `bag` with the Python readers; their JSON summary.
pub fn python_read(bag: &Path, out_dir: &Path) -> serde_json::Value {
    let out = run_ok(Command::new(python()).arg(script("read_bag.py")).arg(bag).arg(out_dir));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// A running child whose output lines are collected.
pub struct Proc {
    pub child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    name: String,
}

impl Proc {
    pub fn spawn(name: &str, mut cmd: Command) -> Self {
        cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).env("NO_COLOR", "1");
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
        Self { child, lines, name: name.into() }
    }

    pub fn log(&self) -> String {
        self.lines.lock().unwrap().join("\n")
    }

    pub fn wait_for(&mut self, needle: &str, timeout: Duration) {
        let start = Instant::now();
        while !self.log().contains(needle) {
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("{} exited ({status}) before printing `{needle}`:\n{}", self.name, self.log());
            }
            assert!(start.elapsed() < timeout, "{} did not print `{needle}`:\n{}", self.name, self.log());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    #[allow(unsafe_code)] // kill(2) on our own child
    pub fn interrupt(&self) {
        // SAFETY: kill(2) on a child we spawned and have not reaped.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
    }

    /// Waits for the process to exit; its status and output.
    pub fn wait_exit(mut self, timeout: Duration) -> (std::process::ExitStatus, String) {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                std::thread::sleep(Duration::from_millis(50));
                return (status, self.log());
            }
            assert!(start.elapsed() < timeout, "{} still running:\n{}", self.name, self.log());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGINT, then waits for a clean exit.
    pub fn stop(self) -> (std::process::ExitStatus, String) {
        self.interrupt();
        self.wait_exit(Duration::from_secs(30))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// graftd on the domain, ready.
pub fn start_graftd(domain: &ShmDomain, dir: &Path) -> Proc {
    let mut cmd = Command::new(workspace_bin("graftd"));
    cmd.arg("run").arg("--config").arg(graftd_config(domain, dir));
    let mut p = Proc::spawn("graftd", cmd);
    p.wait_for("graftd ready", Duration::from_secs(120));
    p
}

/// Asserts the domain left nothing behind once every process is gone.
pub fn finish(domain: ShmDomain) {
    let left = domain.finish();
    assert!(left.is_empty(), "shared-memory files left behind: {left:?}");
}
