//! `graftd check-runtime`: where ONNX Runtime came from, and one clear error when it is missing.

use graft_engine::runtime;
use std::path::Path;
use std::process::Command;

fn tiny_model() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/tiny/tiny.onnx")
}

/// The environment is per process, so the missing-library case runs in a fresh `graftd`.
#[test]
fn a_missing_library_is_one_clear_error_naming_the_setup_script() {
    let out = Command::new(env!("CARGO_BIN_EXE_graftd"))
        .arg("check-runtime")
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("ONNX Runtime library not found"), "{stderr}");
    assert!(stderr.contains("ORT_DYLIB_PATH=/nonexistent/libonnxruntime.so"), "{stderr}");
    assert!(stderr.contains(runtime::SETUP_SCRIPT), "{stderr}");
}

#[test]
fn graftd_reports_the_loaded_library_and_model_io() {
    let out = Command::new(env!("CARGO_BIN_EXE_graftd"))
        .args(["check-runtime", "--threads", "1", "--model"])
        .arg(tiny_model())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("onnxruntime: loaded from"), "{stdout}");
    assert!(stdout.contains("input  x") && stdout.contains("output y"), "{stdout}");
}

/// `--fit` measures the default engine and gives a verdict both ways: a generous budget
/// fits, a budget below the encoder's cost does not and names one that would.
#[test]
fn fit_reports_whether_the_network_fits_the_budget() {
    let run = |budget: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_graftd"))
            .args(["check-runtime", "--fit", "--budget-ms", budget])
            .env("RUST_BACKTRACE", "0")
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let generous = run("10000");
    assert!(generous.contains("measured encoder") && generous.contains(": fits, about"), "{generous}");
    let tiny = run("1");
    assert!(tiny.contains("does not fit") && tiny.contains("a budget of"), "{tiny}");
}
