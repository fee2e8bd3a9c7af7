//! `graftd infer` on a real KITTI frame from `../shared` (graphs of the golden test model:
//! real ONNX Runtime sessions, random weights — this checks the pipeline, not accuracy).

use std::path::{Path, PathBuf};
use std::process::Command;

fn shared() -> PathBuf {
    let dir = std::env::var_os("GRAFT_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared"));
    let sample = dir.join("data/kitti-object-sample");
    assert!(sample.exists(), "KITTI sample missing at {} (set GRAFT_SHARED_DIR)", sample.display());
    sample
}

/// Runs `command`, which must succeed; its standard output.
fn run(command: &mut Command) -> String {
    let output = command.output().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(output.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    stdout
}

#[test]
fn infer_writes_a_kitti_disparity_png_for_a_real_frame() {
    let s = shared();
    let out = std::env::temp_dir().join(format!("graft-infer-{}.png", std::process::id()));
    let mut infer = Command::new(env!("CARGO_BIN_EXE_graftd"));
    infer
        .arg("infer")
        .args(["--left", s.join("image_2/000001.png").to_str().unwrap()])
        .args(["--right", s.join("image_3/000001.png").to_str().unwrap()])
        .args(["--velodyne", s.join("velodyne/000001.bin").to_str().unwrap()])
        .args(["--calib", s.join("calib/000001.txt").to_str().unwrap()])
        .args(["--points", "300", "--iters", "2", "--threads", "1"])
        .arg("--model")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden"))
        .arg("--out")
        .arg(&out);
    let stdout = run(&mut infer);
    assert!(stdout.contains("300 used"), "{stdout}");
    assert!(stdout.contains("1242x375: guidance \"ipbasic\", 2 iterations"), "{stdout}");
    let png = image::open(&out).unwrap();
    assert_eq!((png.width(), png.height()), (1242, 375));
    assert!(matches!(png, image::DynamicImage::ImageLuma16(_)), "KITTI disparity PNGs are 16-bit");
    let color = out.with_extension("color.png");
    assert!(color.exists());
    std::fs::remove_file(&out).unwrap();
    std::fs::remove_file(color).unwrap();
}

#[test]
fn infer_runs_on_a_sim_frame_with_the_neural_prefill() {
    // A graft-sim frame written in the KITTI layout, read back by the CLI like a real one.
    let dir = std::env::temp_dir().join(format!("graft-infer-sim-{}", std::process::id()));
    let config = graft_sim::SceneConfig::default().with_size(320, 96).with_seed(4);
    let frame = graft_sim::Simulator::new(config).unwrap().render(0);
    graft_dataset::KittiWriter::create(&dir).unwrap().write(&frame).unwrap();
    let path = |sub: &str, ext: &str| dir.join(sub).join(format!("{}.{ext}", frame.name));
    let out = dir.join("disp.png");
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
    let mut infer = Command::new(env!("CARGO_BIN_EXE_graftd"));
    infer
        .arg("infer")
        .arg("--left")
        .arg(path("image_2", "png"))
        .arg("--right")
        .arg(path("image_3", "png"))
        .arg("--velodyne")
        .arg(path("velodyne", "bin"))
        .arg("--calib")
        .arg(path("calib", "txt"))
        .args(["--points", "300", "--iters", "3", "--threads", "1", "--guidance", "neural"])
        .arg("--model")
        .arg(models.join("golden"))
        .arg("--prefill-model")
        .arg(models.join("golden-prefill"))
        .arg("--out")
        .arg(&out);
    let stdout = run(&mut infer);
    assert!(stdout.contains("300 used"), "{stdout}");
    assert!(stdout.contains("320x96: guidance \"neural\", 3 iterations"), "{stdout}");
    let png = image::open(&out).unwrap();
    assert_eq!((png.width(), png.height()), (320, 96));
    std::fs::remove_dir_all(&dir).unwrap();
}
