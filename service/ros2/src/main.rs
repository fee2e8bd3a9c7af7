//! `graft-ros2`: graft on a live ROS 2 graph. Subscribes to stereo_image_proc's topics (both
//! rectified images and camera_infos, a PointCloud2, `/tf_static`), feeds graftd over iceoryx2
//! and publishes each result, stamped with its left image's header, as a disparity, a depth
//! image, a confidence image, a point cloud and a status message. Pure-Rust ROS 2 (ros2-client
//! over RustDDS): no ROS installation on the machine.

use anyhow::{Context as _, Result};
use clap::Parser;
use graft_bag::convert::{self, CameraFrame};
use graft_bag::msg::{
    CameraInfo, DisparityImage, Header, Image, PointCloud2, Status, TfMessage, TransformStamped,
};
use graft_bag::read::Rectification;
use graft_bag::rectify::RectifyMap;
use graft_client::schemas::{time::monotonic_ns, CameraId, LidarScanHeader, Limits, StereoCalibration};
use graft_client::{CalibrationPublisher, CameraPublisher, DisparitySubscriber, GraftNode, LidarPublisher};
use graft_harness::{GraftdCommand, Proc};
use ros2_client::{
    qos::{Durability, History, WhenFull},
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile, Subscription,
};
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Parser)]
// A flag given twice keeps its last value (a --params file's, then the command line's).
#[command(args_override_self = true)]
#[command(
    name = "graft-ros2",
    version,
    about = "graft on a live ROS 2 graph (stereo_image_proc's topics in, disparity, depth, confidence, points and status out)"
)]
struct Args {
    /// Start this graftd (`graftd run`) and stop it on exit; without it the node attaches to a
    /// running graftd.
    #[arg(long)]
    graftd: Option<PathBuf>,
    /// graftd's config file: passed to a started graftd, and its `[service]` prefixes and
    /// `[limits]` are the node's too.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Service name prefix (graftd's `service.prefix`) [default: graft, or the --config's].
    #[arg(long)]
    prefix: Option<String>,
    /// iceoryx2 domain (graftd's `service.shm_prefix`) [default: the --config's].
    #[arg(long)]
    shm_prefix: Option<String>,
    /// The ROS 2 node's name.
    #[arg(long, default_value = "graft")]
    node_name: String,
    /// The ROS 2 node's namespace: relative topic names resolve under it.
    #[arg(long, default_value = "/")]
    namespace: String,
    /// The ROS 2 domain id (`ROS_DOMAIN_ID`).
    #[arg(long, default_value_t = 0)]
    domain_id: u16,
    #[command(flatten)]
    topics: Topics,
    #[command(flatten)]
    qos: QosFlags,
    /// How left and right images pair: `exact` stamps, or `approximate` (within --slop-ms),
    /// as stereo_image_proc's `approximate_sync`.
    #[arg(long, value_enum, default_value_t = Sync::Exact)]
    sync: Sync,
    /// The largest stamp difference of an approximate pair.
    #[arg(long, default_value_t = 10.0)]
    slop_ms: f64,
    /// A LiDAR scan guides the pair whose stamp is within this of its own.
    #[arg(long, default_value_t = 60.0)]
    lidar_tolerance_ms: f64,
    /// Images kept per camera while waiting for their pair (the oldest goes first).
    #[arg(long, default_value_t = 5)]
    queue_size: usize,
    /// Rectify the images with their camera_info (D, K, R, P) as stereo_image_proc does:
    /// `auto` when the left topic is an `image_raw`.
    #[arg(long, value_enum, default_value_t = Rectification::Auto)]
    rectify: Rectification,
    /// How camera_info and tf are read (see graft-bag replay --camera-frame).
    #[arg(long, value_enum, default_value_t = CameraFrame::Optical)]
    camera_frame: CameraFrame,
    /// Back-project every N-th pixel of every N-th row into `points2`.
    #[arg(long, default_value_t = 4)]
    points_stride: u32,
    /// Write each calibration the node derives from camera_info and tf (and sends to graftd)
    /// to this file, KITTI object layout (what `graftd infer --calib` reads).
    #[arg(long)]
    calibration_out: Option<PathBuf>,
    /// A TOML file of flags (`left_image = "cam/left/image_raw"`, `slop_ms = 5`, ...), read
    /// in place: the flags after it win.
    #[arg(long, value_name = "FILE")]
    params: Option<PathBuf>,
    /// Stop after this many results (0: run until SIGINT or SIGTERM).
    #[arg(long, default_value_t = 0)]
    max_results: u64,
}

/// The QoS of the node's subscriptions (not `/tf_static`, always latched) and publications.
#[derive(clap::Args, Clone, Debug)]
struct QosFlags {
    /// Subscriptions' reliability (a best-effort one also takes a reliable publisher's).
    #[arg(long, value_enum, default_value_t = Reliability::BestEffort)]
    input_reliability: Reliability,
    /// Subscriptions' history depth (keep last N).
    #[arg(long, default_value_t = 5)]
    input_depth: usize,
    /// Publications' reliability.
    #[arg(long, value_enum, default_value_t = Reliability::Reliable)]
    output_reliability: Reliability,
    /// Publications' history depth (keep last N).
    #[arg(long, default_value_t = 5)]
    output_depth: usize,
}

/// Every topic the node uses, remappable (relative names resolve under --namespace).
#[derive(clap::Args, Clone, Debug)]
struct Topics {
    /// sensor_msgs/Image (rgb8, bgr8, mono8), rectified.
    #[arg(long, default_value = "left/image_rect")]
    left_image: String,
    /// sensor_msgs/Image, rectified.
    #[arg(long, default_value = "right/image_rect")]
    right_image: String,
    /// sensor_msgs/CameraInfo of the left camera.
    #[arg(long, default_value = "left/camera_info")]
    left_info: String,
    /// sensor_msgs/CameraInfo of the right camera.
    #[arg(long, default_value = "right/camera_info")]
    right_info: String,
    /// sensor_msgs/PointCloud2 with float32 x, y, z.
    #[arg(long, default_value = "points")]
    points: String,
    /// tf2_msgs/TFMessage: the LiDAR to camera transform.
    #[arg(long, default_value = "/tf_static")]
    tf_static: String,
    /// tf2_msgs/TFMessage: transforms that move (a LiDAR not rigidly mounted); the newest of
    /// each applies from the next frame on.
    #[arg(long, default_value = "/tf")]
    tf: String,
    /// Out: stereo_msgs/DisparityImage.
    #[arg(long, default_value = "disparity")]
    disparity: String,
    /// Out: sensor_msgs/Image 32FC1, metres, NaN where invalid (REP 118).
    #[arg(long, default_value = "depth")]
    depth: String,
    /// Out: sensor_msgs/Image 32FC1, P(|error| <= 1 px) per pixel, when graftd sends one.
    #[arg(long, default_value = "confidence")]
    confidence: String,
    /// Out: sensor_msgs/PointCloud2 (x, y, z in the left camera's frame).
    #[arg(long, default_value = "points2")]
    points2: String,
    /// Out: graft_msgs/Status (iterations, flags, stage timings, latency).
    #[arg(long, default_value = "status")]
    status: String,
    /// Out: diagnostic_msgs/DiagnosticArray once a second (rates, iterations, deadline misses,
    /// drops by reason, whether graftd runs).
    #[arg(long, default_value = "/diagnostics")]
    diagnostics: String,
}

/// A topic name resolved against the node's namespace (a relative name lands under it), as an
/// absolute name split the way ros2-client takes it: `/a/b/c` → namespace `/a/b`, base `c`.
/// Resolved here because ros2-client 0.12 joins a relative name to the root namespace as
/// `rt//name`, which no ROS 2 peer matches.
fn ros_name(topic: &str, namespace: &str) -> Result<Name> {
    let full = if topic.starts_with('/') {
        topic.to_string()
    } else {
        format!("{}/{topic}", namespace.trim_end_matches('/'))
    };
    let (namespace, base) = match full.rsplit_once('/') {
        Some(("", base)) => ("/", base),
        Some((namespace, base)) => (namespace, base),
        None => ("/", full.as_str()),
    };
    Name::new(namespace, base).map_err(|e| anyhow::anyhow!("`{topic}` is not a ROS 2 topic name: {e:?}"))
}

/// Frames sent to graftd and not answered yet, at most (graftd answers in order; an older
/// frame still waiting when a newer result comes was superseded).
const MAX_IN_FLIGHT: usize = 8;

/// How the two cameras' images pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Sync {
    /// Equal stamps (hardware-triggered cameras).
    Exact,
    /// The newest pair within the slop.
    Approximate,
}

/// A QoS reliability, as the flags name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Reliability {
    /// Drop what does not arrive (rclcpp's `SensorDataQoS`).
    BestEffort,
    /// Resend until acknowledged (rclcpp's default).
    Reliable,
}

/// A volatile keep-last QoS of `reliability` and `depth`.
fn qos(reliability: Reliability, depth: usize) -> QosProfile {
    let base = QosProfile::subscription_default().durability(Durability::Volatile);
    let base = match reliability {
        Reliability::BestEffort => base.reliability_best_effort(),
        Reliability::Reliable => base.reliability_reliable(WhenFull::DEFAULT),
    };
    base.history(History::KeepLast { depth: depth.max(1) })
}
/// `/tf`: reliable, volatile, a deep history (as tf2's broadcaster and listener use it).
const TF_QOS: QosProfile = QosProfile::subscription_default()
    .reliability_reliable(WhenFull::DEFAULT)
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 100 });
/// `/tf_static`: latched (transient local, reliable), as tf2's static broadcaster writes it.
const TF_STATIC_QOS: QosProfile = QosProfile::subscription_default()
    .reliability_reliable(WhenFull::DEFAULT)
    .durability(Durability::TransientLocal)
    .history(History::KeepLast { depth: 100 });

fn subscribe<M: 'static>(
    node: &mut Node,
    topic: &str,
    kind: (&str, &str),
    qos: QosProfile,
) -> Result<Subscription<M>> {
    let t = node
        .create_topic(&ros_name(topic, node.namespace())?, MessageTypeName::new(kind.0, kind.1), &qos)
        .map_err(|e| anyhow::anyhow!("topic {topic}: {e:?}"))?;
    node.create_subscription(&t, Some(qos)).map_err(|e| anyhow::anyhow!("subscribing to {topic}: {e:?}"))
}

fn advertise<M: serde::Serialize>(
    node: &mut Node,
    topic: &str,
    kind: (&str, &str),
    qos: QosProfile,
) -> Result<Publisher<M>> {
    let t = node
        .create_topic(&ros_name(topic, node.namespace())?, MessageTypeName::new(kind.0, kind.1), &qos)
        .map_err(|e| anyhow::anyhow!("topic {topic}: {e:?}"))?;
    node.create_publisher(&t, Some(qos)).map_err(|e| anyhow::anyhow!("publishing {topic}: {e:?}"))
}

/// Frames the node could not use, by reason (logged once per reason, counted always).
#[derive(Default)]
struct Unusable(BTreeMap<String, u64>);

impl Unusable {
    fn count(&mut self, reason: String) {
        let n = self.0.entry(reason.clone()).or_insert(0);
        if *n == 0 {
            tracing::warn!("{reason} (counted from now on; the summary has the totals)");
        }
        *n += 1;
    }
}

/// One camera's images waiting for their pair: (stamp, header, image), oldest first.
type Waiting = VecDeque<(u64, Header, convert::CameraImage)>;

/// The newest left image with a right one within `slop_ns`; both queues lose it and
/// everything older.
fn pair(
    left: &mut Waiting,
    right: &mut Waiting,
    slop_ns: u64,
) -> Option<(Header, convert::CameraImage, convert::CameraImage)> {
    let (li, ri) = left.iter().enumerate().rev().find_map(|(li, (stamp, _, _))| {
        right.iter().position(|(r, _, _)| r.abs_diff(*stamp) <= slop_ns).map(|ri| (li, ri))
    })?;
    let (_, header, l) = left.drain(..=li).next_back()?;
    let (_, _, r) = right.drain(..=ri).next_back()?;
    Some((header, l, r))
}

fn stamp_ns(h: &Header) -> u64 {
    h.stamp.as_ns()
}

/// The camera_infos and transforms seen so far, and the calibration made from them.
#[derive(Default)]
struct Rig {
    left: Option<CameraInfo>,
    right: Option<CameraInfo>,
    transforms: Vec<TransformStamped>,
    lidar_frame: Option<String>,
    changed: bool,
    calibration: Option<StereoCalibration>,
    /// The rectification maps and the camera_infos they were built from (raw images only).
    maps: Option<((CameraInfo, CameraInfo), (RectifyMap, RectifyMap))>,
}

impl Rig {
    fn set_info(slot: &mut Option<CameraInfo>, info: CameraInfo, changed: &mut bool) {
        // Everything but the header: the calibration and the rectification maps depend on it.
        let same = slot
            .as_ref()
            .is_some_and(|old| CameraInfo { header: info.header.clone(), ..old.clone() } == info);
        if !same {
            *changed = true;
        }
        *slot = Some(info);
    }

    /// Both cameras' rectification maps for the camera_infos at hand, rebuilt when one changed.
    fn maps(&mut self) -> Result<&(RectifyMap, RectifyMap), String> {
        let (Some(left), Some(right)) = (&self.left, &self.right) else {
            return Err("raw image pair before both camera_infos (dropped)".into());
        };
        let key = (left.clone(), right.clone());
        let stale = self.maps.as_ref().is_none_or(|(k, _)| {
            let strip = |i: &CameraInfo| CameraInfo { header: Header::default(), ..i.clone() };
            (strip(&k.0), strip(&k.1)) != (strip(&key.0), strip(&key.1))
        });
        if stale {
            let l = RectifyMap::new(left).map_err(|e| format!("left camera_info cannot rectify: {e}"))?;
            let r = RectifyMap::new(right).map_err(|e| format!("right camera_info cannot rectify: {e}"))?;
            self.maps = Some((key, (l, r)));
        }
        Ok(&self.maps.as_ref().expect("built above").1)
    }

    /// The calibration when something it depends on changed and it can be made; logs why not.
    fn update(&mut self, frame: CameraFrame) -> Option<&StereoCalibration> {
        if !std::mem::take(&mut self.changed) {
            return None;
        }
        let (Some(left), Some(right)) = (&self.left, &self.right) else { return None };
        let camera = left.header.frame_id.clone();
        let lidar_to_camera = match &self.lidar_frame {
            Some(lidar) => match convert::lookup_transform(&self.transforms, lidar, &camera) {
                Ok(iso) => iso,
                Err(e) => {
                    tracing::warn!("no LiDAR transform yet ({e}); frames run unguided until it comes");
                    self.changed = !self.transforms.is_empty() || self.changed;
                    nalgebra::Isometry3::identity()
                }
            },
            None => nalgebra::Isometry3::identity(),
        };
        match convert::calibration_from_ros(left, right, &lidar_to_camera, frame) {
            Ok(c) if self.calibration.as_ref() == Some(&c) => None,
            Ok(c) => {
                if self.calibration.as_ref().is_some_and(|old| old.baseline_m() != c.baseline_m()) {
                    tracing::warn!(
                        "camera_info changed: baseline {:.4} m from the next frame",
                        c.baseline_m()
                    );
                }
                self.calibration = Some(c);
                self.calibration.as_ref()
            }
            Err(e) => {
                tracing::warn!("cannot make a calibration from camera_info and tf: {e}");
                None
            }
        }
    }
}

/// `diagnostic_msgs/KeyValue`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct KeyValue {
    key: String,
    value: String,
}

/// `diagnostic_msgs/DiagnosticStatus` (`level`: OK 0, WARN 1, ERROR 2, STALE 3).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct DiagnosticStatus {
    level: u8,
    name: String,
    message: String,
    hardware_id: String,
    values: Vec<KeyValue>,
}

/// `diagnostic_msgs/DiagnosticArray`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct DiagnosticArray {
    header: Header,
    status: Vec<DiagnosticStatus>,
}

/// How often `/diagnostics` is published.
const DIAGNOSTICS_PERIOD: Duration = Duration::from_secs(1);

/// What happened since the last `/diagnostics` message.
struct Health {
    since: Instant,
    pairs: u64,
    results: u64,
    /// Iterations of each result (capacity kept from one period to the next).
    iterations: Vec<u32>,
    deadline_missed: u64,
    unguided: u64,
    dropped_before: u64,
    last_result: Option<Instant>,
}

impl Health {
    fn new() -> Self {
        Self {
            since: Instant::now(),
            pairs: 0,
            results: 0,
            iterations: Vec::with_capacity(64),
            deadline_missed: 0,
            unguided: 0,
            dropped_before: 0,
            last_result: None,
        }
    }

    /// The period's DiagnosticStatus, then a fresh period. `graftd_running`: a graftd
    /// publishes results on the prefix.
    fn report(&mut self, graftd_running: bool, rig: &Rig, unusable: &Unusable) -> DiagnosticStatus {
        let seconds = self.since.elapsed().as_secs_f64().max(1e-3);
        self.iterations.sort_unstable();
        let p50 = self.iterations.get(self.iterations.len() / 2).map_or("-".to_string(), |i| i.to_string());
        let dropped: u64 = unusable.0.values().sum();
        let new_drops = dropped - self.dropped_before;
        let (level, message) = if !graftd_running {
            (2, "graftd is not running: no results".to_string())
        } else if rig.calibration.is_none() {
            (1, "waiting for both camera_infos".to_string())
        } else if self.pairs > 0 && self.results == 0 {
            (1, "image pairs in, no results out".to_string())
        } else if self.deadline_missed > 0 || new_drops > 0 {
            (1, format!("{} deadline misses, {new_drops} frames dropped", self.deadline_missed))
        } else {
            (0, "ok".to_string())
        };
        let kv = |key: &str, value: String| KeyValue { key: key.into(), value };
        let mut values = vec![
            kv("image pairs per s", format!("{:.2}", self.pairs as f64 / seconds)),
            kv("results per s", format!("{:.2}", self.results as f64 / seconds)),
            kv("iterations p50", p50),
            kv("deadline misses", self.deadline_missed.to_string()),
            kv("unguided (no LiDAR scan)", self.unguided.to_string()),
            kv("graftd", if graftd_running { "running" } else { "not running" }.into()),
            kv(
                "last result age s",
                self.last_result.map_or("-".to_string(), |t| format!("{:.2}", t.elapsed().as_secs_f64())),
            ),
            kv(
                "calibration",
                rig.calibration.as_ref().map_or("none yet".to_string(), |c| {
                    format!("f {:.3} px, baseline {:.4} m", c.focal_px(), c.baseline_m())
                }),
            ),
        ];
        values.extend(unusable.0.iter().map(|(reason, n)| kv(&format!("dropped: {reason}"), n.to_string())));
        self.since = Instant::now();
        (self.pairs, self.results, self.deadline_missed, self.unguided) = (0, 0, 0, 0);
        self.iterations.clear();
        self.dropped_before = dropped;
        DiagnosticStatus {
            level,
            name: "graft-ros2: stereo depth".into(),
            message,
            hardware_id: "graftd".into(),
            values,
        }
    }
}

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
                Ok(Some((info, _))) => Rig::set_info(&mut rig.left, info, &mut rig.changed),
                Ok(None) => break,
                Err(e) => unusable.count(take_err(&t.left_info, &e)),
            }
        }
        loop {
            match right_info_sub.take() {
                Ok(Some((info, _))) => Rig::set_info(&mut rig.right, info, &mut rig.changed),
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
                        let mut loan = publisher.loan(img.encoding, img.width, img.height)?;
                        loan.pixels_mut().copy_from_slice(&img.pixels);
                        loan.set_frame_id(id);
                        loan.set_stamp_ns(now);
                        loan.send()?;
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

/// Both raw images rectified with their camera_info's maps (stereo_image_proc's job for
/// `image_raw`; graft-bag's maps, checked against OpenCV there).
fn rectify_pair(
    rig: &mut Rig,
    l: convert::CameraImage,
    r: convert::CameraImage,
) -> Result<(convert::CameraImage, convert::CameraImage), String> {
    let (left_map, right_map) = rig.maps()?;
    let mut out = [l.clone_header(), r.clone_header()];
    for ((raw, map), out) in [(&l, left_map), (&r, right_map)].into_iter().zip(&mut out) {
        if (raw.width, raw.height) != (map.width, map.height) {
            return Err(format!(
                "a raw image of {}x{} with a camera_info of {}x{} (dropped)",
                raw.width, raw.height, map.width, map.height
            ));
        }
        map.remap(raw, out);
    }
    let [l, r] = out;
    Ok((l, r))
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

/// Removes the stale resources of the domain's dead iceoryx2 nodes (a killed graftd's).
fn remove_dead_nodes(config: &iceoryx2::config::Config) {
    use iceoryx2::prelude::{ipc, CallbackProgression, Node as IoxNode, NodeState};
    let mut dead = Vec::new();
    let listed = IoxNode::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::debug!("listing the iceoryx2 nodes: {e:?}");
    }
    for view in dead {
        if let Err(e) = view.blocking_remove_stale_resources(Duration::from_millis(100)) {
            tracing::warn!("removing a dead iceoryx2 node's resources: {e:?}");
        } else {
            tracing::warn!("a dead peer's iceoryx2 resources were removed (graftd killed?)");
        }
    }
}

/// Wall-clock time (ROS stamps diagnostics with the system clock).
fn ros_now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// The command line with a `--params FILE` (TOML: each key a flag's name, e.g.
/// `left_image = "cam/left/image_raw"` or `slop-ms = 5`) expanded in place of it: the flags
/// after it on the command line win (clap keeps a repeated flag's last value).
fn with_params_file(argv: Vec<String>) -> Result<Vec<String>> {
    let Some(at) = argv.iter().position(|a| a == "--params" || a.starts_with("--params=")) else {
        return Ok(argv);
    };
    let (path, taken) = match argv[at].strip_prefix("--params=") {
        Some(path) => (path.to_string(), 1),
        None => (argv.get(at + 1).cloned().context("--params needs a file")?, 2),
    };
    let text = std::fs::read_to_string(&path).with_context(|| format!("--params {path}"))?;
    let table: toml::Table = toml::from_str(&text).with_context(|| format!("--params {path} is not TOML"))?;
    let mut flags = Vec::new();
    for (key, value) in table {
        let value = match value {
            toml::Value::String(s) => s,
            toml::Value::Integer(n) => n.to_string(),
            toml::Value::Float(x) => x.to_string(),
            toml::Value::Boolean(b) => b.to_string(),
            other => anyhow::bail!("--params {path}: `{key}` = {other} is not a flag's value"),
        };
        flags.push(format!("--{}", key.replace('_', "-")));
        flags.push(value);
    }
    let mut out = argv;
    out.splice(at..at + taken, flags);
    Ok(out)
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

#[cfg(test)]
mod tests {
    use super::*;
    use graft_client::schemas::PixelEncoding;

    #[test]
    fn topic_names_resolve_under_the_namespace_as_ros_2_does() {
        let dds = |topic: &str, namespace: &str| {
            let node = NodeName::new("/", "graft").unwrap();
            ros_name(topic, namespace).unwrap().to_dds_name("rt", &node, "")
        };
        assert_eq!(dds("left/image_rect", "/"), "rt/left/image_rect");
        assert_eq!(dds("disparity", "/"), "rt/disparity");
        assert_eq!(dds("disparity", "/stereo"), "rt/stereo/disparity");
        assert_eq!(dds("/tf_static", "/stereo"), "rt/tf_static");
        assert!(ros_name("left//image", "/").is_err());
    }

    #[test]
    fn a_params_file_expands_into_flags_that_the_command_line_overrides() {
        let dir = std::env::temp_dir().join(format!("graft-ros2-params-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("p.toml");
        std::fs::write(&file, "left_image = \"cam/left/image_raw\"\nslop-ms = 5\nqueue_size = 3\n").unwrap();
        let argv = ["graft-ros2", "--params", file.to_str().unwrap(), "--queue-size", "7"].map(String::from);
        let args = Args::parse_from(with_params_file(argv.to_vec()).unwrap());
        assert_eq!(args.topics.left_image, "cam/left/image_raw");
        assert_eq!((args.slop_ms, args.queue_size), (5.0, 7), "the command line wins over the file");
        std::fs::write(&file, "nested = { a = 1 }\n").unwrap();
        let e = with_params_file(argv.to_vec()).unwrap_err().to_string();
        assert!(e.contains("nested"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_newest_pair_within_the_slop_wins_and_older_images_go() {
        let image = |stamp: u64| {
            let h = convert::header(stamp, "camera_left");
            let img = convert::CameraImage {
                encoding: PixelEncoding::Mono8,
                width: 1,
                height: 1,
                pixels: vec![stamp as u8],
            };
            (stamp, h, img)
        };
        let mut left: Waiting = [10, 20, 30].map(image).into();
        let mut right: Waiting = [11, 20, 29].map(image).into();
        // Exact stamps: 20 (30 has no right image at 30).
        let (h, l, r) = pair(&mut left, &mut right, 0).unwrap();
        assert_eq!((stamp_ns(&h), l.pixels[0], r.pixels[0]), (20, 20, 20));
        assert_eq!((left.len(), right.len()), (1, 1), "10 and 11 are dropped with their pair's predecessors");
        // 1 ns of slop pairs 30 with 29.
        assert!(pair(&mut left, &mut right, 0).is_none());
        let (h, _, r) = pair(&mut left, &mut right, 1).unwrap();
        assert_eq!((stamp_ns(&h), r.pixels[0]), (30, 29));
    }
}
