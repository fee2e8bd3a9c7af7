//! Shared memory that runs out is a SIGBUS in whichever process first touches the missing
//! page, not an error: a container's default 64 MiB `/dev/shm` is less than
//! the segments of a KITTI-size graft system (~95 MB). So graftd compares, at start, the free
//! space of the mount iceoryx2 allocates from with what its own result segment will take
//! (refusing to start when it does not fit) and with what the producers' camera and LiDAR
//! segments add (a warning: they are theirs to allocate).

use graft_schemas::transport::{
    INPUT_BORROWED, INPUT_BUFFER, INPUT_MAX_SUBSCRIBERS, RESULT_BUFFER, RESULT_MAX_SUBSCRIBERS,
};
use graft_schemas::LidarPoint;
use std::path::{Path, PathBuf};

/// Where POSIX shared memory (iceoryx2's segments) lives on Linux.
pub const SHM_MOUNT: &str = "/dev/shm";

/// Bytes the segments of one frame size take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShmPlan {
    /// graftd's result segment: every sample a subscriber may buffer or borrow, plus the loan.
    pub results: u64,
    /// The producers' segments: both cameras and the LiDAR, one publisher each.
    pub inputs: u64,
}

impl ShmPlan {
    /// For `width` x `height` RGB frames, scans of `points` points and results of `planes`
    /// planes (the disparity, and the confidence when the model has one).
    pub fn new(width: u32, height: u32, points: u32, planes: u64) -> Self {
        let pixels = u64::from(width) * u64::from(height);
        // One sample per slot a subscriber can hold, per subscriber, and one on loan; plus
        // iceoryx2's header per sample (rounded up generously).
        let result_samples = (RESULT_MAX_SUBSCRIBERS * (RESULT_BUFFER + 1) + 1) as u64;
        let input_samples = (INPUT_MAX_SUBSCRIBERS * (INPUT_BUFFER + INPUT_BORROWED) + 1) as u64;
        let header = 4096;
        let camera = pixels * 3 + header;
        let lidar = u64::from(points) * std::mem::size_of::<LidarPoint>() as u64 + header;
        let result = pixels * 4 * planes + header;
        Self { results: result_samples * result, inputs: input_samples * (2 * camera + lidar) }
    }
}

/// Shared memory too small for graftd's own segment.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{mount} has {free_mib} MiB free but graftd's results at {width}x{height} need {needed_mib} MiB \
     (and the producers' frames about {inputs_mib} MiB more): running out would crash graftd and its \
     peers with SIGBUS; enlarge it (e.g. `docker run --shm-size=256m`) or lower engine.warm_up_size"
)]
pub struct ShmTooSmall {
    pub mount: PathBuf,
    pub free_mib: u64,
    pub needed_mib: u64,
    pub inputs_mib: u64,
    pub width: u32,
    pub height: u32,
}

/// What the check found when graftd may start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShmVerdict {
    /// Room for everything.
    Fits,
    /// Room for graftd's results but not for the producers' segments as well.
    InputsMayNotFit { free: u64 },
    /// The mount could not be inspected (not Linux, or no `/dev/shm`): nothing checked.
    Unknown,
}

/// Checks `plan` against `free` bytes of `mount`.
pub fn check(
    plan: ShmPlan,
    free: Option<u64>,
    mount: &Path,
    width: u32,
    height: u32,
) -> Result<ShmVerdict, ShmTooSmall> {
    let mib = |b: u64| b.div_ceil(1 << 20);
    let Some(free) = free else { return Ok(ShmVerdict::Unknown) };
    if free < plan.results {
        return Err(ShmTooSmall {
            mount: mount.to_path_buf(),
            free_mib: free >> 20,
            needed_mib: mib(plan.results),
            inputs_mib: mib(plan.inputs),
            width,
            height,
        });
    }
    if free < plan.results.saturating_add(plan.inputs) {
        return Ok(ShmVerdict::InputsMayNotFit { free });
    }
    Ok(ShmVerdict::Fits)
}

/// Free bytes on the file system holding `path` (None if it cannot be inspected).
#[allow(unsafe_code)] // libc::statvfs
pub fn free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c_path = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    let mut stats = std::mem::MaybeUninit::<libc::statvfs>::uninit();
    // SAFETY: `c_path` is a NUL-terminated path and `stats` a writable statvfs; statvfs(3)
    // initialises it when it returns 0, and only then is it read.
    let stats = unsafe {
        if libc::statvfs(c_path.as_ptr(), stats.as_mut_ptr()) != 0 {
            return None;
        }
        stats.assume_init()
    };
    Some(stats.f_bavail.saturating_mul(stats.f_frsize))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kitti_system_needs_about_a_hundred_megabytes() {
        let plan = ShmPlan::new(1242, 375, 120_000, 2);
        let total_mb = (plan.results + plan.inputs) as f64 / 1e6;
        assert!((40.0..250.0).contains(&total_mb), "{plan:?}");
        assert!(plan.results > 30_000_000, "{plan:?}");
    }

    #[test]
    fn too_little_space_refuses_with_the_numbers_and_the_fix() {
        let plan = ShmPlan::new(1242, 375, 120_000, 2);
        let mount = Path::new("/dev/shm");
        let err = check(plan, Some(16 << 20), mount, 1242, 375).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("/dev/shm has 16 MiB free") && text.contains("--shm-size"), "{text}");
        assert_eq!(
            check(plan, Some(plan.results), mount, 1242, 375),
            Ok(ShmVerdict::InputsMayNotFit { free: plan.results })
        );
        assert_eq!(check(plan, Some(u64::MAX), mount, 1242, 375), Ok(ShmVerdict::Fits));
        assert_eq!(check(plan, None, mount, 1242, 375), Ok(ShmVerdict::Unknown));
    }

    #[test]
    fn the_free_space_of_a_real_mount_is_read() {
        assert!(free_bytes(Path::new("/")).is_some_and(|b| b > 0));
        assert_eq!(free_bytes(Path::new("/no/such/mount")), None);
    }
}
