//! The iteration cap is the model's (`anytime.max_iters` in model.json, what
//! its held-out curve supports) unless graftd's config sets one; the loop damps the steps as
//! the model's `anytime.damping` says. Real ONNX Runtime sessions on
//! the golden model, a generous deadline, so that only the cap stops the loop.

use graft_engine::engine::model::AnytimeSpec;
use graft_engine::projection::sample_visible_points;
use graft_engine::{Engine, EngineConfig, StopPolicy};
use graft_schemas::{CameraId, FrameLayout, PixelEncoding};
use graft_sim::{SceneConfig, Simulator};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden")
}

/// The golden model with `anytime.max_iters = cap` written into a copy of its model.json.
fn golden_with_cap(cap: u32) -> PathBuf {
    golden_with_anytime(&format!("cap-{cap}"), serde_json::json!({ "max_iters": cap }))
}

/// The golden model with `anytime` set to `anytime` in a copy of its model.json.
fn golden_with_anytime(tag: &str, anytime: serde_json::Value) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("graft-iteration-cap-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for entry in std::fs::read_dir(golden_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "onnx") {
            std::fs::copy(&path, dir.join(path.file_name().unwrap())).unwrap();
        }
    }
    let text = std::fs::read_to_string(golden_dir().join("model.json")).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(json.get("anytime").is_none(), "the golden model declares no cap");
    json["anytime"] = anytime;
    std::fs::write(dir.join("model.json"), serde_json::to_string_pretty(&json).unwrap()).unwrap();
    dir
}

/// An engine on `model_dir` with one guided sim frame loaded, and the frame's size.
fn loaded(model_dir: PathBuf, policy: StopPolicy) -> (Engine, usize) {
    let sim = Simulator::new(SceneConfig::default().with_size(256, 96).with_seed(4)).unwrap();
    let frame = sim.render(0);
    let (w, h) = (frame.width(), frame.height());
    let mut engine = Engine::new(EngineConfig {
        model_dir,
        intra_threads: 1,
        warm_up_size: [w, h],
        policy,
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

/// Iterations one frame runs with a minute to spare.
fn iterations(model_dir: PathBuf, policy: StopPolicy) -> (u32, Option<u32>) {
    let (mut engine, n) = loaded(model_dir, policy);
    let mut out = vec![0.0; n];
    let report = engine.refine(Instant::now() + Duration::from_secs(60), &mut out).unwrap();
    (report.iterations, engine.config().policy.max_iters)
}

/// The answers after each of `checkpoints` steps (one encoder run).
fn answers(model_dir: PathBuf, checkpoints: &[u32]) -> Vec<Vec<f32>> {
    let (mut engine, n) = loaded(model_dir, StopPolicy::default());
    let mut out = vec![0.0; n];
    let mut answers = Vec::new();
    engine.refine_checkpoints(checkpoints, &mut out, |c| answers.push(c.disparity.to_vec())).unwrap();
    answers
}

/// `anytime.damping` (CONTRACT.md §4): the steps past `after` change the disparity and the
/// hidden states by `rate^k` of their change: with rate 0 the answer after 5 steps is the
/// one after 2 bit for bit; with 0.5 it moves, but less than undamped; steps up to `after`
/// are the undamped model's exactly.
#[test]
fn the_models_damping_settles_the_steps_past_after() {
    let undamped = answers(golden_dir(), &[2, 5]);
    let frozen = golden_with_anytime(
        "damp-0",
        serde_json::json!({ "max_iters": 8, "damping": { "after": 2, "rate": 0.0 } }),
    );
    let halved = golden_with_anytime(
        "damp-05",
        serde_json::json!({ "max_iters": 8, "damping": { "after": 2, "rate": 0.5 } }),
    );
    let frozen_answers = answers(frozen.clone(), &[2, 5]);
    let halved_answers = answers(halved.clone(), &[2, 5]);
    assert_eq!(frozen_answers[0], undamped[0], "steps up to `after` are undamped");
    assert_eq!(halved_answers[0], undamped[0]);
    assert_ne!(undamped[1], undamped[0], "the golden model moves between t = 2 and 5");
    assert_eq!(frozen_answers[1], frozen_answers[0], "rate 0: nothing changes after `after`");
    let moved = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| f64::from((x - y).abs())).sum::<f64>();
    let (halved_moved, undamped_moved) =
        (moved(&halved_answers[1], &halved_answers[0]), moved(&undamped[1], &undamped[0]));
    assert!(halved_moved > 0.0 && halved_moved < undamped_moved, "{halved_moved} vs {undamped_moved}");
    // A damping that cannot settle is refused at load.
    let bad = golden_with_anytime(
        "damp-bad",
        serde_json::json!({ "max_iters": 8, "damping": { "after": 2, "rate": 1.0 } }),
    );
    let err =
        Engine::new(EngineConfig { model_dir: bad.clone(), ..Default::default() }).err().expect("refused");
    assert!(err.to_string().contains("anytime.damping"), "{err}");
    for dir in [frozen, halved, bad] {
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn the_models_declared_cap_stops_the_loop_when_the_config_sets_none() {
    let dir = golden_with_cap(3);
    assert_eq!(iterations(dir.clone(), StopPolicy::default()), (3, Some(3)));
    // The config's own cap wins over the model's.
    assert_eq!(
        iterations(dir.clone(), StopPolicy { max_iters: Some(5), ..Default::default() }),
        (5, Some(5))
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_model_that_declares_no_cap_gets_the_historical_one() {
    let undeclared = AnytimeSpec::UNDECLARED_MAX_ITERS;
    assert_eq!(iterations(golden_dir(), StopPolicy::default()), (undeclared, Some(undeclared)));
}
