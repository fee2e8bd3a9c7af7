//! Rig calibration publisher (history 1: a daemon that starts later still receives it).
//!
//! A sample lives in its publisher's shared memory: a graftd that has not read it when the
//! publisher goes never gets it. graftd therefore answers every calibration it reads on
//! `calibration/received`, and a publisher that is dropped with a sample graftd has not
//! answered yet waits for that answer (at most [`HANDOFF_TIMEOUT`], and only while a
//! subscriber is connected), so `CalibrationPublisher::create(&node)?.publish(&calib)?`
//! works as it reads.

use crate::error::{ConnectError, PublishError};
use crate::node::GraftNode;
use graft_schemas::transport::{self, EVENT_SAMPLE};
use graft_schemas::{time::monotonic_ns, CalibrationWire, StereoCalibration};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::cell::Cell;
use std::time::{Duration, Instant};

/// How long a dropped publisher waits for graftd to read its last sample.
pub const HANDOFF_TIMEOUT: Duration = Duration::from_secs(2);

/// Publishes the stereo rig's calibration.
pub struct CalibrationPublisher {
    service: String,
    pubsub: transport::CalibrationService,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, CalibrationWire, ()>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    /// graftd's answers: it has read the calibration samples sent so far.
    received: iceoryx2::port::listener::Listener<ipc::Service>,
    /// A sample was sent that graftd has not answered yet.
    unanswered: Cell<bool>,
}

impl CalibrationPublisher {
    /// Opens the calibration service on `node`'s prefix with a publisher and notifier, and
    /// listens for graftd's answers on `calibration/received`.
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
        let received_service = node.names.calibration_received();
        let received = transport::open_event(&node.node, &received_service)?
            .listener_builder()
            .create()
            .map_err(|e| ConnectError::Port {
                service: received_service,
                port: "listener",
                source: graft_schemas::transport::cause(e),
            })?;
        Ok(Self { service, pubsub, publisher, notifier, received, unanswered: Cell::new(false) })
    }

    /// Checks and sends `calibration`; it replaces any earlier one in graftd.
    pub fn publish(&self, calibration: &StereoCalibration) -> Result<(), PublishError> {
        calibration.check().map_err(|e| PublishError::InvalidCalibration(e.to_string()))?;
        let mut wire = calibration.to_wire();
        wire.stamp_ns = monotonic_ns();
        // Answers to earlier samples do not count for this one.
        let _ = self.received.try_wait(|_| {});
        self.publisher.send_copy(wire).map_err(|e| PublishError::Send {
            service: self.service.clone(),
            source: graft_schemas::transport::cause(e),
        })?;
        let _ = self.notifier.notify_with_custom_event_id(EVENT_SAMPLE);
        self.unanswered.set(true);
        Ok(())
    }

    /// Waits until graftd has read the samples sent so far (true), or `timeout` passed, or a
    /// signal arrived (false). True at once when nothing is unanswered.
    pub fn wait_received(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while self.unanswered.get() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            let mut answered = false;
            if self.received.timed_wait(|activation| answered |= activation.id == EVENT_SAMPLE, left).is_err()
            {
                return false;
            }
            if answered {
                self.unanswered.set(false);
            }
        }
        true
    }

    /// Connects subscribers that arrived since the last send, so they get the history sample
    /// without waiting for the next publish.
    pub fn update_connections(&self) {
        let _ = self.publisher.update_connections();
    }
}

impl Drop for CalibrationPublisher {
    /// Hands the last sample over before its memory goes (see the module's documentation).
    fn drop(&mut self) {
        if self.unanswered.get() && self.pubsub.dynamic_config().number_of_subscribers() > 0 {
            let _ = self.publisher.update_connections();
            self.wait_received(HANDOFF_TIMEOUT);
        }
    }
}
