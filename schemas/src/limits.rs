//! Hard limits both sides validate, so that no header can make either side allocate
//! without bound.

/// Upper bounds on what one frame may carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Widest image accepted, in pixels.
    pub max_width: u32,
    /// Tallest image accepted, in pixels.
    pub max_height: u32,
    /// Most LiDAR points in one scan. An HDL-64E gives ~120k points per revolution.
    pub max_points: u32,
}

impl Limits {
    /// The limits graft is built with: room for 2K stereo cameras and a 128-beam LiDAR.
    pub const DEFAULT: Limits = Limits { max_width: 2048, max_height: 1024, max_points: 262_144 };

    /// Largest camera payload in bytes (3 bytes per pixel).
    pub const fn max_image_bytes(&self) -> usize {
        self.max_width as usize * self.max_height as usize * 3
    }

    /// Largest disparity payload in `f32` elements: the disparity and its confidence plane.
    pub const fn max_disparity_len(&self) -> usize {
        self.max_width as usize * self.max_height as usize * 2
    }
}

impl Default for Limits {
    fn default() -> Self {
        Self::DEFAULT
    }
}
