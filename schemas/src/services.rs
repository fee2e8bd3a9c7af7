//! Names of graft's iceoryx2 services.
//!
//! Every service lives under one prefix, so that several rigs (or parallel tests) can share a
//! machine. Each publish-subscribe service has an event service of the same name beside it,
//! which its publishers notify after each send so that nobody busy-polls.

/// The service names of one graft deployment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    prefix: String,
}

impl ServiceNames {
    /// The prefix used when none is configured.
    pub const DEFAULT_PREFIX: &'static str = "graft";

    /// Names under `prefix` (e.g. `"graft"` or `"robot1/graft"`).
    pub fn new(prefix: impl Into<String>) -> Self {
        let prefix: String = prefix.into();
        Self { prefix: prefix.trim_end_matches('/').to_string() }
    }

    /// The prefix these names live under.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Left camera frames (`[u8]` + [`crate::CameraFrameHeader`]).
    pub fn left_camera(&self) -> String {
        format!("{}/camera/left", self.prefix)
    }

    /// Right camera frames (`[u8]` + [`crate::CameraFrameHeader`]).
    pub fn right_camera(&self) -> String {
        format!("{}/camera/right", self.prefix)
    }

    /// Camera service for one side.
    pub fn camera(&self, camera: crate::CameraId) -> String {
        match camera {
            crate::CameraId::Left => self.left_camera(),
            crate::CameraId::Right => self.right_camera(),
        }
    }

    /// LiDAR scans (`[LidarPoint]` + [`crate::LidarScanHeader`]).
    pub fn lidar(&self) -> String {
        format!("{}/lidar", self.prefix)
    }

    /// Rig calibration ([`crate::CalibrationWire`], history 1).
    pub fn calibration(&self) -> String {
        format!("{}/calibration", self.prefix)
    }

    /// graftd's answer to calibration samples (an event service): it notifies once it has
    /// read them, so that their publisher may go (its samples live in its own memory).
    pub fn calibration_received(&self) -> String {
        format!("{}/calibration/received", self.prefix)
    }

    /// Disparity results (`[f32]` + [`crate::DisparityHeader`]).
    pub fn disparity(&self) -> String {
        format!("{}/disparity", self.prefix)
    }
}

impl Default for ServiceNames {
    fn default() -> Self {
        Self::new(Self::DEFAULT_PREFIX)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_live_under_the_prefix() {
        let names = ServiceNames::new("rig7/graft/");
        assert_eq!(names.left_camera(), "rig7/graft/camera/left");
        assert_eq!(names.right_camera(), "rig7/graft/camera/right");
        assert_eq!(names.lidar(), "rig7/graft/lidar");
        assert_eq!(names.calibration(), "rig7/graft/calibration");
        assert_eq!(names.disparity(), "rig7/graft/disparity");
        assert_eq!(ServiceNames::default().prefix(), "graft");
    }
}
