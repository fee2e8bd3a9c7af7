//! The iceoryx2 services of one graft deployment, opened with the same
//! settings on both sides (graftd and `graft-client`).
//!
//! iceoryx2 refuses to connect peers whose service settings disagree, so the settings live
//! here once and the daemon opens its side through these same functions.
//!
//! Sizing (each subscriber can hold `buffer + borrowed` samples, the publisher `loans`, so a
//! publisher's segment holds `subscribers × (buffer + borrowed) + loans + history` samples):
//!
//! | service | payload | publishers | subscribers | buffer | borrowed | history |
//! |---|---|---|---|---|---|---|
//! | camera/left, camera/right | `[u8]` + `CameraFrameHeader` | 2 | 3 | 2 | 3 | 0 |
//! | lidar | `[LidarPoint]` + `LidarScanHeader` | 2 | 3 | 2 | 3 | 0 |
//! | calibration | `CalibrationWire` | 2 | 4 | 1 | 1 | 1 |
//! | disparity | `[f32]` + `DisparityHeader` | 2 | 8 | 2 | 1 | 0 |
//!
//! Measured at 1242x375 (`ls -l /dev/shm` while graftd and graft-rig run): each camera
//! publisher's data segment is 23.8 MB (17 slots of 1.4 MB), the LiDAR publisher's 1.1 MB
//! (17 slots of 4096 points; it grows by powers of two for larger scans), graftd's disparity
//! publisher's 46.6 MB (25 slots of 1.86 MB), plus a few KB of management segments: about
//! 95 MB of shared memory in all, of which tmpfs backs only the slots actually written. A
//! result with a confidence plane is twice the disparity's: 93 MB for graftd's segment, about
//! 142 MB in all (computed from the slots, not measured).
//!
//! Two publishers per input service leave room for a restarted producer while its dead
//! predecessor is not yet cleaned up. Every service overflows safely: a full subscriber
//! buffer drops its oldest sample, so a slow consumer never blocks a producer (newest wins).

mod error;
pub use error::{cause, Cause, ConnectError, ErrorChain};

use crate::{CalibrationWire, CameraFrameHeader, DisparityHeader, LidarPoint, LidarScanHeader};
use core::fmt::Debug;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    self as pubsub_builder, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

/// Publishers allowed per input service.
pub const INPUT_MAX_PUBLISHERS: usize = 2;
/// Subscribers allowed per input service (graftd plus e.g. a recorder).
pub const INPUT_MAX_SUBSCRIBERS: usize = 3;
/// Samples a subscriber buffers per input service.
pub const INPUT_BUFFER: usize = 2;
/// Samples a subscriber may hold at once per input service: the frame sync holds up to two
/// per stream, plus the one just received before the oldest is dropped.
pub const INPUT_BORROWED: usize = 3;
/// Subscribers allowed on the disparity service.
pub const RESULT_MAX_SUBSCRIBERS: usize = 8;
/// Samples a result subscriber buffers.
pub const RESULT_BUFFER: usize = 2;
/// Publishers allowed on the disparity service: one graftd per prefix, so that a second one
/// cannot publish beside it (subscribers could not tell their results apart).
pub const RESULT_MAX_PUBLISHERS: usize = 1;
/// Event id a publisher sends after each sample.
pub const EVENT_SAMPLE: EventId = EventId::new(1);
/// Event id iceoryx2 sends when a notifier's process died.
pub const EVENT_NOTIFIER_DEAD: EventId = EventId::new(2);

/// An open camera service: `[u8]` pixels with a [`CameraFrameHeader`].
pub type CameraService = publish_subscribe::PortFactory<ipc::Service, [u8], CameraFrameHeader>;
/// The open LiDAR service: `[LidarPoint]` with a [`LidarScanHeader`].
pub type LidarService = publish_subscribe::PortFactory<ipc::Service, [LidarPoint], LidarScanHeader>;
/// The open calibration service: one [`CalibrationWire`] per sample, no user header.
pub type CalibrationService = publish_subscribe::PortFactory<ipc::Service, CalibrationWire, ()>;
/// The open disparity service: `[f32]` disparities with a [`DisparityHeader`].
pub type DisparityService = publish_subscribe::PortFactory<ipc::Service, [f32], DisparityHeader>;
/// An open event service, the wake-up beside a publish-subscribe service of the same name.
pub type EventService = event::PortFactory<ipc::Service>;

fn service_name(name: &str) -> Result<ServiceName, ConnectError> {
    ServiceName::new(name).map_err(|e| ConnectError::InvalidName { name: name.to_string(), source: cause(e) })
}

fn open_error(service: &str, type_name: &str, e: PublishSubscribeOpenOrCreateError) -> ConnectError {
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleTypes,
        ) => ConnectError::SchemaMismatch { service: service.to_string(), type_name: type_name.to_string() },
        other => ConnectError::Service { service: service.to_string(), source: cause(other) },
    }
}

#[allow(unsafe_code)] // iceoryx2's ZeroCopySend::type_name is unsafe
fn header_type_name<T: ZeroCopySend>() -> &'static str {
    // SAFETY: returns the literal given in #[type_name].
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// How a graft publish-subscribe service is sized. Every one has safe overflow: a slow
/// subscriber loses its oldest sample and never blocks a producer.
struct Sizing {
    publishers: usize,
    subscribers: usize,
    buffer: usize,
    borrowed: usize,
    history: usize,
}

/// The camera and LiDAR services: no history (a late subscriber wants the next frame).
const INPUT_SIZING: Sizing = Sizing {
    publishers: INPUT_MAX_PUBLISHERS,
    subscribers: INPUT_MAX_SUBSCRIBERS,
    buffer: INPUT_BUFFER,
    borrowed: INPUT_BORROWED,
    history: 0,
};

fn sized<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
    builder: pubsub_builder::Builder<P, H, ipc::Service>,
    s: Sizing,
) -> pubsub_builder::Builder<P, H, ipc::Service> {
    builder
        .max_publishers(s.publishers)
        .max_subscribers(s.subscribers)
        .subscriber_max_buffer_size(s.buffer)
        .subscriber_max_borrowed_samples(s.borrowed)
        .history_size(s.history)
        .enable_safe_overflow(true)
}

/// Opens (or creates) a camera service.
pub fn open_camera(node: &Node<ipc::Service>, name: &str) -> Result<CameraService, ConnectError> {
    let builder = node.service_builder(&service_name(name)?).publish_subscribe::<[u8]>();
    sized(builder.user_header::<CameraFrameHeader>(), INPUT_SIZING)
        .open_or_create()
        .map_err(|e| open_error(name, header_type_name::<CameraFrameHeader>(), e))
}

/// Opens (or creates) the LiDAR service.
pub fn open_lidar(node: &Node<ipc::Service>, name: &str) -> Result<LidarService, ConnectError> {
    let builder = node.service_builder(&service_name(name)?).publish_subscribe::<[LidarPoint]>();
    sized(builder.user_header::<LidarScanHeader>(), INPUT_SIZING)
        .open_or_create()
        .map_err(|e| open_error(name, header_type_name::<LidarScanHeader>(), e))
}

/// Opens (or creates) the calibration service: history 1, so a late subscriber gets the latest.
pub fn open_calibration(node: &Node<ipc::Service>, name: &str) -> Result<CalibrationService, ConnectError> {
    let sizing =
        Sizing { publishers: INPUT_MAX_PUBLISHERS, subscribers: 4, buffer: 1, borrowed: 1, history: 1 };
    sized(node.service_builder(&service_name(name)?).publish_subscribe::<CalibrationWire>(), sizing)
        .open_or_create()
        .map_err(|e| open_error(name, header_type_name::<CalibrationWire>(), e))
}

/// Opens (or creates) the disparity result service.
pub fn open_disparity(node: &Node<ipc::Service>, name: &str) -> Result<DisparityService, ConnectError> {
    let sizing = Sizing {
        publishers: RESULT_MAX_PUBLISHERS,
        subscribers: RESULT_MAX_SUBSCRIBERS,
        buffer: RESULT_BUFFER,
        borrowed: 1,
        history: 0,
    };
    let builder = node.service_builder(&service_name(name)?).publish_subscribe::<[f32]>();
    sized(builder.user_header::<DisparityHeader>(), sizing)
        .open_or_create()
        .map_err(|e| open_error(name, header_type_name::<DisparityHeader>(), e))
}

/// Opens (or creates) the event service beside a publish-subscribe service of the same name.
pub fn open_event(node: &Node<ipc::Service>, name: &str) -> Result<EventService, ConnectError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(INPUT_MAX_PUBLISHERS + 2)
        .max_listeners(RESULT_MAX_SUBSCRIBERS)
        .notifier_dead_event(EVENT_NOTIFIER_DEAD)
        .open_or_create()
        .map_err(|e| ConnectError::Service { service: name.to_string(), source: cause(e) })
}
