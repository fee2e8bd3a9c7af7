//! A child process whose output lines are collected, awaited, signalled and reaped.

use crate::debug_as_display;
use std::io::{BufRead, BufReader, Read};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How often the waits look at the child and its lines.
const POLL: Duration = Duration::from_millis(20);
/// How long [`Proc::stop`] waits after SIGINT before SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(20);
/// How long the output readers may take to drain the pipes once the child has exited.
const DRAIN: Duration = Duration::from_secs(1);

/// The child could not be started.
#[derive(thiserror::Error)]
#[error("cannot start {name} ({}): {source}", .exe.display())]
pub struct SpawnError {
    /// The name the child was given (for messages).
    pub name: String,
    /// The program that was to run.
    pub exe: PathBuf,
    /// What the OS said.
    #[source]
    pub source: std::io::Error,
}

/// A wait on the child ended without what it waited for.
#[derive(thiserror::Error)]
pub enum WaitError {
    /// The child exited before a line contained the awaited text.
    #[error("{name} exited ({status}) before printing `{needle}`:\n{log}")]
    ExitedEarly {
        /// The child's name.
        name: String,
        /// The text awaited.
        needle: String,
        /// How it exited.
        status: ExitStatus,
        /// Its output lines, joined by newlines.
        log: String,
    },
    /// No line contained the awaited text within the timeout (the child still runs).
    #[error("{name} did not print `{needle}` within {timeout:?}:\n{log}")]
    NotPrinted {
        /// The child's name.
        name: String,
        /// The text awaited.
        needle: String,
        /// How long the wait was.
        timeout: Duration,
        /// Its output lines so far, joined by newlines.
        log: String,
    },
    /// The child had not exited within the timeout.
    #[error("{name} still running after {timeout:?}:\n{log}")]
    StillRunning {
        /// The child's name.
        name: String,
        /// How long the wait was.
        timeout: Duration,
        /// Its output lines so far, joined by newlines.
        log: String,
    },
    /// Asking the OS for the child's status failed.
    #[error("cannot wait for {name}: {source}")]
    Io {
        /// The child's name.
        name: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
}

debug_as_display!(SpawnError, WaitError);

/// A running child whose stderr and stdout lines are collected (in arrival order, both
/// streams in one log). Killed (SIGKILL) and reaped when dropped, unless it has exited: a
/// failing test or tool leaves no process behind.
pub struct Proc {
    child: Child,
    name: String,
    lines: Arc<Mutex<Vec<String>>>,
    readers: Vec<JoinHandle<()>>,
    drop_grace: Option<Duration>,
}

impl Proc {
    /// Starts `cmd` with piped stdout and stderr (and `NO_COLOR=1`: plain lines to match).
    pub fn spawn(name: impl Into<String>, cmd: Command) -> Result<Self, SpawnError> {
        Self::start(name.into(), cmd, false)
    }

    /// [`Proc::spawn`], also echoing every line to this process's stderr as `  [name] line`.
    pub fn spawn_echoed(name: impl Into<String>, cmd: Command) -> Result<Self, SpawnError> {
        Self::start(name.into(), cmd, true)
    }

    fn start(name: String, mut cmd: Command, echo: bool) -> Result<Self, SpawnError> {
        cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).env("NO_COLOR", "1");
        let mut child = cmd.spawn().map_err(|source| SpawnError {
            name: name.clone(),
            exe: PathBuf::from(cmd.get_program()),
            source,
        })?;
        let lines = Arc::new(Mutex::new(Vec::new()));
        let streams: [Option<Box<dyn Read + Send>>; 2] = [
            child.stderr.take().map(|s| Box::new(s) as Box<dyn Read + Send>),
            child.stdout.take().map(|s| Box::new(s) as Box<dyn Read + Send>),
        ];
        let readers = streams
            .into_iter()
            .flatten()
            .map(|stream| {
                let (lines, name) = (lines.clone(), name.clone());
                std::thread::spawn(move || {
                    for line in BufReader::new(stream).lines().map_while(Result::ok) {
                        if echo {
                            eprintln!("  [{name}] {line}");
                        }
                        lines.lock().unwrap_or_else(PoisonError::into_inner).push(line);
                    }
                })
            })
            .collect();
        Ok(Self { child, name, lines, readers, drop_grace: None })
    }

    /// When dropped while running: SIGINT first and up to `grace` to exit (a clean shutdown
    /// of its shared memory), then SIGKILL.
    pub fn stop_on_drop(mut self, grace: Duration) -> Self {
        self.drop_grace = Some(grace);
        self
    }

    /// The name given at spawn (used in messages).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The child's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Every line so far.
    pub fn lines(&self) -> Vec<String> {
        self.lines.lock().unwrap_or_else(PoisonError::into_inner).clone()
    }

    /// Every line so far, joined by newlines.
    pub fn log(&self) -> String {
        self.lines().join("\n")
    }

    /// Whether a line so far contains `needle`.
    pub fn printed(&self, needle: &str) -> bool {
        self.lines.lock().unwrap_or_else(PoisonError::into_inner).iter().any(|l| l.contains(needle))
    }

    /// Whether the child has not exited (an error asking counts as exited).
    pub fn is_alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Waits until a line contains `needle`; fails if the child exits first or `timeout`
    /// passes (the child keeps running).
    pub fn wait_for(&mut self, needle: &str, timeout: Duration) -> Result<(), WaitError> {
        let start = Instant::now();
        loop {
            if self.printed(needle) {
                return Ok(());
            }
            if let Some(status) = self.child.try_wait().map_err(|e| self.io(e))? {
                self.drain();
                if self.printed(needle) {
                    return Ok(());
                }
                return Err(WaitError::ExitedEarly {
                    name: self.name.clone(),
                    needle: needle.into(),
                    status,
                    log: self.log(),
                });
            }
            if start.elapsed() >= timeout {
                return Err(WaitError::NotPrinted {
                    name: self.name.clone(),
                    needle: needle.into(),
                    timeout,
                    log: self.log(),
                });
            }
            std::thread::sleep(POLL);
        }
    }

    /// Sends `signal` (e.g. `libc::SIGINT`) unless the child has exited (its pid may then
    /// be another process's).
    #[allow(unsafe_code)] // kill(2) on our own child
    pub fn signal(&mut self, signal: libc::c_int) {
        if self.is_alive() {
            let pid = self.child.id() as libc::pid_t;
            // SAFETY: kill(2) on a child we spawned and have not reaped (try_wait just said
            // it is running), so the pid is still ours.
            unsafe { libc::kill(pid, signal) };
        }
    }

    /// SIGINT: a clean stop.
    pub fn interrupt(&mut self) {
        self.signal(libc::SIGINT);
    }

    /// SIGTERM.
    pub fn terminate(&mut self) {
        self.signal(libc::SIGTERM);
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) {
        self.signal(libc::SIGKILL);
        let _ = self.child.wait();
        self.drain();
    }

    /// Waits for the child to exit by itself; its status and whole log. Fails (the child
    /// still running) after `timeout`.
    pub fn wait_exit(&mut self, timeout: Duration) -> Result<(ExitStatus, String), WaitError> {
        match self.exit_within(timeout)? {
            Some(status) => Ok((status, self.log())),
            None => Err(WaitError::StillRunning { name: self.name.clone(), timeout, log: self.log() }),
        }
    }

    /// SIGINT, up to 20 s to exit, then SIGKILL; the exit status and whole log (with what
    /// it printed while stopping, e.g. graftd's final stats line).
    pub fn stop(&mut self) -> Result<(ExitStatus, String), WaitError> {
        self.stop_within(STOP_GRACE)
    }

    /// [`Proc::stop`] with another grace period before SIGKILL.
    pub fn stop_within(&mut self, grace: Duration) -> Result<(ExitStatus, String), WaitError> {
        self.interrupt();
        let status = match self.exit_within(grace)? {
            Some(status) => status,
            None => {
                self.signal(libc::SIGKILL);
                self.child.wait().map_err(|e| self.io(e))?
            }
        };
        self.drain();
        Ok((status, self.log()))
    }

    /// The exit status once the child exited within `timeout` (its output drained).
    fn exit_within(&mut self, timeout: Duration) -> Result<Option<ExitStatus>, WaitError> {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().map_err(|e| self.io(e))? {
                self.drain();
                return Ok(Some(status));
            }
            if start.elapsed() >= timeout {
                return Ok(None);
            }
            std::thread::sleep(POLL);
        }
    }

    /// Lets the readers take the last lines once the child has exited (bounded: a
    /// grandchild may hold the pipes open).
    fn drain(&mut self) {
        let start = Instant::now();
        while self.readers.iter().any(|r| !r.is_finished()) && start.elapsed() < DRAIN {
            std::thread::sleep(Duration::from_millis(5));
        }
        for reader in std::mem::take(&mut self.readers) {
            if reader.is_finished() {
                let _ = reader.join();
            }
        }
    }

    fn io(&self, source: std::io::Error) -> WaitError {
        WaitError::Io { name: self.name.clone(), source }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if !self.is_alive() {
            return;
        }
        if let Some(grace) = self.drop_grace {
            let _ = self.stop_within(grace);
        } else {
            self.kill();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(script: &str) -> Command {
        let mut cmd = Command::new("sh");
        cmd.args(["-c", script]);
        cmd
    }

    #[test]
    fn both_streams_are_collected_and_a_line_is_awaited() {
        let mut p = Proc::spawn("sh", sh("echo out; echo err >&2; echo ready; exec sleep 30")).unwrap();
        p.wait_for("ready", Duration::from_secs(10)).unwrap();
        let (status, log) = p.stop().unwrap();
        assert!(!status.success(), "ended by SIGINT: {status}");
        assert!(log.contains("out") && log.contains("err"), "{log}");
    }

    #[test]
    fn an_early_exit_and_a_timeout_are_errors_with_the_log() {
        let mut p = Proc::spawn("early", sh("echo bye; exit 3")).unwrap();
        let e = p.wait_for("ready", Duration::from_secs(10)).unwrap_err();
        assert!(matches!(e, WaitError::ExitedEarly { .. }), "{e}");
        assert!(e.to_string().contains("bye") && e.to_string().contains("exit status: 3"), "{e}");

        let mut p = Proc::spawn("slow", sh("echo working; exec sleep 30")).unwrap();
        let e = p.wait_for("ready", Duration::from_millis(200)).unwrap_err();
        assert!(matches!(e, WaitError::NotPrinted { .. }) && e.to_string().contains("working"), "{e}");
        let e = p.wait_exit(Duration::from_millis(100)).unwrap_err();
        assert!(matches!(e, WaitError::StillRunning { .. }), "{e}");
        p.terminate();
        let (status, _) = p.wait_exit(Duration::from_secs(10)).unwrap();
        assert!(!status.success());
    }

    #[test]
    fn a_missing_binary_cannot_be_spawned() {
        let e = Proc::spawn("nothing", Command::new("/nonexistent/graft-harness-test")).err().unwrap();
        assert!(e.to_string().contains("cannot start nothing (/nonexistent/graft-harness-test)"), "{e}");
    }

    #[test]
    fn a_dropped_child_is_killed() {
        let p = Proc::spawn("sleeper", sh("exec sleep 30")).unwrap();
        let pid = p.pid() as libc::pid_t;
        drop(p);
        // Reaped: the pid is no child of ours any more.
        // SAFETY: waitpid(2) with WNOHANG on a pid we spawned; it only reports.
        #[allow(unsafe_code)]
        let r = unsafe { libc::waitpid(pid, std::ptr::null_mut(), libc::WNOHANG) };
        assert_eq!(r, -1, "the child was reaped");
    }
}
