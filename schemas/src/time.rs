//! The one clock every stamp in graft uses.

/// Nanoseconds of `CLOCK_MONOTONIC`: the clock of every stamp and deadline in the wire types.
///
/// Monotonic time is shared by all processes on one machine, so a producer's capture stamp
/// and the daemon's deadline can be compared directly.
#[allow(unsafe_code)] // libc::clock_gettime
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid pointer we pass.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) cannot fail on Linux");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_advances() {
        let a = monotonic_ns();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = monotonic_ns();
        assert!(b >= a + 1_000_000, "{a} -> {b}");
    }
}
