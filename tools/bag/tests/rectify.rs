//! graft-bag's rectification against OpenCV's (Python cv2, as stereo_image_proc runs it):
//! the maps within 0.05 px, the bilinear remap within 1 grey level, for plumb_bob,
//! rational_polynomial and equidistant cameras, alone and through a bag of `image_raw`.

mod common;

use common::{python, run_ok, scratch, script};
use graft_bag::convert::CameraImage;
use graft_bag::msg::CameraInfo;
use graft_bag::rectify::RectifyMap;
use graft_client::schemas::PixelEncoding;
use std::process::Command;

fn f32s(path: &std::path::Path) -> Vec<f32> {
    std::fs::read(path).unwrap().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
}

/// A one-frame bag of `raw` on both `image_raw` topics with `info` for both cameras, read back.
fn read_raw_bag(
    dir: &std::path::Path,
    name: &str,
    info: &CameraInfo,
    raw: &CameraImage,
) -> graft_bag::read::InputFrame {
    use graft_bag::convert::{self, header};
    use graft_bag::msg::TfMessage;
    use graft_bag::read::{read_bag, ReadOptions, Topics};
    use graft_bag::{schema, write::BagWriter};
    use graft_client::schemas::{LidarPoint, StereoCalibration};
    let path = dir.join(format!("{name}.mcap"));
    let mut bag = BagWriter::create(&path).unwrap();
    let mut right_info = info.clone();
    right_info.p[3] = -0.5 * info.p[0]; // a 0.5 m baseline
    for (topic, info, frame) in
        [("/cam/left/camera_info", info, "left"), ("/cam/right/camera_info", &right_info, "right")]
    {
        let info = CameraInfo { header: header(0, frame), ..info.clone() };
        bag.write(topic, &schema::CAMERA_INFO, 0, &info).unwrap();
        let img = convert::ros_image(header(1, frame), raw.encoding, raw.width, raw.height, &raw.pixels);
        bag.write(&topic.replace("camera_info", "image_raw"), &schema::IMAGE, 1, &img).unwrap();
    }
    let tf = TfMessage {
        transforms: vec![convert::lidar_transform(
            header(0, "left"),
            "lidar",
            &StereoCalibration::kitti_default(),
        )],
    };
    bag.write("/tf_static", &schema::TF_MESSAGE, 0, &tf).unwrap();
    let points = [LidarPoint { x: 10.0, y: 0.0, z: 0.0, intensity: 0.0 }; 4];
    bag.write("/lidar/points", &schema::POINT_CLOUD2, 1, &convert::lidar_cloud(header(1, "lidar"), &points))
        .unwrap();
    bag.finish().unwrap();
    let topics = Topics {
        left: "/cam/left/image_raw".into(),
        right: "/cam/right/image_raw".into(),
        left_info: "/cam/left/camera_info".into(),
        right_info: "/cam/right/camera_info".into(),
        ..Default::default()
    };
    let mut inputs = read_bag(&path, &ReadOptions { topics, ..Default::default() }, None).unwrap();
    assert_eq!(inputs.frames.len(), 1, "{:?}", inputs.skipped);
    inputs.frames.remove(0)
}

#[test]
fn maps_and_remap_match_opencv_for_each_distortion_model() {
    let dir = scratch("rectify-opencv");
    run_ok(Command::new(python()).arg(script("rectify_reference.py")).arg(&dir));
    let cases: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("cases.json")).unwrap()).unwrap();
    let cases = cases.as_array().unwrap();
    assert_eq!(cases.len(), 3);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let numbers =
            |key: &str| case[key].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect::<Vec<_>>();
        let info = CameraInfo {
            width: case["width"].as_u64().unwrap() as u32,
            height: case["height"].as_u64().unwrap() as u32,
            distortion_model: case["model"].as_str().unwrap().into(),
            d: numbers("d"),
            k: numbers("k").try_into().unwrap(),
            r: numbers("r").try_into().unwrap(),
            p: numbers("p").try_into().unwrap(),
            ..Default::default()
        };
        let map = RectifyMap::new(&info).unwrap();
        let (cv_x, cv_y) =
            (f32s(&dir.join(format!("{name}.map_x.f32"))), f32s(&dir.join(format!("{name}.map_y.f32"))));
        assert_eq!((map.map_x.len(), map.map_y.len()), (cv_x.len(), cv_y.len()));
        let worst_map = map
            .map_x
            .iter()
            .zip(&cv_x)
            .chain(map.map_y.iter().zip(&cv_y))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst_map <= 0.05, "{name}: the maps differ from OpenCV's by up to {worst_map} px");

        let raw = CameraImage {
            encoding: PixelEncoding::Rgb8,
            width: info.width,
            height: info.height,
            pixels: std::fs::read(dir.join(format!("{name}.raw.u8"))).unwrap(),
        };
        let mut rect =
            CameraImage { encoding: PixelEncoding::Mono8, width: 0, height: 0, pixels: Vec::new() };
        map.remap(&raw, &mut rect);
        let cv_rect = std::fs::read(dir.join(format!("{name}.rect.u8"))).unwrap();
        assert_eq!(rect.pixels.len(), cv_rect.len());
        let worst = rect.pixels.iter().zip(&cv_rect).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
        assert!(worst <= 1, "{name}: the remap differs from OpenCV's by up to {worst} grey levels");

        // The same through a bag: image_raw + camera_info in, rectified frames out (auto).
        let frames = read_raw_bag(&dir, name, &info, &raw);
        for image in [&frames.left.image, &frames.right.image] {
            let worst = image.pixels.iter().zip(&cv_rect).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
            assert!(
                worst <= 1,
                "{name}: a replayed image_raw differs from OpenCV's rectification by {worst}"
            );
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
