//! The neural pre-fill in the engine (`guidance = "neural"`): a real `prefill.onnx` session
//! completes a simulated frame's 300 LiDAR points into the initial disparity.

use graft_engine::projection::sample_visible_points;
use graft_engine::{Engine, EngineConfig, EngineError, ProjectionConfig, Projector};
use graft_schemas::{CameraId, FrameLayout, PixelEncoding};
use graft_sim::{SceneConfig, Simulator};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(path)
}

/// An engine of `model` with the golden neural pre-fill, for `w × h` frames.
fn neural_engine(model: &str, w: u32, h: u32) -> Engine {
    let config = EngineConfig {
        model_dir: repo(model),
        prefill_model: repo("models/golden-prefill"),
        guidance: graft_schemas::Guidance::Neural,
        intra_threads: 1,
        warm_up_size: [w, h],
        ..Default::default()
    };
    Engine::new(config).unwrap()
}

#[test]
fn neural_guidance_fills_every_pixel_and_keeps_the_lidar_points() {
    let frame = Simulator::new(SceneConfig::default().with_size(320, 96).with_seed(3)).unwrap().render(0);
    let (w, h) = (frame.width(), frame.height());
    let points = sample_visible_points(&frame.scan.points, &frame.calib, w as usize, h as usize, 300, 5);
    let mut engine = neural_engine("models/golden", w, h);
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
    let (ll, rl) = (layout(CameraId::Left), layout(CameraId::Right));
    engine.set_calibration(Some(&frame.calib)).unwrap();
    let load = engine
        .load_frame((&ll, frame.left.as_raw()), (&rl, frame.right.as_raw()), Some(&points), engine.guidance())
        .unwrap();
    assert_eq!(
        load.guidance,
        Some(graft_schemas::Guidance::Neural),
        "{} points, {:?}",
        points.len(),
        load.projection
    );

    let initial = engine.prefill_disparity().expect("pre-fill").to_vec();
    let confidence = engine.neural_confidence().to_vec();
    assert!(initial.iter().all(|d| d.is_finite() && *d > 0.0), "the neural pre-fill is dense and positive");
    assert!(confidence.iter().all(|c| *c > 0.0 && *c <= 1.0), "confidence in (0, 1]");

    // At every projected point the initial disparity is the point's own, fully confident.
    let projector =
        Projector::new(&frame.calib, w as usize, h as usize, ProjectionConfig::default()).unwrap();
    let mut scan = projector.scan_buffer(points.len());
    projector.project(&points, &mut scan).unwrap();
    assert!(scan.points().len() > 200);
    for p in scan.points() {
        let pixel = p.pixel as usize;
        assert!((initial[pixel] - p.disparity).abs() <= 1e-4 * p.disparity, "pixel {pixel}");
        assert_eq!(confidence[pixel], 1.0);
    }

    let mut out = vec![f32::NAN; engine.output_len()];
    let refined = engine.refine(Instant::now() + Duration::from_secs(30), &mut out).unwrap();
    assert!(refined.iterations > 0);
    assert!(out.iter().all(|d| d.is_finite()));
}

#[test]
fn a_missing_neural_prefill_is_a_clear_config_error() {
    let config = EngineConfig {
        model_dir: repo("models/golden"),
        prefill_model: repo("models/no-such-prefill"),
        guidance: graft_schemas::Guidance::Neural,
        warm_up_size: [0, 0],
        ..Default::default()
    };
    match Engine::new(config) {
        Err(e @ EngineError::NoNeuralPrefill { .. }) => {
            let message = e.to_string();
            assert!(message.contains("no-such-prefill") && message.contains("export_prefill.py"), "{message}")
        }
        Err(other) => panic!("unexpected error {other}"),
        Ok(_) => panic!("an engine without its neural pre-fill"),
    }
}

/// A model whose engine pools the encoder's images (`input.downscale_by = "engine"`, the
/// shipped default) hands the neural pre-fill the same full-resolution left image as one
/// whose encoder pools them itself (the golden model): the same pre-fill, bit for bit.
#[test]
fn the_neural_prefill_sees_the_full_frame_whoever_pools_the_encoders_images() {
    let frame = Simulator::new(SceneConfig::default().with_size(320, 96).with_seed(4)).unwrap().render(0);
    let (w, h) = (frame.width(), frame.height());
    let points = sample_visible_points(&frame.scan.points, &frame.calib, w as usize, h as usize, 300, 6);
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
    let (ll, rl) = (layout(CameraId::Left), layout(CameraId::Right));
    let prefill = |model: &str| {
        let mut engine = neural_engine(model, w, h);
        engine.set_calibration(Some(&frame.calib)).unwrap();
        let guidance = engine.guidance();
        engine
            .load_frame((&ll, frame.left.as_raw()), (&rl, frame.right.as_raw()), Some(&points), guidance)
            .unwrap();
        (engine.spec().images_pooled_by(), engine.prefill_disparity().expect("pre-fill").to_vec())
    };
    let (graph_pools, by_graph) = prefill("models/golden");
    let (engine_pools, by_engine) = prefill("models/default");
    assert_eq!((graph_pools, engine_pools), (1, 2), "the two models pool differently");
    assert!(by_graph.iter().zip(&by_engine).all(|(a, b)| a.to_bits() == b.to_bits()));
}
