//! LiDAR scan publisher.

use crate::error::{ConnectError, PublishError};
use crate::node::GraftNode;
use graft_schemas::transport::{self, EVENT_SAMPLE};
use graft_schemas::{LidarPoint, LidarScanHeader};
use iceoryx2::prelude::*;

/// Publishes LiDAR scans (points in the LiDAR frame) to `graftd`.
pub struct LidarPublisher {
    service: String,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [LidarPoint], LidarScanHeader>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    limits: graft_schemas::Limits,
}

/// Builds a [`LidarPublisher`].
#[derive(Debug, Clone)]
pub struct LidarPublisherBuilder {
    typical_points: usize,
}

impl LidarPublisher {
    /// A builder for the LiDAR publisher (default 131072 typical points).
    pub fn builder() -> LidarPublisherBuilder {
        LidarPublisherBuilder { typical_points: 131_072 }
    }

    /// Copies `points` into shared memory and sends them as one scan. The header (see
    /// [`LidarScanHeader::new`]) is validated against the points first.
    pub fn publish(&self, header: LidarScanHeader, points: &[LidarPoint]) -> Result<(), PublishError> {
        header.validate(points.len(), &self.limits)?;
        let mut sample = self.loan_uninit(points.len())?.write_from_slice(points);
        *sample.user_header_mut() = header;
        self.send(sample)
    }

    /// Loans a scan of `count` points, lets `fill` write them in place, and sends it.
    pub fn publish_with(
        &self,
        frame_id: u64,
        stamp_ns: u64,
        count: usize,
        fill: impl FnOnce(&mut [LidarPoint]),
    ) -> Result<(), PublishError> {
        let header = LidarScanHeader::new(frame_id, stamp_ns, u32::try_from(count).unwrap_or(u32::MAX));
        header.validate(count, &self.limits)?;
        let mut sample = self.loan_uninit(count)?.write_from_fn(|_| LidarPoint::default());
        *sample.user_header_mut() = header;
        fill(sample.payload_mut());
        self.send(sample)
    }

    fn loan_uninit(&self, count: usize) -> Result<UninitScan, PublishError> {
        self.publisher.loan_slice_uninit(count).map_err(|e| PublishError::Loan {
            service: self.service.clone(),
            source: graft_schemas::transport::cause(e),
        })
    }

    fn send(&self, sample: Scan) -> Result<(), PublishError> {
        sample.send().map_err(|e| PublishError::Send {
            service: self.service.clone(),
            source: graft_schemas::transport::cause(e),
        })?;
        let _ = self.notifier.notify_with_custom_event_id(EVENT_SAMPLE);
        Ok(())
    }
}

type Scan = iceoryx2::sample_mut::SampleMut<ipc::Service, [LidarPoint], LidarScanHeader>;
type UninitScan = iceoryx2::sample_mut_uninit::SampleMutUninit<
    ipc::Service,
    [core::mem::MaybeUninit<LidarPoint>],
    LidarScanHeader,
>;

impl LidarPublisherBuilder {
    /// Points in a typical scan: sizes the initial shared memory; larger scans grow it.
    pub fn typical_points(mut self, points: usize) -> Self {
        self.typical_points = points.max(1);
        self
    }

    /// Opens the LiDAR service on `node` with a publisher (two loans at most) and a notifier.
    pub fn create(self, node: &GraftNode) -> Result<LidarPublisher, ConnectError> {
        let service = node.names.lidar();
        let pubsub = transport::open_lidar(&node.node, &service)?;
        let events = transport::open_event(&node.node, &service)?;
        let port_error = |port, source| ConnectError::Port { service: service.clone(), port, source };
        let publisher = pubsub
            .publisher_builder()
            .initial_max_slice_len(self.typical_points)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| port_error("publisher", graft_schemas::transport::cause(e)))?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(|e| port_error("notifier", graft_schemas::transport::cause(e)))?;
        Ok(LidarPublisher { service, publisher, notifier, limits: node.limits })
    }
}
