//! Camera frames: a `[u8]` payload of pixels with a [`CameraFrameHeader`] as user header.

use crate::limits::Limits;
#[cfg(feature = "shm")]
use iceoryx2::prelude::ZeroCopySend;

/// Which camera of the stereo rig a frame comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum CameraId {
    /// The reference camera: disparity is expressed in its pixels (KITTI `image_2`).
    Left = 0,
    /// The matching camera (KITTI `image_3`).
    Right = 1,
}

impl CameraId {
    /// Decodes a raw header value.
    pub fn from_raw(raw: u32) -> Option<Self> {
        match raw {
            0 => Some(Self::Left),
            1 => Some(Self::Right),
            _ => None,
        }
    }
}

/// How the pixels of a frame are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum PixelEncoding {
    /// 3 bytes per pixel, red first.
    Rgb8 = 1,
    /// 3 bytes per pixel, blue first (OpenCV's default).
    Bgr8 = 2,
    /// 1 byte per pixel, luminance.
    Mono8 = 3,
}

impl PixelEncoding {
    /// Decodes a raw header value.
    pub fn from_raw(raw: u32) -> Option<Self> {
        match raw {
            1 => Some(Self::Rgb8),
            2 => Some(Self::Bgr8),
            3 => Some(Self::Mono8),
            _ => None,
        }
    }

    /// Bytes one pixel takes.
    pub const fn bytes_per_pixel(self) -> u32 {
        match self {
            Self::Rgb8 | Self::Bgr8 => 3,
            Self::Mono8 => 1,
        }
    }
}

/// User header of a camera frame sample.
///
/// Stamps are `CLOCK_MONOTONIC` nanoseconds ([`crate::time::monotonic_ns`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend), type_name("graft.CameraFrameHeader.v3"))]
#[repr(C)]
pub struct CameraFrameHeader {
    /// Frame counter shared by the left image, right image and LiDAR scan of one capture.
    pub frame_id: u64,
    /// Capture time (exposure midpoint), monotonic ns.
    pub stamp_ns: u64,
    /// Absolute deadline for the result, monotonic ns; 0 = none (the daemon's budget applies).
    pub deadline_ns: u64,
    /// [`CameraId`] as a raw value.
    pub camera: u32,
    /// [`PixelEncoding`] as a raw value.
    pub encoding: u32,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Bytes from the start of one row to the start of the next (≥ width × bytes per pixel).
    pub row_stride: u32,
    /// Keeps the size a multiple of 8 with no implicit padding; always 0.
    pub reserved: u32,
}

/// A validated view of how a frame's payload is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLayout {
    /// Which camera the frame comes from.
    pub camera: CameraId,
    /// How its pixels are laid out.
    pub encoding: PixelEncoding,
    /// Image width in pixels, 1..=[`Limits::max_width`].
    pub width: u32,
    /// Image height in pixels, 1..=[`Limits::max_height`].
    pub height: u32,
    /// Bytes from the start of one row to the start of the next (≥ width × bytes per pixel).
    pub row_stride: u32,
}

impl FrameLayout {
    /// A tightly packed image (stride = width × bytes per pixel), the layout of
    /// [`CameraFrameHeader::packed`].
    pub fn packed(camera: CameraId, encoding: PixelEncoding, width: u32, height: u32) -> Self {
        Self { camera, encoding, width, height, row_stride: width * encoding.bytes_per_pixel() }
    }

    /// Payload bytes a frame of this layout needs.
    pub fn payload_len(&self) -> usize {
        self.row_stride as usize * self.height as usize
    }
}

/// Why a camera frame was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The header's `camera` is no [`CameraId`] (the raw value).
    #[error("unknown camera id {0} (expected 0 = left or 1 = right)")]
    UnknownCamera(u32),
    /// The header's `encoding` is no [`PixelEncoding`] (the raw value).
    #[error("unknown pixel encoding {0} (expected 1 = RGB8, 2 = BGR8, 3 = MONO8)")]
    UnknownEncoding(u32),
    /// Width or height is 0.
    #[error("empty image {width}x{height}")]
    Empty {
        /// Width from the header, in pixels.
        width: u32,
        /// Height from the header, in pixels.
        height: u32,
    },
    /// Width or height is over the [`Limits`].
    #[error("image {width}x{height} exceeds the limit {max_width}x{max_height}")]
    TooLarge {
        /// Width from the header, in pixels.
        width: u32,
        /// Height from the header, in pixels.
        height: u32,
        /// [`Limits::max_width`].
        max_width: u32,
        /// [`Limits::max_height`].
        max_height: u32,
    },
    /// The row stride is shorter than one row, or longer than twice a row (counted as at
    /// least 64 bytes), which would let a header inflate the payload. The message says
    /// "shorter" in both cases.
    #[error("row stride {row_stride} is shorter than a row of {row_bytes} bytes")]
    StrideTooShort {
        /// Stride from the header, in bytes.
        row_stride: u32,
        /// Bytes one row of pixels takes (width × bytes per pixel).
        row_bytes: u32,
    },
    /// The payload's length does not match `row_stride × height`.
    #[error("payload holds {actual} bytes but the header describes {expected}")]
    PayloadSize {
        /// Bytes the header describes.
        expected: usize,
        /// Bytes the payload holds.
        actual: usize,
    },
}

impl CameraFrameHeader {
    /// A header for a tightly packed image (stride = width × bytes per pixel).
    pub fn packed(
        camera: CameraId,
        encoding: PixelEncoding,
        width: u32,
        height: u32,
        frame_id: u64,
        stamp_ns: u64,
    ) -> Self {
        Self {
            frame_id,
            stamp_ns,
            deadline_ns: 0,
            camera: camera as u32,
            encoding: encoding as u32,
            width,
            height,
            row_stride: width * encoding.bytes_per_pixel(),
            reserved: 0,
        }
    }

    /// Checks the header against `limits` alone (before any payload is loaned or read).
    pub fn layout(&self, limits: &Limits) -> Result<FrameLayout, FrameError> {
        let camera = CameraId::from_raw(self.camera).ok_or(FrameError::UnknownCamera(self.camera))?;
        let encoding =
            PixelEncoding::from_raw(self.encoding).ok_or(FrameError::UnknownEncoding(self.encoding))?;
        let (width, height) = (self.width, self.height);
        if width == 0 || height == 0 {
            return Err(FrameError::Empty { width, height });
        }
        if width > limits.max_width || height > limits.max_height {
            return Err(FrameError::TooLarge {
                width,
                height,
                max_width: limits.max_width,
                max_height: limits.max_height,
            });
        }
        let row_bytes = width * encoding.bytes_per_pixel();
        if self.row_stride < row_bytes {
            return Err(FrameError::StrideTooShort { row_stride: self.row_stride, row_bytes });
        }
        // A stride may pad a row, but no more than one extra row's worth: keeps payloads bounded.
        if self.row_stride > 2 * row_bytes.max(64) {
            return Err(FrameError::StrideTooShort { row_stride: self.row_stride, row_bytes });
        }
        Ok(FrameLayout { camera, encoding, width, height, row_stride: self.row_stride })
    }

    /// Checks the header against `limits` and the received payload length.
    pub fn validate(&self, payload_len: usize, limits: &Limits) -> Result<FrameLayout, FrameError> {
        let layout = self.layout(limits)?;
        let expected = layout.payload_len();
        if payload_len != expected {
            return Err(FrameError::PayloadSize { expected, actual: payload_len });
        }
        Ok(layout)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_fixed() {
        assert_eq!(core::mem::size_of::<CameraFrameHeader>(), 48);
        assert_eq!(core::mem::align_of::<CameraFrameHeader>(), 8);
    }

    #[test]
    fn packed_header_validates_its_own_payload() {
        let h = CameraFrameHeader::packed(CameraId::Right, PixelEncoding::Rgb8, 1242, 375, 7, 99);
        let layout = h.validate(1242 * 375 * 3, &Limits::DEFAULT).unwrap();
        assert_eq!(layout.camera, CameraId::Right);
        assert_eq!(layout.encoding, PixelEncoding::Rgb8);
        assert_eq!(layout.payload_len(), 1242 * 375 * 3);
        assert_eq!(layout, FrameLayout::packed(CameraId::Right, PixelEncoding::Rgb8, 1242, 375));
        let copy = h;
        assert_eq!(copy, h);
    }

    #[test]
    fn bad_headers_are_rejected_with_a_reason() {
        let good = CameraFrameHeader::packed(CameraId::Left, PixelEncoding::Mono8, 64, 32, 0, 0);
        let limits = Limits::DEFAULT;
        assert_eq!(
            good.validate(64 * 32 - 1, &limits),
            Err(FrameError::PayloadSize { expected: 2048, actual: 2047 })
        );
        let mut h = good;
        h.camera = 5;
        assert_eq!(h.validate(2048, &limits), Err(FrameError::UnknownCamera(5)));
        let mut h = good;
        h.encoding = 0;
        assert_eq!(h.validate(2048, &limits), Err(FrameError::UnknownEncoding(0)));
        let mut h = good;
        h.width = 100_000;
        h.row_stride = 100_000;
        assert!(matches!(h.validate(0, &limits), Err(FrameError::TooLarge { .. })));
        let mut h = good;
        h.row_stride = 10;
        assert!(matches!(h.validate(320, &limits), Err(FrameError::StrideTooShort { .. })));
        let mut h = good;
        h.height = 0;
        assert!(matches!(h.validate(0, &limits), Err(FrameError::Empty { .. })));
        assert!(FrameError::UnknownEncoding(9).to_string().contains("unknown pixel encoding 9"));
    }
}
