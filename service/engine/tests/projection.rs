//! LiDAR projection: hand-computed points, drop reasons, the z-buffer, reduction.

use graft_engine::{ProjectionConfig, ProjectionError, ProjectionStats, Projector, SparseScan};
use graft_schemas::{LidarPoint, StereoCalibration};
use nalgebra::{Matrix3, Vector3};

const W: usize = 1242;
const H: usize = 375;

fn point(x: f32, y: f32, z: f32) -> LidarPoint {
    LidarPoint { x, y, z, intensity: 0.5 }
}

fn disparity_map(scan: &SparseScan) -> Vec<f32> {
    let mut map = vec![1.0; scan.width() * scan.height()];
    scan.write_disparity(&mut map);
    map
}

fn projector() -> Projector {
    Projector::new(&StereoCalibration::kitti_default(), W, H, ProjectionConfig::default()).unwrap()
}

fn project(points: &[LidarPoint]) -> (SparseScan, ProjectionStats) {
    let p = projector();
    let mut scan = p.scan_buffer(points.len());
    let stats = p.project(points, &mut scan).unwrap();
    (scan, stats)
}

/// The LiDAR point that projects to `(u, v)` at depth `z`: solves
/// `M · [X; 1] = [u·z, v·z, z]` for the rig's 3x4 `M`.
fn unproject(u: f64, v: f64, z: f64) -> LidarPoint {
    let m = StereoCalibration::kitti_default().velo_to_left_image();
    let m3: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let x = m3.try_inverse().unwrap() * (Vector3::new(u * z, v * z, z) - m.column(3));
    point(x.x as f32, x.y as f32, x.z as f32)
}

#[test]
fn points_land_where_numpy_puts_them() {
    // Expected values computed independently with numpy (float64) from the KITTI default rig:
    // M = P2 @ R0 @ Tr (R0, Tr as 4x4), [u·z, v·z, z] = M @ [x, y, z, 1], disparity = f·b / z
    // with f·b = P2[0,3] - P3[0,3] = 384.38148; pixel = floor(u + 0.5), floor(v + 0.5).
    let expected = [
        // (x, y, z) LiDAR        u                   v                   depth              disparity          col  row
        (
            (10.0, 0.0, 0.0),
            613.964_148_688_887_6,
            175.006_537_231_017_1,
            9.730_066_973_214_152,
            39.504_505_062_314_75,
            614,
            175,
        ),
        (
            (20.0, 3.0, -1.0),
            502.440_815_340_035,
            215.485_462_088_224_7,
            19.719_442_651_973_665,
            19.492_512_378_970_726,
            502,
            215,
        ),
        (
            (5.5, -2.0, 0.5),
            892.500_859_835_960_9,
            98.558_269_503_969_02,
            5.235_289_645_426_202,
            73.421_244_292_722_93,
            893,
            99,
        ),
        (
            (40.0, 10.0, 1.5),
            428.947_839_846_990_2,
            153.761_943_520_619_98,
            39.745_349_238_351_59,
            9.671_105_861_842_516,
            429,
            154,
        ),
    ];
    let points: Vec<LidarPoint> = expected.iter().map(|&((x, y, z), ..)| point(x, y, z)).collect();
    let (scan, stats) = project(&points);
    assert_eq!(stats, ProjectionStats { input: 4, kept: 4, ..Default::default() });
    assert_eq!(projector().focal_baseline(), 384.38148);
    for (p, &(_, u, v, depth, disparity, col, row)) in scan.points().iter().zip(&expected) {
        assert!((p.u as f64 - u).abs() < 1e-3, "u {} vs {u}", p.u);
        assert!((p.v as f64 - v).abs() < 1e-3, "v {} vs {v}", p.v);
        assert!((p.depth as f64 - depth).abs() < 1e-5 * depth, "depth {} vs {depth}", p.depth);
        assert!((p.disparity as f64 - disparity).abs() < 1e-5 * disparity);
        assert_eq!(p.pixel as usize, row * W + col);
        assert_eq!(scan.depth()[row * W + col], p.depth);
        assert_eq!(disparity_map(&scan)[row * W + col], p.disparity);
    }
    assert_eq!(scan.points().iter().map(|p| p.index).collect::<Vec<_>>(), [0, 1, 2, 3]);
    assert_eq!(scan.depth().iter().filter(|&&d| d > 0.0).count(), 4);
}

#[test]
fn an_empty_scan_gives_empty_maps() {
    let (scan, stats) = project(&[]);
    assert_eq!(stats, ProjectionStats::default());
    assert!(scan.points().is_empty());
    assert!(scan.depth().iter().chain(&disparity_map(&scan)).all(|&v| v == 0.0));
}

#[test]
fn every_drop_reason_is_counted() {
    let points = [
        point(f32::NAN, 0.0, 0.0),
        point(10.0, f32::INFINITY, 0.0),
        point(-10.0, 0.0, 0.0), // behind the LiDAR, so behind the camera
        point(0.2, 0.0, 0.0),   // in front of the LiDAR but behind the camera (0.27 m ahead)
        point(95.0, 0.0, 0.0),  // beyond the 80 m limit
        point(10.0, 30.0, 0.0), // far left of the image
        point(10.0, 0.0, 12.0), // above the image
        point(10.0, 0.0, 0.0),  // kept
    ];
    let (scan, stats) = project(&points);
    assert_eq!(
        stats,
        ProjectionStats {
            input: 8,
            kept: 1,
            non_finite: 2,
            behind: 2,
            beyond_range: 1,
            outside_image: 2,
            occluded: 0
        }
    );
    assert_eq!(scan.points()[0].index, 7);
}

#[test]
fn a_scan_entirely_outside_the_image_keeps_nothing() {
    let points: Vec<LidarPoint> = (0..100).map(|i| point(5.0 + i as f32 * 0.1, 25.0, 0.0)).collect();
    let (scan, stats) = project(&points);
    assert_eq!((stats.kept, stats.outside_image), (0, 100));
    assert!(scan.depth().iter().all(|&v| v == 0.0));
}

#[test]
fn the_nearest_point_wins_a_shared_pixel_in_any_order() {
    let (near, far, farther) =
        (unproject(600.2, 200.1, 8.0), unproject(599.8, 199.9, 20.0), unproject(600.0, 200.0, 50.0));
    for order in [[near, far, farther], [farther, far, near], [far, near, farther]] {
        let (scan, stats) = project(&order);
        assert_eq!((stats.kept, stats.occluded), (1, 2), "one pixel, two losers");
        let p = scan.points()[0];
        assert_eq!(p.pixel as usize, 200 * W + 600);
        assert!((p.depth - 8.0).abs() < 1e-4, "{}", p.depth);
        assert_eq!(scan.depth()[p.pixel as usize], p.depth);
        assert_eq!(scan.depth().iter().filter(|&&d| d > 0.0).count(), 1);
    }
    // On equal depth the earlier point stays.
    let (scan, stats) = project(&[near, near]);
    assert_eq!((stats.kept, stats.occluded, scan.points()[0].index), (1, 1, 0));
}

#[test]
fn a_buffer_is_reused_without_residue() {
    let p = projector();
    let mut scan = p.scan_buffer(16);
    p.project(&[point(10.0, 0.0, 0.0), point(20.0, 3.0, -1.0)], &mut scan).unwrap();
    let first: Vec<u32> = scan.points().iter().map(|q| q.pixel).collect();
    p.project(&[point(5.5, -2.0, 0.5)], &mut scan).unwrap();
    assert_eq!(scan.points().len(), 1);
    for pixel in first {
        assert_eq!(scan.depth()[pixel as usize], 0.0);
        assert_eq!(disparity_map(&scan)[pixel as usize], 0.0);
    }
    assert_eq!(scan.depth().iter().filter(|&&d| d > 0.0).count(), 1);
}

#[test]
fn reduction_keeps_the_nearest_point_per_cell_in_coarse_pixels() {
    let near = point(12.0, 1.0, -0.5);
    let (scan, _) = project(&[near, point(20.0, 3.0, -1.0)]);
    for factor in [1, 2, 4, 8] {
        let (cw, ch) = scan.reduced_size(factor);
        assert_eq!((cw, ch), (W.div_ceil(factor), H.div_ceil(factor)));
        let mut coarse = vec![7.0; cw * ch];
        assert_eq!(scan.reduce_disparity(factor, &mut coarse).unwrap(), 2);
        for p in scan.points() {
            let (row, col) = (p.pixel as usize / W, p.pixel as usize % W);
            assert_eq!(coarse[(row / factor) * cw + col / factor], p.disparity / factor as f32);
        }
        assert_eq!(coarse.iter().filter(|&&d| d != 0.0).count(), 2);
    }
    // Two points in one 8x8 cell (pixels 600 and 601 of row 200): the nearer one wins.
    let (scan2, _) = project(&[unproject(601.0, 200.0, 30.0), unproject(600.0, 200.0, 10.0)]);
    let mut coarse = vec![0.0; scan2.reduced_size(8).0 * scan2.reduced_size(8).1];
    assert_eq!(scan2.reduce_disparity(8, &mut coarse).unwrap(), 1);
    let cell = coarse[(200 / 8) * scan2.reduced_size(8).0 + 600 / 8];
    assert!((cell - 384.38148 / 10.0 / 8.0).abs() < 1e-4, "{cell}");
    let err = scan2.reduce_disparity(8, &mut [0.0; 3]).unwrap_err();
    assert!(matches!(err, ProjectionError::BadReduction { .. }), "{err}");
}

#[test]
fn bad_setups_are_rejected() {
    let rig = StereoCalibration::kitti_default();
    assert!(matches!(
        Projector::new(&rig, 0, 10, ProjectionConfig::default()),
        Err(ProjectionError::BadImageSize { .. })
    ));
    let bad = ProjectionConfig { min_depth_m: 5.0, max_depth_m: 1.0 };
    assert!(matches!(Projector::new(&rig, W, H, bad), Err(ProjectionError::BadDepthLimits { .. })));
    let mut wrong = SparseScan::new(10, 10, 4);
    let err = projector().project(&[], &mut wrong).unwrap_err();
    assert!(err.to_string().contains("scan buffer is 10x10"), "{err}");
}

/// The projector's f32 pre-filter only skips work: on points packed around every edge of the
/// image and both depth limits (and hostile ones), it classifies and places every point as a
/// plain per-point f64 projection does.
#[test]
fn the_prefilter_never_changes_a_result() {
    let calib = StereoCalibration::kitti_default();
    let config = ProjectionConfig::default();
    let p = projector();
    let m = calib.velo_to_left_image();
    let mut state = 0x1234_5678_9abc_def0u64;
    let mut uniform = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut points = Vec::new();
    for i in 0..200_000 {
        // u, v within a pixel or two of an edge (or anywhere), depth near a limit (or anywhere).
        let near = |x: f64, span: f64, r: f64| x + (r - 0.5) * span;
        let u = match i % 4 {
            0 => near(-0.5, 4.0, uniform()),
            1 => near(W as f64 - 0.5, 4.0, uniform()),
            _ => near(W as f64 / 2.0, 3.0 * W as f64, uniform()),
        };
        let v = match i % 3 {
            0 => near(-0.5, 4.0, uniform()),
            1 => near(H as f64 - 0.5, 4.0, uniform()),
            _ => near(H as f64 / 2.0, 3.0 * H as f64, uniform()),
        };
        let z = match i % 5 {
            0 => near(config.min_depth_m, 1e-3, uniform()),
            1 => near(config.max_depth_m, 1e-3, uniform()),
            2 => -near(10.0, 10.0, uniform()),
            _ => near(40.0, 80.0, uniform()),
        };
        points.push(unproject(u, v, z));
    }
    points.extend([
        point(f32::NAN, 1.0, 1.0),
        point(f32::INFINITY, 0.0, 0.0),
        point(1e38, 1e38, -1e38),
        point(f32::MAX, f32::MIN_POSITIVE, 0.0),
    ]);
    let (scan, stats) = {
        let mut scan = p.scan_buffer(points.len());
        let stats = p.project(&points, &mut scan).unwrap();
        (scan, stats)
    };
    // The reference: every point on its own, as the module documentation states the rules.
    let mut want = ProjectionStats { input: points.len(), ..Default::default() };
    let mut best: std::collections::HashMap<usize, (f64, usize)> = Default::default();
    for (index, pt) in points.iter().enumerate() {
        if !pt.is_finite() {
            want.non_finite += 1;
            continue;
        }
        let q = m * nalgebra::Vector4::new(pt.x as f64, pt.y as f64, pt.z as f64, 1.0);
        if q.z <= config.min_depth_m {
            want.behind += 1;
        } else if q.z > config.max_depth_m {
            want.beyond_range += 1;
        } else {
            let (col, row) = ((q.x / q.z + 0.5).floor(), (q.y / q.z + 0.5).floor());
            if !(col >= 0.0 && col < W as f64 && row >= 0.0 && row < H as f64) {
                want.outside_image += 1;
                continue;
            }
            let pixel = row as usize * W + col as usize;
            match best.get(&pixel) {
                Some(&(held, _)) => {
                    want.occluded += 1;
                    if q.z < held {
                        best.insert(pixel, (q.z, index));
                    }
                }
                None => {
                    best.insert(pixel, (q.z, index));
                }
            }
        }
    }
    want.kept = best.len();
    assert_eq!(stats, want);
    assert!(want.outside_image > 10_000 && want.kept > 5_000 && want.occluded > 5_000, "{want:?}");
    for kept in scan.points() {
        let (_, index) = best[&(kept.pixel as usize)];
        assert_eq!(kept.index as usize, index);
    }
}
