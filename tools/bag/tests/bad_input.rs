//! Bags replay cannot use, whole or in part: each is a clear error naming the topic (and the
//! message index), or a counted skip of just the unusable messages; never silent.

mod common;

use graft_bag::convert::{self, header};
use graft_bag::msg::{Image, TfMessage};
use graft_bag::read::{read_bag, ReadError, ReadOptions};
use graft_bag::schema;
use graft_bag::write::BagWriter;
use graft_client::schemas::{LidarPoint, PixelEncoding, StereoCalibration};
use std::path::{Path, PathBuf};
use std::process::Command;

const W: u32 = 155;
const H: u32 = 47;

/// KITTI's rig scaled to a W x H image.
fn calib() -> StereoCalibration {
    let mut c = StereoCalibration::kitti_default();
    for p in [&mut c.p_left, &mut c.p_right] {
        for col in 0..4 {
            p[(0, col)] *= 0.125;
            p[(1, col)] *= 0.125;
        }
    }
    c
}

#[derive(Clone, Copy, PartialEq)]
enum Flaw {
    None,
    NoLidar,
    Yuv { frame: usize },
    SmallRight { frame: usize },
    NoZ { frame: usize },
    LidarIsImage,
}

/// A 4-frame bag at 10 Hz with one flaw.
fn bag(dir: &Path, name: &str, flaw: Flaw) -> PathBuf {
    let path = dir.join(format!("{name}.mcap"));
    let mut bag = BagWriter::create(&path).unwrap();
    let c = calib();
    let (li, ri) = convert::camera_infos(header(0, "camera_left"), header(0, "camera_right"), &c, W, H);
    bag.write("/camera/left/camera_info", &schema::CAMERA_INFO, 0, &li).unwrap();
    bag.write("/camera/right/camera_info", &schema::CAMERA_INFO, 0, &ri).unwrap();
    let tf = TfMessage { transforms: vec![convert::lidar_transform(header(0, "camera_left"), "lidar", &c)] };
    bag.write("/tf_static", &schema::TF_MESSAGE, 0, &tf).unwrap();
    for i in 0..4usize {
        let stamp = 1_000_000_000 + i as u64 * 100_000_000;
        for (topic, frame) in
            [("/camera/left/image_rect", "camera_left"), ("/camera/right/image_rect", "camera_right")]
        {
            let small = flaw == Flaw::SmallRight { frame: i } && frame == "camera_right";
            let w = if small { W - 1 } else { W };
            // Noise, so that the chunks are most of the file and a cut lands in them.
            let pixels: Vec<u8> =
                (0..w * H * 3).map(|k| (k.wrapping_mul(2_654_435_761) >> 13) as u8 ^ i as u8).collect();
            let mut img: Image = convert::ros_image(header(stamp, frame), PixelEncoding::Rgb8, w, H, &pixels);
            if flaw == (Flaw::Yuv { frame: i }) && frame == "camera_left" {
                img.encoding = "yuv422".into();
            }
            bag.write(topic, &schema::IMAGE, stamp, &img).unwrap();
        }
        let points = vec![LidarPoint { x: 10.0, y: 0.5, z: -1.0, intensity: 0.3 }; 50];
        let mut cloud = convert::lidar_cloud(header(stamp, "lidar"), &points);
        match flaw {
            Flaw::NoLidar => continue,
            Flaw::NoZ { frame } if frame == i => cloud.fields.retain(|f| f.name != "z"),
            Flaw::LidarIsImage => {
                let img = convert::ros_image(header(stamp, "lidar"), PixelEncoding::Mono8, 1, 1, &[0]);
                bag.write("/lidar/points", &schema::IMAGE, stamp, &img).unwrap();
                continue;
            }
            _ => {}
        }
        bag.write("/lidar/points", &schema::POINT_CLOUD2, stamp, &cloud).unwrap();
    }
    bag.finish().unwrap();
    path
}

#[test]
fn a_clean_bag_reads_with_the_ros_calibration() {
    let dir = common::scratch("bad-clean");
    let inputs = read_bag(&bag(&dir, "clean", Flaw::None), &ReadOptions::default(), None).unwrap();
    assert_eq!(inputs.frames.len(), 4);
    assert!(inputs.skipped.is_empty(), "{:?}", inputs.skipped);
    assert!(inputs.frames.iter().all(|f| f.lidar.as_ref().is_some_and(|s| s.points.len() == 50)));
    let c = &inputs.calibration;
    assert!(
        (c.focal_px() - calib().focal_px()).abs() < 1e-12
            && (c.baseline_m() - calib().baseline_m()).abs() < 1e-12
    );
    assert!((c.velo_to_cam - calib().velo_to_cam).abs().max() < 1e-4);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_missing_topic_is_an_error_naming_it_and_what_the_bag_has() {
    let dir = common::scratch("bad-missing");
    let err = read_bag(&bag(&dir, "nolidar", Flaw::NoLidar), &ReadOptions::default(), None).unwrap_err();
    assert!(matches!(err, ReadError::MissingTopic { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("/lidar/points") && text.contains("/camera/left/image_rect (sensor_msgs/msg/Image, 4)"),
        "{text}"
    );
    assert!(text.contains("--lidar-topic"), "{text}");

    // The command line says the same and fails.
    let out = Command::new(common::graft_bag())
        .arg("replay")
        .arg(dir.join("nolidar.mcap"))
        .arg("--out")
        .arg(dir.join("out.mcap"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("no message on /lidar/points"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_topic_of_another_type_is_an_error() {
    let dir = common::scratch("bad-type");
    let err = read_bag(&bag(&dir, "type", Flaw::LidarIsImage), &ReadOptions::default(), None).unwrap_err();
    let text = err.to_string();
    assert!(text.contains("/lidar/points carries `sensor_msgs/msg/Image`"), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn unusable_messages_are_skipped_and_counted_with_topic_and_index() {
    let dir = common::scratch("bad-skip");
    let inputs = read_bag(&bag(&dir, "yuv", Flaw::Yuv { frame: 1 }), &ReadOptions::default(), None).unwrap();
    assert_eq!(inputs.frames.len(), 3);
    let s: Vec<String> = inputs.skipped.iter().map(ToString::to_string).collect();
    assert!(
        s.iter().any(|s| s.starts_with("/camera/left/image_rect message #1: encoding `yuv422`")),
        "{s:?}"
    );
    assert!(
        s.iter().any(|s| s.starts_with("/camera/right/image_rect message #1: no image on /camera/left")),
        "{s:?}"
    );
    assert!(
        s.iter().any(|s| s.starts_with("/lidar/points message #1")),
        "the scan of the lost frame too: {s:?}"
    );

    let inputs =
        read_bag(&bag(&dir, "size", Flaw::SmallRight { frame: 2 }), &ReadOptions::default(), None).unwrap();
    assert_eq!(inputs.frames.len(), 3);
    let s: Vec<String> = inputs.skipped.iter().map(ToString::to_string).collect();
    assert!(
        s.iter().any(|s| s == "/camera/right/image_rect message #2: 154x47 but its left image (/camera/left/image_rect #2) is 155x47"),
        "{s:?}"
    );

    let inputs = read_bag(&bag(&dir, "noz", Flaw::NoZ { frame: 3 }), &ReadOptions::default(), None).unwrap();
    assert_eq!(inputs.frames.len(), 4, "the pair still runs, unguided");
    assert!(inputs.frames[3].lidar.is_none());
    let s: Vec<String> = inputs.skipped.iter().map(ToString::to_string).collect();
    assert_eq!(
        s,
        ["/lidar/points message #3: PointCloud2 without float32 `z` (fields: x, y, intensity)"],
        "{s:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_truncated_bag_is_refused_naming_the_last_message_read_or_replayed_up_to_it() {
    let dir = common::scratch("bad-truncated");
    let path = bag(&dir, "full", Flaw::None);
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 7 / 10]).unwrap();
    let err = read_bag(&cut, &ReadOptions::default(), None).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, ReadError::Truncated { .. }) && text.contains("--allow-truncated"), "{text}");
    assert!(text.contains("the last one #") || text.contains("none read"), "{text}");
    let lenient = ReadOptions { allow_truncated: true, ..ReadOptions::default() };
    match read_bag(&cut, &lenient, None) {
        Ok(inputs) => {
            assert!(inputs.truncated.is_some() && inputs.frames.len() <= 4);
        }
        // Cut inside the first chunk: nothing is readable, and the error still says where.
        Err(e) => {
            assert!(e.to_string().contains("/lidar/points") || e.to_string().contains("no message"), "{e}")
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A bag whose /tf_static reaches the left camera's rectified frame (R0 and the offset from
/// KITTI's reference camera already in it, as some converters write): read as the ROS
/// convention its LiDAR lands pixels off; with `CameraFrame::Rectified` it projects as the rig.
#[test]
fn a_tf_to_the_rectified_frame_is_read_with_camera_frame_rectified() {
    use graft_bag::convert::CameraFrame;
    use nalgebra::{Matrix3x4, Vector3};
    let dir = common::scratch("bad-rectified-tf");
    let c = calib();
    // [I | t2] R0 Tr: the LiDAR straight into the left camera's rectified frame.
    let k = c.p_left.fixed_view::<3, 3>(0, 0).into_owned();
    let t2 = k.try_inverse().unwrap() * c.p_left.column(3);
    let mut rect = nalgebra::Matrix4::identity();
    rect.fixed_view_mut::<3, 1>(0, 3).copy_from(&t2);
    let to_rect = rect * c.velo_to_rect();
    let tf_calib =
        StereoCalibration { velo_to_cam: Matrix3x4::from(to_rect.fixed_view::<3, 4>(0, 0)), ..c.clone() };

    let path = dir.join("rectified-tf.mcap");
    let mut bag = BagWriter::create(&path).unwrap();
    let (li, ri) = convert::camera_infos(header(0, "camera_left"), header(0, "camera_right"), &c, W, H);
    bag.write("/camera/left/camera_info", &schema::CAMERA_INFO, 0, &li).unwrap();
    bag.write("/camera/right/camera_info", &schema::CAMERA_INFO, 0, &ri).unwrap();
    let tf = TfMessage {
        transforms: vec![convert::lidar_transform(header(0, "camera_left"), "lidar", &tf_calib)],
    };
    bag.write("/tf_static", &schema::TF_MESSAGE, 0, &tf).unwrap();
    for (topic, frame) in
        [("/camera/left/image_rect", "camera_left"), ("/camera/right/image_rect", "camera_right")]
    {
        let img =
            convert::ros_image(header(5, frame), PixelEncoding::Mono8, W, H, &vec![7; (W * H) as usize]);
        bag.write(topic, &schema::IMAGE, 5, &img).unwrap();
    }
    let points = vec![LidarPoint { x: 10.0, y: 0.5, z: -1.0, intensity: 0.3 }; 4];
    bag.write("/lidar/points", &schema::POINT_CLOUD2, 5, &convert::lidar_cloud(header(5, "lidar"), &points))
        .unwrap();
    bag.finish().unwrap();

    let worst_px = |frame: CameraFrame| {
        let options = ReadOptions { camera_frame: frame, ..Default::default() };
        let read = read_bag(&path, &options, None).unwrap().calibration;
        assert!(
            (read.focal_px() - c.focal_px()).abs() < 1e-9
                && (read.baseline_m() - c.baseline_m()).abs() < 1e-9
        );
        let mut worst = 0.0f64;
        for p in [Vector3::new(10.0, 0.5, -1.0), Vector3::new(30.0, -4.0, 0.5), Vector3::new(6.0, 2.0, -1.5)]
        {
            let (u, v, _) = c.project_velo_to_left(p).unwrap();
            let (ru, rv, _) = read.project_velo_to_left(p).unwrap();
            worst = worst.max((u - ru).hypot(v - rv));
        }
        worst
    };
    let right = worst_px(CameraFrame::Rectified);
    let wrong = worst_px(CameraFrame::Optical);
    // The quaternion on /tf_static rounds KITTI's (not quite orthonormal) Tr: hundredths of a px.
    assert!(right < 0.05, "read as rectified: {right} px off");
    assert!(wrong > 0.5, "read as optical the points move (the silent misregistration): {wrong} px");
    std::fs::remove_dir_all(&dir).unwrap();
}
