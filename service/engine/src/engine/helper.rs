//! A second thread for the engine's Rust pixel stages, for a 2-core machine.
//!
//! ONNX Runtime spreads its graphs over both cores; the Rust stages between them (the local
//! match, the census codes, the convex upsampling) ran on one, leaving the other idle for
//! several ms of every KITTI frame. [`PixelHelper::share`] splits a stage into a few chunks that
//! the caller's thread and one persistent helper thread claim from a shared counter; the caller
//! never waits for a helper that has not started (on a loaded machine the helper may not get a
//! core for a while: the caller then takes its chunks back by withdrawing the offer), only for
//! the chunk a started helper is in. No pool, no queue, no allocation per call: the work is
//! handed over by pointer under a mutex (held only to hand it over or back, never while work
//! runs) and the caller waits on a condition variable (a futex on Linux).
//!
//! The helper is only given work while the caller works too (ONNX Runtime is not running then),
//! so the engine never has more than two busy threads of its own.

use std::any::Any;
use std::panic::{self, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long the helper polls for the next offer after a piece of work before it parks: the
/// engine's stages offer work back to back (the confidence map twice in a row), and a parked
/// thread on a 2-vCPU VM took long enough to wake that the caller had done most chunks alone
/// (benches/micro.rs `confidence_map`: 2 threads barely faster than 1). It polls with
/// `yield_now`, so a caller that shares its core still runs.
const POLL_BEFORE_PARKING: Duration = Duration::from_micros(200);

/// Work offered to the helper: a type-erased `&dyn Fn()` whose borrow [`PixelHelper::share`]
/// keeps alive until the offer is withdrawn or the helper has reported back.
struct Offer(*const (dyn Fn() + Sync + 'static));

#[allow(unsafe_code)]
// SAFETY: the pointee is `Sync` (the bound on `share`'s work), so calling it from the helper
// while the caller calls it too is sound; `share` keeps it alive while the helper may use it.
unsafe impl Send for Offer {}

enum Slot {
    Idle,
    Offered(Offer),
    Running,
    /// The work returned (`Ok`) or panicked (the payload, re-raised on the caller's thread).
    Done(Result<(), Box<dyn Any + Send>>),
    Shutdown,
}

struct Shared {
    slot: Mutex<Slot>,
    /// Set with every offer (and at shutdown), cleared when the helper takes it: what the
    /// helper polls before it parks (the slot itself is only read under the mutex).
    pending: AtomicBool,
    /// Signalled when work is offered (or at shutdown).
    work: Condvar,
    /// Signalled when the helper is done with its part.
    done: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Slot> {
        // No code that can panic runs with the lock held (work runs outside it).
        self.slot.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// One helper thread; dropping it stops and joins the thread.
pub struct PixelHelper {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for PixelHelper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PixelHelper").finish_non_exhaustive()
    }
}

/// Why the helper thread could not be started.
#[derive(Debug, thiserror::Error)]
#[error("could not start the engine's pixel helper thread")]
pub struct HelperSpawnError(#[source] std::io::Error);

/// Which thread runs a chunk of [`PixelHelper::share`]: each has its own scratch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Worker {
    /// The thread that called `share`.
    Caller,
    /// The helper thread.
    Helper,
}

impl Worker {
    /// 0 for the caller, 1 for the helper (an index into per-worker scratch).
    pub fn index(self) -> usize {
        match self {
            Worker::Caller => 0,
            Worker::Helper => 1,
        }
    }
}

impl PixelHelper {
    /// Starts the helper thread (named `graft-pixels`).
    pub fn spawn() -> Result<Self, HelperSpawnError> {
        let shared = Arc::new(Shared {
            slot: Mutex::new(Slot::Idle),
            pending: AtomicBool::new(false),
            work: Condvar::new(),
            done: Condvar::new(),
        });
        let theirs = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("graft-pixels".into())
            .spawn(move || serve(&theirs))
            .map_err(HelperSpawnError)?;
        Ok(Self { shared, thread: Some(thread) })
    }

    /// Runs `work(worker, i)` once for each chunk `i` in `0..chunks`, in claim order, on this
    /// thread and on the helper when it starts in time; returns when every chunk is done. A
    /// panic in a chunk is resumed here (after the helper has stopped using `work`).
    pub fn share<F>(&self, chunks: usize, work: F)
    where
        F: Fn(Worker, usize) + Sync,
    {
        let next = AtomicUsize::new(0);
        let claim = |worker: Worker| loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= chunks {
                break;
            }
            work(worker, i);
        };
        let theirs = || claim(Worker::Helper);
        let offer: &(dyn Fn() + Sync + '_) = &theirs;
        #[allow(unsafe_code)] // lifetime erasure of a borrow that outlives its use (below)
        // SAFETY: only the lifetime changes. This function does not return or unwind before
        // `settle` has either withdrawn the offer (the helper never saw it) or seen `Done`
        // (the helper is finished with it); `theirs` lives on this frame until then.
        let offer: *const (dyn Fn() + Sync + 'static) = unsafe { std::mem::transmute(offer) };
        {
            let mut slot = self.shared.lock();
            if !matches!(*slot, Slot::Idle) {
                // Another caller's work holds the helper: this one runs alone.
                drop(slot);
                claim(Worker::Caller);
                return;
            }
            *slot = Slot::Offered(Offer(offer));
            self.shared.pending.store(true, Ordering::Release);
        }
        self.shared.work.notify_one();
        let ours = panic::catch_unwind(AssertUnwindSafe(|| claim(Worker::Caller)));
        let theirs = self.settle();
        if let Err(payload) = ours.and(theirs) {
            panic::resume_unwind(payload);
        }
    }

    /// Runs `here` and `there`, each once, on this thread and the helper ([`Self::share`] of
    /// two chunks: this thread starts with `here`, and runs `there` too when the helper has
    /// not taken it by then).
    pub fn join<A, B>(&self, here: A, there: B)
    where
        A: FnOnce() + Send,
        B: FnOnce() + Send,
    {
        let (here, there) = (Mutex::new(Some(here)), Mutex::new(Some(there)));
        self.share(2, |_, i| {
            if i == 0 {
                if let Some(f) = take(&here) {
                    f();
                }
            } else if let Some(f) = take(&there) {
                f();
            }
        });
    }

    /// Withdraws an offer the helper has not taken, or waits for its report.
    fn settle(&self) -> Result<(), Box<dyn Any + Send>> {
        let mut slot = self.shared.lock();
        loop {
            match std::mem::replace(&mut *slot, Slot::Idle) {
                Slot::Offered(_) | Slot::Idle => return Ok(()),
                Slot::Done(result) => return result,
                other => *slot = other,
            }
            slot = self.shared.done.wait(slot).unwrap_or_else(PoisonError::into_inner);
        }
    }
}

fn take<T>(m: &Mutex<Option<T>>) -> Option<T> {
    m.lock().unwrap_or_else(PoisonError::into_inner).take()
}

fn serve(shared: &Shared) {
    let mut worked = false;
    loop {
        if std::mem::take(&mut worked) {
            let since = Instant::now();
            while !shared.pending.load(Ordering::Acquire) && since.elapsed() < POLL_BEFORE_PARKING {
                std::thread::yield_now();
            }
        }
        let offer = {
            let mut slot = shared.lock();
            loop {
                match std::mem::replace(&mut *slot, Slot::Idle) {
                    Slot::Offered(offer) => {
                        *slot = Slot::Running;
                        shared.pending.store(false, Ordering::Relaxed);
                        break offer;
                    }
                    Slot::Shutdown => return,
                    other => *slot = other,
                }
                slot = shared.work.wait(slot).unwrap_or_else(PoisonError::into_inner);
            }
        };
        #[allow(unsafe_code)] // the pointer `share` offered (see there)
        // SAFETY: `share` keeps the work alive until it has seen `Done`, reported below.
        let result = panic::catch_unwind(AssertUnwindSafe(|| unsafe { (*offer.0)() }));
        *shared.lock() = Slot::Done(result);
        shared.done.notify_one();
        worked = true;
    }
}

impl Drop for PixelHelper {
    fn drop(&mut self) {
        *self.shared.lock() = Slot::Shutdown;
        self.shared.pending.store(true, Ordering::Release);
        self.shared.work.notify_one();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// [`PixelHelper::share`] when a helper is given; all chunks on this thread, in order, when not.
pub fn share_on<F>(helper: Option<&PixelHelper>, chunks: usize, work: F)
where
    F: Fn(Worker, usize) + Sync,
{
    match helper {
        Some(helper) => helper.share(chunks, work),
        None => (0..chunks).for_each(|i| work(Worker::Caller, i)),
    }
}

/// [`PixelHelper::join`] when a helper is given; `here` then `there` on this thread when not.
pub fn join_on<A, B>(helper: Option<&PixelHelper>, here: A, there: B)
where
    A: FnOnce() + Send,
    B: FnOnce() + Send,
{
    match helper {
        Some(helper) => helper.join(here, there),
        None => {
            here();
            there();
        }
    }
}

/// A mutex of per-band or per-thread data of a [`PixelHelper::share`]: one thread each, never
/// contended, never poisoned (a panic inside is resumed by `share`).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn both_halves_run_and_write_their_own_data() {
        let helper = PixelHelper::spawn().unwrap();
        let mut data = vec![0u32; 1000];
        for round in 1..=50u32 {
            let (a, b) = data.split_at_mut(500);
            helper.join(
                || a.iter_mut().for_each(|v| *v += round),
                || b.iter_mut().for_each(|v| *v += 2 * round),
            );
        }
        let total: u32 = (1..=50).sum();
        assert!(data[..500].iter().all(|&v| v == total));
        assert!(data[500..].iter().all(|&v| v == 2 * total));
    }

    #[test]
    fn every_chunk_runs_once_and_the_helper_takes_some_on_another_thread() {
        let helper = PixelHelper::spawn().unwrap();
        let caller = std::thread::current().id();
        for (chunks, pause) in [(0, 0), (1, 0), (2, 0), (5, 0), (64, 200)] {
            let counts: Vec<AtomicUsize> = (0..chunks).map(|_| AtomicUsize::new(0)).collect();
            let by_helper = AtomicUsize::new(0);
            for _ in 0..20 {
                helper.share(chunks, |worker, i| {
                    counts[i].fetch_add(1, Ordering::SeqCst);
                    let on_caller = std::thread::current().id() == caller;
                    assert_eq!(on_caller, worker == Worker::Caller);
                    if worker == Worker::Helper {
                        by_helper.fetch_add(1, Ordering::SeqCst);
                    }
                    std::thread::sleep(Duration::from_micros(pause));
                });
            }
            assert!(counts.iter().all(|c| c.load(Ordering::SeqCst) == 20), "{chunks} chunks");
            if pause > 0 {
                // 64 chunks of 0.2 ms: the helper starts long before the caller is through.
                assert!(by_helper.load(Ordering::SeqCst) > 0);
            }
        }
    }

    #[test]
    fn a_second_caller_while_the_helper_is_busy_runs_alone_and_does_not_wait() {
        let helper = Arc::new(PixelHelper::spawn().unwrap());
        let release = Arc::new(std::sync::Barrier::new(2));
        let held = AtomicUsize::new(0);
        std::thread::scope(|scope| {
            let (h, r) = (helper.clone(), release.clone());
            let held = &held;
            let first = scope.spawn(move || {
                // 64 slow chunks: the helper is inside one of them for most of a second.
                h.share(64, |worker, _| {
                    if worker == Worker::Helper && held.fetch_add(1, Ordering::SeqCst) == 0 {
                        r.wait();
                    }
                    std::thread::sleep(Duration::from_millis(2));
                });
            });
            while held.load(Ordering::SeqCst) == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
            // The helper is blocked on the barrier: this share must not wait for it.
            let mut ran = vec![false; 3];
            let flags: Vec<Mutex<&mut bool>> = ran.iter_mut().map(Mutex::new).collect();
            helper.share(3, |worker, i| {
                assert_eq!(worker, Worker::Caller);
                **flags[i].lock().unwrap() = true;
            });
            drop(flags);
            assert_eq!(ran, [true; 3]);
            release.wait();
            first.join().unwrap();
        });
    }

    #[test]
    fn a_panic_on_either_side_reaches_the_caller_and_the_helper_survives() {
        let helper = PixelHelper::spawn().unwrap();
        for chunks in [1, 2, 16] {
            let caught = panic::catch_unwind(AssertUnwindSafe(|| {
                helper.share(chunks, |_, i| {
                    std::thread::sleep(Duration::from_micros(100));
                    if i == chunks - 1 {
                        panic!("chunk {i}");
                    }
                })
            }));
            assert!(caught.is_err(), "{chunks} chunks");
        }
        let mut after = 0;
        helper.join(|| (), || after = 7);
        assert_eq!(after, 7);
    }

    #[test]
    fn without_a_helper_chunks_run_in_order_on_the_caller() {
        let order = Mutex::new(Vec::new());
        share_on(None, 4, |worker, i| order.lock().unwrap().push((worker, i)));
        let want: Vec<_> = (0..4).map(|i| (Worker::Caller, i)).collect();
        assert_eq!(*order.lock().unwrap(), want);
        let (mut a, mut b) = (None, None);
        join_on(None, || a = Some(1), || b = Some(2));
        assert_eq!((a, b), (Some(1), Some(2)));
    }
}
