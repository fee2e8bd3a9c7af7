//! A simulated sensor rig: `graft-sim` frames published through `graft-client` exactly as a
//! camera and LiDAR driver would publish them, from this process ([`SimRig`], or its own
//! thread: [`spawn_rig`]). Drives the demo, the end-to-end tests and the end-to-end bench.

use graft_client::schemas::{time::monotonic_ns, CameraId, LidarPoint, LidarScanHeader, PixelEncoding};
use graft_client::{
    CalibrationPublisher, CameraPublisher, ConnectError, GraftNode, LidarPublisher, PublishError,
};
use graft_sim::{Frame, SceneConfig, SimError, Simulator};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// One pre-rendered frame and the sparse scan the rig sends with it.
pub struct RigFrame {
    /// The rendered frame: the rectified pair, its calibration, the full scan and ground truth.
    pub frame: Frame,
    /// The LiDAR points sent (LiDAR frame): `points` random visible points of the full scan,
    /// or the whole scan.
    pub scan: Vec<LidarPoint>,
}

/// Renders `count` frames of `config` (frame indices 0..count) and keeps `points` LiDAR points
/// that land in the left image per frame (0 = the whole 64-beam scan).
pub fn render_frames(config: &SceneConfig, count: usize, points: usize) -> Result<Vec<RigFrame>, SimError> {
    let sim = Simulator::new(config.clone())?;
    Ok((0..count as u64)
        .map(|i| {
            let frame = sim.render(i);
            let scan =
                sparse_visible_points(&frame, points, config.seed ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15));
            RigFrame { frame, scan }
        })
        .collect())
}

/// `n` points of the frame's scan that land in its left image, uniformly at random.
pub fn sparse_visible_points(frame: &Frame, n: usize, seed: u64) -> Vec<LidarPoint> {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    graft_engine::projection::sample_visible_points(&frame.scan.points, &frame.calib, w, h, n, seed)
}

/// Why the rig could not publish.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// A publisher could not be created on the node.
    #[error(transparent)]
    Connect(#[from] ConnectError),
    /// Loaning or sending a sample failed.
    #[error(transparent)]
    Publish(#[from] PublishError),
}

/// The rig's publishers.
pub struct SimRig {
    left: CameraPublisher,
    right: CameraPublisher,
    lidar: LidarPublisher,
    calibration: CalibrationPublisher,
}

impl SimRig {
    /// Connects the rig's publishers for frames of up to `width × height`.
    pub fn connect(node: &GraftNode, width: u32, height: u32) -> Result<Self, RigError> {
        Ok(Self {
            left: CameraPublisher::builder(CameraId::Left).max_size(width, height).create(node)?,
            right: CameraPublisher::builder(CameraId::Right).max_size(width, height).create(node)?,
            lidar: LidarPublisher::builder().typical_points(4096).create(node)?,
            calibration: CalibrationPublisher::create(node)?,
        })
    }

    /// Publishes the calibration of `frame` (history 1: late subscribers still get it).
    pub fn publish_calibration(&self, frame: &Frame) -> Result<(), RigError> {
        Ok(self.calibration.publish(&frame.calib)?)
    }

    /// Publishes one capture as `frame_id`: LiDAR first, then left and right, each loaned in
    /// shared memory and written in place. `deadline_ns` 0 = graftd's budget applies.
    pub fn publish(&self, rig_frame: &RigFrame, frame_id: u64, deadline_ns: u64) -> Result<u64, RigError> {
        let stamp = monotonic_ns();
        let count = u32::try_from(rig_frame.scan.len()).unwrap_or(u32::MAX);
        self.lidar.publish(LidarScanHeader::new(frame_id, stamp, count), &rig_frame.scan)?;
        let frame = &rig_frame.frame;
        for (publisher, image) in [(&self.left, &frame.left), (&self.right, &frame.right)] {
            let mut loan = publisher.loan(PixelEncoding::Rgb8, frame.width(), frame.height())?;
            loan.pixels_mut().copy_from_slice(image.as_raw());
            loan.set_frame_id(frame_id);
            loan.set_stamp_ns(stamp);
            loan.set_deadline_ns(deadline_ns);
            loan.send()?;
        }
        Ok(stamp)
    }

    /// Re-sends the calibration sample to subscribers that connected since.
    pub fn update_connections(&self) {
        self.calibration.update_connections();
    }
}

/// End-point error of `disparity` against the frame's ground truth over valid pixels, and
/// the share of valid pixels off by more than 3 px (KITTI's D1-style outlier rate uses 3 px).
pub fn epe(disparity: &[f32], frame: &Frame) -> Option<(f64, f64)> {
    let truth = frame.truth.as_ref()?;
    let gt = truth.disparity.as_slice();
    if gt.len() != disparity.len() {
        return None;
    }
    let (mut sum, mut bad, mut n) = (0.0f64, 0usize, 0usize);
    for (&d, &g) in disparity.iter().zip(gt) {
        if g > 0.0 && g < 192.0 {
            let e = (d - g).abs() as f64;
            sum += e;
            bad += (e > 3.0) as usize;
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64, bad as f64 / n as f64 * 100.0))
}

/// Publishes `frames` (cycling through `scenes`) at `rate_hz` from its own thread (iceoryx2
/// ports stay on the thread that made them). Returns when done.
pub fn spawn_rig(
    shm_prefix: String,
    scenes: Arc<Vec<RigFrame>>,
    frames: u64,
    rate_hz: f64,
) -> JoinHandle<Result<(), RigError>> {
    std::thread::spawn(move || {
        let node = GraftNode::builder().shm_prefix(&shm_prefix).name("graft-harness-rig").create()?;
        let (w, h) = (scenes[0].frame.width(), scenes[0].frame.height());
        let rig = SimRig::connect(&node, w, h)?;
        rig.publish_calibration(&scenes[0].frame)?;
        std::thread::sleep(Duration::from_millis(100));
        let period = Duration::from_secs_f64(1.0 / rate_hz.max(0.1));
        let mut next = Instant::now();
        for id in 0..frames {
            rig.publish(&scenes[(id as usize) % scenes.len()], id, 0)?;
            next += period;
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
        Ok(())
    })
}
