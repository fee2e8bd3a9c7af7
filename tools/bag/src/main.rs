//! `graft-bag`: replay ROS 2 bags (MCAP) through graftd, convert KITTI folders into bags, and
//! record graft's live iceoryx2 traffic into bags.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use graft_bag::convert::{self, header};
use graft_bag::msg::{Header, TfMessage};
use graft_bag::read::{self, CalibrationSource, ReadOptions, Topics};
use graft_bag::write::BagWriter;
use graft_bag::{frames, schema, topics};
use graft_client::schemas::{
    time::monotonic_ns, CameraFrameHeader, CameraId, DisparityHeader, LidarScanHeader, Limits,
    StereoCalibration,
};
use graft_client::{
    CalibrationPublisher, CameraPublisher, DisparityResult, DisparitySubscriber, GraftNode, LidarPublisher,
};
use graft_harness::{GraftdCommand, Proc};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(name = "graft-bag", version, about = "ROS 2 bags (MCAP) in and out of graftd")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Publish a bag's stereo + LiDAR frames into graftd and write its results to a new bag.
    Replay(Box<ReplayArgs>),
    /// Convert a KITTI-layout folder (image_2, image_3, velodyne, calib; what graft-sim
    /// writes) into a bag replay reads.
    FromKitti(FromKittiArgs),
    /// Capture graft's live iceoryx2 traffic (inputs and results) into a bag.
    Record(RecordArgs),
}

/// Which graft deployment to talk to.
#[derive(Args, Clone)]
struct Connection {
    /// Service name prefix (graftd's `service.prefix`) [default: graft, or the --config's].
    #[arg(long)]
    prefix: Option<String>,
    /// iceoryx2 domain (graftd's `service.shm_prefix`) [default: the --config's, else
    /// iceoryx2's own].
    #[arg(long)]
    shm_prefix: Option<String>,
    /// The size limits graftd runs with (the --config's `[limits]`, else graft's defaults):
    /// replay and record validate frames against the same ones.
    #[arg(skip)]
    limits: Limits,
}

impl Connection {
    fn prefix(&self) -> &str {
        self.prefix.as_deref().unwrap_or("graft")
    }

    /// Takes the prefixes this command was not given from a graftd.toml's `[service]`, and
    /// the size limits from its `[limits]` (a key it leaves out keeps graft's default).
    fn or_from_config(mut self, config: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(config).with_context(|| format!("cannot read {}", config.display()))?;
        let value: toml::Table =
            toml::from_str(&text).with_context(|| format!("{} is not TOML", config.display()))?;
        let service = value.get("service");
        let field =
            |name: &str| service.and_then(|s| s.get(name)).and_then(|v| v.as_str()).map(str::to_string);
        self.prefix = self.prefix.or_else(|| field("prefix"));
        self.shm_prefix = self.shm_prefix.or_else(|| field("shm_prefix"));
        let limits = value.get("limits");
        let limit = |name: &str, default: u32| -> Result<u32> {
            match limits.and_then(|l| l.get(name)) {
                None => Ok(default),
                Some(v) => v.as_integer().and_then(|n| u32::try_from(n).ok()).with_context(|| {
                    format!("{}: limits.{name} = {v} is not a count (0 to {})", config.display(), u32::MAX)
                }),
            }
        };
        let d = Limits::DEFAULT;
        self.limits = Limits {
            max_width: limit("max_width", d.max_width)?,
            max_height: limit("max_height", d.max_height)?,
            max_points: limit("max_points", d.max_points)?,
        };
        Ok(self)
    }

    fn node(&self, name: &str) -> Result<GraftNode> {
        let mut builder = GraftNode::builder().prefix(self.prefix()).name(name).limits(self.limits);
        if let Some(shm) = &self.shm_prefix {
            builder = builder.shm_prefix(shm);
        }
        let node = builder.create().context("cannot create the iceoryx2 node")?;
        // The first wait installs iceoryx2's SIGINT/SIGTERM handler, so Ctrl-C from now on
        // ends the run cleanly (the output bag is finished) instead of killing it.
        let _ = node.iceoryx2().wait(Duration::ZERO);
        Ok(node)
    }
}

/// True once SIGINT or SIGTERM arrived (iceoryx2 records them); sleeps up to `d`. Sticky:
/// iceoryx2 reports a signal to one wait, and every later check must see it too.
fn stop_requested(node: &GraftNode, d: Duration) -> bool {
    use std::sync::atomic::{AtomicBool, Ordering};
    static STOP: AtomicBool = AtomicBool::new(false);
    if STOP.load(Ordering::Relaxed) || node.iceoryx2().wait(d).is_err() {
        STOP.store(true, Ordering::Relaxed);
    }
    STOP.load(Ordering::Relaxed)
}

#[derive(Clone, Copy, Debug)]
enum Rate {
    /// Bag time scaled by this factor (1 = as recorded).
    Scaled(f64),
    /// Each frame once the previous result came back.
    Max,
}

fn parse_rate(s: &str) -> Result<Rate, String> {
    if s == "max" {
        return Ok(Rate::Max);
    }
    match s.parse::<f64>() {
        Ok(r) if r.is_finite() && r > 0.0 => Ok(Rate::Scaled(r)),
        _ => Err(format!("`{s}`: a factor > 0 (1.0 = recorded rate) or `max`")),
    }
}

fn parse_gap(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(g) if g.is_finite() && g >= 0.0 => Ok(g),
        _ => Err(format!("`{s}`: seconds >= 0")),
    }
}

#[derive(Args)]
struct ReplayArgs {
    /// The bag to replay (MCAP with ROS 2 CDR messages).
    input: PathBuf,
    /// The bag to write: /graft/disparity, /graft/depth, /graft/confidence (when graftd sends one), /graft/points, /graft/status.
    #[arg(long)]
    out: PathBuf,
    /// KITTI object-format calib.txt; wins over any calibration in the bag.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Ignore /graft/calibration (graft's exact calibration) and build it from CameraInfo and /tf_static.
    #[arg(long)]
    ros_calibration: bool,
    /// What /tf_static's LiDAR transform reaches: `optical` (the ROS convention: CameraInfo's
    /// R and the left P's offset still apply) or `rectified` (some converters' tf already
    /// includes both).
    #[arg(long, value_enum, default_value_t = convert::CameraFrame::Optical)]
    camera_frame: convert::CameraFrame,
    /// Rectify the images with their CameraInfo (D, K, R, P; plumb_bob, rational_polynomial,
    /// equidistant) as stereo_image_proc does: `auto` when the left topic is an `image_raw`.
    #[arg(long, value_enum, default_value_t = read::Rectification::Auto)]
    rectify: read::Rectification,
    /// Write the calibration replay sends to graftd to this file, KITTI object layout, every
    /// value exact (what `graftd infer --calib` reads).
    #[arg(long)]
    calibration_out: Option<PathBuf>,
    /// Playback speed: a factor of the recorded rate, or `max` (next frame once the result
    /// of the previous one came back).
    #[arg(long, default_value = "1.0", value_parser = parse_rate)]
    rate: Rate,
    /// The longest wait between two frames at a --rate factor, in bag seconds: a longer gap
    /// in the stamps (a pause in the recording, a bad stamp) is played as this long.
    #[arg(long, default_value_t = 1.0, value_parser = parse_gap)]
    max_gap_s: f64,
    /// Start this graftd binary (`graftd run`) for the replay instead of using a running one.
    #[arg(long)]
    graftd: Option<PathBuf>,
    /// graftd.toml for the started graftd; its `[service]` prefixes apply unless --prefix /
    /// --shm-prefix are given (which then override the file's).
    #[arg(long, requires = "graftd")]
    config: Option<PathBuf>,
    #[arg(long, default_value = "/camera/left/image_rect")]
    left_topic: String,
    #[arg(long, default_value = "/camera/right/image_rect")]
    right_topic: String,
    #[arg(long, default_value = "/camera/left/camera_info")]
    left_info_topic: String,
    #[arg(long, default_value = "/camera/right/camera_info")]
    right_info_topic: String,
    #[arg(long, default_value = "/lidar/points")]
    lidar_topic: String,
    #[arg(long, default_value = "/tf_static")]
    tf_topic: String,
    #[arg(long, default_value = "/graft/calibration")]
    calibration_topic: String,
    /// Back-project every N-th pixel of every N-th row into /graft/points.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..))]
    points_stride: u32,
    /// Left and right images at most this far apart (ms) form a pair.
    #[arg(long, default_value_t = 5.0)]
    pair_tolerance_ms: f64,
    /// A pair's LiDAR scan is the nearest one within this (ms); else it runs unguided.
    #[arg(long, default_value_t = 50.0)]
    lidar_tolerance_ms: f64,
    /// Replay the readable part of a truncated bag instead of refusing it.
    #[arg(long)]
    allow_truncated: bool,
    /// How long to wait for a frame's result before counting it dropped (s).
    #[arg(long, default_value_t = 10.0)]
    result_timeout_s: f64,
    #[command(flatten)]
    connection: Connection,
}

#[derive(Args)]
struct FromKittiArgs {
    /// KITTI-layout folder.
    dir: PathBuf,
    /// The bag to write: both images (rgb8), CameraInfo, the scan as PointCloud2, /tf_static
    /// and /graft/calibration, on replay's default topics.
    #[arg(long)]
    out: PathBuf,
    /// Convert at most this many frames (sorted by name).
    #[arg(long)]
    frames: Option<usize>,
    /// Frame rate the stamps are spaced at.
    #[arg(long, default_value_t = 10.0)]
    hz: f64,
    /// Stamp of the first frame, seconds.
    #[arg(long, default_value_t = 1_700_000_000.0)]
    start_s: f64,
}

#[derive(Args)]
struct RecordArgs {
    /// The bag to write (standard input topics as replay reads them, plus /graft/calibration).
    #[arg(long)]
    out: PathBuf,
    /// Record the inputs (cameras, LiDAR, calibration); with neither flag, both are recorded.
    #[arg(long)]
    inputs: bool,
    /// Record graftd's results (/graft/disparity, /graft/depth, /graft/confidence, /graft/points, /graft/status).
    #[arg(long)]
    results: bool,
    /// Stop after this many seconds (default: at SIGINT / SIGTERM).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Back-project every N-th pixel of every N-th row of each result into /graft/points.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..))]
    points_stride: u32,
    #[command(flatten)]
    connection: Connection,
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Cmd::Replay(args) => replay(*args),
        Cmd::FromKitti(args) => from_kitti(args),
        Cmd::Record(args) => record(args),
    }
}

// ---------------------------------------------------------------------------------------------
// from-kitti

/// The standard input topics a graft bag carries, and graft's exact calibration.
fn write_calibration(
    bag: &mut BagWriter,
    t: &Topics,
    stamp_ns: u64,
    calib: &StereoCalibration,
    size: (u32, u32),
) -> Result<()> {
    let (left, right) = convert::camera_infos(
        header(stamp_ns, frames::CAMERA_LEFT),
        header(stamp_ns, frames::CAMERA_RIGHT),
        calib,
        size.0,
        size.1,
    );
    bag.write(&t.left_info, &schema::CAMERA_INFO, stamp_ns, &left)?;
    bag.write(&t.right_info, &schema::CAMERA_INFO, stamp_ns, &right)?;
    let tf = TfMessage {
        transforms: vec![convert::lidar_transform(
            header(stamp_ns, frames::CAMERA_LEFT),
            frames::LIDAR,
            calib,
        )],
    };
    bag.write(&t.tf_static, &schema::TF_MESSAGE, stamp_ns, &tf)?;
    let exact = convert::calibration_msg(header(stamp_ns, frames::CAMERA_LEFT), calib);
    bag.write(&t.calibration, &schema::CALIBRATION, stamp_ns, &exact)?;
    Ok(())
}

fn from_kitti(args: FromKittiArgs) -> Result<()> {
    if !(args.hz.is_finite() && args.hz > 0.0) {
        bail!("--hz must be > 0");
    }
    let dataset = graft_dataset::KittiDataset::open(&args.dir)
        .with_context(|| format!("cannot open {} as a KITTI-layout folder", args.dir.display()))?;
    if dataset.is_empty() {
        bail!("{} has no frames (no image_2/*.png)", args.dir.display());
    }
    let names: Vec<&String> = dataset.names().iter().take(args.frames.unwrap_or(usize::MAX)).collect();
    let t = Topics::default();
    let mut bag = BagWriter::create(&args.out)?;
    let start_ns = (args.start_s * 1e9) as u64;
    let period_ns = 1e9 / args.hz;
    let progress = bar(names.len() as u64, "converting");
    let mut calib_written: Option<StereoCalibration> = None;
    for (i, name) in names.iter().enumerate() {
        let frame = dataset.load(name).with_context(|| format!("frame {name}"))?;
        let stamp = start_ns + (i as f64 * period_ns).round() as u64;
        if calib_written.as_ref() != Some(&frame.calib) {
            write_calibration(&mut bag, &t, stamp, &frame.calib, (frame.width(), frame.height()))?;
            calib_written = Some(frame.calib.clone());
        }
        let rgb = graft_client::schemas::PixelEncoding::Rgb8;
        for (topic, frame_id, img) in
            [(&t.left, frames::CAMERA_LEFT, &frame.left), (&t.right, frames::CAMERA_RIGHT, &frame.right)]
        {
            let msg =
                convert::ros_image(header(stamp, frame_id), rgb, img.width(), img.height(), img.as_raw());
            bag.write(topic, &schema::IMAGE, stamp, &msg)?;
        }
        let cloud = convert::lidar_cloud(header(stamp, frames::LIDAR), &frame.scan.points);
        bag.write(&t.lidar, &schema::POINT_CLOUD2, stamp, &cloud)?;
        progress.inc(1);
    }
    progress.finish_and_clear();
    let messages = bag.finish()?;
    println!("graft-bag from-kitti: {} frames, {messages} messages into {}", names.len(), args.out.display());
    Ok(())
}

fn bar(len: u64, what: &'static str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed})")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(what);
    bar
}

// ---------------------------------------------------------------------------------------------
// replay

/// `graftd run` of `exe` for the replay, on the connection's prefixes, ready; stopped (SIGINT,
/// then SIGKILL after 10 s) when dropped.
fn start_graftd(exe: &Path, config: Option<&Path>, conn: &Connection) -> Result<Proc> {
    let mut cmd = GraftdCommand::new().exe(exe).args(["--prefix", conn.prefix()]);
    if let Some(config) = config {
        cmd = cmd.config(config);
    }
    if let Some(shm) = &conn.shm_prefix {
        cmd = cmd.args(["--shm-prefix", shm]);
    }
    let graftd = cmd.ready_timeout(Duration::from_secs(120)).start()?;
    Ok(graftd.stop_on_drop(GRAFTD_STOP_GRACE))
}

/// How long a started graftd has to exit after SIGINT before it is killed.
const GRAFTD_STOP_GRACE: Duration = Duration::from_secs(10);

/// Waits until a graftd publishes results on this deployment.
fn wait_for_running_graftd(node: &GraftNode, conn: &Connection) -> Result<()> {
    use iceoryx2::prelude::PortFactory;
    let service = graft_client::transport::open_disparity(node.iceoryx2(), &node.names().disparity())?;
    let start = Instant::now();
    while service.dynamic_config().number_of_publishers() == 0 {
        if start.elapsed() > Duration::from_secs(30) || stop_requested(node, Duration::from_millis(50)) {
            bail!(
                "no graftd is running on prefix `{}`, iceoryx2 domain `{}`: start one, or pass --graftd PATH",
                conn.prefix(),
                conn.shm_prefix.as_deref().unwrap_or("(default)")
            );
        }
    }
    Ok(())
}

/// What became of the frames, for the summary.
#[derive(Default)]
struct Tally {
    results: u64,
    /// Results that carried a confidence.
    confidence: u64,
    latencies_ms: Vec<f64>,
    iterations: Vec<u32>,
    flags: BTreeMap<&'static str, u64>,
    deadline_held: u64,
    foreign: u64,
    /// Frames graftd skipped because a newer one was complete first.
    superseded: u64,
    /// graftd's registration check as the latest result carried it.
    registration: graft_client::schemas::Registration,
    /// Whether its warning was printed.
    registration_warned: bool,
}

/// Turns graftd's results into the output bag's messages.
struct ResultWriter {
    bag: BagWriter,
    calib: Option<StereoCalibration>,
    stride: u32,
    tally: Tally,
}

impl ResultWriter {
    fn write(&mut self, result: &DisparityResult, ros: Header, latency: Option<Duration>) -> Result<()> {
        let h: &DisparityHeader = result.header();
        let stamp = ros.stamp.as_ns();
        let disp = convert::disparity_image(ros.clone(), h, result.disparity());
        self.bag.write(topics::DISPARITY, &schema::DISPARITY_IMAGE, stamp, &disp)?;
        if let Some(calib) = &self.calib {
            let cloud = convert::disparity_points(ros.clone(), h, result.disparity(), calib, self.stride);
            self.bag.write(topics::POINTS, &schema::POINT_CLOUD2, stamp, &cloud)?;
        }
        let depth = convert::depth_image(ros.clone(), h, result.disparity());
        self.bag.write(topics::DEPTH, &schema::IMAGE, stamp, &depth)?;
        if let Some(confidence) = result.confidence() {
            let image = convert::confidence_image(ros.clone(), h, confidence);
            self.bag.write(topics::CONFIDENCE, &schema::IMAGE, stamp, &image)?;
            self.tally.confidence += 1;
        }
        let latency_us = latency.map_or(0, |l| l.as_micros().min(u32::MAX as u128) as u32);
        self.bag.write(topics::STATUS, &schema::STATUS, stamp, &convert::status(ros, h, latency_us))?;
        let t = &mut self.tally;
        t.results += 1;
        if let Some(l) = latency {
            t.latencies_ms.push(l.as_secs_f64() * 1e3);
        }
        t.iterations.push(h.iterations);
        t.deadline_held += u64::from(h.deadline_held());
        for name in h.status.names() {
            *t.flags.entry(name).or_insert(0) += 1;
        }
        t.registration = h.registration;
        if let Some(warning) =
            convert::registration_warning(&h.registration).filter(|_| !t.registration_warned)
        {
            t.registration_warned = true;
            eprintln!("warning: graftd's registration check: {warning}");
        }
        Ok(())
    }
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

struct Sent {
    ros: Header,
    at: Instant,
}

fn replay(args: ReplayArgs) -> Result<()> {
    let options = ReadOptions {
        topics: Topics {
            left: args.left_topic.clone(),
            right: args.right_topic.clone(),
            left_info: args.left_info_topic.clone(),
            right_info: args.right_info_topic.clone(),
            lidar: args.lidar_topic.clone(),
            tf_static: args.tf_topic.clone(),
            calibration: args.calibration_topic.clone(),
        },
        pair_tolerance_ns: (args.pair_tolerance_ms.max(0.0) * 1e6) as u64,
        lidar_tolerance_ns: (args.lidar_tolerance_ms.max(0.0) * 1e6) as u64,
        graft_calibration: !args.ros_calibration,
        camera_frame: args.camera_frame,
        rectification: args.rectify,
        allow_truncated: args.allow_truncated,
    };
    let calib = args
        .calib
        .as_ref()
        .map(|p| {
            StereoCalibration::from_kitti_object_file(p).with_context(|| format!("--calib {}", p.display()))
        })
        .transpose()?;
    let inputs = read::read_bag(&args.input, &options, calib)?;
    if let Some(t) = &inputs.truncated {
        eprintln!("warning: {t}");
    }
    const SHOWN: usize = 20;
    for s in inputs.skipped.iter().take(SHOWN) {
        eprintln!("skipped: {s}");
    }
    if inputs.skipped.len() > SHOWN {
        eprintln!("skipped: ... and {} more (counted in the summary)", inputs.skipped.len() - SHOWN);
    }
    if inputs.frames.is_empty() {
        bail!(
            "{}: no usable frame ({} messages skipped; the first: {})",
            args.input.display(),
            inputs.skipped.len(),
            inputs.skipped.first().map_or("none".to_string(), |s| s.to_string())
        );
    }
    let source = match inputs.calibration_source {
        CalibrationSource::File => "--calib",
        CalibrationSource::Graft => args.calibration_topic.as_str(),
        CalibrationSource::Ros => "camera_info + tf_static",
    };
    let calib = inputs.calibration.clone();
    if let Some(path) = &args.calibration_out {
        std::fs::write(path, calib.to_kitti_object_string_exact())
            .with_context(|| format!("--calibration-out {}", path.display()))?;
    }
    eprintln!(
        "graft-bag replay: {} frames from {} (calibration from {source}: f {:.3} px, baseline {:.4} m)",
        inputs.frames.len(),
        args.input.display(),
        calib.focal_px(),
        calib.baseline_m()
    );

    let connection = match &args.config {
        Some(config) => args.connection.clone().or_from_config(config)?,
        None => args.connection.clone(),
    };
    let mut graftd = match &args.graftd {
        Some(exe) => Some(start_graftd(exe, args.config.as_deref(), &connection)?),
        None => None,
    };
    let node = connection.node("graft-bag-replay")?;
    let subscriber = DisparitySubscriber::builder().create(&node)?;
    if graftd.is_none() {
        wait_for_running_graftd(&node, &connection)?;
    }
    let max_w = inputs.frames.iter().map(|f| f.left.image.width).max().unwrap_or(1);
    let max_h = inputs.frames.iter().map(|f| f.left.image.height).max().unwrap_or(1);
    let max_points =
        inputs.frames.iter().filter_map(|f| f.lidar.as_ref()).map(|s| s.points.len()).max().unwrap_or(1);
    let left = CameraPublisher::builder(CameraId::Left).max_size(max_w, max_h).create(&node)?;
    let right = CameraPublisher::builder(CameraId::Right).max_size(max_w, max_h).create(&node)?;
    let lidar = LidarPublisher::builder().typical_points(max_points).create(&node)?;
    let calibration = CalibrationPublisher::create(&node)?;
    calibration.publish(&calib).context("publishing the calibration")?;
    // Let graftd take the calibration before the first frame arrives.
    std::thread::sleep(Duration::from_millis(100));
    calibration.update_connections();

    let mut out = ResultWriter {
        bag: BagWriter::create(&args.out)?,
        calib: Some(calib.clone()),
        stride: args.points_stride,
        tally: Tally::default(),
    };
    let mut sent: HashMap<u64, Sent> = HashMap::new();
    let timeout = Duration::from_secs_f64(args.result_timeout_s.max(0.1));
    let progress = bar(inputs.frames.len() as u64, "replaying");
    let receive =
        |out: &mut ResultWriter, sent: &mut HashMap<u64, Sent>, wait: Duration| -> Result<Option<u64>> {
            let result = match subscriber.wait(wait) {
                Ok(result) => result,
                // Ctrl-C ends the wait with an error: the run stops with its summary.
                Err(_) if stop_requested(&node, Duration::ZERO) => None,
                Err(e) => return Err(e.into()),
            };
            let Some(result) = result else { return Ok(None) };
            let id = result.header().frame_id;
            match sent.remove(&id) {
                Some(s) => {
                    out.write(&result, s.ros, Some(s.at.elapsed()))?;
                    progress.inc(1);
                    // graftd answers in order: an older frame still waiting was dropped by
                    // its frame sync (the newest complete set wins) and will not come.
                    let older: Vec<u64> = sent.keys().copied().filter(|&k| k < id).collect();
                    for k in older {
                        sent.remove(&k);
                        out.tally.superseded += 1;
                        progress.inc(1);
                    }
                    Ok(Some(id))
                }
                None => {
                    out.tally.foreign += 1;
                    Ok(None)
                }
            }
        };

    let started = Instant::now();
    // Bag time since the first frame, each gap between frames at most --max-gap-s.
    let mut bag_time = Duration::ZERO;
    let mut previous_stamp = inputs.frames[0].left.stamp_ns;
    let max_gap = Duration::from_secs_f64(args.max_gap_s);
    let (mut gaps_shortened, mut longest_gap) = (0u64, Duration::ZERO);
    let mut published = 0u64;
    let mut without_lidar = 0u64;
    let mut publish_failed: Vec<String> = Vec::new();
    let mut interrupted = false;
    let mut timed_out = 0u64;
    for (i, frame) in inputs.frames.iter().enumerate() {
        let id = i as u64;
        if let Rate::Scaled(rate) = args.rate {
            let gap = Duration::from_nanos(frame.left.stamp_ns.saturating_sub(previous_stamp));
            previous_stamp = frame.left.stamp_ns;
            if gap > max_gap {
                gaps_shortened += 1;
                longest_gap = longest_gap.max(gap);
            }
            bag_time += gap.min(max_gap);
            let due = started + bag_time.div_f64(rate);
            while Instant::now() < due && !interrupted {
                receive(
                    &mut out,
                    &mut sent,
                    due.saturating_duration_since(Instant::now()).min(Duration::from_millis(20)),
                )?;
                interrupted = stop_requested(&node, Duration::ZERO);
            }
        }
        if stop_requested(&node, Duration::ZERO) {
            interrupted = true;
            break;
        }
        let stamp = monotonic_ns();
        let publish = || -> Result<(), graft_client::PublishError> {
            if let Some(scan) = &frame.lidar {
                lidar.publish(LidarScanHeader::new(id, stamp, scan.points.len() as u32), &scan.points)?;
            }
            for (publisher, img) in [(&left, &frame.left.image), (&right, &frame.right.image)] {
                let (camera, encoding) = (publisher.camera(), img.encoding);
                let header = CameraFrameHeader::packed(camera, encoding, img.width, img.height, id, stamp);
                publisher.publish(header, &img.pixels)?;
            }
            Ok(())
        };
        let ros = header(frame.left.stamp_ns, &frame.left.frame_id);
        sent.insert(id, Sent { ros, at: Instant::now() });
        if let Err(e) = publish() {
            sent.remove(&id);
            publish_failed.push(format!("{} #{}: {e}", args.left_topic, frame.left.index));
            continue;
        }
        published += 1;
        without_lidar += u64::from(frame.lidar.is_none());
        if matches!(args.rate, Rate::Max) {
            let deadline = Instant::now() + timeout;
            while sent.contains_key(&id) && Instant::now() < deadline {
                receive(&mut out, &mut sent, Duration::from_millis(50))?;
                if stop_requested(&node, Duration::ZERO) {
                    interrupted = true;
                    break;
                }
            }
            if sent.remove(&id).is_some() {
                timed_out += 1;
            }
            if interrupted {
                break;
            }
        }
    }
    // The results still under way: until all came, the timeout passed, or graftd has been
    // quiet for 3 s (it drops a frame only for a newer one, so a quiet graftd is done).
    let deadline = Instant::now() + timeout;
    let mut last_result = Instant::now();
    let quiet = timeout.min(Duration::from_secs(3));
    while !sent.is_empty() && Instant::now() < deadline && last_result.elapsed() < quiet && !interrupted {
        if receive(&mut out, &mut sent, Duration::from_millis(50))?.is_some() {
            last_result = Instant::now();
        }
        interrupted = stop_requested(&node, Duration::ZERO);
    }
    let no_result = timed_out + sent.len() as u64;
    progress.finish_and_clear();
    let elapsed = started.elapsed();
    if let Some(g) = &mut graftd {
        g.stop_within(GRAFTD_STOP_GRACE)?;
    }
    let ResultWriter { bag, mut tally, .. } = out;
    let messages = bag.finish()?;

    // Summary.
    let mut skipped_by_kind: BTreeMap<(&str, &str), usize> = BTreeMap::new();
    for s in &inputs.skipped {
        *skipped_by_kind.entry((s.topic.as_str(), s.kind)).or_insert(0) += 1;
    }
    println!(
        "graft-bag replay summary ({}{}):",
        args.input.display(),
        if interrupted { ", interrupted" } else { "" }
    );
    println!("  frames in: {} (image pairs assembled from the bag)", inputs.frames.len());
    println!("  frames published: {published} ({without_lidar} without a LiDAR scan)");
    if gaps_shortened > 0 {
        println!(
            "  stamp gaps over {:.1} s played as {:.1} s (--max-gap-s): {gaps_shortened}, the longest {:.1} s",
            max_gap.as_secs_f64(),
            max_gap.as_secs_f64(),
            longest_gap.as_secs_f64()
        );
    }
    println!("  frames out: {} in {:.2} s -> {}", tally.results, elapsed.as_secs_f64(), args.out.display());
    println!("    with a confidence ({}): {}", topics::CONFIDENCE, tally.confidence);
    let r = &tally.registration;
    println!(
        "  LiDAR registration (graftd's check): {} (score {:.2}, best alternative {:.2}, {} points)",
        r.verdict().map_or("unknown", |v| v.name()),
        r.score,
        r.alternative_score,
        r.points
    );
    let dropped = no_result + tally.superseded + publish_failed.len() as u64;
    println!("  frames dropped: {dropped}");
    if tally.superseded > 0 {
        println!(
            "    {}: skipped by graftd, a newer frame was complete first (replay slower: --rate 0.5, or max)",
            tally.superseded
        );
    }
    if no_result > 0 {
        println!(
            "    {no_result}: no result from graftd within {:.1} s (dropped by its sync, or too slow)",
            timeout.as_secs_f64()
        );
    }
    for f in &publish_failed {
        println!("    publish failed: {f}");
    }
    if interrupted {
        println!("    {}: not replayed (interrupted)", inputs.frames.len() as u64 - published);
    }
    let skipped_total: usize = skipped_by_kind.values().sum();
    println!("  messages skipped: {skipped_total}");
    for ((topic, kind), n) in &skipped_by_kind {
        println!("    {n}: {topic}: {kind}");
    }
    if tally.foreign > 0 {
        println!("  results of other producers ignored: {}", tally.foreign);
    }
    let (p50, p99) = (quantile(&mut tally.latencies_ms, 0.5), quantile(&mut tally.latencies_ms, 0.99));
    println!("  latency (publish -> result): p50 {p50:.1} ms, p99 {p99:.1} ms");
    let mut iters: Vec<f64> = tally.iterations.iter().map(|&i| f64::from(i)).collect();
    let (min, max) =
        (iters.iter().copied().fold(f64::INFINITY, f64::min), iters.iter().copied().fold(0.0, f64::max));
    println!("  iterations: median {} (min {min}, max {max})", quantile(&mut iters, 0.5));
    println!("  deadline held: {}/{}", tally.deadline_held, tally.results);
    for (flag, n) in &tally.flags {
        println!("  status {flag}: {n}");
    }
    println!("  messages written: {messages}");
    if interrupted {
        bail!("interrupted");
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// record

fn record(args: RecordArgs) -> Result<()> {
    use graft_client::transport;
    let (inputs, results) = match (args.inputs, args.results) {
        (false, false) => (true, true),
        other => other,
    };
    let node = args.connection.node("graft-bag-record")?;
    let names = node.names().clone();
    let ice = node.iceoryx2();
    let port = |what: &str| format!("cannot subscribe to {what}");
    let mut cameras = Vec::new();
    let mut lidar_sub = None;
    let mut calib_sub = None;
    if inputs {
        for (camera, topic, frame) in [
            (CameraId::Left, Topics::default().left, frames::CAMERA_LEFT),
            (CameraId::Right, Topics::default().right, frames::CAMERA_RIGHT),
        ] {
            let service = transport::open_camera(ice, &names.camera(camera))?;
            let sub = service.subscriber_builder().create().with_context(|| port(&names.camera(camera)))?;
            cameras.push((sub, topic, frame, None::<u64>, 0u64));
        }
        let service = transport::open_lidar(ice, &names.lidar())?;
        lidar_sub = Some(service.subscriber_builder().create().with_context(|| port(&names.lidar()))?);
        let service = transport::open_calibration(ice, &names.calibration())?;
        calib_sub = Some(service.subscriber_builder().create().with_context(|| port(&names.calibration()))?);
    }
    let result_sub = if results { Some(DisparitySubscriber::builder().create(&node)?) } else { None };

    // graft stamps are CLOCK_MONOTONIC; the bag gets wall-clock time (one offset for the run).
    let wall_ns = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_nanos() as u64;
    let offset = wall_ns.saturating_sub(monotonic_ns());
    let ros_ns = |mono: u64| mono.saturating_add(offset);

    let t = Topics::default();
    let mut out = ResultWriter {
        bag: BagWriter::create(&args.out)?,
        calib: None,
        stride: args.points_stride,
        tally: Tally::default(),
    };
    let limits = *node.limits();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut pending_infos = false;
    let (mut lidar_last, mut lidar_gaps) = (None::<u64>, 0u64);
    println!(
        "graft-bag record ready: {}{}on prefix `{}` -> {}",
        if inputs { "inputs " } else { "" },
        if results { "results " } else { "" },
        args.connection.prefix(),
        args.out.display()
    );
    let started = Instant::now();
    loop {
        let mut idle = true;
        if let Some(sub) = &calib_sub {
            while let Some(sample) = sub.receive().context("calibration")? {
                idle = false;
                match sample.payload().to_calibration() {
                    Ok(calib) => {
                        let stamp = ros_ns(sample.payload().stamp_ns);
                        let exact = convert::calibration_msg(header(stamp, frames::CAMERA_LEFT), &calib);
                        out.bag.write(&t.calibration, &schema::CALIBRATION, stamp, &exact)?;
                        let tf = TfMessage {
                            transforms: vec![convert::lidar_transform(
                                header(stamp, frames::CAMERA_LEFT),
                                frames::LIDAR,
                                &calib,
                            )],
                        };
                        out.bag.write(&t.tf_static, &schema::TF_MESSAGE, stamp, &tf)?;
                        *counts.entry(t.calibration.clone()).or_insert(0) += 1;
                        out.calib = Some(calib);
                        pending_infos = true;
                    }
                    Err(e) => eprintln!("warning: an invalid calibration was published: {e}"),
                }
            }
        }
        for (sub, topic, frame, last, gaps) in &mut cameras {
            while let Some(sample) = sub.receive().with_context(|| topic.clone())? {
                idle = false;
                let h = *sample.user_header();
                let layout = match h.validate(sample.payload().len(), &limits) {
                    Ok(l) => l,
                    Err(e) => {
                        eprintln!("warning: {topic}: an invalid frame {} was published: {e}", h.frame_id);
                        continue;
                    }
                };
                if let Some(prev) = *last {
                    *gaps += h.frame_id.saturating_sub(prev.saturating_add(1));
                }
                *last = Some(h.frame_id);
                let stamp = ros_ns(h.stamp_ns);
                if pending_infos && h.camera == CameraId::Left as u32 {
                    if let Some(calib) = &out.calib {
                        let (l, r) = convert::camera_infos(
                            header(stamp, frames::CAMERA_LEFT),
                            header(stamp, frames::CAMERA_RIGHT),
                            calib,
                            layout.width,
                            layout.height,
                        );
                        out.bag.write(&t.left_info, &schema::CAMERA_INFO, stamp, &l)?;
                        out.bag.write(&t.right_info, &schema::CAMERA_INFO, stamp, &r)?;
                        pending_infos = false;
                    }
                }
                let img = graft_bag::msg::Image {
                    header: header(stamp, frame),
                    height: layout.height,
                    width: layout.width,
                    encoding: convert::encoding_name(layout.encoding).into(),
                    is_bigendian: 0,
                    step: layout.row_stride,
                    data: sample.payload().to_vec(),
                };
                out.bag.write(topic, &schema::IMAGE, stamp, &img)?;
                *counts.entry(topic.clone()).or_insert(0) += 1;
            }
        }
        if let Some(sub) = &lidar_sub {
            while let Some(sample) = sub.receive().context("lidar")? {
                idle = false;
                let h = *sample.user_header();
                if let Some(prev) = lidar_last {
                    lidar_gaps += h.frame_id.saturating_sub(prev.saturating_add(1));
                }
                lidar_last = Some(h.frame_id);
                let stamp = ros_ns(h.stamp_ns);
                let cloud = convert::lidar_cloud(header(stamp, frames::LIDAR), sample.payload());
                out.bag.write(&t.lidar, &schema::POINT_CLOUD2, stamp, &cloud)?;
                *counts.entry(t.lidar.clone()).or_insert(0) += 1;
            }
        }
        if let Some(sub) = &result_sub {
            while let Some(result) = sub.try_receive()? {
                idle = false;
                let stamp = ros_ns(result.header().left_stamp_ns);
                out.write(&result, header(stamp, frames::CAMERA_LEFT), None)?;
            }
        }
        if args.duration_s.is_some_and(|d| started.elapsed().as_secs_f64() >= d) {
            break;
        }
        if stop_requested(&node, if idle { Duration::from_millis(1) } else { Duration::ZERO }) {
            break;
        }
    }
    let messages = out.bag.finish()?;
    println!(
        "graft-bag record summary: {messages} messages in {:.1} s -> {}",
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    for (topic, n) in &counts {
        println!("  {topic}: {n}");
    }
    if results {
        println!("  {}: {}", topics::DISPARITY, out.tally.results);
        println!("  {}: {}", topics::DEPTH, out.tally.results);
        println!("  {}: {}", topics::CONFIDENCE, out.tally.confidence);
    }
    for (_, topic, _, _, gaps) in &cameras {
        if *gaps > 0 {
            println!(
                "  {topic}: {gaps} frames missed (the recorder fell behind; iceoryx2 dropped the oldest)"
            );
        }
    }
    if lidar_gaps > 0 {
        println!("  {}: {lidar_gaps} scans missed", t.lidar);
    }
    Ok(())
}
