//! Camera frame publisher: loan a frame in shared memory, write the image in place, send.

use crate::error::{ConnectError, PublishError};
use crate::node::GraftNode;
use graft_schemas::transport::{self, EVENT_SAMPLE};
use graft_schemas::{time::monotonic_ns, CameraFrameHeader, CameraId, PixelEncoding};
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;

/// Publishes one camera's frames to `graftd`.
pub struct CameraPublisher {
    camera: CameraId,
    service: String,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], CameraFrameHeader>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    max_width: u32,
    max_height: u32,
    limits: graft_schemas::Limits,
}

/// Builds a [`CameraPublisher`].
#[derive(Debug, Clone)]
pub struct CameraPublisherBuilder {
    camera: CameraId,
    max_width: u32,
    max_height: u32,
}

/// A frame loaned in shared memory: fill [`pixels_mut`](Self::pixels_mut), then [`send`](Self::send).
pub struct CameraFrameLoan<'a> {
    sample: SampleMut<ipc::Service, [u8], CameraFrameHeader>,
    publisher: &'a CameraPublisher,
}

impl CameraPublisher {
    /// A builder for `camera`'s publisher (default maximum size 1242x375, KITTI's).
    pub fn builder(camera: CameraId) -> CameraPublisherBuilder {
        CameraPublisherBuilder { camera, max_width: 1242, max_height: 375 }
    }

    /// Which camera this publisher sends for.
    pub fn camera(&self) -> CameraId {
        self.camera
    }

    /// Loans a zeroed, tightly packed frame of `width` × `height` in shared memory, its header
    /// filled (frame id 0, stamped now, no deadline): set those and write the pixels, then send.
    pub fn loan(
        &self,
        encoding: PixelEncoding,
        width: u32,
        height: u32,
    ) -> Result<CameraFrameLoan<'_>, PublishError> {
        let header = CameraFrameHeader::packed(self.camera, encoding, width, height, 0, monotonic_ns());
        let layout = header.layout(&self.limits)?;
        if width > self.max_width || height > self.max_height {
            return Err(PublishError::LargerThanConfigured {
                width,
                height,
                max_width: self.max_width,
                max_height: self.max_height,
            });
        }
        let mut sample = self.publisher.loan_slice(layout.payload_len()).map_err(|e| PublishError::Loan {
            service: self.service.clone(),
            source: graft_schemas::transport::cause(e),
        })?;
        *sample.user_header_mut() = header;
        Ok(CameraFrameLoan { sample, publisher: self })
    }

    /// Copies `pixels` into shared memory and sends them, for drivers whose frames already
    /// live in their own buffers (one copy). The header (see [`CameraFrameHeader::packed`])
    /// is validated first: this rejects what graftd would.
    pub fn publish(&self, header: CameraFrameHeader, pixels: &[u8]) -> Result<(), PublishError> {
        let layout = header.validate(pixels.len(), &self.limits)?;
        if layout.camera != self.camera {
            return Err(PublishError::InvalidFrame(graft_schemas::FrameError::UnknownCamera(header.camera)));
        }
        let mut sample = self.publisher.loan_slice_uninit(pixels.len()).map_err(|e| PublishError::Loan {
            service: self.service.clone(),
            source: graft_schemas::transport::cause(e),
        })?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(pixels);
        self.send_sample(sample)
    }

    fn send_sample(
        &self,
        sample: SampleMut<ipc::Service, [u8], CameraFrameHeader>,
    ) -> Result<(), PublishError> {
        sample.send().map_err(|e| PublishError::Send {
            service: self.service.clone(),
            source: graft_schemas::transport::cause(e),
        })?;
        // A lost wake-up only delays graftd to its next timeout; the frame itself is sent.
        let _ = self.notifier.notify_with_custom_event_id(EVENT_SAMPLE);
        Ok(())
    }
}

impl CameraPublisherBuilder {
    /// Largest frame this publisher will send (sizes its shared memory; default 1242x375).
    pub fn max_size(mut self, width: u32, height: u32) -> Self {
        self.max_width = width;
        self.max_height = height;
        self
    }

    /// Opens the camera's service on `node` with a publisher (two loans at most, each sized
    /// for the maximum frame at 3 bytes per pixel) and a notifier.
    pub fn create(self, node: &GraftNode) -> Result<CameraPublisher, ConnectError> {
        let service = node.names.camera(self.camera);
        let pubsub = transport::open_camera(&node.node, &service)?;
        let events = transport::open_event(&node.node, &service)?;
        let max_bytes = self.max_width as usize * self.max_height as usize * 3;
        let port_error = |port, source| ConnectError::Port { service: service.clone(), port, source };
        let publisher = pubsub
            .publisher_builder()
            .initial_max_slice_len(max_bytes)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| port_error("publisher", graft_schemas::transport::cause(e)))?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(|e| port_error("notifier", graft_schemas::transport::cause(e)))?;
        Ok(CameraPublisher {
            camera: self.camera,
            service,
            publisher,
            notifier,
            max_width: self.max_width,
            max_height: self.max_height,
            limits: node.limits,
        })
    }
}

impl CameraFrameLoan<'_> {
    /// The frame's pixels, row-major, tightly packed, in shared memory.
    pub fn pixels_mut(&mut self) -> &mut [u8] {
        self.sample.payload_mut()
    }

    /// The header that will be sent.
    pub fn header_mut(&mut self) -> &mut CameraFrameHeader {
        self.sample.user_header_mut()
    }

    /// Frame counter shared with the other camera's frame and the LiDAR scan of the same
    /// capture (default 0); graftd pairs inputs by it.
    pub fn set_frame_id(&mut self, frame_id: u64) {
        self.sample.user_header_mut().frame_id = frame_id;
    }

    /// Capture stamp, `CLOCK_MONOTONIC` ns (default: when the frame was loaned).
    pub fn set_stamp_ns(&mut self, stamp_ns: u64) {
        self.sample.user_header_mut().stamp_ns = stamp_ns;
    }

    /// Absolute deadline for the result, `CLOCK_MONOTONIC` ns (0 = graftd's budget applies).
    pub fn set_deadline_ns(&mut self, deadline_ns: u64) {
        self.sample.user_header_mut().deadline_ns = deadline_ns;
    }

    /// Sends the frame and wakes graftd.
    pub fn send(self) -> Result<(), PublishError> {
        let publisher = self.publisher;
        publisher.send_sample(self.sample)
    }
}
