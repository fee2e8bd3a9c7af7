//! `graft-ros2`: graft on a live ROS 2 graph. Subscribes to stereo_image_proc's topics (both
//! rectified images and camera_infos, a PointCloud2, `/tf_static`), feeds graftd over iceoryx2
//! and publishes each result, stamped with its left image's header, as a disparity, a depth
//! image, a confidence image, a point cloud and a status message. Pure-Rust ROS 2 (ros2-client
//! over RustDDS): no ROS installation on the machine.
//!
//! | module | what |
//! |---|---|
//! | [`cli`] | the flags and `--params FILE` |
//! | [`ros`] | topic names, QoS, subscriptions and publishers |
//! | [`pairing`] | left and right images waiting for their pair |
//! | [`rig`] | camera_info + tf into graft's calibration; raw images rectified |
//! | [`health`] | frames it could not use, `/diagnostics`, a dead graftd's clean-up |
//! | `main` | the loop: take, pair, send to graftd, publish its answers |

mod cli;
mod health;
mod pairing;
mod rig;
mod ros;

use cli::{with_params_file, Args, Sync};
use health::{remove_dead_nodes, ros_now_ns, DiagnosticArray, Health, Unusable, DIAGNOSTICS_PERIOD};
use pairing::{pair, stamp_ns, Waiting};
use rig::{rectify_pair, Rig};
use ros::{advertise, qos, subscribe, TF_QOS, TF_STATIC_QOS};

use anyhow::{Context as _, Result};
use clap::Parser;
use graft_bag::convert;
use graft_bag::msg::{CameraInfo, DisparityImage, Header, Image, PointCloud2, Status, TfMessage};
use graft_bag::read::Rectification;
use graft_client::schemas::{
    time::monotonic_ns, CameraFrameHeader, CameraId, LidarScanHeader, Limits, StereoCalibration,
};
use graft_client::{CalibrationPublisher, CameraPublisher, DisparitySubscriber, GraftNode, LidarPublisher};
use graft_harness::{GraftdCommand, Proc};
use ros2_client::{Context, NodeName, NodeOptions, Publisher, Subscription};
use std::collections::VecDeque;
use std::path::Path;
use std::time::{Duration, Instant};

/// Frames sent to graftd and not answered yet, at most (graftd answers in order; an older
/// frame still waiting when a newer result comes was superseded).
const MAX_IN_FLIGHT: usize = 8;

/// The ROS side's publishers.
struct Outputs {
    disparity: Publisher<DisparityImage>,
    depth: Publisher<Image>,
    confidence: Publisher<Image>,
    points2: Publisher<PointCloud2>,
    status: Publisher<Status>,
    diagnostics: Publisher<DiagnosticArray>,
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,rustdds=error,ros2_client=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse_from(with_params_file(std::env::args().collect())?);
    let (prefix, shm_prefix, limits) = connection(&args)?;

    // graftd first: the ROS side only starts once results can come back.
    let _graftd = match &args.graftd {
        Some(exe) => Some(start_graftd(exe, args.config.as_deref(), &prefix, shm_prefix.as_deref())?),
        None => None,
    };
    let mut builder = GraftNode::builder().prefix(&prefix).name("graft-ros2").limits(limits);
    if let Some(shm) = &shm_prefix {
        builder = builder.shm_prefix(shm);
    }
    let graft = builder.create().context("cannot create the iceoryx2 node")?;
    let results = DisparitySubscriber::builder().create(&graft)?;
    let (max_w, max_h) = (limits.max_width, limits.max_height);
    let left_cam = CameraPublisher::builder(CameraId::Left).max_size(max_w, max_h).create(&graft)?;
    let right_cam = CameraPublisher::builder(CameraId::Right).max_size(max_w, max_h).create(&graft)?;
    let lidar =
        LidarPublisher::builder().typical_points(200_000.min(limits.max_points as usize)).create(&graft)?;
    let calibration_out = CalibrationPublisher::create(&graft)?;

    let context = Context::with_options(ros2_client::ContextOptions::new().domain_id(args.domain_id))
        .map_err(|e| anyhow::anyhow!("DDS: {e:?}"))?;
    let mut node = context
        .new_node(
            NodeName::new(&args.namespace, &args.node_name)
                .map_err(|e| anyhow::anyhow!("node name: {e:?}"))?,
            NodeOptions::new().enable_rosout(false),
        )
        .map_err(|e| anyhow::anyhow!("ROS 2 node: {e:?}"))?;
    let t = &args.topics;
    let (inputs_qos, outputs_qos) = (
        qos(args.qos.input_reliability, args.qos.input_depth),
        qos(args.qos.output_reliability, args.qos.output_depth),
    );
    let left_sub: Subscription<Image> =
        subscribe(&mut node, &t.left_image, ("sensor_msgs", "Image"), inputs_qos.clone())?;
    let right_sub: Subscription<Image> =
        subscribe(&mut node, &t.right_image, ("sensor_msgs", "Image"), inputs_qos.clone())?;
    let left_info_sub: Subscription<CameraInfo> =
        subscribe(&mut node, &t.left_info, ("sensor_msgs", "CameraInfo"), inputs_qos.clone())?;
    let right_info_sub: Subscription<CameraInfo> =
        subscribe(&mut node, &t.right_info, ("sensor_msgs", "CameraInfo"), inputs_qos.clone())?;
    let points_sub: Subscription<PointCloud2> =
        subscribe(&mut node, &t.points, ("sensor_msgs", "PointCloud2"), inputs_qos.clone())?;
    let tf_static_sub: Subscription<TfMessage> =
        subscribe(&mut node, &t.tf_static, ("tf2_msgs", "TFMessage"), TF_STATIC_QOS)?;
    let tf_sub: Subscription<TfMessage> = subscribe(&mut node, &t.tf, ("tf2_msgs", "TFMessage"), TF_QOS)?;
    let out = Outputs {
        disparity: advertise(
            &mut node,
            &t.disparity,
            ("stereo_msgs", "DisparityImage"),
            outputs_qos.clone(),
        )?,
        depth: advertise(&mut node, &t.depth, ("sensor_msgs", "Image"), outputs_qos.clone())?,
        confidence: advertise(&mut node, &t.confidence, ("sensor_msgs", "Image"), outputs_qos.clone())?,
        points2: advertise(&mut node, &t.points2, ("sensor_msgs", "PointCloud2"), outputs_qos.clone())?,
        status: advertise(&mut node, &t.status, ("graft_msgs", "Status"), outputs_qos.clone())?,
        diagnostics: advertise(
            &mut node,
            &t.diagnostics,
            ("diagnostic_msgs", "DiagnosticArray"),
            outputs_qos,
        )?,
    };
    let disparity_service =
        graft_client::transport::open_disparity(graft.iceoryx2(), &graft.names().disparity())?;
    let mut health = Health::new();
    eprintln!("graft-ros2 ready: node {}{} on ROS domain {}", args.namespace, args.node_name, args.domain_id);

    let rectify = match args.rectify {
        Rectification::On => true,
        Rectification::Off => false,
        Rectification::Auto => t.left_image.rsplit('/').next() == Some("image_raw"),
    };
    if rectify {
        eprintln!("rectifying {} and {} with their camera_info", t.left_image, t.right_image);
    }
    let slop_ns = match args.sync {
        Sync::Exact => 0,
        Sync::Approximate => (args.slop_ms.max(0.0) * 1e6) as u64,
    };
    let lidar_tolerance_ns = (args.lidar_tolerance_ms.max(0.0) * 1e6) as u64;
    let queue = args.queue_size.max(1);
    let (mut lefts, mut rights): (Waiting, Waiting) = (VecDeque::new(), VecDeque::new());
    let mut scans: VecDeque<(u64, Vec<graft_client::schemas::LidarPoint>)> = VecDeque::new();
    let mut rig = Rig::default();
    let mut unusable = Unusable::default();
    // Frames sent to graftd and not answered yet: id, the left image's header and pixels
    // (points2's colours), sent when; graftd answers in order, so a few are enough.
    let mut sent: VecDeque<(u64, Header, convert::CameraImage, Instant)> = VecDeque::new();
    let mut next_id = 0u64;
    let (mut frames_in, mut frames_out, mut unguided) = (0u64, 0u64, 0u64);
    let started = Instant::now();
    let take_err = |topic: &str, e: &dyn std::fmt::Debug| format!("{topic}: undecodable message ({e:?})");

    loop {
        if graft.iceoryx2().wait(Duration::ZERO).is_err() {
            break; // SIGINT or SIGTERM
        }
        let mut busy = false;
        loop {
            match left_info_sub.take() {
                Ok(Some((info, _))) => rig.set_info(CameraId::Left, info),
                Ok(None) => break,
                Err(e) => unusable.count(take_err(&t.left_info, &e)),
            }
        }
        loop {
            match right_info_sub.take() {
                Ok(Some((info, _))) => rig.set_info(CameraId::Right, info),
                Ok(None) => break,
                Err(e) => unusable.count(take_err(&t.right_info, &e)),
            }
        }
        for (sub, topic) in [(&tf_static_sub, &t.tf_static), (&tf_sub, &t.tf)] {
            loop {
                match sub.take() {
                    Ok(Some((tf, _))) => {
                        for new in tf.transforms {
                            rig.transforms.retain(|old| old.child_frame_id != new.child_frame_id);
                            rig.transforms.push(new);
                        }
                        rig.changed = true;
                    }
                    Ok(None) => break,
                    Err(e) => unusable.count(take_err(topic, &e)),
                }
            }
        }
        loop {
            match points_sub.take() {
                Ok(Some((cloud, _))) => {
                    busy = true;
                    if rig.lidar_frame.as_deref() != Some(cloud.header.frame_id.as_str()) {
                        rig.lidar_frame = Some(cloud.header.frame_id.clone());
                        rig.changed = true;
                    }
                    match convert::lidar_points(&cloud) {
                        Ok((points, _)) if points.len() <= limits.max_points as usize => {
                            scans.push_back((stamp_ns(&cloud.header), points));
                            while scans.len() > queue {
                                scans.pop_front();
                            }
                        }
                        Ok((points, _)) => unusable.count(format!(
                            "{}: {} points, over the limit {}",
                            t.points,
                            points.len(),
                            limits.max_points
                        )),
                        Err(e) => unusable.count(format!("{}: {e}", t.points)),
                    }
                }
                Ok(None) => break,
                Err(e) => unusable.count(take_err(&t.points, &e)),
            }
        }
        for (sub, waiting, topic) in
            [(&left_sub, &mut lefts, &t.left_image), (&right_sub, &mut rights, &t.right_image)]
        {
            loop {
                match sub.take() {
                    Ok(Some((img, _))) => {
                        busy = true;
                        match convert::camera_image(&img) {
                            Ok(c) if c.width <= max_w && c.height <= max_h => {
                                waiting.push_back((stamp_ns(&img.header), img.header, c));
                                while waiting.len() > queue {
                                    waiting.pop_front();
                                }
                            }
                            Ok(c) => unusable.count(format!(
                                "{topic}: {}x{}, over the limit {max_w}x{max_h}",
                                c.width, c.height
                            )),
                            Err(e) => unusable.count(format!("{topic}: {e}")),
                        }
                    }
                    Ok(None) => break,
                    Err(e) => unusable.count(take_err(topic, &e)),
                }
            }
        }
        if let Some(c) = rig.update(args.camera_frame) {
            eprintln!("calibration: f {:.3} px, baseline {:.4} m", c.focal_px(), c.baseline_m());
            if let Err(e) = calibration_out.publish(c) {
                unusable.count(format!("calibration refused by graft-client: {e}"));
            }
            if let Some(path) = &args.calibration_out {
                std::fs::write(path, c.to_kitti_object_string_exact())
                    .with_context(|| format!("--calibration-out {}", path.display()))?;
            }
        }
        if let Some((header, l, r)) = pair(&mut lefts, &mut rights, slop_ns) {
            busy = true;
            frames_in += 1;
            health.pairs += 1;
            let rectified = if rectify { rectify_pair(&mut rig, l, r) } else { Ok((l, r)) };
            let (l, r) = match rectified {
                Ok(pair) => pair,
                Err(reason) => {
                    unusable.count(reason);
                    continue;
                }
            };
            if rig.calibration.is_none() {
                unusable.count("image pair before both camera_infos (dropped)".into());
            } else {
                let stamp = stamp_ns(&header);
                let scan = scans
                    .iter()
                    .filter(|(s, _)| s.abs_diff(stamp) <= lidar_tolerance_ns)
                    .min_by_key(|(s, _)| s.abs_diff(stamp));
                let id = next_id;
                next_id += 1;
                let now = monotonic_ns();
                let publish = || -> Result<(), graft_client::PublishError> {
                    if let Some((_, points)) = scan {
                        lidar.publish(LidarScanHeader::new(id, now, points.len() as u32), points)?;
                    }
                    for (publisher, img) in [(&left_cam, &l), (&right_cam, &r)] {
                        let (camera, encoding) = (publisher.camera(), img.encoding);
                        let header =
                            CameraFrameHeader::packed(camera, encoding, img.width, img.height, id, now);
                        publisher.publish(header, &img.pixels)?;
                    }
                    Ok(())
                };
                match publish() {
                    Ok(()) => {
                        unguided += u64::from(scan.is_none());
                        health.unguided += u64::from(scan.is_none());
                        sent.push_back((id, header, l, Instant::now()));
                        while sent.len() > MAX_IN_FLIGHT {
                            sent.pop_front();
                            unusable.count("no result from graftd while newer frames were sent".into());
                        }
                    }
                    Err(e) => unusable.count(format!("graftd refused the frame: {e}")),
                }
            }
        }
        while let Some(result) = results.try_receive()? {
            busy = true;
            let h = result.header();
            // graftd answers in order; an older frame still waiting was superseded.
            while sent.front().is_some_and(|(id, ..)| *id < h.frame_id) {
                sent.pop_front();
                unusable.count("superseded by a newer frame in graftd".into());
            }
            if sent.front().is_none_or(|(id, ..)| *id != h.frame_id) {
                continue; // not one of this node's frames
            }
            let Some((_, ros, left, at)) = sent.pop_front() else { continue };
            let latency_us = at.elapsed().as_micros().min(u32::MAX as u128) as u32;
            let frame = Answered { ros, left: &left, latency_us };
            publish_result(&out, &result, frame, rig.calibration.as_ref(), args.points_stride);
            frames_out += 1;
            health.results += 1;
            health.iterations.push(h.iterations);
            health.deadline_missed += u64::from(!h.deadline_held());
            health.last_result = Some(Instant::now());
            health.registration = h.registration;
        }
        if health.since.elapsed() >= DIAGNOSTICS_PERIOD {
            use iceoryx2::prelude::PortFactory;
            // A graftd that was killed still counts as a publisher until its node's stale
            // resources are removed, which is every living peer's job in iceoryx2.
            remove_dead_nodes(graft.iceoryx2().config());
            let running = disparity_service.dynamic_config().number_of_publishers() > 0;
            // A graftd that restarted gets the calibration again (the history sample).
            calibration_out.update_connections();
            let status = health.report(running, &rig, &unusable);
            let header = convert::header(ros_now_ns(), "");
            if let Err(e) = out.diagnostics.publish(DiagnosticArray { header, status: vec![status] }) {
                tracing::warn!("publishing /diagnostics: {e:?}");
            }
        }
        if args.max_results > 0 && frames_out >= args.max_results {
            break;
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    eprintln!(
        "graft-ros2 summary: {frames_in} image pairs in, {frames_out} results out ({unguided} without a LiDAR scan) in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    for (reason, n) in &unusable.0 {
        eprintln!("  {n}: {reason}");
    }
    Ok(())
}

/// What the node kept of an answered frame.
struct Answered<'a> {
    /// The left image's header: every output carries it.
    ros: Header,
    /// The left image (points2's colours).
    left: &'a convert::CameraImage,
    /// From sending the frame to graftd to its result.
    latency_us: u32,
}

/// One result onto the ROS graph, every message with the left image's header.
fn publish_result(
    out: &Outputs,
    result: &graft_client::DisparityResult,
    frame: Answered<'_>,
    calib: Option<&StereoCalibration>,
    stride: u32,
) {
    let Answered { ros, left, latency_us } = frame;
    let h = result.header();
    let d = result.disparity();
    let log = |topic: &str, e: &dyn std::fmt::Debug| tracing::warn!("publishing {topic}: {e:?}");
    if let Err(e) = out.disparity.publish(convert::disparity_image(ros.clone(), h, d)) {
        log("disparity", &e);
    }
    if let Err(e) = out.depth.publish(convert::depth_image(ros.clone(), h, d)) {
        log("depth", &e);
    }
    if let Some(c) = result.confidence() {
        if let Err(e) = out.confidence.publish(convert::confidence_image(ros.clone(), h, c)) {
            log("confidence", &e);
        }
    }
    if let Some(calib) = calib {
        let extras = convert::PointExtras { stride, left: Some(left), confidence: result.confidence() };
        let cloud = convert::disparity_points_with(ros.clone(), h, d, calib, &extras);
        if let Err(e) = out.points2.publish(cloud) {
            log("points2", &e);
        }
    }
    if let Err(e) = out.status.publish(convert::status(ros, h, latency_us)) {
        log("status", &e);
    }
}

/// The iceoryx2 prefixes and limits: the flags, else the --config's, else graft's defaults.
fn connection(args: &Args) -> Result<(String, Option<String>, Limits)> {
    let (mut prefix, mut shm) = (args.prefix.clone(), args.shm_prefix.clone());
    let mut limits = Limits::DEFAULT;
    if let Some(config) = &args.config {
        let text =
            std::fs::read_to_string(config).with_context(|| format!("cannot read {}", config.display()))?;
        let value: toml::Table =
            toml::from_str(&text).with_context(|| format!("{} is not TOML", config.display()))?;
        let service = value.get("service");
        let field =
            |name: &str| service.and_then(|s| s.get(name)).and_then(|v| v.as_str()).map(str::to_string);
        prefix = prefix.or_else(|| field("prefix"));
        shm = shm.or_else(|| field("shm_prefix"));
        let limit = |name: &str, default: u32| {
            value
                .get("limits")
                .and_then(|l| l.get(name))
                .and_then(|v| v.as_integer())
                .map_or(Ok(default), |n| {
                    u32::try_from(n).with_context(|| format!("{}: limits.{name} = {n}", config.display()))
                })
        };
        let d = Limits::DEFAULT;
        limits = Limits {
            max_width: limit("max_width", d.max_width)?,
            max_height: limit("max_height", d.max_height)?,
            max_points: limit("max_points", d.max_points)?,
        };
    }
    Ok((prefix.unwrap_or_else(|| "graft".into()), shm, limits))
}

/// `graftd run` of `exe`, ready; stopped (SIGINT, then SIGKILL after 10 s) when dropped.
fn start_graftd(exe: &Path, config: Option<&Path>, prefix: &str, shm: Option<&str>) -> Result<Proc> {
    let mut cmd = GraftdCommand::new().exe(exe).args(["--prefix", prefix]);
    if let Some(config) = config {
        cmd = cmd.config(config);
    }
    if let Some(shm) = shm {
        cmd = cmd.args(["--shm-prefix", shm]);
    }
    let graftd = cmd.ready_timeout(Duration::from_secs(120)).start()?;
    Ok(graftd.stop_on_drop(Duration::from_secs(10)))
}
