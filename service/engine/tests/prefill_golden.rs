//! The Rust pre-fill against the training-side reference (`models/graft_models/ipbasic.py`,
//! which runs kujason/ip_basic's pipelines on OpenCV itself).
//!
//! Golden cases are written by `models/tools/make_ipbasic_golden.py`: the synthetic ones are
//! committed under `tests/data/ipbasic/`; a real one (KITTI object frame 000001, 300 LiDAR
//! points) is generated into the target directory when the KITTI sample (`../shared/data/
//! kitti-object-sample`, or `GRAFT_KITTI_SAMPLE`) and the Python venv (`models/.venv`) are
//! both present; KITTI data is never committed.
//!
//! Tolerances: nearest-neighbour fill and everything before the blurs (morphology, median,
//! masks) are exact, so which pixels hold a depth must match exactly, and `nearest` must
//! match to the bit. The blurs add float rounding (summation order, `exp`, OpenCV's
//! per-CPU SIMD/IPP dispatch): blurred depths must agree within `GRAPH_ULPS` float32 ulps
//! of the map's largest depth (4.9e-4 m at 80 m); observed at most 5.3e-5 m (7 ulps). That
//! also covers OpenCV built without IPP, whose bilateral filter interpolates a 4096-bin
//! weight table instead of evaluating `exp` (~4e-5 m from the IPP result on these maps).

use graft_engine::prefill::{Blur, IpBasicOptions, Prefiller, VALID_DEPTH};
use graft_engine::{PrefillConfig, PrefillMethod, ProjectionConfig, Projector};
use graft_schemas::{LidarPoint, StereoCalibration};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::process::Command;

mod tolerance;
use tolerance::{scale_ulp, GRAPH_ULPS};

#[derive(Deserialize)]
struct Manifest {
    opencv: String,
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    width: usize,
    height: usize,
    input: String,
    outputs: Vec<Output>,
    projection: Option<ProjectionRef>,
}

#[derive(Deserialize)]
struct Output {
    variant: String,
    method: String,
    extrapolate: Option<bool>,
    blur_type: Option<String>,
    file: String,
}

#[derive(Deserialize)]
struct ProjectionRef {
    file: String,
    min_depth_m: f64,
    max_depth_m: f64,
    occupied_pixels: usize,
    scan: String,
}

fn read_f32(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

fn read_manifest(dir: &Path) -> Manifest {
    let text = std::fs::read_to_string(dir.join("manifest.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn config_of(output: &Output) -> PrefillConfig {
    let method = match output.method.as_str() {
        "fast" => PrefillMethod::Fast,
        "multiscale" => PrefillMethod::Multiscale,
        "nearest" => PrefillMethod::Nearest,
        "fast_nearest" => PrefillMethod::FastNearest,
        "multiscale_nearest" => PrefillMethod::MultiscaleNearest,
        other => panic!("unknown method {other}"),
    };
    let blur = match output.blur_type.as_deref() {
        None | Some("bilateral") => Blur::Bilateral,
        Some("gaussian") => Blur::Gaussian,
        Some(other) => panic!("unknown blur {other}"),
    };
    let extrapolate = output.extrapolate.unwrap_or(false);
    PrefillConfig { method, ip_basic: IpBasicOptions { extrapolate, blur, ..Default::default() } }
}

/// Checks every output of every case in `dir`; returns the number of maps compared.
fn check_cases(dir: &Path) -> usize {
    let manifest = read_manifest(dir);
    let mut compared = 0;
    for case in &manifest.cases {
        let sparse = read_f32(&dir.join(&case.input));
        assert_eq!(sparse.len(), case.width * case.height, "{}", case.name);
        let mut prefiller = Prefiller::new(case.width, case.height).unwrap();
        let mut ours = vec![0.0; sparse.len()];
        for output in &case.outputs {
            let expected = read_f32(&dir.join(&output.file));
            let config = config_of(output);
            prefiller.prefill(&config, &sparse, &mut ours).unwrap();
            let label = format!("{}/{} (OpenCV {})", case.name, output.variant, manifest.opencv);

            let valid = |v: f32| v > VALID_DEPTH;
            let mask_mismatch = ours.iter().zip(&expected).filter(|(a, b)| valid(**a) != valid(**b)).count();
            assert_eq!(mask_mismatch, 0, "{label}: pixels with depth differ");
            let (worst, at) = ours
                .iter()
                .zip(&expected)
                .map(|(a, b)| (a - b).abs())
                .enumerate()
                .fold((0.0f32, 0), |(w, at), (i, d)| if d > w { (d, i) } else { (w, at) });
            let tolerance =
                if config.method == PrefillMethod::Nearest { 0.0 } else { GRAPH_ULPS * scale_ulp(&expected) };
            assert!(
                worst <= tolerance,
                "{label}: max |Δ| {worst} m at pixel {at} (ours {}, reference {})",
                ours[at],
                expected[at]
            );
            eprintln!("{label}: max |Δ| = {worst:.2e} m");
            compared += 1;
        }
    }
    compared
}

#[test]
fn synthetic_cases_match_the_opencv_reference() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/ipbasic");
    assert_eq!(check_cases(&dir), 27);
}

fn kitti_sample() -> Option<PathBuf> {
    let dir = std::env::var_os("GRAFT_KITTI_SAMPLE").map(PathBuf::from).unwrap_or_else(|| {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/kitti-object-sample")
    });
    dir.join("velodyne/000001.bin").is_file().then_some(dir)
}

fn read_scan(path: &Path) -> Vec<LidarPoint> {
    read_f32(path)
        .chunks_exact(4)
        .map(|p| LidarPoint { x: p[0], y: p[1], z: p[2], intensity: p[3] })
        .collect()
}

/// Generates the real case with the Python reference and checks projection and pre-fill.
#[test]
fn kitti_frame_matches_the_opencv_reference_when_the_sample_is_present() {
    let Some(sample) = kitti_sample() else {
        eprintln!("skipped: no KITTI sample (set GRAFT_KITTI_SAMPLE or provide ../shared/data)");
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let python = root.join("models/.venv/bin/python");
    if !python.is_file() {
        eprintln!("skipped: no Python venv (run models/setup-venv.sh)");
        return;
    }
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ipbasic-kitti-000001");
    let status = Command::new(&python)
        .arg(root.join("models/tools/make_ipbasic_golden.py"))
        .arg("--kitti")
        .arg(&sample)
        .args(["--frame", "000001", "--points", "300", "--out"])
        .arg(&out)
        .status()
        .expect("run the golden generator");
    assert!(status.success(), "make_ipbasic_golden.py failed");

    // Projection: the whole scan, against the generator's independent numpy projection.
    let manifest = read_manifest(&out);
    let case = &manifest.cases[0];
    let reference = case.projection.as_ref().expect("projection in the KITTI case");
    let calib = StereoCalibration::from_kitti_object_file(sample.join("calib/000001.txt")).unwrap();
    let config = ProjectionConfig { min_depth_m: reference.min_depth_m, max_depth_m: reference.max_depth_m };
    let projector = Projector::new(&calib, case.width, case.height, config).unwrap();
    let scan = read_scan(&sample.join(&reference.scan));
    let mut projected = projector.scan_buffer(scan.len());
    let stats = projector.project(&scan, &mut projected).unwrap();
    assert_eq!(stats.kept, reference.occupied_pixels);
    let expected = read_f32(&out.join(&reference.file));
    let mismatched = projected.depth().iter().zip(&expected).filter(|(a, b)| a != b).count();
    assert_eq!(mismatched, 0, "projected depths differ from numpy's");
    eprintln!("projection: {stats:?}");

    assert_eq!(check_cases(&out), 5);
}
