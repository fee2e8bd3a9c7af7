//! graft-ros2 on a live ROS 2 graph, end to end: an independent peer (Python Cyclone DDS, the
//! DDS ROS 2's rmw_cyclonedds uses, with ROS 2's IDL names) publishes graft-sim frames as
//! stereo and LiDAR drivers would; graft-ros2 and a real graftd (over real iceoryx2) answer;
//! every message the node publishes is decoded by the peer and checked here against
//! `graftd infer` on the same frames.
//!
//! DDS discovery multicasts on every interface it sees, so the whole exchange runs inside a
//! private network namespace this test makes (`unshare --net`, `lo` up with multicast on): no
//! packet leaves the machine. Where the namespace cannot be made (not root, no `unshare`), the
//! test says why and skips.

use graft_client::schemas::StereoCalibration;
use graft_harness::{assert_no_leftovers, ShmDomain};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The frame size of most runs (small: fast in a debug build).
const WIDTH: u32 = 320;
const HEIGHT: u32 = 96;
/// KITTI's, for the main run (`SIZE_KEY` in its `env`).
const KITTI_SIZE: &str = "1242x375";
const SIZE_KEY: &str = "GRAFT_TEST_SIZE";
const FRAMES: usize = 3;
/// Refinement iterations of graftd and `graftd infer` (fixed: deterministic).
const ITERS: u32 = 3;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path).unwrap().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
}

/// Whether this machine lets the test make a private network namespace (and why not).
fn namespace_available() -> Result<(), String> {
    let out = Command::new("unshare")
        .args(["--net", "sh", "-c", "ip link set lo up && ip link set lo multicast on"])
        .output()
        .map_err(|e| format!("no unshare: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("unshare --net failed (needs root): {}", String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// `graftd infer` on frame `name` with the test graftd's settings and the calibration file
/// `calib`.
fn infer(kitti: &Path, name: &str, calib: &Path, dir: &Path) -> Vec<f32> {
    let path = |sub: &str, ext: &str| kitti.join(sub).join(format!("{name}.{ext}"));
    let raw = dir.join(format!("infer-{name}.f32"));
    let out = Command::new(graft_harness::workspace_bin("graftd").unwrap())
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
        .arg(&raw)
        .output()
        .unwrap();
    assert!(out.status.success(), "graftd infer: {}", String::from_utf8_lossy(&out.stderr));
    read_f32(&raw)
}

/// One run of the peer (and so of graft-ros2 and graftd) in its own network namespace:
/// `frames` graft-sim frames from `dir`/kitti; the peer's JSON summary, its output folder
/// and the iceoryx2 domain (to check for leftovers). None when no namespace can be made.
fn run_peer(
    name: &str,
    frames: usize,
    env: &[(&str, &str)],
) -> Option<(serde_json::Value, PathBuf, ShmDomain)> {
    run_peer_with(name, frames, env, Graftd::StartedByTheNode, &[])
}

/// The model every test graftd runs: the golden one (no confidence.json), unless a test sets
/// `GRAFT_TEST_MODEL` in its `env` (which the peer ignores).
const MODEL_KEY: &str = "GRAFT_TEST_MODEL";

/// Who runs graftd in a [`run_peer_with`].
#[derive(Clone, Copy, PartialEq)]
enum Graftd {
    /// `graft-ros2 --graftd`.
    StartedByTheNode,
    /// The peer (`GRAFT_PEER_GRAFTD`), so that it can kill and restart it; the node attaches.
    RunByThePeer,
}

/// [`run_peer`] with graftd run by `graftd` and `node_args` for graft-ros2.
fn run_peer_with(
    name: &str,
    frames: usize,
    env: &[(&str, &str)],
    graftd: Graftd,
    node_args: &[&str],
) -> Option<(serde_json::Value, PathBuf, ShmDomain)> {
    if let Err(why) = namespace_available() {
        eprintln!("SKIPPED: this DDS test runs only inside a private network namespace: {why}");
        return None;
    }
    let (width, height) = env.iter().find(|(k, _)| *k == SIZE_KEY).map_or((WIDTH, HEIGHT), |(_, v)| {
        let (w, h) = v.split_once('x').expect("WxH");
        (w.parse().unwrap(), h.parse().unwrap())
    });
    let dir = std::env::temp_dir().join(format!("graft-ros2-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let kitti = dir.join("kitti");
    let sim =
        graft_sim::Simulator::new(graft_sim::SceneConfig::default().with_size(width, height).with_seed(7))
            .unwrap();
    let writer = graft_dataset::KittiWriter::create(&kitti).unwrap();
    for i in 0..frames as u64 {
        writer.write(&sim.render(i)).unwrap();
    }
    let domain = ShmDomain::new(&format!("ros2_{name}"));
    let config = dir.join("graftd.toml");
    std::fs::write(
        &config,
        format!(
            "[service]\nshm_prefix = \"{}\"\n\n[engine]\nmodel_dir = \"{}\"\nintra_threads = 1\nwarm_up_size = [{width}, {height}]\n\n\
             [engine.policy]\nmax_iters = {ITERS}\n\n[deadline]\nbudget_ms = 60000.0\n\n[sync]\nmax_age_ms = 60000.0\n",
            domain.prefix(),
            repo().join(env.iter().find(|(k, _)| *k == MODEL_KEY).map_or("models/golden", |(_, v)| v)).display()
        ),
    )
    .unwrap();

    let python = repo().join("models/.venv/bin/python");
    assert!(python.exists(), "{} missing: run models/setup-venv.sh (scripts/test.sh does)", python.display());
    let peer = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/ros2_peer.py");
    // Inside the namespace: lo up with multicast, Cyclone DDS on lo only, then the peer, which
    // starts graft-ros2, which starts graftd.
    let script = "ip link set lo up && ip link set lo multicast on && exec \"$@\"";
    let graftd_exe = graft_harness::workspace_bin("graftd").unwrap();
    let mut command = Command::new("unshare");
    command
        .args(["--net", "sh", "-c", script, "sh"])
        .arg(&python)
        .arg(&peer)
        .arg(&kitti)
        .arg(dir.join("out"))
        .arg(frames.to_string())
        .arg("--")
        .arg(env!("CARGO_BIN_EXE_graft-ros2"));
    match graftd {
        Graftd::StartedByTheNode => {
            command.arg("--graftd").arg(&graftd_exe);
        }
        Graftd::RunByThePeer => {
            command.env(
                "GRAFT_PEER_GRAFTD",
                format!("{} run --config {}", graftd_exe.display(), config.display()),
            );
        }
    }
    let output = command
        .arg("--config")
        .arg(&config)
        .args(["--points-stride", "8"])
        .args(node_args)
        .arg("--calibration-out")
        .arg(dir.join("calib_node.txt"))
        .env(
            "CYCLONEDDS_URI",
            "<CycloneDDS><Domain><General><Interfaces><NetworkInterface name=\"lo\"/></Interfaces></General></Domain></CycloneDDS>",
        )
        .envs(env.iter().copied())
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "the ROS 2 peer failed ({}):\n{}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    let read: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(read["exit"], 0, "graft-ros2 exit on SIGINT:\n{}", read["log"].as_str().unwrap_or_default());
    Some((read, dir, domain))
}

#[test]
fn a_ros2_stereo_stream_comes_back_as_graftds_disparity_depth_and_status() {
    // A KITTI-size stream: 1242x375 images and a full 64-beam scan per frame.
    let Some((read, dir, domain)) = run_peer("live", FRAMES, &[(SIZE_KEY, KITTI_SIZE)]) else { return };
    let (kitti, out_dir) = (dir.join("kitti"), dir.join("out"));
    let log = read["log"].as_str().unwrap_or_default();
    let disparity = read["disparity"].as_array().unwrap();
    assert_eq!(disparity.len(), FRAMES, "one disparity per frame:\n{log}");
    assert_eq!(read["depth"].as_array().unwrap().len(), FRAMES);
    assert_eq!(read["status"].as_array().unwrap().len(), FRAMES);
    assert_eq!(read["points2"].as_array().unwrap().len(), FRAMES);
    assert!(read["confidence"].as_array().unwrap().is_empty(), "the golden model has no confidence");
    // /diagnostics once a second: graftd running, what came through.
    let diagnostics = read["diagnostics"].as_array().unwrap();
    assert!(!diagnostics.is_empty(), "no /diagnostics:\n{log}");
    let rig = StereoCalibration::from_kitti_object_file(kitti.join("calib/000000.txt")).unwrap();
    for d in diagnostics {
        assert_eq!(d["values"]["graftd"], "running", "{d}");
        let calibration = d["values"]["calibration"].as_str().unwrap();
        assert!(calibration.starts_with(&format!("f {:.3} px", rig.focal_px())), "{d}");
    }
    assert!(diagnostics.iter().any(|d| d["level"] == 0 && d["message"] == "ok"), "{diagnostics:?}");
    let dataset = graft_dataset::KittiDataset::open(&kitti).unwrap();
    let node_calib = StereoCalibration::from_kitti_object_file(dir.join("calib_node.txt")).unwrap();
    let published = StereoCalibration::from_kitti_object_file(out_dir.join("calib_published.txt")).unwrap();
    let worst = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    assert!(worst(node_calib.p_left.as_slice(), published.p_left.as_slice()) < 1e-9, "{node_calib:?}");
    assert!(worst(node_calib.p_right.as_slice(), published.p_right.as_slice()) < 1e-9, "{node_calib:?}");
    assert!(worst(node_calib.r0_rect.as_slice(), published.r0_rect.as_slice()) < 1e-12, "{node_calib:?}");
    assert!(
        worst(node_calib.velo_to_cam.as_slice(), published.velo_to_cam.as_slice()) < 1e-9,
        "{node_calib:?}"
    );
    for (i, (d, name)) in disparity.iter().zip(dataset.names()).enumerate() {
        let sent = &read["sent"][i];
        assert_eq!(d["stamp_ns"], sent["stamp_ns"], "stamped with the left image's header");
        assert_eq!(d["frame_id"], "camera_left");
        let calib =
            StereoCalibration::from_kitti_object_file(kitti.join("calib").join(format!("{name}.txt")))
                .unwrap();
        assert!((d["f"].as_f64().unwrap() - calib.focal_px()).abs() < 1e-3, "{d}");
        assert!((d["t"].as_f64().unwrap() - calib.baseline_m()).abs() < 1e-5, "{d}");
        assert_eq!(d["valid_window"], serde_json::json!([0, 0, 1242, 375]), "{d}");
        let status = &read["status"][i];
        assert_eq!(
            (&status["stamp_ns"], &status["iterations"]),
            (&sent["stamp_ns"], &serde_json::json!(ITERS))
        );
        assert!(status["lidar_points_used"].as_u64().unwrap() > 100, "guided by the cloud: {status}");
        assert_eq!(read["points2"][i]["frame_id"], "camera_left");
        assert_eq!(
            read["points2"][i]["fields"],
            serde_json::json!(["x", "y", "z", "rgb"]),
            "coloured from the left image"
        );
        assert!(read["points2"][i]["width"].as_u64().unwrap() > 100, "{}", read["points2"][i]);

        let ours = read_f32(&out_dir.join(d["file"].as_str().unwrap()));
        // The reference: graftd infer with the calibration the node derived (to the bit: at
        // the 1e-16 level a LiDAR point's depth can tie-break IP-Basic the other way), which
        // is the one the peer's messages describe (checked below).
        let reference = infer(&kitti, name, &dir.join("calib_node.txt"), &dir);
        assert_eq!(ours.len(), reference.len());
        let worst = ours.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-4, "frame {name}: graft-ros2 differs from graftd infer by {worst} px");
        // REP 118 depth: f·T/d in metres, NaN where the disparity is invalid.
        let depth = &read["depth"][i];
        assert_eq!(
            (&depth["stamp_ns"], &depth["encoding"]),
            (&sent["stamp_ns"], &serde_json::json!("32FC1"))
        );
        let z = read_f32(&out_dir.join(depth["file"].as_str().unwrap()));
        let fb = d["f"].as_f64().unwrap() * d["t"].as_f64().unwrap();
        for (&z, &d) in z.iter().zip(&ours) {
            if d > 0.0 {
                let want = fb / d as f64;
                assert!((z as f64 - want).abs() <= 1e-5 * want, "depth {z} at disparity {d}");
            } else {
                assert!(z.is_nan());
            }
        }
    }
    assert_no_leftovers(domain);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_camera_info_that_changes_mid_stream_is_used_from_then_on_and_logged() {
    // The right camera_info's baseline grows by 10 % from frame 2 on: the node logs it and
    // sends the new calibration; the results before say the old baseline, the last the new.
    let Some((read, dir, domain)) = run_peer("camera-info", 4, &[("GRAFT_PEER_CHANGE_BASELINE_AT", "2")])
    else {
        return;
    };
    let log = read["log"].as_str().unwrap_or_default();
    let t: Vec<f64> =
        read["disparity"].as_array().unwrap().iter().map(|d| d["t"].as_f64().unwrap()).collect();
    assert_eq!(t.len(), 4, "{log}");
    let calib = StereoCalibration::from_kitti_object_file(dir.join("kitti/calib/000000.txt")).unwrap();
    let (old, new) = (calib.baseline_m(), calib.baseline_m() * 1.1);
    assert!((t[0] - old).abs() < 1e-5 && (t[1] - old).abs() < 1e-5, "before the change: {t:?}");
    // Frame 2 may meet graftd before or after its new calibration (two services); frame 3 not.
    assert!((t[3] - new).abs() < 1e-5, "after the change: {t:?} (want {new})");
    assert!(log.contains("camera_info changed: baseline"), "logged:\n{log}");
    assert_no_leftovers(domain);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_graftd_that_dies_is_reported_and_a_restarted_one_is_used() {
    // The peer runs graftd itself and kills it before frame 2 (SIGKILL), sends frame 2 into
    // the gap, starts graftd again: the node keeps running, /diagnostics says ERROR while
    // graftd is gone, and frames 3 and 4 come back from the new graftd (the calibration
    // offered to it again).
    let env = [("GRAFT_PEER_KILL_GRAFTD_AT", "2")];
    let Some((read, dir, domain)) = run_peer_with("graftd-restart", 5, &env, Graftd::RunByThePeer, &[])
    else {
        return;
    };
    let log = read["log"].as_str().unwrap_or_default();
    let stamps: Vec<u64> =
        read["status"].as_array().unwrap().iter().map(|s| s["stamp_ns"].as_u64().unwrap()).collect();
    let sent: Vec<u64> =
        read["sent"].as_array().unwrap().iter().map(|s| s["stamp_ns"].as_u64().unwrap()).collect();
    assert_eq!(stamps, [sent[0], sent[1], sent[3], sent[4]], "results before and after the outage:\n{log}");
    let diagnostics = read["diagnostics"].as_array().unwrap();
    assert!(
        diagnostics.iter().any(|d| d["level"] == 2 && d["values"]["graftd"] == "not running"),
        "/diagnostics reports the outage: {diagnostics:?}"
    );
    assert_eq!(diagnostics.last().unwrap()["values"]["graftd"], "running", "{diagnostics:?}");
    // A killed graftd leaves its shared memory behind; the domain is cleaned, not judged.
    let _ = domain.finish();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_lidar_that_stops_leaves_frames_unguided_and_flagged_and_a_restarted_camera_driver_is_taken() {
    // The LiDAR stops from frame 2 on; the stereo driver's participant goes away before frame
    // 4 and a new one comes: every frame still gets its answer, the unguided ones flagged
    // `missing_lidar`, and the node never stops.
    let env = [("GRAFT_PEER_LIDAR_STOPS_AT", "2"), ("GRAFT_PEER_CAMERAS_RESTART_AT", "4")];
    let Some((read, dir, domain)) = run_peer("lidar-stops", 5, &env) else { return };
    let log = read["log"].as_str().unwrap_or_default();
    let status = read["status"].as_array().unwrap();
    assert_eq!(status.len(), 5, "every frame answered:\n{log}");
    for (i, s) in status.iter().enumerate() {
        assert_eq!(s["stamp_ns"], read["sent"][i]["stamp_ns"], "{s}");
        let flagged = s["status_flags"].as_array().unwrap().iter().any(|f| f == "missing_lidar");
        assert_eq!(flagged, i >= 2, "frame {i}: missing_lidar iff the LiDAR had stopped: {s}");
        if i < 2 {
            assert!(s["lidar_points_used"].as_u64().unwrap() > 100, "{s}");
        }
    }
    assert!(
        log.contains("graft-ros2 summary: 5 image pairs in, 5 results out (3 without a LiDAR scan)"),
        "{log}"
    );
    assert_no_leftovers(domain);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn raw_images_are_rectified_with_their_camera_info_before_graftd_sees_them() {
    // image_raw topics (rectification on by their name) with camera_infos whose rectification
    // is the identity (no distortion, R = I, K = P's): the rectified images are the raw ones,
    // so the answer equals graftd infer's on the files, with the node's calibration.
    let args = ["--left-image", "left/image_raw", "--right-image", "right/image_raw"];
    let Some((read, dir, domain)) =
        run_peer_with("raw", 2, &[("GRAFT_PEER_RAW", "1")], Graftd::StartedByTheNode, &args)
    else {
        return;
    };
    let log = read["log"].as_str().unwrap_or_default();
    assert!(log.contains("rectifying left/image_raw and right/image_raw"), "{log}");
    let disparity = read["disparity"].as_array().unwrap();
    assert_eq!(disparity.len(), 2, "{log}");
    let kitti = dir.join("kitti");
    let dataset = graft_dataset::KittiDataset::open(&kitti).unwrap();
    for (d, name) in disparity.iter().zip(dataset.names()) {
        let ours = read_f32(&dir.join("out").join(d["file"].as_str().unwrap()));
        let reference = infer(&kitti, name, &dir.join("calib_node.txt"), &dir);
        let worst = ours.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-4, "frame {name}: {worst} px from graftd infer");
    }
    assert_no_leftovers(domain);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_model_with_a_confidence_publishes_it_and_colours_points2_with_it() {
    let env = [(MODEL_KEY, "models/default")];
    let Some((read, dir, domain)) = run_peer("confidence", 2, &env) else { return };
    let log = read["log"].as_str().unwrap_or_default();
    let confidence = read["confidence"].as_array().unwrap();
    assert_eq!(confidence.len(), 2, "one confidence per result:\n{log}");
    for (c, d) in confidence.iter().zip(read["disparity"].as_array().unwrap()) {
        assert_eq!((&c["stamp_ns"], &c["encoding"]), (&d["stamp_ns"], &serde_json::json!("32FC1")));
        let p = read_f32(&dir.join("out").join(c["file"].as_str().unwrap()));
        let disparity = read_f32(&dir.join("out").join(d["file"].as_str().unwrap()));
        assert!(p.iter().zip(&disparity).all(|(&p, &d)| (0.0..=1.0).contains(&p) && (d > 0.0 || p == 0.0)));
        assert!(p.iter().sum::<f32>() / p.len() as f32 > 0.3, "mostly sure on a sim frame");
    }
    for points in read["points2"].as_array().unwrap() {
        assert_eq!(points["fields"], serde_json::json!(["x", "y", "z", "rgb", "confidence"]), "{points}");
    }
    assert_no_leftovers(domain);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_lidar_transform_can_come_on_tf() {
    // The LiDAR transform broadcast on /tf with every frame (no /tf_static): the frames are
    // guided by it, and the answer equals graftd infer's with the node's calibration.
    let Some((read, dir, domain)) = run_peer("tf", 2, &[("GRAFT_PEER_TF_DYNAMIC", "1")]) else { return };
    let log = read["log"].as_str().unwrap_or_default();
    let status = read["status"].as_array().unwrap();
    assert_eq!(status.len(), 2, "{log}");
    assert!(status.iter().all(|s| s["lidar_points_used"].as_u64().unwrap() > 100), "{status:?}");
    let kitti = dir.join("kitti");
    let dataset = graft_dataset::KittiDataset::open(&kitti).unwrap();
    for (d, name) in read["disparity"].as_array().unwrap().iter().zip(dataset.names()) {
        let ours = read_f32(&dir.join("out").join(d["file"].as_str().unwrap()));
        let reference = infer(&kitti, name, &dir.join("calib_node.txt"), &dir);
        let worst = ours.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-4, "frame {name}: {worst} px from graftd infer");
    }
    assert_no_leftovers(domain);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_stereo_driver_process_killed_and_started_again_is_taken_again() {
    // The stereo driver runs as a process of its own; the peer SIGKILLs it before frame 2
    // (no goodbye on the graph) and starts a new one: every frame is answered, the node never
    // stops.
    let Some((read, dir, domain)) = run_peer("driver-killed", 4, &[("GRAFT_PEER_DRIVER_KILLED_AT", "2")])
    else {
        return;
    };
    let log = read["log"].as_str().unwrap_or_default();
    let stamps: Vec<&serde_json::Value> =
        read["status"].as_array().unwrap().iter().map(|s| &s["stamp_ns"]).collect();
    let sent: Vec<&serde_json::Value> =
        read["sent"].as_array().unwrap().iter().map(|s| &s["stamp_ns"]).collect();
    assert_eq!(stamps, sent, "every frame answered, before and after the driver died:\n{log}");
    assert_eq!(read["exit"], 0);
    assert_no_leftovers(domain);
    std::fs::remove_dir_all(&dir).unwrap();
}
