//! `graft-bag replay` end to end: a real graftd over real iceoryx2, the output read back by
//! the independent Python readers (`mcap` + `mcap-ros2-support`) and compared with
//! `graftd infer` on the same frames.

mod common;

use common::*;
use graft_client::schemas::StereoCalibration;
use graft_client::testing::ShmDomain;
use std::path::Path;
use std::process::Command;

const FRAMES: u64 = 3;

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path).unwrap().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
}

/// `graftd infer` on frame `name` of the KITTI folder with the test graftd's settings.
fn infer(kitti: &Path, name: &str, dir: &Path) -> Vec<f32> {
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
            .arg(path("calib", "txt"))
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
            .arg(graftd_config(domain, dir)),
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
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
