//! A camera + LiDAR producer: publishes one KITTI frame (both images, a subsample of its
//! scan, its calibration) to graftd at a fixed rate, as a stereo and a LiDAR driver would.
//!
//! ```text
//! target/release/graftd run &
//! cargo run --release --example producer -- --kitti ../shared/data/kitti-object-sample --frame 000001
//! cargo run --release --example consumer        # in another terminal
//! ```

use anyhow::{Context, Result};
use clap::Parser;
use graft_client::schemas::time::monotonic_ns;
use graft_client::schemas::{CameraId, LidarScanHeader, PixelEncoding};
use graft_client::{CalibrationPublisher, CameraPublisher, GraftNode, LidarPublisher};
use graft_dataset::KittiDataset;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser)]
struct Args {
    /// A KITTI-layout folder (image_2, image_3, velodyne, calib).
    #[arg(long)]
    kitti: PathBuf,
    #[arg(long, default_value = "000001")]
    frame: String,
    /// Frames to publish (the same capture, new ids and stamps).
    #[arg(long, default_value_t = 10)]
    frames: u64,
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
    /// Every N-th point of the scan is sent (a sparse LiDAR; 1 sends the whole scan).
    #[arg(long, default_value_t = 400)]
    point_stride: usize,
    /// iceoryx2 domain; must match graftd's `service.shm_prefix`.
    #[arg(long)]
    shm_prefix: Option<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let capture = KittiDataset::open(&args.kitti)?.load(&args.frame).context("loading the KITTI frame")?;
    let (width, height) = (capture.width(), capture.height());
    let points: Vec<_> = capture.scan.points.iter().step_by(args.point_stride.max(1)).copied().collect();

    let mut node = GraftNode::builder().name("example-producer");
    if let Some(prefix) = &args.shm_prefix {
        node = node.shm_prefix(prefix);
    }
    let node = node.create()?;
    // Keep the calibration publisher for as long as the rig runs: its sample lives in the
    // publisher's memory, and a graftd that (re)connects later receives it from there.
    let calibration = CalibrationPublisher::create(&node)?;
    calibration.publish(&capture.calib)?;
    let left = CameraPublisher::builder(CameraId::Left).max_size(width, height).create(&node)?;
    let right = CameraPublisher::builder(CameraId::Right).max_size(width, height).create(&node)?;
    let lidar = LidarPublisher::builder().typical_points(points.len()).create(&node)?;
    println!("producer ready: {width}x{height}, {} LiDAR points per frame", points.len());

    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let start = Instant::now();
    for frame_id in 1..=args.frames {
        calibration.update_connections();
        // All three parts of one capture carry the same frame id and capture stamp.
        let stamp = monotonic_ns();
        lidar.publish(LidarScanHeader::new(frame_id, stamp, points.len() as u32), &points)?;
        for (camera, image) in [(&left, &capture.left), (&right, &capture.right)] {
            // Loan a sample in shared memory and write the image straight into it.
            let mut loan = camera.loan(PixelEncoding::Rgb8, width, height)?;
            loan.pixels_mut().copy_from_slice(image.as_raw());
            loan.set_frame_id(frame_id);
            loan.set_stamp_ns(stamp);
            loan.send()?;
        }
        std::thread::sleep((start + period * frame_id as u32).saturating_duration_since(Instant::now()));
    }
    println!("producer sent {} frames", args.frames);
    Ok(())
}
