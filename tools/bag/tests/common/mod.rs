//! Helpers of graft-bag's multi-process tests: real graftd, graft-rig and graft-bag
//! processes (through `graft-harness`) on a private iceoryx2 domain per test, and the Python
//! reference readers.
#![allow(dead_code, unused_imports)]

pub use graft_harness::{assert_no_leftovers as finish, GraftdCommand, Proc, ShmDomain};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

pub const WIDTH: u32 = 320;
pub const HEIGHT: u32 = 96;
/// Refinement iterations of every test graftd and `graftd infer` (fixed: deterministic).
pub const ITERS: u32 = 3;

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A binary of another workspace member, built beside this test by `cargo test --workspace`.
pub fn workspace_bin(name: &str) -> PathBuf {
    graft_harness::workspace_bin(name).unwrap()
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
    graftd_config_for(domain, dir, &repo().join("models/golden"))
}

/// [`graftd_config`] with the model in `model` (the golden one has no confidence.json).
pub fn graftd_config_for(domain: &ShmDomain, dir: &Path, model: &Path) -> PathBuf {
    let path = dir.join("graftd.toml");
    let toml = format!(
        "[service]\nshm_prefix = \"{}\"\n\n[engine]\nmodel_dir = \"{}\"\nintra_threads = 1\nwarm_up_size = [{WIDTH}, {HEIGHT}]\n\n\
         [engine.policy]\nmax_iters = {ITERS}\n\n[deadline]\nbudget_ms = 60000.0\n\n[sync]\nmax_age_ms = 60000.0\n",
        domain.prefix(),
        model.display()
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

/// graftd on the domain, ready.
pub fn start_graftd(domain: &ShmDomain, dir: &Path) -> Proc {
    GraftdCommand::new()
        .config(&graftd_config(domain, dir))
        .ready_timeout(Duration::from_secs(120))
        .start()
        .unwrap()
}
