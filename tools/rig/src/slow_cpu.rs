//! A slower machine, emulated on this one: one real-time duty-cycle thread per core that takes
//! a fixed share of every short period, so everything else (graftd, ONNX Runtime, the rig) runs
//! on what is left, in sub-millisecond gaps, on every core alike.
//!
//! Why: slow 2-vCPU VMs (2-4x slower than the developers' machine) are not always
//! at hand, and a tighter budget is only a proxy for them (it scales the deadline, not the
//! daemon's own fixed costs, the rig or the scheduler). With `share_left = 0.4` each core gives
//! 40 % of its time to the rest: a core ~2.5-3x slower for every thread (docs/performance.md). It needs `CAP_SYS_NICE` (root) for `SCHED_FIFO`; the kernel's
//! real-time throttling (95 % by default) keeps the machine responsive even if a thread spins.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// One duty cycle: the thread spins for `(1 - share_left) * PERIOD`, then sleeps the rest.
/// Short enough that a 1 ms stage is slowed, not stalled for a whole period.
const PERIOD: Duration = Duration::from_micros(2500);

/// Why the emulation could not start.
#[derive(Debug, thiserror::Error)]
pub enum SlowCpuError {
    /// `share_left` was not strictly between 0 and 1 (or was NaN); carries the value given.
    #[error("share_left must be in (0, 1), got {0}")]
    Share(f64),
    /// The duty-cycle thread for `cpu` could not be spawned, or ended before it was set up.
    #[error("spawning the duty-cycle thread for cpu {cpu}")]
    Spawn {
        /// The core whose thread failed (0-based).
        cpu: usize,
        /// The spawn error.
        #[source]
        source: std::io::Error,
    },
    /// `sched_setaffinity` refused to pin the thread to `cpu`.
    #[error("pinning the duty-cycle thread to cpu {cpu} (sched_setaffinity)")]
    Affinity {
        /// The core the thread was to be pinned to (0-based).
        cpu: usize,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// `sched_setscheduler(SCHED_FIFO)` refused, typically for want of root or `CAP_SYS_NICE`.
    #[error(
        "making the duty-cycle thread real-time (sched_setscheduler SCHED_FIFO; needs root or CAP_SYS_NICE)"
    )]
    RealTime {
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

/// The running emulation; dropping it stops the threads.
pub struct SlowCpu {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    share_left: f64,
}

impl SlowCpu {
    /// Starts one duty-cycle thread per available core, leaving `share_left` of each core's
    /// time to everything else. Returns once every thread is pinned and real-time.
    pub fn start(share_left: f64) -> Result<Self, SlowCpuError> {
        if !(share_left > 0.0 && share_left < 1.0) {
            return Err(SlowCpuError::Share(share_left));
        }
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let busy = PERIOD.mul_f64(1.0 - share_left);
        let idle = PERIOD - busy;
        let stop = Arc::new(AtomicBool::new(false));
        let mut slow = Self { stop: stop.clone(), threads: Vec::with_capacity(cpus), share_left };
        for cpu in 0..cpus {
            let (ready_tx, ready_rx) = std::sync::mpsc::channel();
            let stop = stop.clone();
            let thread = std::thread::Builder::new()
                .name(format!("slow-cpu-{cpu}"))
                .spawn(move || {
                    let setup = pin_real_time(cpu);
                    let ok = setup.is_ok();
                    let _ = ready_tx.send(setup);
                    if ok {
                        duty_cycle(&stop, busy, idle);
                    }
                })
                .map_err(|source| SlowCpuError::Spawn { cpu, source })?;
            slow.threads.push(thread);
            // Drop stops the threads started so far if this one could not be set up (or died
            // before it said so).
            ready_rx.recv().map_err(|_| SlowCpuError::Spawn {
                cpu,
                source: std::io::Error::other("the duty-cycle thread ended before it was set up"),
            })??;
        }
        Ok(slow)
    }

    /// The share of each core's time left to everything else.
    pub fn share_left(&self) -> f64 {
        self.share_left
    }
}

impl Drop for SlowCpu {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

fn duty_cycle(stop: &AtomicBool, busy: Duration, idle: Duration) {
    while !stop.load(Ordering::Relaxed) {
        let until = Instant::now() + busy;
        while Instant::now() < until {
            std::hint::spin_loop();
        }
        std::thread::sleep(idle);
    }
}

/// Pins the calling thread to `cpu` and makes it `SCHED_FIFO` (priority 50).
#[allow(unsafe_code)] // sched_setaffinity(2), sched_setscheduler(2) on the calling thread
fn pin_real_time(cpu: usize) -> Result<(), SlowCpuError> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes one bit inside it
    // (cpu < available_parallelism <= CPU_SETSIZE on the machines this runs on; CPU_SET
    // itself ignores larger indices).
    let set = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        set
    };
    // SAFETY: pid 0 is the calling thread; the set is a valid cpu_set_t of the size passed.
    if unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) } != 0 {
        return Err(SlowCpuError::Affinity { cpu, source: std::io::Error::last_os_error() });
    }
    let param = libc::sched_param { sched_priority: 50 };
    // SAFETY: pid 0 is the calling thread; param is a valid sched_param.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        return Err(SlowCpuError::RealTime { source: std::io::Error::last_os_error() });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_share_outside_the_open_unit_interval_is_refused() {
        for share in [0.0, 1.0, -0.5, 1.5, f64::NAN] {
            assert!(matches!(SlowCpu::start(share), Err(SlowCpuError::Share(_))), "{share}");
        }
    }
}
