//! The confidence beside the answer (engine::confidence), on the shipped model with its
//! `confidence.json`, real ONNX Runtime sessions: it never changes the disparity, it is a
//! probability (0 where the answer is invalid), and an answer still moving (fewer iterations)
//! is trusted less.

use graft_engine::projection::sample_visible_points;
use graft_engine::{ConfidenceMode, Engine, EngineConfig, StopPolicy};
use graft_schemas::{CameraId, FrameLayout, PixelEncoding};
use graft_sim::{SceneConfig, Simulator};
use std::time::{Duration, Instant};

/// An engine on the shipped model with one guided sim frame loaded; the frame's pixel count.
fn loaded(confidence: ConfidenceMode) -> (Engine, usize) {
    let sim = Simulator::new(SceneConfig::default().with_size(320, 128).with_seed(7)).unwrap();
    let frame = sim.render(0);
    let (w, h) = (frame.width(), frame.height());
    let mut engine = Engine::new(EngineConfig {
        intra_threads: 1,
        warm_up_size: [w, h],
        // A fixed count: only the cap stops the loop, with or without the confidence.
        policy: StopPolicy { max_iters: Some(4), converge_threshold: 0.0, ..Default::default() },
        confidence,
        ..Default::default()
    })
    .unwrap();
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
    let points = sample_visible_points(&frame.scan.points, &frame.calib, w as usize, h as usize, 300, 1);
    engine.set_calibration(Some(&frame.calib)).unwrap();
    engine
        .load_frame(
            (&layout(CameraId::Left), frame.left.as_raw()),
            (&layout(CameraId::Right), frame.right.as_raw()),
            Some(&points),
            engine.guidance(),
        )
        .unwrap();
    (engine, (w * h) as usize)
}

#[test]
fn the_confidence_is_a_probability_and_leaves_the_disparity_bit_for_bit() {
    let (mut on, n) = loaded(ConfidenceMode::Auto);
    assert!(on.confidence_model().is_some(), "the shipped model has a confidence.json");
    let (mut off, _) = loaded(ConfidenceMode::Off);
    assert!(off.confidence_model().is_none());
    let deadline = || Instant::now() + Duration::from_secs(60);
    let (mut with, mut without, mut confidence) = (vec![0.0; n], vec![0.0; n], vec![-1.0; n]);
    let a = on.refine_with(deadline(), &mut with, Some(&mut confidence)).unwrap();
    let b = off.refine(deadline(), &mut without).unwrap();
    assert_eq!((a.iterations, b.iterations), (4, 4));
    assert!(a.confidence.is_some() && b.confidence.is_none());
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert!(bits(&with) == bits(&without), "the confidence changed the disparity");
    for (&d, &c) in with.iter().zip(&confidence) {
        assert!((0.0..=1.0).contains(&c), "{c}");
        if d <= 0.0 || d.is_nan() {
            assert_eq!(c, 0.0, "an invalid disparity has confidence 0");
        }
    }
    let mean = confidence.iter().map(|&c| c as f64).sum::<f64>() / n as f64;
    assert!(mean > 0.3 && mean < 0.99, "mean confidence {mean}");
    // Without a model, a given buffer is zeroed.
    let (mut off, _) = loaded(ConfidenceMode::Off);
    let r = off.refine_with(deadline(), &mut without, Some(&mut confidence)).unwrap();
    assert!(r.confidence.is_none() && confidence.iter().all(|&c| c == 0.0));
}

#[test]
fn fewer_iterations_mean_a_lower_confidence() {
    let (mut engine, n) = loaded(ConfidenceMode::Auto);
    let mut out = vec![0.0; n];
    let mut means = Vec::new();
    engine
        .refine_checkpoints(&[1, 8], &mut out, |c| {
            let confidence = c.confidence.expect("a confidence model");
            means.push((c.iterations, confidence.iter().map(|&v| v as f64).sum::<f64>() / n as f64));
            // The features are the map's: the model at them gives the map's value.
            let model = c.confidence_features(10, 10);
            assert!(model.is_none() || c.disparity[10 * 320 + 10] > 0.0);
        })
        .unwrap();
    assert_eq!(means.len(), 2);
    assert!(means[0].1 < means[1].1, "t = 1 is not less sure than t = 8: {means:?}");
}

#[test]
fn confidence_on_without_a_model_is_refused() {
    let golden = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden");
    let config = EngineConfig { model_dir: golden, confidence: ConfidenceMode::On, ..Default::default() };
    let e = Engine::new(config).err().expect("refused").to_string();
    assert!(e.contains("confidence.json"), "{e}");
}
