//! `graftd run` as a child process.

use crate::proc::{Proc, SpawnError, WaitError};
use crate::{debug_as_display, workspace_bin, MissingBinary};
use std::ffi::{OsStr, OsString};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// The line graftd logs once it serves (its services are open, the engine warmed up).
pub const GRAFTD_READY: &str = "graftd ready";

/// graftd could not be started and made ready.
#[derive(thiserror::Error)]
pub enum StartError {
    /// No graftd binary was given and none is built where [`workspace_bin`] looks.
    #[error(transparent)]
    Missing(#[from] MissingBinary),
    /// The binary could not be started.
    #[error(transparent)]
    Spawn(#[from] SpawnError),
    /// It exited before it was ready, or was not ready in time (its log in the message).
    #[error(transparent)]
    NotReady(#[from] WaitError),
}

debug_as_display!(StartError);

/// How to start `graftd run`: which binary, its arguments and environment, how long it may
/// take to be ready.
#[derive(Clone)]
pub struct GraftdCommand {
    exe: Option<PathBuf>,
    args: Vec<OsString>,
    envs: Vec<(OsString, OsString)>,
    echo: bool,
    ready_timeout: Duration,
}

impl Default for GraftdCommand {
    fn default() -> Self {
        Self::new()
    }
}

impl GraftdCommand {
    /// `graftd run` of the workspace (see [`workspace_bin`]), ready within 60 s.
    pub fn new() -> Self {
        Self {
            exe: None,
            args: Vec::new(),
            envs: Vec::new(),
            echo: false,
            ready_timeout: Duration::from_secs(60),
        }
    }

    /// This graftd binary instead of the workspace's.
    pub fn exe(mut self, exe: impl Into<PathBuf>) -> Self {
        self.exe = Some(exe.into());
        self
    }

    /// `--config <path>`.
    pub fn config(self, path: &Path) -> Self {
        self.arg("--config").arg(path)
    }

    /// One more argument after `run`.
    pub fn arg(mut self, arg: impl AsRef<OsStr>) -> Self {
        self.args.push(arg.as_ref().to_owned());
        self
    }

    /// More arguments after `run`.
    pub fn args(mut self, args: impl IntoIterator<Item = impl AsRef<OsStr>>) -> Self {
        self.args.extend(args.into_iter().map(|a| a.as_ref().to_owned()));
        self
    }

    /// An environment variable of the child.
    pub fn env(mut self, key: impl AsRef<OsStr>, value: impl AsRef<OsStr>) -> Self {
        self.envs.push((key.as_ref().to_owned(), value.as_ref().to_owned()));
        self
    }

    /// Echo graftd's lines to this process's stderr (`  [graftd] line`).
    pub fn echo(mut self, echo: bool) -> Self {
        self.echo = echo;
        self
    }

    /// How long [`GraftdCommand::start`] waits for [`GRAFTD_READY`].
    pub fn ready_timeout(mut self, timeout: Duration) -> Self {
        self.ready_timeout = timeout;
        self
    }

    /// Starts graftd without waiting for it to be ready (e.g. to see it refuse to start).
    pub fn spawn(&self) -> Result<Proc, StartError> {
        let exe = match &self.exe {
            Some(exe) => exe.clone(),
            None => workspace_bin("graftd")?,
        };
        let mut cmd = Command::new(exe);
        cmd.arg("run").args(&self.args).envs(self.envs.iter().map(|(k, v)| (k, v)));
        Ok(if self.echo { Proc::spawn_echoed("graftd", cmd)? } else { Proc::spawn("graftd", cmd)? })
    }

    /// Starts graftd and waits for its [`GRAFTD_READY`] line; a graftd that exits first, or
    /// is not ready in time, is an error with its log (and is killed).
    pub fn start(&self) -> Result<Proc, StartError> {
        let mut graftd = self.spawn()?;
        graftd.wait_for(GRAFTD_READY, self.ready_timeout)?;
        Ok(graftd)
    }
}
