//! What is written in KITTI's layout reads back, through the project's own parsers, as the
//! frame that was rendered.

mod common;

use graft_dataset::kitti::{read_velodyne, CALIB, VELODYNE};
use graft_dataset::{KittiDataset, KittiWriter, Sparsity};
use graft_schemas::StereoCalibration;
use graft_sim::Simulator;

#[test]
fn written_frames_read_back_as_rendered() {
    let dir = common::temp_dir("round-trip");
    let sim = Simulator::new(common::small_config(31)).unwrap();
    let writer = KittiWriter::create(&dir).unwrap();
    let frames: Vec<_> = (0..2).map(|i| sim.render(i)).collect();
    for f in &frames {
        writer.write(f).unwrap();
    }
    let dataset = KittiDataset::open(&dir).unwrap();
    assert_eq!(dataset.names(), ["000000", "000001"]);
    for (frame, read) in frames.iter().zip(dataset.iter()) {
        let read = read.unwrap();
        assert_eq!(read.name, frame.name);
        assert_eq!(read.left, frame.left, "PNG is lossless");
        assert_eq!(read.right, frame.right);
        assert_eq!(read.scan, frame.scan, "points and rings are stored exactly");

        // The calibration parses with graft-schemas' KITTI parser to the same matrices.
        let calib =
            StereoCalibration::from_kitti_object_file(dir.join(CALIB).join(format!("{}.txt", frame.name)))
                .unwrap();
        for (a, b) in [
            (calib.p_left, frame.calib.p_left),
            (calib.p_right, frame.calib.p_right),
            (calib.velo_to_cam, frame.calib.velo_to_cam),
        ] {
            assert!((a - b).abs().max() < 1e-9, "{a} vs {b}");
        }
        assert!((calib.r0_rect - frame.calib.r0_rect).abs().max() < 1e-12);
        assert_eq!(read.calib, calib);

        // Ground truth within the 1/256 quantisation of KITTI's uint16 PNGs.
        let (gt, back) = (frame.truth.as_ref().unwrap(), read.truth.as_ref().unwrap());
        for (want, got) in [(&gt.disparity, &back.disparity), (&gt.depth, &back.depth)] {
            for (&a, &b) in want.as_slice().iter().zip(got.as_slice()) {
                assert_eq!(a > 0.0, b > 0.0, "validity survives");
                assert!((a - b).abs() <= 0.5 / 256.0 + 1e-6, "{a} vs {b}");
            }
        }
        assert_eq!(back.occlusion, gt.occlusion, "occlusion survives as disp_noc_0");
        let raw = read_velodyne(&dir.join(VELODYNE).join(format!("{}.bin", frame.name))).unwrap();
        assert_eq!(raw.len(), frame.scan.len());

        // Pre-computed guidance reads back at the same pixels, within 1/256 px.
        for setting in [Sparsity::Uniform(300), Sparsity::Beams(8)] {
            let sparse = setting.sample(frame, 9);
            writer.write_sparse(&frame.name, setting, &sparse).unwrap();
            let back = dataset.load_sparse(&frame.name, setting).unwrap().unwrap();
            assert_eq!(back.len(), sparse.len());
            for (a, b) in sparse.points.iter().zip(&back.points) {
                assert_eq!((a.u, a.v), (b.u, b.v));
                assert!((a.disparity - b.disparity).abs() <= 0.5 / 256.0 + 1e-6);
            }
        }
        assert!(dataset.load_sparse(&frame.name, Sparsity::Full).unwrap().is_none());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
