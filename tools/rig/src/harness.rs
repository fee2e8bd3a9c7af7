//! Running graftd as a child process next to an in-process simulated rig: shared by the demo
//! and the end-to-end benchmark.

use crate::rig::{RigFrame, SimRig};
use graft_client::GraftNode;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Why the harness could not run.
#[derive(Debug, thiserror::Error)]
pub enum HarnessError {
    #[error("{0} not found: build it with `cargo build --release -p graft-engine`")]
    MissingGraftd(String),
    #[error("cannot start graftd: {0}")]
    Spawn(std::io::Error),
    #[error("graftd exited before it was ready ({0})")]
    EarlyExit(String),
    #[error("graftd was not ready within {0:?}")]
    NotReady(Duration),
}

/// A running graftd whose stderr is echoed (optionally) and kept.
pub struct Graftd {
    child: Child,
    log: Arc<Mutex<Vec<String>>>,
    echo: Option<JoinHandle<()>>,
}

impl Graftd {
    /// Starts `graftd run` (the binary beside the current executable) with `args` and waits
    /// for its "graftd ready" line.
    pub fn start(args: &[String], echo: bool) -> Result<Self, HarnessError> {
        let exe = std::env::current_exe().map_err(HarnessError::Spawn)?;
        let graftd = sibling(&exe, "graftd");
        if !graftd.exists() {
            return Err(HarnessError::MissingGraftd(graftd.display().to_string()));
        }
        let mut child = Command::new(&graftd)
            .arg("run")
            .args(args)
            .stderr(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()
            .map_err(HarnessError::Spawn)?;
        let log = Arc::new(Mutex::new(Vec::new()));
        let ready = Arc::new(AtomicBool::new(false));
        let stderr = child.stderr.take().expect("piped");
        let (log2, ready2) = (log.clone(), ready.clone());
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if line.contains("graftd ready") {
                    ready2.store(true, Ordering::SeqCst);
                }
                if echo {
                    eprintln!("  [graftd] {line}");
                }
                log2.lock().expect("log").push(line);
            }
        });
        let start = Instant::now();
        let limit = Duration::from_secs(60);
        while !ready.load(Ordering::SeqCst) {
            if let Ok(Some(status)) = child.try_wait() {
                return Err(HarnessError::EarlyExit(format!("{status}")));
            }
            if start.elapsed() > limit {
                let _ = child.kill();
                return Err(HarnessError::NotReady(limit));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(Self { child, log, echo: Some(reader) })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Every stderr line so far.
    pub fn log(&self) -> Vec<String> {
        self.log.lock().expect("log").clone()
    }

    /// SIGINT, then waits for graftd's clean exit; returns its status and whole log
    /// (including the final stats line).
    #[allow(unsafe_code)] // libc::kill on our own child
    pub fn stop(mut self) -> std::io::Result<(std::process::ExitStatus, Vec<String>)> {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
        let status = self.child.wait()?;
        if let Some(reader) = self.echo.take() {
            let _ = reader.join();
        }
        Ok((status, self.log()))
    }
}

impl Drop for Graftd {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn sibling(exe: &Path, name: &str) -> PathBuf {
    // Benches run from target/release/deps; binaries live one level up.
    let dir = exe.parent().expect("exe dir");
    let here = dir.join(name);
    if here.exists() {
        here
    } else {
        dir.parent().map(|p| p.join(name)).unwrap_or(here)
    }
}

/// Publishes `frames` (cycling through `scenes`) at `rate_hz` from its own thread (iceoryx2
/// ports stay on the thread that made them). Returns when done.
pub fn spawn_rig(
    shm_prefix: String,
    scenes: Arc<Vec<RigFrame>>,
    frames: u64,
    rate_hz: f64,
) -> JoinHandle<Result<(), crate::rig::RigError>> {
    std::thread::spawn(move || {
        let node = GraftNode::builder().shm_prefix(&shm_prefix).name("graft-harness-rig").create()?;
        let (w, h) = (scenes[0].frame.width(), scenes[0].frame.height());
        let rig = SimRig::connect(&node, w, h)?;
        rig.publish_calibration(&scenes[0].frame)?;
        std::thread::sleep(Duration::from_millis(100));
        let period = Duration::from_secs_f64(1.0 / rate_hz.max(0.1));
        let mut next = Instant::now();
        for id in 0..frames {
            rig.publish(&scenes[(id as usize) % scenes.len()], id, 0)?;
            next += period;
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
        Ok(())
    })
}
