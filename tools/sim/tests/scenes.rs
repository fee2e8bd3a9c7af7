//! Scenes cover KITTI's depth range and the paper's sparsity settings apply to them.

mod common;

use graft_dataset::Sparsity;
use graft_sim::Simulator;

#[test]
fn scenes_span_kittis_depth_range_with_sky_and_near_objects() {
    // Depth in metres does not depend on the resolution.
    let sim = Simulator::new(common::small_config(7)).unwrap();
    let (mut nearest, mut farthest, mut sky) = (f32::INFINITY, 0f32, 0usize);
    let mut all = 0usize;
    for index in 0..6 {
        let frame = sim.render(index);
        let gt = frame.truth.as_ref().unwrap();
        for &z in gt.depth.as_slice() {
            if z > 0.0 {
                nearest = nearest.min(z);
                farthest = farthest.max(z);
            } else {
                sky += 1;
            }
            all += 1;
        }
        for (&z, &d) in gt.depth.as_slice().iter().zip(gt.disparity.as_slice()) {
            assert_eq!(z > 0.0, d > 0.0);
            if z > 0.0 {
                let want = frame.calib.focal_baseline() as f32 / z;
                assert!((d - want).abs() <= 1e-4 * want);
            }
        }
        assert!(frame.scan.len() > 40_000, "{}", frame.scan.len());
        for s in Sparsity::PAPER {
            let sparse = s.sample(&frame, index);
            assert!(!sparse.is_empty(), "{s} on frame {index}");
            if let Sparsity::Uniform(n) = s {
                assert_eq!(sparse.len(), n);
            }
        }
    }
    assert!(nearest < 4.0, "nearest surface {nearest} m: want disparities near 190 px at full size");
    assert!(farthest > 80.0, "farthest surface {farthest} m");
    let sky = sky as f64 / all as f64;
    assert!((0.01..0.5).contains(&sky), "sky fraction {sky}");
}
