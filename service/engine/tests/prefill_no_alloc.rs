//! Once built for an image size, a `Prefiller` pre-fills with every method without
//! allocating, and a `Projector` projects into a `SparseScan` without allocating (after the
//! scan buffer has held the largest scan once). A counting global allocator proves it.

use graft_engine::prefill::{depth_to_disparity, Blur, IpBasicOptions, Prefiller};
use graft_engine::{PrefillConfig, PrefillMethod, ProjectionConfig, Projector};
use graft_schemas::{LidarPoint, StereoCalibration};

mod alloc_counter;

use alloc_counter::allocations_during;

/// A synthetic scan: `n` points spread over the field of view, 4-60 m ahead.
fn scan(n: usize, seed: u64) -> Vec<LidarPoint> {
    let mut s = seed;
    let mut next = move || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    (0..n)
        .map(|_| {
            let x = 4.0 + 56.0 * next();
            LidarPoint { x, y: (next() - 0.5) * x, z: -1.7 + 2.5 * next(), intensity: 0.3 }
        })
        .collect()
}

/// One test function: the counter is process-wide, so nothing may run beside it.
#[test]
fn projection_and_prefill_do_not_allocate_after_warm_up() {
    let (width, height) = (1242, 375);
    let projector =
        Projector::new(&StereoCalibration::kitti_default(), width, height, ProjectionConfig::default())
            .unwrap();
    let mut sparse = projector.scan_buffer(4096);
    let mut prefiller = Prefiller::new(width, height).unwrap();
    let (mut depth, mut disparity) = (vec![0.0; width * height], vec![0.0; width * height]);
    let mut coarse = vec![0.0; sparse.reduced_size(4).0 * sparse.reduced_size(4).1];
    let mut configs: Vec<PrefillConfig> =
        PrefillMethod::ALL.iter().map(|&method| PrefillConfig { method, ..Default::default() }).collect();
    for ip_basic in [
        IpBasicOptions { blur: Blur::Gaussian, ..Default::default() },
        IpBasicOptions { extrapolate: true, ..Default::default() },
    ] {
        configs.push(PrefillConfig { method: PrefillMethod::FastNearest, ip_basic });
        configs.push(PrefillConfig { method: PrefillMethod::MultiscaleNearest, ip_basic });
    }
    let scans: Vec<Vec<LidarPoint>> = (0..3).map(|i| scan(3000, i)).collect();
    // Only the reusable per-frame outputs need a first frame; the Prefiller sized itself.
    projector.project(&scans[0], &mut sparse).unwrap();
    let mut frame = |points: &[LidarPoint]| {
        projector.project(points, &mut sparse).unwrap();
        sparse.reduce_disparity(4, &mut coarse).unwrap();
        for config in &configs {
            let stats = prefiller.prefill(config, sparse.depth(), &mut depth).unwrap();
            assert!(stats.input_points > 1000, "{stats:?}");
            depth_to_disparity(&depth, projector.focal_baseline() as f32, &mut disparity);
        }
    };
    let allocations = allocations_during(|| {
        for points in &scans {
            frame(points);
        }
    });
    assert_eq!(allocations, 0);
}
