//! Disparity result subscriber: wait with a timeout, then read header and map in place.

use crate::error::{ConnectError, ReceiveError, SaveError};
use crate::node::GraftNode;
use graft_schemas::transport;
use graft_schemas::{ConfidenceKind, DisparityHeader};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use std::path::Path;

pub use graft_dataset::viz::colorize_disparity;
use std::time::{Duration, Instant};

/// Receives `graftd`'s disparity results.
pub struct DisparitySubscriber {
    service: String,
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, [f32], DisparityHeader>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
}

/// Builds a [`DisparitySubscriber`].
#[derive(Debug, Clone, Default)]
pub struct DisparitySubscriberBuilder {
    _private: (),
}

/// One result, viewed in shared memory (the sample is released when this is dropped).
pub struct DisparityResult {
    sample: Sample<ipc::Service, [f32], DisparityHeader>,
}

impl DisparitySubscriber {
    /// A builder for a result subscriber.
    pub fn builder() -> DisparitySubscriberBuilder {
        DisparitySubscriberBuilder::default()
    }

    /// The next result if one is waiting, without blocking.
    pub fn try_receive(&self) -> Result<Option<DisparityResult>, ReceiveError> {
        let sample = self.subscriber.receive().map_err(|e| ReceiveError::Receive {
            service: self.service.clone(),
            source: graft_schemas::transport::cause(e),
        })?;
        match sample {
            None => Ok(None),
            Some(sample) => {
                let result = DisparityResult { sample };
                result.check()?;
                Ok(Some(result))
            }
        }
    }

    /// Waits up to `timeout` for the next result (sleeping on graftd's event, not polling).
    pub fn wait(&self, timeout: Duration) -> Result<Option<DisparityResult>, ReceiveError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(result) = self.try_receive()? {
                return Ok(Some(result));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // Drain every pending notification; the samples themselves are read above.
            self.listener.timed_wait(|_| {}, left).map_err(|e| ReceiveError::Wait {
                service: self.service.clone(),
                source: graft_schemas::transport::cause(e),
            })?;
        }
    }

    /// Waits for the newest result, dropping older ones that are already queued.
    ///
    /// A subscriber may borrow one result at a time, so each older one is released before
    /// the next is received (receiving first would fail with `ExceedsMaxBorrows`).
    pub fn wait_latest(&self, timeout: Duration) -> Result<Option<DisparityResult>, ReceiveError> {
        let deadline = Instant::now() + timeout;
        let Some(mut latest) = self.wait(timeout)? else { return Ok(None) };
        while self.has_queued()? {
            drop(latest);
            match self.try_receive()? {
                Some(newer) => latest = newer,
                // Only this subscriber takes from its queue, so this does not happen; if it
                // did, wait out the rest of the timeout rather than report nothing.
                None => return self.wait(deadline.saturating_duration_since(Instant::now())),
            }
        }
        Ok(Some(latest))
    }

    /// Whether results are queued for this subscriber.
    fn has_queued(&self) -> Result<bool, ReceiveError> {
        self.subscriber.has_samples().map_err(|e| ReceiveError::Receive {
            service: self.service.clone(),
            source: graft_schemas::transport::cause(e),
        })
    }
}

impl DisparitySubscriberBuilder {
    /// Opens the disparity service on `node` with a subscriber and a listener on its event.
    pub fn create(self, node: &GraftNode) -> Result<DisparitySubscriber, ConnectError> {
        let service = node.names.disparity();
        let pubsub = transport::open_disparity(&node.node, &service)?;
        let events = transport::open_event(&node.node, &service)?;
        let port_error = |port, source| ConnectError::Port { service: service.clone(), port, source };
        let subscriber = pubsub
            .subscriber_builder()
            .create()
            .map_err(|e| port_error("subscriber", graft_schemas::transport::cause(e)))?;
        let listener = events
            .listener_builder()
            .create()
            .map_err(|e| port_error("listener", graft_schemas::transport::cause(e)))?;
        Ok(DisparitySubscriber { service, subscriber, listener })
    }
}

impl DisparityResult {
    fn check(&self) -> Result<(), ReceiveError> {
        let h = self.header();
        let found = self.sample.payload().len();
        match h.payload_len() {
            Some(expected) if expected == found => Ok(()),
            Some(_) => Err(ReceiveError::Malformed(format!(
                "header says {}x{} with {} plane(s) but the payload holds {found} values",
                h.width,
                h.height,
                h.confidence_kind().map_or(0, |k| k.planes())
            ))),
            None => Err(ReceiveError::Malformed(format!("unknown confidence kind {}", h.confidence))),
        }
    }

    /// The result's header, as graftd wrote it (checked against the payload's length).
    pub fn header(&self) -> &DisparityHeader {
        self.sample.user_header()
    }

    /// The publisher this result came from (iceoryx2's unique publisher id, as a value that
    /// compares and prints): a subscriber can tell apart results of two graftd instances,
    /// e.g. across a restart.
    pub fn origin(&self) -> u128 {
        self.sample.origin().value()
    }

    /// Disparity in pixels, row-major, `width × height`, 0 = invalid.
    pub fn disparity(&self) -> &[f32] {
        &self.sample.payload()[..self.plane_len()]
    }

    /// Per pixel, the estimated probability in [0, 1] that the disparity is within 1 px of the
    /// truth (0 where it is invalid), row-major; `None` when graftd sends no confidence (its
    /// model has none, or `engine.confidence = "off"`).
    pub fn confidence(&self) -> Option<&[f32]> {
        match self.header().confidence_kind() {
            Some(ConfidenceKind::WithinOnePx) => Some(&self.sample.payload()[self.plane_len()..]),
            _ => None,
        }
    }

    /// Whether each pixel's disparity is valid (> 0) with a confidence of at least
    /// `min_confidence` (0: validity alone; a result without a confidence has no pixel above
    /// a positive threshold), into `out`, reusing its memory.
    pub fn valid_into(&self, min_confidence: f32, out: &mut Vec<bool>) {
        out.clear();
        let confidence = self.confidence();
        out.extend(self.disparity().iter().enumerate().map(|(i, &d)| {
            d > 0.0 && (min_confidence <= 0.0 || confidence.is_some_and(|c| c[i] >= min_confidence))
        }));
    }

    /// Values per plane: `width × height`.
    fn plane_len(&self) -> usize {
        let h = self.header();
        h.width as usize * h.height as usize
    }

    /// Map width in pixels.
    pub fn width(&self) -> u32 {
        self.header().width
    }

    /// Map height in pixels.
    pub fn height(&self) -> u32 {
        self.header().height
    }

    /// Depth in metres (`f·T/d`, 0 where the disparity is invalid) into `out`, reusing its memory.
    pub fn depth_into(&self, out: &mut Vec<f32>) {
        self.confident_depth_into(0.0, out);
    }

    /// [`Self::depth_into`], 0 also where the confidence is below `min_confidence` (see
    /// [`Self::valid_into`]).
    pub fn confident_depth_into(&self, min_confidence: f32, out: &mut Vec<f32>) {
        let h = self.header();
        let fb = h.focal_px * h.baseline_m;
        let confidence = self.confidence();
        out.clear();
        out.extend(self.disparity().iter().enumerate().map(|(i, &d)| {
            let sure = min_confidence <= 0.0 || confidence.is_some_and(|c| c[i] >= min_confidence);
            if d > 0.0 && sure {
                fb / d
            } else {
                0.0
            }
        }));
    }

    /// Depth in metres as a new vector.
    pub fn depth(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.disparity().len());
        self.depth_into(&mut out);
        out
    }

    /// Writes the map as a KITTI disparity PNG (uint16, value = disparity × 256, 0 = invalid).
    pub fn save_kitti_png(&self, path: impl AsRef<Path>) -> Result<(), SaveError> {
        save_kitti_disparity_png(path.as_ref(), self.disparity(), self.width(), self.height())
    }

    /// Writes a colourised preview PNG (near = warm, far = cool, invalid = black).
    pub fn save_colorized_png(&self, path: impl AsRef<Path>) -> Result<(), SaveError> {
        let max = self.header().max_disparity.max(1.0);
        let image = colorize_disparity(self.disparity(), self.width(), self.height(), max);
        graft_dataset::viz::save_png(path.as_ref(), &image).map_err(SaveError::from)
    }
}

/// Writes `disparity` (row-major) as a KITTI uint16 PNG (value = disparity × 256, 0 =
/// invalid).
pub fn save_kitti_disparity_png(
    path: &Path,
    disparity: &[f32],
    width: u32,
    height: u32,
) -> Result<(), SaveError> {
    graft_dataset::write_png16_values(path, disparity, width, height).map_err(SaveError::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colours_go_from_cool_to_warm() {
        let img = colorize_disparity(&[0.0, 1.0, f32::NAN, 200.0], 2, 2, 100.0);
        let (far, near) = (img.get_pixel(1, 0).0, img.get_pixel(1, 1).0);
        assert!(far[2] > far[0], "{far:?}");
        assert!(near[0] > near[2], "{near:?}");
        assert_eq!(img.get_pixel(0, 0).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(0, 1).0, [0, 0, 0]);
    }

    #[test]
    fn kitti_png_round_trips_at_1_over_256_px() {
        let dir = std::env::temp_dir().join(format!("graft-client-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("d.png");
        let disp = [0.0, 1.5, 37.123, 191.99];
        save_kitti_disparity_png(&path, &disp, 2, 2).unwrap();
        let back = image::open(&path).unwrap().into_luma16();
        for (raw, d) in back.pixels().zip(disp) {
            assert!((raw.0[0] as f32 / 256.0 - d).abs() <= 0.5 / 256.0, "{raw:?} vs {d}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
