//! After warm-up, neither an update iteration nor a whole frame (load, encode, iterate,
//! upsample) allocates on the Rust heap. A counting global allocator proves it.
//! (ONNX Runtime's own arena is outside Rust's allocator and reuses its buffers.)

use graft_schemas::{CameraId, FrameLayout, LidarPoint, PixelEncoding, StereoCalibration};
use graft_service::engine::anytime::StopPolicy;
use graft_service::engine::model::ModelSpec;
use graft_service::engine::network::Network;
use graft_service::engine::{Engine, EngineConfig};
use graft_service::runtime::SessionOptions;
use std::path::Path;
use std::time::{Duration, Instant};

mod alloc_counter;

use alloc_counter::allocations_during;

fn golden_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/golden")
}

/// One test function: the counter is process-wide, so nothing may run beside it.
#[test]
fn steps_and_frames_do_not_allocate_after_warm_up() {
    // Network level: iterations.
    let mut net =
        Network::load(ModelSpec::load(golden_dir()).unwrap(), SessionOptions { intra_threads: 1 }).unwrap();
    net.prepare(64, 256).unwrap();
    net.encode().unwrap();
    net.step().unwrap();
    net.upsample().unwrap();
    let n = allocations_during(|| {
        for _ in 0..10 {
            net.step().unwrap();
        }
        net.upsample().unwrap();
    });
    assert_eq!(n, 0, "10 iterations + upsample allocated {n} times");
    drop(net);

    // Engine level: a whole frame with LiDAR guidance.
    let config = EngineConfig {
        model_dir: golden_dir(),
        intra_threads: 1,
        warm_up_size: [251, 59],
        policy: StopPolicy { max_iters: 6, ..Default::default() },
        ..Default::default()
    };
    let mut engine = Engine::new(config).unwrap();
    engine.warm_up_for(251, 59).unwrap();
    let (w, h) = (251u32, 59u32);
    let pixels: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
    let layout = |camera| FrameLayout {
        camera,
        encoding: PixelEncoding::Rgb8,
        width: w,
        height: h,
        row_stride: w * 3,
    };
    let (left, right) = (layout(CameraId::Left), layout(CameraId::Right));
    let calib = StereoCalibration::kitti_default();
    let points: Vec<LidarPoint> = (0..300)
        .map(|i| LidarPoint { x: 8.0 + (i % 30) as f32, y: (i % 7) as f32 - 3.0, z: -1.0, intensity: 0.5 })
        .collect();
    let mut frame = || {
        engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), Some(&calib)).unwrap();
        engine.refine(Instant::now() + Duration::from_secs(10)).unwrap()
    };
    frame();
    let n_load = allocations_during(|| {
        engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), Some(&calib)).unwrap();
    });
    let mut iterations = 0;
    let n_refine = allocations_during(|| {
        iterations = engine.refine(Instant::now() + Duration::from_secs(10)).unwrap().iterations;
    });
    assert_eq!(iterations, 6);
    assert_eq!((n_load, n_refine), (0, 0), "a warmed-up frame allocated (load, refine) times");
    drop(engine);

    // The same frame pre-filled by the neural network.
    let config = EngineConfig {
        model_dir: golden_dir(),
        prefill_model: Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/golden-prefill"),
        guidance: "neural".into(),
        intra_threads: 1,
        warm_up_size: [251, 59],
        policy: StopPolicy { max_iters: 2, ..Default::default() },
        ..Default::default()
    };
    let mut engine = Engine::new(config).unwrap();
    engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), Some(&calib)).unwrap();
    engine.refine(Instant::now() + Duration::from_secs(10)).unwrap();
    let n_load = allocations_during(|| {
        engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), Some(&calib)).unwrap();
    });
    assert_eq!(n_load, 0, "a warmed-up neural pre-fill allocated {n_load} times");
}
