//! Rig calibration publisher (history 1: a daemon that starts later still receives it).

use crate::error::{ConnectError, PublishError};
use crate::node::GraftNode;
use graft_schemas::transport::{self, EVENT_SAMPLE};
use graft_schemas::{time::monotonic_ns, CalibrationWire, StereoCalibration};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

/// Publishes the stereo rig's calibration.
pub struct CalibrationPublisher {
    service: String,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, CalibrationWire, ()>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
}

impl CalibrationPublisher {
    pub fn create(node: &GraftNode) -> Result<Self, ConnectError> {
        let service = node.names.calibration();
        let pubsub = transport::open_calibration(&node.node, &service)?;
        let events = transport::open_event(&node.node, &service)?;
        let port_error = |port, source| ConnectError::Port { service: service.clone(), port, source };
        let publisher = pubsub
            .publisher_builder()
            .create()
            .map_err(|e| port_error("publisher", graft_schemas::transport::cause(e)))?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(|e| port_error("notifier", graft_schemas::transport::cause(e)))?;
        Ok(Self { service, publisher, notifier })
    }

    /// Checks and sends `calibration`; it replaces any earlier one in graftd.
    pub fn publish(&self, calibration: &StereoCalibration) -> Result<(), PublishError> {
        calibration.check().map_err(|e| PublishError::InvalidCalibration(e.to_string()))?;
        let mut wire = calibration.to_wire();
        wire.stamp_ns = monotonic_ns();
        self.publisher.send_copy(wire).map_err(|e| PublishError::Send {
            service: self.service.clone(),
            source: graft_schemas::transport::cause(e),
        })?;
        let _ = self.notifier.notify_with_custom_event_id(EVENT_SAMPLE);
        Ok(())
    }

    /// Connects subscribers that arrived since the last send, so they get the history sample
    /// without waiting for the next publish.
    pub fn update_connections(&self) {
        let _ = self.publisher.update_connections();
    }
}
