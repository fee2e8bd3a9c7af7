//! Early fusion in the engine: a model with XYZ input channels (`models/golden-fusion`,
//! random weights) gets the frame's LiDAR points and the neural pre-fill's top-K pixels in
//! both images, through real ONNX Runtime sessions.

use graft_engine::projection::sample_visible_points;
use graft_engine::{Engine, EngineConfig, FrameLoad, ProjectionConfig, Projector, SparseGuidance};
use graft_schemas::{CameraId, FrameLayout, Guidance, LidarPoint, PixelEncoding};
use graft_sim::{Frame, SceneConfig, Simulator};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(path)
}

fn engine(guidance: &str, top_k: usize, size: (u32, u32)) -> Engine {
    Engine::new(EngineConfig {
        model_dir: repo("models/golden-fusion"),
        prefill_model: repo("models/golden-prefill"),
        guidance: guidance.parse().unwrap(),
        top_k,
        intra_threads: 1,
        warm_up_size: [size.0, size.1],
        policy: graft_engine::StopPolicy { max_iters: Some(3), ..Default::default() },
        ..Default::default()
    })
    .unwrap()
}

fn layouts(w: u32, h: u32) -> (FrameLayout, FrameLayout) {
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
    (layout(CameraId::Left), layout(CameraId::Right))
}

/// Loads `frame` with its LiDAR `points` and its rig.
fn load_with_lidar(
    engine: &mut Engine,
    frame: &Frame,
    points: &[LidarPoint],
    guidance: Guidance,
) -> FrameLoad {
    let (ll, rl) = layouts(frame.width(), frame.height());
    engine.set_calibration(Some(&frame.calib)).unwrap();
    engine
        .load_frame((&ll, frame.left.as_raw()), (&rl, frame.right.as_raw()), Some(points), guidance)
        .unwrap()
}

fn sim_frame() -> (Frame, Vec<LidarPoint>) {
    let frame = Simulator::new(SceneConfig::default().with_size(320, 96).with_seed(8)).unwrap().render(0);
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let points = sample_visible_points(&frame.scan.points, &frame.calib, w, h, 300, 2);
    (frame, points)
}

/// Pixels of the padded `name` input whose Z channel holds a point.
fn xyz_pixels(engine: &mut Engine, name: &str) -> usize {
    let input = engine.bound_mut().expect("a frame was loaded").image_input(name).unwrap();
    let plane = input.len() / 3;
    input[2 * plane..].iter().filter(|&&z| z != 0.0).count()
}

#[test]
fn lidar_points_and_top_k_reach_both_xyz_inputs() {
    let (frame, points) = sim_frame();
    let (w, h) = (frame.width(), frame.height());
    let mut engine = engine("neural", 50, (w, h));
    let load = load_with_lidar(&mut engine, &frame, &points, Guidance::Neural);
    let kept = load.projection.unwrap().kept;
    let fusion = load.fusion.expect("an early-fusion model fills its XYZ inputs");
    assert_eq!((fusion.lidar_points, fusion.top_k_points), (kept, 50));
    // Top-K skips the LiDAR pixels, so every point owns its left pixel.
    assert_eq!(fusion.left_pixels, kept + 50);
    assert!(fusion.right_pixels > kept / 2 && fusion.right_pixels <= fusion.left_pixels);
    assert_eq!(xyz_pixels(&mut engine, "left_xyz"), fusion.left_pixels);
    assert_eq!(xyz_pixels(&mut engine, "right_xyz"), fusion.right_pixels);
    let mut out = vec![0.0; engine.output_len()];
    let refined = engine.refine(Instant::now() + Duration::from_secs(30), &mut out).unwrap();
    assert_eq!(refined.iterations, 3);

    // With IP-Basic initialisation the XYZ inputs are the same (the model was trained so)...
    let load = load_with_lidar(&mut engine, &frame, &points, Guidance::IpBasic);
    assert!(load.grid.is_some(), "the loop starts from the feature-grid pre-fill");
    assert_eq!(load.fusion.map(|f| (f.lidar_points, f.top_k_points)), Some((kept, 50)));
    // ... and without LiDAR guidance they stay empty.
    let load = load_with_lidar(&mut engine, &frame, &points, Guidance::None);
    assert_eq!(load.fusion, None);
    assert_eq!(xyz_pixels(&mut engine, "left_xyz"), 0);

    // Without a neural pre-fill an early-fusion model gets the LiDAR points alone.
    let mut engine = Engine::new(EngineConfig {
        model_dir: repo("models/golden-fusion"),
        prefill_model: repo("models/no-such-prefill"),
        intra_threads: 1,
        warm_up_size: [0, 0],
        ..Default::default()
    })
    .unwrap();
    let load = load_with_lidar(&mut engine, &frame, &points, Guidance::IpBasic);
    let fusion = load.fusion.unwrap();
    assert_eq!((fusion.lidar_points, fusion.top_k_points, fusion.left_pixels), (kept, 0, kept));
    assert_eq!(xyz_pixels(&mut engine, "left_xyz"), kept);
}

#[test]
fn the_xyz_inputs_change_the_answer_and_stay_zero_without_a_rig() {
    let (frame, points) = sim_frame();
    let (w, h) = (frame.width(), frame.height());
    let (ll, rl) = layouts(w, h);
    // The same sparse disparity with and without the rig: only the XYZ inputs differ.
    let projector =
        Projector::new(&frame.calib, w as usize, h as usize, ProjectionConfig::default()).unwrap();
    let mut scan = projector.scan_buffer(points.len());
    projector.project(&points, &mut scan).unwrap();
    let fb = frame.calib.focal_baseline() as f32;
    let mut engine = engine("ipbasic", 0, (w, h));
    let mut disparity = vec![0.0; (w * h) as usize];
    scan.write_disparity(&mut disparity);
    let mut run = |calib| {
        let sparse = SparseGuidance::Disparity(&disparity);
        engine.set_calibration(calib).unwrap();
        let load = engine
            .load_frame_sparse(
                (&ll, frame.left.as_raw()),
                (&rl, frame.right.as_raw()),
                sparse,
                fb,
                Guidance::IpBasic,
            )
            .unwrap();
        let pixels = xyz_pixels(&mut engine, "left_xyz");
        let mut out = vec![0.0; engine.output_len()];
        engine.refine(Instant::now() + Duration::from_secs(30), &mut out).unwrap();
        (load.fusion, pixels, out)
    };
    let (with_rig, pixels_with, fused) = run(Some(&frame.calib));
    let (without, pixels_without, plain) = run(None);
    assert_eq!(with_rig.map(|f| f.left_pixels), Some(scan.points().len()));
    assert_eq!(pixels_with, scan.points().len());
    assert_eq!((without, pixels_without), (None, 0));
    let changed = fused.iter().zip(&plain).filter(|(a, b)| (*a - *b).abs() > 1e-4).count();
    assert!(changed > fused.len() / 10, "XYZ moved only {changed} of {} pixels", fused.len());
}
