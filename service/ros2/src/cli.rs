//! The command line: the flags, their enums, and `--params FILE`.

use anyhow::{Context as _, Result};
use clap::Parser;
use graft_bag::convert::CameraFrame;
use graft_bag::read::Rectification;
use std::path::PathBuf;

#[derive(Parser)]
// A flag given twice keeps its last value (a --params file's, then the command line's).
#[command(args_override_self = true)]
#[command(
    name = "graft-ros2",
    version,
    about = "graft on a live ROS 2 graph (stereo_image_proc's topics in, disparity, depth, confidence, points and status out)"
)]
pub(crate) struct Args {
    /// Start this graftd (`graftd run`) and stop it on exit; without it the node attaches to a
    /// running graftd.
    #[arg(long)]
    pub(crate) graftd: Option<PathBuf>,
    /// graftd's config file: passed to a started graftd, and its `[service]` prefixes and
    /// `[limits]` are the node's too.
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Service name prefix (graftd's `service.prefix`) [default: graft, or the --config's].
    #[arg(long)]
    pub(crate) prefix: Option<String>,
    /// iceoryx2 domain (graftd's `service.shm_prefix`) [default: the --config's].
    #[arg(long)]
    pub(crate) shm_prefix: Option<String>,
    /// The ROS 2 node's name.
    #[arg(long, default_value = "graft")]
    pub(crate) node_name: String,
    /// The ROS 2 node's namespace: relative topic names resolve under it.
    #[arg(long, default_value = "/")]
    pub(crate) namespace: String,
    /// The ROS 2 domain id (`ROS_DOMAIN_ID`).
    #[arg(long, default_value_t = 0)]
    pub(crate) domain_id: u16,
    #[command(flatten)]
    pub(crate) topics: Topics,
    #[command(flatten)]
    pub(crate) qos: QosFlags,
    /// How left and right images pair: `exact` stamps, or `approximate` (within --slop-ms),
    /// as stereo_image_proc's `approximate_sync`.
    #[arg(long, value_enum, default_value_t = Sync::Exact)]
    pub(crate) sync: Sync,
    /// The largest stamp difference of an approximate pair.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) slop_ms: f64,
    /// A LiDAR scan guides the pair whose stamp is within this of its own.
    #[arg(long, default_value_t = 60.0)]
    pub(crate) lidar_tolerance_ms: f64,
    /// Images kept per camera while waiting for their pair (the oldest goes first).
    #[arg(long, default_value_t = 5)]
    pub(crate) queue_size: usize,
    /// Rectify the images with their camera_info (D, K, R, P) as stereo_image_proc does:
    /// `auto` when the left topic is an `image_raw`.
    #[arg(long, value_enum, default_value_t = Rectification::Auto)]
    pub(crate) rectify: Rectification,
    /// How camera_info and tf are read (see graft-bag replay --camera-frame).
    #[arg(long, value_enum, default_value_t = CameraFrame::Optical)]
    pub(crate) camera_frame: CameraFrame,
    /// Back-project every N-th pixel of every N-th row into `points2`.
    #[arg(long, default_value_t = 4)]
    pub(crate) points_stride: u32,
    /// Write each calibration the node derives from camera_info and tf (and sends to graftd)
    /// to this file, KITTI object layout (what `graftd infer --calib` reads).
    #[arg(long)]
    pub(crate) calibration_out: Option<PathBuf>,
    /// A TOML file of flags (`left_image = "cam/left/image_raw"`, `slop_ms = 5`, ...), read
    /// in place: the flags after it win.
    #[arg(long, value_name = "FILE")]
    pub(crate) params: Option<PathBuf>,
    /// Stop after this many results (0: run until SIGINT or SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub(crate) max_results: u64,
}

/// The QoS of the node's subscriptions (not `/tf_static`, always latched) and publications.
#[derive(clap::Args, Clone, Debug)]
pub(crate) struct QosFlags {
    /// Subscriptions' reliability (a best-effort one also takes a reliable publisher's).
    #[arg(long, value_enum, default_value_t = Reliability::BestEffort)]
    pub(crate) input_reliability: Reliability,
    /// Subscriptions' history depth (keep last N).
    #[arg(long, default_value_t = 5)]
    pub(crate) input_depth: usize,
    /// Publications' reliability.
    #[arg(long, value_enum, default_value_t = Reliability::Reliable)]
    pub(crate) output_reliability: Reliability,
    /// Publications' history depth (keep last N).
    #[arg(long, default_value_t = 5)]
    pub(crate) output_depth: usize,
}

/// Every topic the node uses, remappable (relative names resolve under --namespace).
#[derive(clap::Args, Clone, Debug)]
pub(crate) struct Topics {
    /// sensor_msgs/Image (rgb8, bgr8, mono8), rectified.
    #[arg(long, default_value = "left/image_rect")]
    pub(crate) left_image: String,
    /// sensor_msgs/Image, rectified.
    #[arg(long, default_value = "right/image_rect")]
    pub(crate) right_image: String,
    /// sensor_msgs/CameraInfo of the left camera.
    #[arg(long, default_value = "left/camera_info")]
    pub(crate) left_info: String,
    /// sensor_msgs/CameraInfo of the right camera.
    #[arg(long, default_value = "right/camera_info")]
    pub(crate) right_info: String,
    /// sensor_msgs/PointCloud2 with float32 x, y, z.
    #[arg(long, default_value = "points")]
    pub(crate) points: String,
    /// tf2_msgs/TFMessage: the LiDAR to camera transform.
    #[arg(long, default_value = "/tf_static")]
    pub(crate) tf_static: String,
    /// tf2_msgs/TFMessage: transforms that move (a LiDAR not rigidly mounted); the newest of
    /// each applies from the next frame on.
    #[arg(long, default_value = "/tf")]
    pub(crate) tf: String,
    /// Out: stereo_msgs/DisparityImage.
    #[arg(long, default_value = "disparity")]
    pub(crate) disparity: String,
    /// Out: sensor_msgs/Image 32FC1, metres, NaN where invalid (REP 118).
    #[arg(long, default_value = "depth")]
    pub(crate) depth: String,
    /// Out: sensor_msgs/Image 32FC1, P(|error| <= 1 px) per pixel, when graftd sends one.
    #[arg(long, default_value = "confidence")]
    pub(crate) confidence: String,
    /// Out: sensor_msgs/PointCloud2 (x, y, z in the left camera's frame).
    #[arg(long, default_value = "points2")]
    pub(crate) points2: String,
    /// Out: graft_msgs/Status (iterations, flags, stage timings, latency).
    #[arg(long, default_value = "status")]
    pub(crate) status: String,
    /// Out: diagnostic_msgs/DiagnosticArray once a second (rates, iterations, deadline misses,
    /// drops by reason, whether graftd runs).
    #[arg(long, default_value = "/diagnostics")]
    pub(crate) diagnostics: String,
}

/// How the two cameras' images pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Sync {
    /// Equal stamps (hardware-triggered cameras).
    Exact,
    /// The newest pair within the slop.
    Approximate,
}

/// A QoS reliability, as the flags name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Reliability {
    /// Drop what does not arrive (rclcpp's `SensorDataQoS`).
    BestEffort,
    /// Resend until acknowledged (rclcpp's default).
    Reliable,
}

/// The command line with a `--params FILE` (TOML: each key a flag's name, e.g.
/// `left_image = "cam/left/image_raw"` or `slop-ms = 5`) expanded in place of it: the flags
/// after it on the command line win (clap keeps a repeated flag's last value).
pub(crate) fn with_params_file(argv: Vec<String>) -> Result<Vec<String>> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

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
}
