//! The registration check on the two real KITTI frames in `../shared`: their own calibration
//! agrees, and each misregistration users run into is caught and named.

use graft_dataset::{Frame, KittiDataset};
use graft_engine::registration::{Candidate, RegistrationCheck, RegistrationReport, Verdict, FRAMES};
use graft_schemas::{CameraId, FrameLayout, PixelEncoding, StereoCalibration};
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::path::PathBuf;

fn kitti() -> KittiDataset {
    let shared = std::env::var_os("GRAFT_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared"));
    KittiDataset::open(shared.join("data/kitti-object-sample")).expect("KITTI sample (set GRAFT_SHARED_DIR)")
}

/// The check's report after the frame is fed [`FRAMES`] times with `calibration`.
fn check(frame: &Frame, calibration: &StereoCalibration) -> RegistrationReport {
    let (w, h) = (frame.width(), frame.height());
    let left = FrameLayout::packed(CameraId::Left, PixelEncoding::Rgb8, w, h);
    let right = FrameLayout::packed(CameraId::Right, PixelEncoding::Rgb8, w, h);
    let mut check = RegistrationCheck::new();
    let mut report = check.report();
    assert_eq!(report.verdict, Verdict::Pending);
    while check.wants_frame() {
        check.capture(
            (&left, frame.left.as_raw()),
            (&right, frame.right.as_raw()),
            &frame.scan.points,
            calibration,
        );
        report = check.evaluate();
    }
    assert_eq!(report.frames, FRAMES);
    report
}

/// A converter's tf that already reaches the rectified frame (rotation and the offset from
/// KITTI's reference camera included), read as the ROS convention reads it: `R0_rect` and the
/// offset applied twice.
fn rectified_tf_read_as_optical(c: &StereoCalibration) -> StereoCalibration {
    let k = c.p_left.fixed_view::<3, 3>(0, 0).into_owned();
    let offset = k.try_inverse().unwrap() * c.p_left.column(3);
    let rotation = c.r0_rect * c.velo_to_cam.fixed_view::<3, 3>(0, 0);
    let translation = c.r0_rect * c.velo_to_cam.column(3) + offset;
    let mut read = c.clone();
    read.velo_to_cam.fixed_view_mut::<3, 3>(0, 0).copy_from(&rotation);
    read.velo_to_cam.set_column(3, &translation);
    read
}

/// The LiDAR pitched by `degrees` about the camera's x axis (points move up or down the image).
fn pitched(c: &StereoCalibration, degrees: f64) -> StereoCalibration {
    let r: Matrix3<f64> = *Rotation3::from_axis_angle(&Vector3::x_axis(), degrees.to_radians()).matrix();
    let mut read = c.clone();
    let rotation = r * c.velo_to_cam.fixed_view::<3, 3>(0, 0);
    let translation = r * c.velo_to_cam.column(3);
    read.velo_to_cam.fixed_view_mut::<3, 3>(0, 0).copy_from(&rotation);
    read.velo_to_cam.set_column(3, &translation);
    read
}

#[test]
fn real_frames_agree_with_their_own_calibration_and_each_misregistration_is_named() {
    let data = kitti();
    for name in data.names() {
        let frame = data.load(name).unwrap();
        let good = check(&frame, &frame.calib);
        println!("{name} registered: {good:?}");
        assert_eq!(good.verdict, Verdict::Agrees, "{name}");
        assert!(good.score > 0.6, "{name}: {good:?}");

        let converter = check(&frame, &rectified_tf_read_as_optical(&frame.calib));
        println!("{name} rectified tf read as optical: {converter:?}");
        assert_eq!(converter.verdict, Verdict::RectifiedFrameBetter, "{name}");
        let (candidate, better) = converter.best_alternative.unwrap();
        assert!(better >= converter.score + 0.06, "{name}: {converter:?}");
        // The rectified reading is the frame's own calibration again: its score is the good one.
        assert!(
            candidate == Candidate::RectifiedFrame || (better - good.score).abs() < 0.03,
            "{name}: {converter:?}"
        );

        let off = check(&frame, &pitched(&frame.calib, 0.4));
        println!("{name} pitched 0.4°: {off:?}");
        assert!(off.score < good.score - 0.1, "{name}: {off:?} vs {good:?}");
        let Verdict::ShiftBetter { dx: _, dy } = off.verdict else { panic!("{name}: {off:?}") };
        // 0.4° moves the points about 5 px (f = 707-721 px); the grid has 2 px steps in rows.
        assert!((2..=8).contains(&dy.abs()), "{name}: {off:?}");
    }
}
