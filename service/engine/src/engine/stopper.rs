//! Stops an ONNX Runtime run at a set time, from a watchdog thread.
//!
//! The planner runs the encoder only where a slow encoder still leaves time to publish the
//! pre-fill instead; a stall of the machine beyond that (the encoder at 97 ms against a
//! median of 40, measured on a 2-vCPU VM) made the frame late, because a run cannot be
//! interrupted from the thread that waits on it. ONNX Runtime's run options carry a
//! terminate flag, set from any thread and checked between the graph's nodes, so the
//! overrun is bounded by one node (a few ms here). [`RunStopper::arm`] hands the watchdog
//! a time; past it the watchdog sets the flag, and the run fails with ORT's "terminate
//! flag" error, which [`RunStopper::disarm`] turns into [`RunEnd::Stopped`]. The same
//! watchdog stops a first update step tried where only its likely cost fits
//! ([`super::anytime::StopPolicy::run`]).
//!
//! The mutex is held only to hand over the time or to set the flag, never across the run;
//! arming and disarming allocate nothing (a condvar wake-up).

use ort::session::RunOptions;
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

/// How a run watched by a [`RunStopper`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// The run completed (even if the time passed as it returned).
    Completed,
    /// The watchdog stopped it: its outputs are not to be used.
    Stopped,
}

#[derive(Debug, Default)]
struct Watch {
    /// When to stop the armed run (None: disarmed).
    stop_at: Option<Instant>,
    /// Whether the flag was set for the armed run.
    fired: bool,
    shutdown: bool,
}

struct Shared {
    options: RunOptions,
    watch: Mutex<Watch>,
    wake: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Watch> {
        // Nothing panics while holding it; a poisoned watch is still a consistent one.
        self.watch.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Sets the terminate flag if the armed time has passed (and disarms the watch); says
    /// whether it did.
    fn fire_if_due(&self, watch: &mut Watch) -> bool {
        if watch.stop_at.is_none_or(|at| Instant::now() < at) {
            return false;
        }
        watch.fired = self.options.terminate().is_ok();
        watch.stop_at = None;
        true
    }
}

/// A watchdog thread that stops the runs made with [`Self::options`] at the armed time.
pub struct RunStopper {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for RunStopper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunStopper").field("watch", &*self.shared.lock()).finish_non_exhaustive()
    }
}

impl RunStopper {
    /// Its run options and its watchdog thread.
    pub fn new() -> Result<Self, ort::Error> {
        let shared = Arc::new(Shared {
            options: RunOptions::new()?,
            watch: Mutex::new(Watch::default()),
            wake: Condvar::new(),
        });
        let watched = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("graft-run-stopper".into())
            .spawn(move || watchdog(&watched))
            .map_err(|e| ort::Error::new(format!("could not start the run watchdog: {e}")))?;
        Ok(Self { shared, thread: Some(thread) })
    }

    /// The run options to run with (their terminate flag is this stopper's).
    pub fn options(&self) -> &RunOptions {
        &self.shared.options
    }

    /// Stops the next run made with [`Self::options`] at `stop_at`. A time that has passed
    /// sets the flag here and now, so that the run does not start at all (ORT checks the
    /// flag first).
    pub fn arm(&self, stop_at: Instant) {
        let mut watch = self.shared.lock();
        watch.fired = false;
        watch.stop_at = Some(stop_at);
        if !self.shared.fire_if_due(&mut watch) {
            drop(watch);
            self.shared.wake.notify_one();
        }
    }

    /// Ends the watch after the run returned with `ok` (whether it succeeded): a failed run
    /// after the flag was set was stopped. Clears the flag for the next run.
    pub fn disarm(&self, ok: bool) -> RunEnd {
        let mut watch = self.shared.lock();
        watch.stop_at = None;
        let fired = std::mem::take(&mut watch.fired);
        if fired {
            // Only fails for an invalid pointer, which ort's RunOptions never holds.
            let _ = self.shared.options.unterminate();
        }
        if fired && !ok {
            RunEnd::Stopped
        } else {
            RunEnd::Completed
        }
    }
}

impl Drop for RunStopper {
    fn drop(&mut self) {
        self.shared.lock().shutdown = true;
        self.shared.wake.notify_one();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn watchdog(shared: &Shared) {
    let mut watch = shared.lock();
    loop {
        if watch.shutdown {
            return;
        }
        if shared.fire_if_due(&mut watch) {
            continue;
        }
        watch = match watch.stop_at {
            None => shared.wake.wait(watch).unwrap_or_else(PoisonError::into_inner),
            Some(at) => {
                let left = at.saturating_duration_since(Instant::now());
                shared.wake.wait_timeout(watch, left).unwrap_or_else(PoisonError::into_inner).0
            }
        };
    }
}
