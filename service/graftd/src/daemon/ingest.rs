//! graftd's input side: subscribers and listeners on the camera, LiDAR and calibration
//! services, validation of every received header, and hand-off to the frame sync.
//!
//! Samples stay in shared memory while they wait in the sync (zero copy); the engine reads
//! them once, straight into its input tensors, and they are released before inference.

use super::stats::{Rejection, Stats};
use super::sync::{DropReason, FrameSync, Part, Stream};
use graft_schemas::time::monotonic_ns;
use graft_schemas::transport::ConnectError;
use graft_schemas::transport::{self, EVENT_NOTIFIER_DEAD, EVENT_SAMPLE};
use graft_schemas::{
    CalibrationWire, CameraFrameHeader, CameraId, FrameLayout, LidarPoint, LidarScanHeader, Limits,
    ServiceNames, StereoCalibration,
};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use std::cell::Cell;
use std::time::Duration;

/// Ids skipped between the `last` id seen and `id` (0 on the first, a repeat, or a restart);
/// safe for any pair of u64 (a peer may send `u64::MAX`).
fn ids_skipped(last: Option<u64>, id: u64) -> u64 {
    match last {
        Some(last) if id > last => id - last - 1,
        _ => 0,
    }
}

pub type CameraSample = Sample<ipc::Service, [u8], CameraFrameHeader>;
pub type LidarSample = Sample<ipc::Service, [LidarPoint], LidarScanHeader>;

/// A validated input waiting in the sync. The header was copied and the payload's length
/// checked once, at validation; the sample stays in shared memory that its publisher can
/// still write, so every later read uses the validated layout and length only.
#[derive(Debug)]
pub enum Input {
    /// `deadline_ns` as the validated header gave it.
    Camera {
        layout: FrameLayout,
        len: usize,
        deadline_ns: u64,
        sample: CameraSample,
    },
    Lidar {
        count: usize,
        sample: LidarSample,
    },
}

impl Input {
    /// The validated layout and exactly the validated bytes; `None` for a scan, or when the
    /// payload no longer holds them (its publisher changed it after validation).
    pub fn camera(&self) -> Option<(&FrameLayout, &[u8])> {
        match self {
            Input::Camera { layout, len, sample, .. } => sample.payload().get(..*len).map(|p| (layout, p)),
            Input::Lidar { .. } => None,
        }
    }

    /// Exactly the validated points; `None` as for [`Self::camera`].
    pub fn lidar(&self) -> Option<&[LidarPoint]> {
        match self {
            Input::Lidar { count, sample } => sample.payload().get(..*count),
            Input::Camera { .. } => None,
        }
    }
}

/// What draining the inputs found, beyond the samples pushed into the sync.
#[derive(Debug, Default)]
pub struct Drained {
    /// The newest calibration sample, if one arrived.
    pub calibration: Option<ReceivedCalibration>,
    /// A producer's process died (its node should be cleaned up).
    pub producer_died: bool,
}

struct Port<
    P: ?Sized + core::fmt::Debug + IceoryxSend + ZeroCopySend + 'static,
    H: core::fmt::Debug + ZeroCopySend + 'static,
> {
    service: String,
    /// Kept for the service's dynamic state (which publishers are alive).
    factory: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, P, H>,
    subscriber: Subscriber<ipc::Service, P, H>,
    listener: Listener<ipc::Service>,
}

/// A calibration sample as received: its contents (checked) and the publisher it came from.
#[derive(Debug)]
pub struct ReceivedCalibration {
    pub calibration: Result<StereoCalibration, graft_schemas::calib::KittiCalibError>,
    /// iceoryx2's unique id of the publisher that sent it.
    pub origin: u128,
}

/// Per-drain counters, folded into [`Stats`] once the sync no longer borrows them.
#[derive(Default)]
struct Counts {
    malformed: [u64; 3],
    receive: [u64; 3],
    future: [u64; 3],
    gaps: [u64; 3],
}

/// The daemon's input ports.
pub struct Ingest {
    left: Port<[u8], CameraFrameHeader>,
    right: Port<[u8], CameraFrameHeader>,
    lidar: Port<[LidarPoint], LidarScanHeader>,
    calibration: Port<CalibrationWire, ()>,
    /// Tells calibration publishers that their samples were read (they may go then).
    calibration_received: Notifier<ipc::Service>,
    limits: Limits,
    /// Capture stamps later than now + this are rejected (ns).
    future_tolerance_ns: u64,
    /// Last frame id seen per stream, to count ids skipped (frames lost upstream of the sync).
    last_ids: [Cell<Option<u64>>; 3],
}

fn port_error(
    service: &str,
    port: &'static str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> ConnectError {
    ConnectError::Port { service: service.to_string(), port, source: graft_schemas::transport::cause(e) }
}

macro_rules! open_port {
    ($node:expr, $service:expr, $open:path) => {{
        let service: String = $service;
        let pubsub = $open($node, &service)?;
        let events = transport::open_event($node, &service)?;
        let subscriber =
            pubsub.subscriber_builder().create().map_err(|e| port_error(&service, "subscriber", e))?;
        let listener = events.listener_builder().create().map_err(|e| port_error(&service, "listener", e))?;
        Port { service, factory: pubsub, subscriber, listener }
    }};
}

impl Ingest {
    pub fn open(
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        limits: Limits,
        future_tolerance: Duration,
    ) -> Result<Self, ConnectError> {
        Ok(Self {
            left: open_port!(node, names.left_camera(), transport::open_camera),
            right: open_port!(node, names.right_camera(), transport::open_camera),
            lidar: open_port!(node, names.lidar(), transport::open_lidar),
            calibration: open_port!(node, names.calibration(), transport::open_calibration),
            calibration_received: {
                let service = names.calibration_received();
                transport::open_event(node, &service)?
                    .notifier_builder()
                    .create()
                    .map_err(|e| port_error(&service, "notifier", e))?
            },
            limits,
            future_tolerance_ns: u64::try_from(future_tolerance.as_nanos()).unwrap_or(u64::MAX),
            last_ids: Default::default(),
        })
    }

    /// The listeners to attach to the daemon's WaitSet.
    pub fn listeners(&self) -> [&Listener<ipc::Service>; 4] {
        [&self.left.listener, &self.right.listener, &self.lidar.listener, &self.calibration.listener]
    }

    /// Drains every pending notification and sample: valid parts go into `sync`, invalid
    /// ones are logged and counted, displaced ones counted.
    pub fn drain(&self, sync: &mut FrameSync<Input>, stats: &mut Stats) -> Drained {
        let mut drained = Drained::default();
        for listener in self.listeners() {
            let _ = listener.try_wait(|activation| {
                if activation.id == EVENT_NOTIFIER_DEAD {
                    drained.producer_died = true;
                }
            });
        }
        let mut on_drop = |stream: Stream, reason: DropReason, part: Part<Input>| {
            tracing::debug!(
                stream = stream.name(),
                reason = reason.name(),
                frame_id = part.frame_id,
                "dropped input"
            );
            stats.record_drop(stream, reason);
        };
        let mut counts = Counts::default();
        self.drain_camera(&self.left, CameraId::Left, Stream::Left, sync, &mut on_drop, &mut counts);
        self.drain_camera(&self.right, CameraId::Right, Stream::Right, sync, &mut on_drop, &mut counts);
        self.drain_lidar(sync, &mut on_drop, &mut counts);
        for &stream in Stream::ALL {
            let i = stream as usize;
            for (reason, n) in [
                (Rejection::Malformed, counts.malformed[i]),
                (Rejection::Receive, counts.receive[i]),
                (Rejection::FutureStamp, counts.future[i]),
            ] {
                for _ in 0..n {
                    stats.record_rejection(stream, reason);
                }
            }
            if counts.gaps[i] > 0 {
                stats.record_gap(stream, counts.gaps[i]);
            }
        }
        drained.calibration = self.drain_calibration();
        drained
    }

    fn drain_camera(
        &self,
        port: &Port<[u8], CameraFrameHeader>,
        side: CameraId,
        stream: Stream,
        sync: &mut FrameSync<Input>,
        on_drop: &mut impl FnMut(Stream, DropReason, Part<Input>),
        counts: &mut Counts,
    ) {
        loop {
            let sample = match port.subscriber.receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => return,
                Err(e) => {
                    tracing::warn!(service = %port.service, error = ?e, "receive failed");
                    counts.receive[stream as usize] += 1;
                    return;
                }
            };
            let header = *sample.user_header();
            let len = sample.payload().len(); // read once: validated and kept
            let layout = match header.validate(len, &self.limits) {
                Ok(layout) if layout.camera == side => layout,
                Ok(layout) => {
                    tracing::warn!(service = %port.service, frame_id = header.frame_id, camera = ?layout.camera, "frame from the wrong camera rejected");
                    counts.malformed[stream as usize] += 1;
                    continue;
                }
                Err(e) => {
                    tracing::warn!(service = %port.service, frame_id = header.frame_id, error = %e, "malformed frame rejected");
                    counts.malformed[stream as usize] += 1;
                    continue;
                }
            };
            if self.is_from_the_future(header.stamp_ns) {
                tracing::warn!(service = %port.service, frame_id = header.frame_id, stamp_ns = header.stamp_ns, "frame stamped in the future rejected (stamps are CLOCK_MONOTONIC)");
                counts.future[stream as usize] += 1;
                continue;
            }
            counts.gaps[stream as usize] += self.skipped(stream, header.frame_id);
            let part = Part {
                frame_id: header.frame_id,
                stamp_ns: header.stamp_ns,
                value: Input::Camera { layout, len, deadline_ns: header.deadline_ns, sample },
            };
            if sync.push(stream, part, on_drop) {
                tracing::warn!(service = %port.service, frame_id = header.frame_id, "frame ids went backwards with a newer stamp: treating it as a restarted producer");
            }
        }
    }

    fn drain_lidar(
        &self,
        sync: &mut FrameSync<Input>,
        on_drop: &mut impl FnMut(Stream, DropReason, Part<Input>),
        counts: &mut Counts,
    ) {
        let port = &self.lidar;
        loop {
            let sample = match port.subscriber.receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => return,
                Err(e) => {
                    tracing::warn!(service = %port.service, error = ?e, "receive failed");
                    counts.receive[Stream::Lidar as usize] += 1;
                    return;
                }
            };
            let header = *sample.user_header();
            let count = sample.payload().len(); // read once: validated and kept
            if let Err(e) = header.validate(count, &self.limits) {
                tracing::warn!(service = %port.service, frame_id = header.frame_id, error = %e, "malformed scan rejected");
                counts.malformed[Stream::Lidar as usize] += 1;
                continue;
            }
            if self.is_from_the_future(header.stamp_ns) {
                tracing::warn!(service = %port.service, frame_id = header.frame_id, stamp_ns = header.stamp_ns, "scan stamped in the future rejected (stamps are CLOCK_MONOTONIC)");
                counts.future[Stream::Lidar as usize] += 1;
                continue;
            }
            counts.gaps[Stream::Lidar as usize] += self.skipped(Stream::Lidar, header.frame_id);
            let part = Part {
                frame_id: header.frame_id,
                stamp_ns: header.stamp_ns,
                value: Input::Lidar { count, sample },
            };
            if sync.push(Stream::Lidar, part, on_drop) {
                tracing::warn!(service = %port.service, frame_id = header.frame_id, "scan ids went backwards with a newer stamp: treating it as a restarted producer");
            }
        }
    }

    /// Whether a capture stamp lies beyond now + the tolerance.
    fn is_from_the_future(&self, stamp_ns: u64) -> bool {
        stamp_ns > monotonic_ns().saturating_add(self.future_tolerance_ns)
    }

    /// Ids skipped since the last frame of `stream` (0 on the first frame or a restart).
    fn skipped(&self, stream: Stream, id: u64) -> u64 {
        ids_skipped(self.last_ids[stream as usize].replace(Some(id)), id)
    }

    fn drain_calibration(&self) -> Option<ReceivedCalibration> {
        let mut newest = None;
        while let Ok(Some(sample)) = self.calibration.subscriber.receive() {
            newest = Some(ReceivedCalibration {
                calibration: sample.payload().to_calibration(),
                origin: sample.origin().value(),
            });
        }
        if newest.is_some() {
            let _ = self.calibration_received.notify_with_custom_event_id(EVENT_SAMPLE);
        }
        newest
    }

    /// Whether the calibration publisher `origin` is still connected to the service.
    pub fn calibration_publisher_alive(&self, origin: u128) -> bool {
        let mut alive = false;
        self.calibration.factory.dynamic_config().list_publishers(|p| {
            alive |= p.publisher_id.value() == origin;
            CallbackProgression::Continue
        });
        alive
    }
}

#[cfg(test)]
mod tests {
    use super::ids_skipped;

    #[test]
    fn skipped_ids_are_counted_without_overflow() {
        assert_eq!(ids_skipped(None, 5), 0);
        assert_eq!(ids_skipped(Some(5), 6), 0);
        assert_eq!(ids_skipped(Some(5), 9), 3);
        assert_eq!(ids_skipped(Some(9), 5), 0); // a restart
        assert_eq!(ids_skipped(Some(u64::MAX), u64::MAX), 0);
        assert_eq!(ids_skipped(Some(u64::MAX), 0), 0);
        assert_eq!(ids_skipped(Some(0), u64::MAX), u64::MAX - 1);
    }
}
