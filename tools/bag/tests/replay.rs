//! `graft-bag replay` end to end: a real graftd over real iceoryx2, the output read back by
//! the independent Python readers (`mcap` + `mcap-ros2-support`) and compared with
//! `graftd infer` on the same frames.

mod common;

use common::*;
use graft_client::schemas::StereoCalibration;
use graft_client::testing::ShmDomain;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;

const FRAMES: u64 = 3;

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path).unwrap().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
}

/// `graftd infer` on frame `name` of the KITTI folder with the test graftd's settings.
fn infer(kitti: &Path, name: &str, dir: &Path) -> Vec<f32> {
    infer_with(kitti, name, dir, &kitti.join("calib").join(format!("{name}.txt")))
}

/// [`infer`] with the calibration in `calib` (KITTI layout).
fn infer_with(kitti: &Path, name: &str, dir: &Path, calib: &Path) -> Vec<f32> {
    let path = |sub: &str, ext: &str| kitti.join(sub).join(format!("{name}.{ext}"));
    let raw = dir.join(format!("infer-{name}.f32"));
    run_ok(
        Command::new(workspace_bin("graftd"))
            .arg("infer")
            .arg("--left")
            .arg(path("image_2", "png"))
            .arg("--right")
            .arg(path("image_3", "png"))
            .arg("--velodyne")
            .arg(path("velodyne", "bin"))
            .arg("--calib")
            .arg(calib)
            .args(["--points", "0", "--iters", &ITERS.to_string(), "--threads", "1"])
            .arg("--model")
            .arg(repo().join("models/golden"))
            .arg("--out")
            .arg(dir.join(format!("infer-{name}.png")))
            .arg("--raw-out")
            .arg(&raw),
    );
    read_f32(&raw)
}

fn replay(domain: &ShmDomain, dir: &Path, input: &Path, out: &Path, rate: &str) -> String {
    replay_with(input, out, rate, &graftd_config(domain, dir))
}

/// [`replay`] with graftd's config file `config`.
fn replay_with(input: &Path, out: &Path, rate: &str, config: &Path) -> String {
    replay_flags(input, out, rate, config, &[]).0
}

#[test]
fn replayed_disparity_equals_graftd_infer_and_python_decodes_every_message() {
    let dir = scratch("replay-infer");
    let kitti = sim_dataset(&dir, FRAMES);
    let input = dir.join("in.mcap");
    run_ok(
        Command::new(graft_bag()).arg("from-kitti").arg(&kitti).arg("--out").arg(&input).args(["--hz", "10"]),
    );
    // The input bag is standard ROS 2 too: Python decodes all of it.
    let read_in = python_read(&input, &dir.join("in"));
    for (topic, n) in [
        ("/camera/left/image_rect", FRAMES),
        ("/camera/right/image_rect", FRAMES),
        ("/lidar/points", FRAMES),
        ("/camera/left/camera_info", 1),
        ("/tf_static", 1),
        ("/graft/calibration", 1),
    ] {
        assert_eq!(read_in["topics"][topic]["count"], n, "{topic}: {}", read_in["topics"]);
    }

    let domain = ShmDomain::new("bag_replay");
    let out = dir.join("out.mcap");
    let summary = replay(&domain, &dir, &input, &out, "max");
    assert!(summary.contains(&format!("frames out: {FRAMES}")), "{summary}");
    assert!(summary.contains("frames dropped: 0"), "{summary}");
    finish(domain);

    let read = python_read(&out, &dir.join("out"));
    let disparity = read["disparity"].as_array().unwrap();
    assert_eq!(disparity.len(), FRAMES as usize, "{read}");
    assert_eq!(read["status"].as_array().unwrap().len(), FRAMES as usize);
    assert_eq!(read["points"].as_array().unwrap().len(), FRAMES as usize);
    // The golden model has no confidence.json: a depth image per result, no confidence.
    assert_eq!(read["topics"]["/graft/depth"]["count"], FRAMES, "{}", read["topics"]);
    assert!(read["topics"].get("/graft/confidence").is_none(), "{}", read["topics"]);
    assert!(summary.contains("with a confidence (/graft/confidence): 0"), "{summary}");
    check_depth(&read, &dir.join("out"));
    let dataset = graft_dataset::KittiDataset::open(&kitti).unwrap();
    for (i, (d, name)) in disparity.iter().zip(dataset.names()).enumerate() {
        let calib =
            StereoCalibration::from_kitti_object_file(kitti.join("calib").join(format!("{name}.txt")))
                .unwrap();
        assert_eq!(d["f"].as_f64().unwrap() as f32, calib.focal_px() as f32, "{d}");
        assert_eq!(d["t"].as_f64().unwrap() as f32, calib.baseline_m() as f32, "{d}");
        assert_eq!(d["valid_window"], serde_json::json!([0, 0, WIDTH, HEIGHT]), "{d}");
        assert_eq!(
            (d["encoding"].as_str(), d["width"].as_u64(), d["height"].as_u64()),
            (Some("32FC1"), Some(WIDTH as u64), Some(HEIGHT as u64))
        );
        // The input stamps: from-kitti spaces frames 100 ms apart from 1.7e9 s.
        assert_eq!(d["stamp_ns"].as_u64().unwrap(), 1_700_000_000_000_000_000 + i as u64 * 100_000_000);
        assert_eq!(d["frame_id"], "camera_left");
        let status = &read["status"][i];
        assert_eq!(status["iterations"], ITERS, "{status}");
        assert!(status["lidar_points_used"].as_u64().unwrap() > 100, "{status}");

        let ours = read_f32(&dir.join("out").join(d["file"].as_str().unwrap()));
        let reference = infer(&kitti, name, &dir);
        assert_eq!(ours.len(), reference.len());
        let worst = ours.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-4, "frame {name}: replay differs from graftd infer by {worst} px");
        assert!(ours.iter().filter(|&&v| v > 0.0).count() > ours.len() / 2, "a dense map");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Each `/graft/depth` image (decoded by Python) is REP 118's depth of its disparity: 32FC1,
/// `f·T/d` metres, NaN where the disparity is invalid, with the disparity's stamp and frame.
fn check_depth(read: &serde_json::Value, dir: &Path) {
    let depths = read["images"]["/graft/depth"].as_array().unwrap();
    assert_eq!(depths.len(), read["disparity"].as_array().unwrap().len());
    for (depth, d) in depths.iter().zip(read["disparity"].as_array().unwrap()) {
        assert_eq!((&depth["stamp_ns"], &depth["frame_id"]), (&d["stamp_ns"], &d["frame_id"]), "{depth}");
        assert_eq!(
            (&depth["encoding"], &depth["width"], &depth["height"]),
            (&d["encoding"], &d["width"], &d["height"])
        );
        let fb = d["f"].as_f64().unwrap() * d["t"].as_f64().unwrap();
        let z = read_f32(&dir.join(depth["file"].as_str().unwrap()));
        let disparity = read_f32(&dir.join(d["file"].as_str().unwrap()));
        assert!(disparity.iter().any(|&v| v > 0.0));
        for (&z, &d) in z.iter().zip(&disparity) {
            if d > 0.0 {
                let want = fb / d as f64;
                assert!(
                    ((z as f64) - want).abs() <= 1e-5 * want,
                    "depth {z} m at disparity {d} px, want {want}"
                );
            } else {
                assert!(z.is_nan(), "an invalid disparity's depth is NaN, not {z}");
            }
        }
    }
}

#[test]
fn a_model_with_a_confidence_puts_it_in_the_bag_beside_the_depth() {
    // The shipped model has a confidence.json: /graft/confidence carries it, one image per
    // result, P in [0, 1], 0 exactly where the disparity is invalid.
    let dir = scratch("replay-confidence");
    let kitti = sim_dataset(&dir, 2);
    let input = dir.join("in.mcap");
    run_ok(Command::new(graft_bag()).arg("from-kitti").arg(&kitti).arg("--out").arg(&input));
    let domain = ShmDomain::new("bag_confidence");
    let out = dir.join("out.mcap");
    let config = graftd_config_for(&domain, &dir, &repo().join("models/default"));
    let summary = replay_with(&input, &out, "max", &config);
    assert!(summary.contains("with a confidence (/graft/confidence): 2"), "{summary}");
    finish(domain);

    let read = python_read(&out, &dir.join("out"));
    check_depth(&read, &dir.join("out"));
    let confidences = read["images"]["/graft/confidence"].as_array().unwrap();
    assert_eq!(confidences.len(), 2, "{}", read["topics"]);
    for (c, d) in confidences.iter().zip(read["disparity"].as_array().unwrap()) {
        assert_eq!((&c["stamp_ns"], &c["encoding"]), (&d["stamp_ns"], &serde_json::json!("32FC1")), "{c}");
        let confidence = read_f32(&dir.join("out").join(c["file"].as_str().unwrap()));
        let disparity = read_f32(&dir.join("out").join(d["file"].as_str().unwrap()));
        assert_eq!(confidence.len(), disparity.len());
        for (&p, &d) in confidence.iter().zip(&disparity) {
            assert!((0.0..=1.0).contains(&p), "{p}");
            assert!(d > 0.0 || p == 0.0, "confidence {p} at an invalid disparity");
        }
        let mean = confidence.iter().sum::<f32>() / confidence.len() as f32;
        assert!(mean > 0.3, "a converged sim answer is mostly sure: mean {mean}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_bag_written_by_python_from_the_standard_definitions_replays() {
    let dir = scratch("replay-python");
    let kitti = sim_dataset(&dir, 2);
    let input = dir.join("python.mcap");
    run_ok(Command::new(python()).arg(script("write_ros2_bag.py")).arg(&kitti).arg(&input).arg("2"));

    let domain = ShmDomain::new("bag_python");
    let out = dir.join("out.mcap");
    // At twice the recorded rate (frames 50 ms apart), paced by the bag's stamps.
    let summary = replay(&domain, &dir, &input, &out, "2");
    assert!(summary.contains("frames out: 2"), "{summary}");
    assert!(
        summary.contains("frames dropped: 0") && summary.contains("(0 without a LiDAR scan)"),
        "{summary}"
    );
    finish(domain);

    let read = python_read(&out, &dir.join("out"));
    let calib = StereoCalibration::from_kitti_object_file(kitti.join("calib/000000.txt")).unwrap();
    let disparity = read["disparity"].as_array().unwrap();
    assert_eq!(disparity.len(), 2, "{read}");
    for d in disparity {
        assert_eq!(d["f"].as_f64().unwrap() as f32, calib.focal_px() as f32, "{d}");
        assert!((d["t"].as_f64().unwrap() - calib.baseline_m()).abs() < 1e-6, "{d}");
    }
    for s in read["status"].as_array().unwrap() {
        // The cloud's x/y/z sit between other fields; the /tf_static chain gives the transform.
        assert!(s["lidar_points_used"].as_u64().unwrap() > 100, "{s}");
        assert!(!s["status_flags"].as_array().unwrap().iter().any(|f| f == "missing_lidar"), "{s}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A 3-frame bag of noise images whose stamps jump by 1.7e9 s after the first, each frame with
/// a scan of `points` points, and graft's calibration (KITTI's rig scaled to WIDTH x HEIGHT).
fn gap_bag(path: &Path, points: usize) {
    use graft_bag::convert::{self, header};
    use graft_bag::{schema, write::BagWriter};
    use graft_client::schemas::{LidarPoint, PixelEncoding};
    let mut calib = StereoCalibration::kitti_default();
    for p in [&mut calib.p_left, &mut calib.p_right] {
        for col in 0..4 {
            p[(0, col)] *= WIDTH as f64 / 1242.0;
            p[(1, col)] *= HEIGHT as f64 / 375.0;
        }
    }
    let mut bag = BagWriter::create(path).unwrap();
    bag.write(
        "/graft/calibration",
        &schema::CALIBRATION,
        0,
        &convert::calibration_msg(header(0, "camera_left"), &calib),
    )
    .unwrap();
    let scan: Vec<LidarPoint> = (0..points)
        .map(|k| LidarPoint {
            x: 5.0 + (k % 97) as f32 * 0.4,
            y: ((k / 97) % 61) as f32 * 0.2 - 6.0,
            z: ((k / 5917) % 17) as f32 * 0.1 - 1.5,
            intensity: 0.5,
        })
        .collect();
    for (i, stamp) in [0u64, 1_700_000_000_000_000_000, 1_700_000_000_100_000_000].into_iter().enumerate() {
        for (topic, frame) in
            [("/camera/left/image_rect", "camera_left"), ("/camera/right/image_rect", "camera_right")]
        {
            let pixels: Vec<u8> = (0..WIDTH * HEIGHT * 3)
                .map(|k| (k.wrapping_mul(2_654_435_761) >> 13) as u8 ^ i as u8)
                .collect();
            let img = convert::ros_image(header(stamp, frame), PixelEncoding::Rgb8, WIDTH, HEIGHT, &pixels);
            bag.write(topic, &schema::IMAGE, stamp, &img).unwrap();
        }
        let cloud = convert::lidar_cloud(header(stamp, "velodyne"), &scan);
        bag.write("/lidar/points", &schema::POINT_CLOUD2, stamp, &cloud).unwrap();
    }
    bag.finish().unwrap();
}

#[test]
fn a_decades_long_stamp_gap_plays_as_max_gap_and_the_configs_limits_admit_a_big_scan() {
    let dir = scratch("replay-gap");
    let input = dir.join("gap.mcap");
    // Over graft's default limit of 262,144 points; the config's [limits] admits it.
    gap_bag(&input, 300_000);
    let domain = ShmDomain::new("bag_gap");
    let config = graftd_config(&domain, &dir);
    let mut toml = std::fs::read_to_string(&config).unwrap();
    toml.push_str("\n[limits]\nmax_points = 400000\n");
    std::fs::write(&config, toml).unwrap();
    let mut replay = Command::new(graft_bag());
    replay.arg("replay").arg(&input).arg("--out").arg(dir.join("out.mcap"));
    replay.args(["--rate", "1.0", "--graftd"]).arg(workspace_bin("graftd")).arg("--config").arg(&config);
    let summary = String::from_utf8_lossy(&run_ok(&mut replay).stdout).into_owned();
    assert!(summary.contains("frames published: 3 (0 without a LiDAR scan)"), "{summary}");
    assert!(summary.contains("frames out: 3"), "{summary}");
    assert!(
        summary
            .contains("stamp gaps over 1.0 s played as 1.0 s (--max-gap-s): 1, the longest 1700000000.0 s"),
        "{summary}"
    );

    // Ctrl-C in the middle of a long gap ends the run with its summary.
    let mut long_gap = Command::new(graft_bag());
    long_gap.arg("replay").arg(&input).arg("--out").arg(dir.join("interrupted.mcap"));
    long_gap.args(["--rate", "1.0", "--max-gap-s", "3600", "--graftd"]).arg(workspace_bin("graftd"));
    long_gap.arg("--config").arg(&config);
    let mut long_gap = Proc::spawn("graft-bag", long_gap).unwrap();
    long_gap.wait_for("graft-bag replay: 3 frames", std::time::Duration::from_secs(120)).unwrap();
    std::thread::sleep(std::time::Duration::from_secs(2));
    long_gap.interrupt();
    let (status, log) = long_gap.wait_exit(std::time::Duration::from_secs(60)).unwrap();
    assert_eq!(status.code(), Some(1), "{log}");
    assert!(log.contains("graft-bag replay summary") && log.contains(", interrupted)"), "{log}");
    assert!(log.contains("not replayed (interrupted)"), "{log}");
    assert!(!log.contains("cannot wait"), "{log}");
    drop(long_gap);
    finish(domain);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// rosbag2 folders as Python `rosbags` writes them (sqlite3 and mcap storage), a lone `.db3`,
/// and sensor_msgs/CompressedImage (png, jpeg) replay, calibrated from CameraInfo and
/// /tf_static; png images (lossless) give the disparity that raw images give; `--out` a
/// folder writes a rosbag2 folder that rosbags reads back.
#[test]
fn rosbag2_folders_db3_files_and_compressed_images_replay_and_a_folder_comes_out() {
    let dir = scratch("replay-rosbag2");
    let kitti = sim_dataset(&dir, 2);
    let write = |name: &str, storage: &str, images: &str| {
        let out = dir.join(name);
        run_ok(
            Command::new(python())
                .arg(script("write_rosbag2.py"))
                .arg(&kitti)
                .arg(&out)
                .args(["2", storage, images]),
        );
        out
    };
    let raw_sqlite = write("raw-sqlite3", "sqlite3", "raw");
    let png_mcap = write("png-mcap", "mcap", "png");
    let jpeg_db3 = write("jpeg-sqlite3", "sqlite3", "jpeg").join("jpeg-sqlite3.db3");
    assert!(jpeg_db3.is_file(), "rosbags names its storage file after the folder");

    let domain = ShmDomain::new("bag_rosbag2");
    let mut maps = Vec::new();
    for (input, name) in [(&raw_sqlite, "raw"), (&png_mcap, "png"), (&jpeg_db3, "jpeg")] {
        let out = dir.join(format!("{name}.mcap"));
        let summary = replay(&domain, &dir, input, &out, "max");
        assert!(
            summary.contains("frames out: 2") && summary.contains("frames dropped: 0"),
            "{name}: {summary}"
        );
        assert!(summary.contains("(0 without a LiDAR scan)"), "{name}: {summary}");
        let read = python_read(&out, &dir.join(name));
        let frames: Vec<Vec<f32>> = read["disparity"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| read_f32(&dir.join(name).join(d["file"].as_str().unwrap())))
            .collect();
        for s in read["status"].as_array().unwrap() {
            assert!(s["lidar_points_used"].as_u64().unwrap() > 100, "{name}: {s}");
        }
        for map in &frames {
            assert!(map.iter().filter(|&&v| v > 0.0).count() > map.len() / 2, "{name}: a dense map");
        }
        maps.push(frames);
    }
    // The output as a rosbag2 folder: Python rosbags opens it and decodes its disparity.
    let folder = dir.join("results");
    let summary = replay(&domain, &dir, &raw_sqlite, &folder, "max");
    assert!(summary.contains("frames out: 2"), "{summary}");
    assert!(folder.join("metadata.yaml").is_file() && folder.join("results_0.mcap").is_file());
    let out = run_ok(Command::new(python()).arg(script("read_rosbag2.py")).arg(&folder));
    let read: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(read["topics"]["/graft/disparity"]["type"], "stereo_msgs/msg/DisparityImage", "{read}");
    for topic in ["/graft/disparity", "/graft/points", "/graft/status"] {
        assert_eq!(read["topics"][topic]["count"], 2, "{topic}: {read}");
    }
    for d in read["disparity"].as_array().unwrap() {
        assert_eq!(
            (d["width"].as_u64(), d["height"].as_u64()),
            (Some(WIDTH as u64), Some(HEIGHT as u64)),
            "{d}"
        );
        assert!(d["f"].as_f64().unwrap() > 150.0 && d["t"].as_f64().unwrap() > 0.5, "{d}");
    }
    finish(domain);
    for (raw, png) in maps[0].iter().zip(&maps[1]) {
        let worst = raw.iter().zip(png).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-4, "png images replay {worst} px away from raw ones");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A KITTI-layout folder holding `copies` copies of the shared real frame `name` (so that a bag
/// from it has one calibration and enough frames for graftd's registration check).
fn real_frame_copies(dir: &Path, name: &str, copies: usize) -> PathBuf {
    let shared = std::env::var_os("GRAFT_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join("../shared"))
        .join("data/kitti-object-sample");
    assert!(shared.exists(), "KITTI sample missing at {} (set GRAFT_SHARED_DIR)", shared.display());
    let root = dir.join("real");
    for (sub, ext) in [("image_2", "png"), ("image_3", "png"), ("velodyne", "bin"), ("calib", "txt")] {
        std::fs::create_dir_all(root.join(sub)).unwrap();
        for i in 0..copies {
            std::fs::copy(
                shared.join(sub).join(format!("{name}.{ext}")),
                root.join(sub).join(format!("{i:06}.{ext}")),
            )
            .unwrap();
        }
    }
    root
}

/// `graft-bag replay` of `input` at `rate` with graftd's config file `config` and extra flags:
/// (stdout, stderr).
fn replay_flags(input: &Path, out: &Path, rate: &str, config: &Path, flags: &[&OsStr]) -> (String, String) {
    let output = run_ok(
        Command::new(graft_bag())
            .arg("replay")
            .arg(input)
            .arg("--out")
            .arg(out)
            // No --shm-prefix: the domain comes from the graftd.toml, for graftd and replay alike.
            .args(["--rate", rate])
            .arg("--graftd")
            .arg(workspace_bin("graftd"))
            .arg("--config")
            .arg(config)
            .args(flags),
    );
    (
        String::from_utf8_lossy(&output.stdout).into_owned(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// Every result's disparity of a replayed bag, decoded by Python, and its statuses.
fn replayed(out: &Path, dir: &Path) -> (Vec<Vec<f32>>, Vec<serde_json::Value>) {
    let read = python_read(out, dir);
    let maps = read["disparity"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| read_f32(&dir.join(d["file"].as_str().unwrap())))
        .collect();
    (maps, read["status"].as_array().unwrap().clone())
}

fn worst_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max)
}

/// A real KITTI frame in ROS conventions through rosbag2 folders that Python `rosbags` wrote,
/// each split into two storage files (sqlite3, mcap): replay equals `graftd infer` with the
/// calibration replay derived (which projects as KITTI's own), and graftd's registration check
/// agrees. The same frame from a converter whose tf already reaches the rectified frame: the
/// check warns and names `--camera-frame rectified`; with it, the answer is the ROS-convention
/// bag's. A calibration moved by 5 px on purpose: the score drops and the warning says so.
#[test]
fn real_kitti_split_rosbag2_bags_replay_as_infer_and_the_registration_check_names_each_misregistration() {
    const COPIES: usize = 4; // the check scores 3 frames; the 4th result carries its verdict
    let dir = scratch("replay-registration");
    let kitti = real_frame_copies(&dir, "000000", COPIES);
    let write = |name: &str, storage: &str, extra: &[&str]| {
        let out = dir.join(name);
        run_ok(
            Command::new(python())
                .arg(script("write_rosbag2.py"))
                .arg(&kitti)
                .arg(&out)
                .args([&COPIES.to_string(), storage, "raw", "split"])
                .args(extra),
        );
        assert!(out.join(format!("{name}_1.{}", if storage == "mcap" { "mcap" } else { "db3" })).is_file());
        out
    };
    let ros = write("ros-sqlite3", "sqlite3", &[]);
    let converter = write("rectified-tf-mcap", "mcap", &["tf=rectified"]);
    let domain = ShmDomain::new("bag_registration");
    let config = graftd_config(&domain, &dir);
    let calib_out = dir.join("ros-calib.txt");
    let flag = |s: &'static str| OsStr::new(s);

    // ROS conventions: as graftd infer, and the check agrees.
    let (summary, log) = replay_flags(
        &ros,
        &dir.join("ros.mcap"),
        "max",
        &config,
        &[flag("--calibration-out"), calib_out.as_os_str()],
    );
    assert!(summary.contains(&format!("frames out: {COPIES}")), "{summary}");
    assert!(summary.contains("LiDAR registration (graftd's check): agrees"), "{summary}");
    assert!(!log.contains("registration check:"), "{log}");
    let (ros_maps, statuses) = replayed(&dir.join("ros.mcap"), &dir.join("ros"));
    let last = statuses.last().unwrap();
    assert_eq!(last["registration"], "agrees", "{last}");
    let good_score = last["registration_score"].as_f64().unwrap();
    assert!(good_score > 0.6, "{last}");
    assert_eq!(statuses[0]["registration"], "unchecked", "{}", statuses[0]);
    let derived = StereoCalibration::from_kitti_object_file(&calib_out).unwrap();
    let kitti_calib = StereoCalibration::from_kitti_object_file(kitti.join("calib/000000.txt")).unwrap();
    let scan = graft_dataset::kitti::read_velodyne(&kitti.join("velodyne/000000.bin")).unwrap();
    // Within 1e-4 px, not exactly: KITTI's Tr_velo_to_cam is a rotation to about 1e-6, tf a
    // unit quaternion (the nearest rotation).
    for p in scan.iter().step_by(97) {
        let x = nalgebra::Vector3::new(p.x as f64, p.y as f64, p.z as f64);
        let in_image =
            |q: &(f64, f64, f64)| q.2 > 1.0 && (0.0..1242.0).contains(&q.0) && (0.0..375.0).contains(&q.1);
        let (a, b) = (derived.project_velo_to_left(x), kitti_calib.project_velo_to_left(x));
        if let (Some(a), Some(b)) = (a.filter(in_image), b.filter(in_image)) {
            assert!((a.0 - b.0).abs() < 1e-4 && (a.1 - b.1).abs() < 1e-4, "{a:?} vs {b:?}");
        }
    }
    let reference = infer_with(&kitti, "000000", &dir, &calib_out);
    for (i, map) in ros_maps.iter().enumerate() {
        let worst = worst_difference(map, &reference);
        assert!(worst <= 1e-4, "frame {i}: replay differs from graftd infer by {worst} px");
    }

    // The converter's tf read as the ROS convention: warned, with both numbers and the flag.
    let (summary, log) = replay_flags(&converter, &dir.join("optical.mcap"), "max", &config, &[]);
    assert!(summary.contains("LiDAR registration (graftd's check): rectified_frame_better"), "{summary}");
    assert!(log.contains("pass --camera-frame rectified") && log.contains(" vs "), "{log}");
    assert_eq!(log.matches("registration check:").count(), 1, "warned once: {log}");
    let (_, statuses) = replayed(&dir.join("optical.mcap"), &dir.join("optical"));
    let last = statuses.last().unwrap();
    assert_eq!(last["registration"], "rectified_frame_better", "{last}");
    assert!(last["status_flags"].as_array().unwrap().iter().any(|f| f == "lidar_misregistered"), "{last}");
    assert!(
        last["registration_alternative_score"].as_f64().unwrap()
            >= last["registration_score"].as_f64().unwrap() + 0.06,
        "{last}"
    );

    // ... and with the flag it is the ROS-convention bag's answer: exactly graftd infer's with
    // the calibration it derived, and all but a few pixels within 1e-3 px of the
    // ROS-convention bag's. The two calibrations are the same rig rounded differently: a LiDAR
    // depth 1e-16 m apart flips an IP-Basic tie, and which way depends on the machine (worst
    // 6.3e-4 px on an AVX-512 Xeon; on an AVX2-only EPYC 535 of 452,880 pixels past 1e-3 px,
    // up to 2.8 px, mean 3e-5 px). A wrong frame moves most guided pixels, not 0.5 %.
    let rectified_calib = dir.join("rectified-calib.txt");
    let (summary, _) = replay_flags(
        &converter,
        &dir.join("rectified.mcap"),
        "max",
        &config,
        &[flag("--camera-frame"), flag("rectified"), flag("--calibration-out"), rectified_calib.as_os_str()],
    );
    assert!(summary.contains("LiDAR registration (graftd's check): agrees"), "{summary}");
    let (maps, _) = replayed(&dir.join("rectified.mcap"), &dir.join("rectified"));
    let reference = infer_with(&kitti, "000000", &dir, &rectified_calib);
    for (i, (a, b)) in maps.iter().zip(&ros_maps).enumerate() {
        let worst = worst_difference(a, &reference);
        assert!(worst <= 1e-4, "frame {i}: --camera-frame rectified differs from graftd infer by {worst} px");
        let apart = a.iter().zip(b).filter(|(a, b)| (*a - *b).abs() > 1e-3).count();
        let mean = a.iter().zip(b).map(|(a, b)| f64::from((a - b).abs())).sum::<f64>() / a.len() as f64;
        assert!(
            apart * 200 <= a.len() && mean <= 1e-3,
            "frame {i}: --camera-frame rectified is more than 1e-3 px from the ROS-convention bag on \
             {apart} of {} pixels (mean difference {mean} px)",
            a.len()
        );
    }

    // A calibration moved 5 px down the image on purpose: a lower score, and a warning that says so.
    let mut shifted = kitti_calib.clone();
    shifted.p_left[(1, 2)] += 5.0;
    shifted.p_right[(1, 2)] += 5.0;
    let shifted_path = dir.join("shifted.txt");
    std::fs::write(&shifted_path, shifted.to_kitti_object_string_exact()).unwrap();
    let (summary, log) = replay_flags(
        &ros,
        &dir.join("shifted.mcap"),
        "max",
        &config,
        &[flag("--calib"), shifted_path.as_os_str()],
    );
    assert!(summary.contains("LiDAR registration (graftd's check): shift_better"), "{summary}");
    assert!(log.contains("px from where the images put it") && log.contains("extrinsic"), "{log}");
    let (_, statuses) = replayed(&dir.join("shifted.mcap"), &dir.join("shifted"));
    let last = statuses.last().unwrap();
    assert!(last["registration_score"].as_f64().unwrap() < good_score - 0.1, "{last} vs {good_score}");
    let dy = last["registration_shift_px"][1].as_f64().unwrap();
    assert!((-8.0..=-2.0).contains(&dy), "points moved down 5 px are found up: {last}");
    finish(domain);
    std::fs::remove_dir_all(&dir).unwrap();
}
