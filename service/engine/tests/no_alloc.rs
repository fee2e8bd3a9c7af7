//! After warm-up, neither an update iteration nor a whole frame (load, encode, iterate,
//! upsample) allocates on the Rust heap. A counting global allocator proves it.
//! (ONNX Runtime's own arena is outside Rust's allocator and reuses its buffers.)

use graft_engine::engine::network::Network;
use graft_engine::{Engine, EngineConfig, ModelSpec, SessionOptions, StopPolicy};
use graft_schemas::{CameraId, FrameLayout, LidarPoint, PixelEncoding, StereoCalibration};
use std::path::Path;
use std::time::{Duration, Instant};

mod alloc_counter;

use alloc_counter::allocations_during;

fn golden_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden")
}

/// The engine's own threads (the encoder's watchdog, the pixel helper) start asynchronously;
/// on a busy machine a thread's start-up can fall inside a counted window and be counted
/// (seen once in CI-like runs: 1 allocation). Let them park first.
fn let_background_threads_settle() {
    std::thread::sleep(std::time::Duration::from_millis(50));
}

/// One test function: the counter is process-wide, so nothing may run beside it.
#[test]
fn steps_and_frames_do_not_allocate_after_warm_up() {
    // Network level: iterations.
    let mut net =
        Network::load(ModelSpec::load(golden_dir()).unwrap(), SessionOptions { intra_threads: 1 }).unwrap();
    let mut b = net.prepare(64, 256).unwrap();
    net.encode(&mut b).unwrap();
    net.step(&mut b).unwrap();
    net.upsample(&mut b).unwrap();
    let_background_threads_settle();
    let n = allocations_during(|| {
        for _ in 0..10 {
            net.step(&mut b).unwrap();
        }
        net.upsample(&mut b).unwrap();
    });
    assert_eq!(n, 0, "10 iterations + upsample allocated {n} times");
    drop(net);

    // Engine level: a whole frame with LiDAR guidance, on two pixel threads, tall enough (131
    // rows) that the local match splits its rows over them.
    let config = EngineConfig {
        model_dir: golden_dir(),
        intra_threads: 1,
        pixel_threads: 2,
        warm_up_size: [251, 131],
        policy: StopPolicy { max_iters: Some(6), ..Default::default() },
        ..Default::default()
    };
    let mut engine = Engine::new(config).unwrap();
    engine.warm_up_for(251, 131).unwrap();
    let_background_threads_settle();
    let (w, h) = (251u32, 131u32);
    let pixels: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
    let (left, right) = (layout(CameraId::Left), layout(CameraId::Right));
    let calib = StereoCalibration::kitti_default();
    engine.set_calibration(Some(&calib)).unwrap();
    // 300 LiDAR points that land in this small image: pixels on a grid at 8-38 m, taken back
    // through P2 and the LiDAR-to-camera transform.
    let to_velo = calib.velo_to_rect().try_inverse().unwrap();
    let m_inv = calib.p_left.fixed_view::<3, 3>(0, 0).into_owned().try_inverse().unwrap();
    let t = calib.p_left.column(3).into_owned();
    let points: Vec<LidarPoint> = (0..300)
        .map(|i| {
            let (u, v, z) = ((i * 37 % 251) as f64, (i * 13 % 131) as f64, 8.0 + (i % 30) as f64);
            let rect = m_inv * (nalgebra::Vector3::new(u * z, v * z, z) - t);
            let velo = to_velo * rect.push(1.0);
            LidarPoint { x: velo.x as f32, y: velo.y as f32, z: velo.z as f32, intensity: 0.5 }
        })
        .collect();
    let mut out = vec![0.0; (w * h) as usize]; // the caller's answer buffer (graftd: the loaned sample)
    let load =
        engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), engine.guidance()).unwrap();
    assert!(load.projection.is_some_and(|p| p.kept > 250), "{:?}", load.projection);
    assert!(load.grid.is_some(), "the feature-grid pre-fill ran");
    let refined = engine.refine(Instant::now() + Duration::from_secs(10), &mut out).unwrap();
    assert!(refined.local_match_stats.is_some(), "the local match (on by default) ran");
    let n_load = allocations_during(|| {
        engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), engine.guidance()).unwrap();
    });
    let mut iterations = 0;
    let n_refine = allocations_during(|| {
        iterations = engine.refine(Instant::now() + Duration::from_secs(10), &mut out).unwrap().iterations;
    });
    assert_eq!(iterations, 6);
    assert_eq!((n_load, n_refine), (0, 0), "a warmed-up frame allocated (load, refine) times");
    // No room for the network: the deferred full-resolution pre-fill runs inside refine and
    // is the answer; it allocates nothing either.
    engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), engine.guidance()).unwrap();
    let mut fallback = None;
    let n_fallback = allocations_during(|| {
        fallback = Some(engine.refine(Instant::now(), &mut out).unwrap());
    });
    let fallback = fallback.unwrap();
    assert_eq!((fallback.iterations, n_fallback), (0, 0), "{fallback:?}");
    assert!(fallback.deferred_prefill > Duration::ZERO, "{fallback:?}");
    assert!(out.iter().all(|&d| d > 0.0), "the dense pre-fill is the answer");
    drop(engine);

    // The same frame pre-filled by the neural network.
    let config = EngineConfig {
        model_dir: golden_dir(),
        prefill_model: Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden-prefill"),
        guidance: graft_schemas::Guidance::Neural,
        intra_threads: 1,
        warm_up_size: [251, 59],
        policy: StopPolicy { max_iters: Some(2), ..Default::default() },
        ..Default::default()
    };
    let mut engine = Engine::new(config).unwrap();
    engine.set_calibration(Some(&calib)).unwrap();
    engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), engine.guidance()).unwrap();
    engine.refine(Instant::now() + Duration::from_secs(10), &mut out).unwrap();
    let n_load = allocations_during(|| {
        engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), engine.guidance()).unwrap();
    });
    assert_eq!(n_load, 0, "a warmed-up neural pre-fill allocated {n_load} times");
    drop(engine);

    // Full fusion: neural pre-fill, top-K and the XYZ inputs of an early-fusion model.
    let config = EngineConfig {
        model_dir: Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden-fusion"),
        prefill_model: Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden-prefill"),
        guidance: graft_schemas::Guidance::Neural,
        top_k: 100,
        intra_threads: 1,
        warm_up_size: [251, 59],
        policy: StopPolicy { max_iters: Some(2), ..Default::default() },
        ..Default::default()
    };
    let mut engine = Engine::new(config).unwrap();
    engine.set_calibration(Some(&calib)).unwrap();
    let load =
        engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), engine.guidance()).unwrap();
    assert!(load.fusion.is_some_and(|f| f.top_k_points == 100), "{:?} {:?}", load.projection, load.fusion);
    engine.refine(Instant::now() + Duration::from_secs(10), &mut out).unwrap();
    let n_load = allocations_during(|| {
        engine.load_frame((&left, &pixels), (&right, &pixels), Some(&points), engine.guidance()).unwrap();
    });
    assert_eq!(n_load, 0, "a warmed-up early-fusion frame allocated {n_load} times");
}
