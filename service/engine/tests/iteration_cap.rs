//! Issue 16 item 4: the iteration cap is the model's (`anytime.max_iters` in model.json, what
//! its held-out curve supports) unless graftd's config sets one. Real ONNX Runtime sessions on
//! the golden model, a generous deadline, so that only the cap stops the loop.

use graft_engine::engine::anytime::StopPolicy;
use graft_engine::engine::model::AnytimeSpec;
use graft_engine::engine::{Engine, EngineConfig};
use graft_engine::projection::sample_visible_points;
use graft_schemas::{CameraId, FrameLayout, PixelEncoding};
use graft_sim::{SceneConfig, Simulator};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden")
}

/// The golden model with `anytime.max_iters = cap` written into a copy of its model.json.
fn golden_with_cap(cap: u32) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("graft-iteration-cap-{}-{cap}", std::process::id()));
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
    json["anytime"] = serde_json::json!({ "max_iters": cap });
    std::fs::write(dir.join("model.json"), serde_json::to_string_pretty(&json).unwrap()).unwrap();
    dir
}

/// Iterations one frame runs with a minute to spare.
fn iterations(model_dir: PathBuf, policy: StopPolicy) -> (u32, Option<u32>) {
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
    let mut out = vec![0.0; (w * h) as usize];
    let report = engine.refine(Instant::now() + Duration::from_secs(60), &mut out).unwrap();
    (report.iterations, engine.config().policy.max_iters)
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
