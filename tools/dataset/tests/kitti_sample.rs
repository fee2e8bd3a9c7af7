//! The dataset reader on the two real KITTI frames in `../shared` (no ground truth there).

use graft_dataset::{beam_subset, visible_rings, KittiDataset, Sparsity};
use std::path::PathBuf;

/// `$GRAFT_SHARED_DIR` or `<workspace>/../shared`.
fn shared_dir() -> PathBuf {
    std::env::var_os("GRAFT_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared"))
}

#[test]
fn reads_the_shared_kitti_sample() {
    let root = shared_dir().join("data/kitti-object-sample");
    assert!(root.exists(), "KITTI sample missing at {} (set GRAFT_SHARED_DIR)", root.display());
    let dataset = KittiDataset::open(&root).unwrap();
    assert_eq!(dataset.names(), ["000000", "000001"]);
    let sizes = [(1224, 370), (1242, 375)];
    for (frame, size) in dataset.iter().zip(sizes) {
        let frame = frame.unwrap();
        assert_eq!((frame.width(), frame.height()), size);
        assert!(frame.truth.is_none(), "the object sample has no dense ground truth");
        assert!(frame.scan.len() > 100_000);
        // HDL-64E rings recovered from KITTI's point order.
        assert_eq!(frame.scan.ring_count(), 64, "{}", frame.name);
        let band = visible_rings(&frame.scan, &frame.calib, frame.width(), frame.height()).unwrap();
        assert!(*band.start() < 8 && *band.end() > 40, "{band:?}");
        let four = beam_subset(&frame.scan, band, 4);
        assert!(!four.is_empty());
        let mut rings = four.rings.clone();
        rings.dedup();
        assert_eq!(rings.len(), 4);

        let full = Sparsity::Full.sample(&frame, 0);
        assert!(full.len() > 15_000, "{}", full.len());
        let uniform = Sparsity::Uniform(300).sample(&frame, 0);
        assert_eq!(uniform.len(), 300);
        let beams = Sparsity::Beams(16).sample(&frame, 0);
        assert!(beams.len() > 1_000 && beams.len() < full.len() / 2, "{} of {}", beams.len(), full.len());
        // LiDAR disparities are in KITTI's range (2 to ~150 px).
        assert!(full.points.iter().all(|p| p.disparity > 1.0 && p.disparity < 250.0));
    }
}
