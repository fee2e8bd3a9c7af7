//! LiDAR scans: a `[LidarPoint]` payload with a [`LidarScanHeader`] as user header.

use crate::limits::Limits;
#[cfg(feature = "shm")]
use iceoryx2::prelude::ZeroCopySend;

/// One LiDAR return in the LiDAR frame (KITTI `velodyne/*.bin` layout: x, y, z, reflectance).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend), type_name("graft.LidarPoint.v3"))]
#[repr(C)]
pub struct LidarPoint {
    /// Forward, metres.
    pub x: f32,
    /// Left, metres.
    pub y: f32,
    /// Up, metres.
    pub z: f32,
    /// Reflectance in [0, 1].
    pub intensity: f32,
}

impl LidarPoint {
    /// True when every coordinate is a finite number.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

/// User header of a LiDAR scan sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend), type_name("graft.LidarScanHeader.v3"))]
#[repr(C)]
pub struct LidarScanHeader {
    /// Frame counter matching the camera frames of the same capture.
    pub frame_id: u64,
    /// Scan time (the moment the scan crosses the camera's field of view), monotonic ns.
    pub stamp_ns: u64,
    /// Points in the payload.
    pub point_count: u32,
    /// Always 0.
    pub reserved: u32,
}

/// Why a LiDAR scan was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScanError {
    /// The header's point count is over [`Limits::max_points`].
    #[error("scan of {count} points exceeds the limit of {max}")]
    TooManyPoints {
        /// Points the header claims.
        count: u32,
        /// [`Limits::max_points`].
        max: u32,
    },
    /// The header's point count differs from the points in the payload.
    #[error("header says {header} points but the payload holds {payload}")]
    CountMismatch {
        /// Points the header claims.
        header: u32,
        /// Points the payload holds.
        payload: usize,
    },
}

impl LidarScanHeader {
    /// A header for `point_count` points.
    pub fn new(frame_id: u64, stamp_ns: u64, point_count: u32) -> Self {
        Self { frame_id, stamp_ns, point_count, reserved: 0 }
    }

    /// Checks the header against `limits` and the received payload length (in points).
    /// Zero points is a valid (empty) scan.
    pub fn validate(&self, payload_points: usize, limits: &Limits) -> Result<(), ScanError> {
        if self.point_count > limits.max_points {
            return Err(ScanError::TooManyPoints { count: self.point_count, max: limits.max_points });
        }
        if payload_points != self.point_count as usize {
            return Err(ScanError::CountMismatch { header: self.point_count, payload: payload_points });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_fixed() {
        assert_eq!(core::mem::size_of::<LidarPoint>(), 16);
        assert_eq!(core::mem::align_of::<LidarPoint>(), 4);
        assert_eq!(core::mem::size_of::<LidarScanHeader>(), 24);
        assert_eq!(core::mem::align_of::<LidarScanHeader>(), 8);
    }

    #[test]
    fn scans_are_validated() {
        let limits = Limits::DEFAULT;
        assert_eq!(LidarScanHeader::new(1, 2, 0).validate(0, &limits), Ok(()));
        assert_eq!(LidarScanHeader::new(1, 2, 300).validate(300, &limits), Ok(()));
        assert_eq!(
            LidarScanHeader::new(1, 2, 300).validate(299, &limits),
            Err(ScanError::CountMismatch { header: 300, payload: 299 })
        );
        assert!(matches!(
            LidarScanHeader::new(1, 2, 1_000_000).validate(1_000_000, &limits),
            Err(ScanError::TooManyPoints { .. })
        ));
        assert!(!LidarPoint { x: f32::NAN, ..Default::default() }.is_finite());
        assert!(LidarPoint { x: 1.0, y: 2.0, z: 3.0, intensity: 0.5 }.is_finite());
    }
}
