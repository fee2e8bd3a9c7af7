//! Wire types shared by `graftd` and its clients.
//!
//! Everything that crosses shared memory is `#[repr(C)]` and, with the `shm` feature (what
//! graftd and `graft-client` turn on), iceoryx2's `ZeroCopySend`, with an iceoryx2 type name that carries [`SCHEMA_VERSION`]: a client and a daemon built against
//! different schema versions fail to connect with iceoryx2's `IncompatibleTypes` instead of
//! misreading each other's memory. Enumerations travel as raw integers and are decoded with
//! a checked conversion, so a corrupt header is an error, never undefined behaviour.
//!
//! - [`camera`]: camera frame header (user header of a `[u8]` payload).
//! - [`lidar`]: LiDAR point and scan header (user header of a `[LidarPoint]` payload).
//! - [`disparity`]: result header (user header of an `[f32]` disparity payload).
//! - [`calib`]: stereo rig calibration (nalgebra form, zero-copy form, serde form, KITTI parsers).
//! - [`services`]: service names under a prefix.
//! - [`limits`]: hard size limits both sides validate before touching a payload.
//! - `transport` (feature `shm`): the iceoryx2 service settings and how ports are opened.

#![warn(missing_docs)]
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod calib;
pub mod camera;
pub mod disparity;
pub mod lidar;
pub mod limits;
pub mod services;
pub mod time;
#[cfg(feature = "shm")]
pub mod transport;

pub use calib::{CalibrationWire, KittiCalibError, StereoCalibration};
pub use camera::{CameraFrameHeader, CameraId, FrameError, FrameLayout, PixelEncoding};
pub use disparity::{
    ConfidenceKind, DisparityHeader, Guidance, Registration, RegistrationVerdict, ResultStatus, StageTimings,
    ValidWindow,
};
pub use lidar::{LidarPoint, LidarScanHeader, ScanError};
pub use limits::Limits;
pub use services::ServiceNames;

/// Re-exported so that users of the wire types need not depend on iceoryx2 for the trait.
#[cfg(feature = "shm")]
pub use iceoryx2::prelude::ZeroCopySend;

/// Version of the wire layout. Every type name below ends in `.v{SCHEMA_VERSION}`; bump both
/// together whenever a field is added, removed, reordered or changes meaning.
pub const SCHEMA_VERSION: u32 = 3;

#[cfg(all(test, feature = "shm"))]
mod tests {
    use super::*;

    /// Every wire type's iceoryx2 name must carry the schema version, so that peers built
    /// against different layouts refuse to connect.
    #[test]
    #[allow(unsafe_code)] // iceoryx2's ZeroCopySend::type_name is unsafe
    fn type_names_carry_the_schema_version() {
        let suffix = format!(".v{SCHEMA_VERSION}");
        // SAFETY: type_name only returns the string given in #[type_name].
        let names = unsafe {
            [
                <CameraFrameHeader as ZeroCopySend>::type_name(),
                <LidarPoint as ZeroCopySend>::type_name(),
                <LidarScanHeader as ZeroCopySend>::type_name(),
                <DisparityHeader as ZeroCopySend>::type_name(),
                <CalibrationWire as ZeroCopySend>::type_name(),
                <ResultStatus as ZeroCopySend>::type_name(),
                <StageTimings as ZeroCopySend>::type_name(),
                <ValidWindow as ZeroCopySend>::type_name(),
                <Registration as ZeroCopySend>::type_name(),
            ]
        };
        for name in names {
            assert!(name.starts_with("graft.") && name.ends_with(&suffix), "{name}");
        }
    }
}
