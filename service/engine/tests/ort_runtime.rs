//! ONNX Runtime is loaded from the provisioned library and runs a real (tiny) committed model.

use graft_engine::runtime;
use graft_engine::SessionOptions;
use ort::value::TensorRef;
use std::path::Path;

fn tiny_model() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/tiny/tiny.onnx")
}

#[test]
fn tiny_model_runs_and_computes_two_x_plus_one() {
    let mut session = runtime::load_session(&tiny_model(), SessionOptions { intra_threads: 1 }).unwrap();
    let input: Vec<f32> = (0..2 * 3 * 5).map(|i| i as f32 * 0.5 - 3.0).collect();
    let tensor = TensorRef::from_array_view(([1usize, 2, 3, 5], input.as_slice())).unwrap();
    let outputs = session.run(ort::inputs!["x" => tensor]).unwrap();
    let (shape, y) = outputs["y"].try_extract_tensor::<f32>().unwrap();
    assert_eq!(&**shape, &[1, 2, 3, 5]);
    for (x, y) in input.iter().zip(y) {
        assert_eq!(*y, 2.0 * x + 1.0);
    }
}

#[test]
fn the_environment_is_shared_by_every_session() {
    let a = runtime::environment().unwrap() as *const _;
    let b = runtime::environment().unwrap() as *const _;
    assert_eq!(a, b);
    // Two sessions from the one environment coexist.
    let _s1 = runtime::load_session(&tiny_model(), SessionOptions::default()).unwrap();
    let _s2 = runtime::load_session(&tiny_model(), SessionOptions::default()).unwrap();
}

#[test]
fn a_missing_model_names_its_path() {
    let err =
        runtime::load_session(Path::new("/nonexistent/model.onnx"), SessionOptions::default()).unwrap_err();
    assert!(err.to_string().starts_with("cannot load model /nonexistent/model.onnx"), "{err}");
}
