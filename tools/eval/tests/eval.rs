//! `graftd eval`'s runner end to end on real parts: a tiny graft-sim dataset written with
//! graft-sim's library, the golden test model (real ONNX Runtime sessions, random weights:
//! this checks the harness, not accuracy), and the two real KITTI object frames.

use graft_dataset::{write_png16, KittiWriter};
use graft_engine::{Engine, EngineConfig, SparseGuidance};
use graft_eval::dataset::{Dataset, DatasetError, Format, Sparsity};
use graft_eval::metrics::{self, MeanScores};
use graft_eval::{self as eval, plot, report::EvalReport, EvalConfig, EvalError, GuidanceSpec};
use graft_schemas::{CameraId, FrameLayout, Guidance, PixelEncoding};
use graft_sim::{LidarConfig, SceneConfig, Simulator};
use std::path::{Path, PathBuf};

fn golden() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("graft-eval-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn simulator() -> Simulator {
    let config = SceneConfig::default()
        .with_size(320, 96)
        .with_seed(7)
        .with_lidar(LidarConfig::hdl64e().with_columns(1024));
    Simulator::new(config).unwrap()
}

/// Two frames in graft-sim's layout, with `sparse_uniform_300/` (beams are sparsified on the
/// fly from the scan).
fn write_sim(dir: &Path) {
    let sim = simulator();
    let writer = KittiWriter::create(dir).unwrap();
    for i in 0..2 {
        let frame = sim.render(i);
        writer.write(&frame).unwrap();
        let sparse = graft_dataset::Sparsity::Uniform(300).sample(&frame, i);
        writer.write_sparse(&frame.name, graft_dataset::Sparsity::Uniform(300), &sparse).unwrap();
    }
}

fn config(dir: &Path, guidance: &[&str]) -> EvalConfig {
    EvalConfig {
        dataset: dir.to_path_buf(),
        model_dir: golden(),
        points: vec![300],
        beams: Some(vec![8]),
        iters: vec![0, 1, 2],
        guidance: guidance.iter().map(|g| g.parse::<GuidanceSpec>().unwrap()).collect(),
        threads: 1,
        ..Default::default()
    }
}

fn assert_finite(report: &EvalReport) {
    for r in &report.records {
        let m = r.all.unwrap_or_else(|| panic!("{} t={:?}: no valid pixel", r.label, r.iters));
        for v in [m.bad1, m.bad2, m.epe, m.mae_mm.unwrap(), m.rmse_mm.unwrap(), m.pixels] {
            assert!(v.is_finite(), "{} t={:?}: {m:?}", r.label, r.iters);
        }
        assert!((0.0..=100.0).contains(&m.bad1) && m.bad2 <= m.bad1, "{m:?}");
    }
}

/// Equal up to the last digit serde_json's shortest float printing may not read back.
fn assert_json_round_trip(a: &EvalReport, b: &EvalReport) {
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * x.abs().max(1.0);
    assert_eq!(
        (&a.dataset, &a.format, &a.model, a.frames, a.seed),
        (&b.dataset, &b.format, &b.model, b.frames, b.seed)
    );
    assert_eq!(a.records.len(), b.records.len());
    for (r, s) in a.records.iter().zip(&b.records) {
        assert_eq!(
            (&r.label, &r.guidance, &r.sparsity, r.iters, r.budget_ms),
            (&s.label, &s.guidance, &s.sparsity, s.iters, s.budget_ms)
        );
        assert_eq!((r.frames, r.mean_iterations), (s.frames, s.mean_iterations));
        for (m, n) in [(r.all, s.all), (r.near, s.near), (r.far, s.far)] {
            let (m, n) = (m.unwrap(), n.unwrap());
            for (x, y) in [(m.bad1, n.bad1), (m.bad2, n.bad2), (m.epe, n.epe), (m.pixels, n.pixels)] {
                assert!(close(x, y), "{m:?} vs {n:?}");
            }
            assert!(
                close(m.mae_mm.unwrap(), n.mae_mm.unwrap()) && close(m.rmse_mm.unwrap(), n.rmse_mm.unwrap())
            );
        }
    }
}

#[test]
fn sim_sweep_records_json_png_and_the_prefill_row() {
    let dir = temp_dir("sim");
    write_sim(&dir);
    let mut config = config(&dir, &["none", "naive", "ipbasic"]);
    config.budget_ms = vec![10_000.0];
    config.budget_max_iters = Some(2);
    let report = eval::run(&config).unwrap();
    assert_eq!(report.format, "sim");
    assert_eq!(report.frames, 2);
    // none: t = 1, 2; naive × {300, beams8} × t = 1, 2; ipbasic × 2 × t = 0, 1, 2; and one
    // budget record per run (5 runs).
    let iteration: Vec<_> = report.iteration_records().collect();
    assert_eq!(iteration.len(), 2 + 4 + 6, "{:#?}", report.records);
    assert_eq!(report.budget_records().count(), 5);
    assert!(report.records.iter().all(|r| r.frames == 2 && r.dataset == "sim"));
    assert!(iteration.iter().filter(|r| r.iters == Some(0)).all(|r| r.guidance == "ipbasic"));
    // A far deadline runs the policy's cap.
    assert!(report.budget_records().all(|r| r.mean_iterations == 2.0), "{:#?}", report.records);
    assert_finite(&report);

    // t = 0 of IP-Basic is the engine's own pre-fill, scored.
    let dataset = Dataset::open(&dir, None).unwrap();
    let mut engine = Engine::new(EngineConfig {
        model_dir: golden(),
        intra_threads: 1,
        warm_up_size: [0, 0],
        ..Default::default()
    })
    .unwrap();
    for (sparsity, label) in [(Sparsity::Points(300), "ipbasic_300"), (Sparsity::Beams(8), "ipbasic_beams8")]
    {
        let mut mean = MeanScores::default();
        for i in 0..2 {
            let frame = dataset.load(i).unwrap();
            let sample = frame.sample(sparsity, config.seed).unwrap();
            assert!(sample.guide.iter().filter(|&&d| d > 0.0).count() > 50, "{label}: guidance drawn");
            let (w, h) = (frame.width(), frame.height());
            let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
            engine.set_calibration(frame.calib.as_ref()).unwrap();
            engine
                .load_frame_sparse(
                    (&layout(CameraId::Left), frame.left.as_raw()),
                    (&layout(CameraId::Right), frame.right.as_raw()),
                    SparseGuidance::Disparity(&sample.guide),
                    frame.focal_baseline,
                    Guidance::IpBasic,
                )
                .unwrap();
            mean.add(&metrics::score(
                engine.prefill_disparity().expect("pre-fill"),
                &sample.truth,
                frame.focal_baseline,
            ));
        }
        let want = mean.finish();
        let got = report.records.iter().find(|r| r.label == label && r.iters == Some(0)).unwrap();
        assert_eq!((got.all, got.near, got.far), (want.all, want.near, want.far), "{label}");
    }

    // JSON round-trips; Markdown has every row; the PNGs decode.
    let back = EvalReport::from_json(&report.to_json()).unwrap();
    assert_json_round_trip(&report, &back);
    let md = report.markdown();
    assert!(md.contains("| ipbasic_beams8 | 0 (pre-fill alone) |"), "{md}");
    assert_eq!(md.lines().filter(|l| l.starts_with("| ipbasic_300 |")).count(), 4, "{md}");
    let png = dir.join("anytime.png");
    let written = plot::write_plots(&report, &png).unwrap();
    assert_eq!(written, [png.clone(), plot::budget_path(&png)]);
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (900, 560));
    assert_eq!(image::open(plot::budget_path(&png)).unwrap().width(), 1600);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn kitti_2015_and_depth_completion_layouts() {
    let dir = temp_dir("layouts");
    let (k15, dc) = (dir.join("kitti2015"), dir.join("dc"));
    let sim = simulator();
    let writer = KittiWriter::create(&k15).unwrap();
    for d in ["image_2", "image_3", "calib", "velodyne_raw", "groundtruth"] {
        std::fs::create_dir_all(dc.join(d)).unwrap();
    }
    for i in 0..2 {
        let mut frame = sim.render(i);
        let name = frame.name.clone();
        // KITTI 2015 names its ground-truth frames NNNNNN_10.
        frame.name = format!("{name}_10");
        writer.write(&frame).unwrap();
        // Depth completion: the scan projected as depth, the dense depth as ground truth.
        let truth = frame.truth.as_ref().unwrap();
        let fb = frame.calib.focal_baseline() as f32;
        let scan = graft_dataset::project_scan(&frame.scan.points, &frame.calib, 320, 96).to_dense();
        let raw = scan.map(|d| if d > 0.0 { fb / d } else { 0.0 });
        write_png16(&dc.join(format!("velodyne_raw/{name}.png")), &raw).unwrap();
        write_png16(&dc.join(format!("groundtruth/{name}.png")), &truth.depth).unwrap();
        frame.left.save(dc.join(format!("image_2/{name}.png"))).unwrap();
        frame.right.save(dc.join(format!("image_3/{name}.png"))).unwrap();
        std::fs::write(dc.join(format!("calib/{name}.txt")), frame.calib.to_kitti_object_string()).unwrap();
    }
    assert_eq!(Format::detect(&dc).unwrap(), Format::KittiDc);
    for (root, format) in [(&k15, Format::Kitti2015), (&dc, Format::KittiDc)] {
        let mut c = config(root, &["ipbasic_300"]);
        c.format = Some(format);
        c.beams = None;
        c.iters = vec![0, 1];
        let report = eval::run(&c).unwrap();
        assert_eq!(report.records.len(), 2, "{format}: {:#?}", report.records);
        assert_eq!(report.frames, 2);
        assert_finite(&report);
        // No scan, no beams.
        c.guidance = vec!["ipbasic_beams8".parse().unwrap()];
        assert!(matches!(eval::run(&c), Err(EvalError::Dataset(DatasetError::NoBeams { .. }))), "{format}");
    }
    // The depth-completion guidance is depth, drawn from velodyne_raw.
    let frame = Dataset::open(&dc, None).unwrap().load(0).unwrap();
    let sample = frame.sample(Sparsity::Points(300), 0).unwrap();
    assert!(sample.guide_is_depth);
    assert_eq!(sample.guide.iter().filter(|&&z| z > 0.0).count(), 300);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn kitti_object_sample_is_scored_on_held_out_points() {
    let sample = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/kitti-object-sample"));
    assert!(sample.exists(), "KITTI sample missing at {}", sample.display());
    let mut c = config(sample, &["none", "ipbasic"]);
    c.iters = vec![0, 1];
    c.frames = Some(1);
    let report = eval::run(&c).unwrap();
    assert_eq!(report.format, "kitti-object");
    let labels: Vec<_> = report.records.iter().map(|r| (r.label.as_str(), r.iters.unwrap())).collect();
    assert_eq!(
        labels,
        [("none", 1), ("ipbasic_300", 0), ("ipbasic_300", 1), ("ipbasic_beams8", 0), ("ipbasic_beams8", 1)]
    );
    assert_finite(&report);
    // Guidance and scoring points are disjoint: the unguided row scores every projected
    // point, the 300-point row 300 fewer.
    let pixels = |label: &str| report.records.iter().find(|r| r.label == label).unwrap().all.unwrap().pixels;
    let frame = Dataset::open(sample, None).unwrap().load(0).unwrap();
    let s = frame.sample(Sparsity::Points(300), 0).unwrap();
    let guided = s.guide.iter().filter(|&&z| z > 0.0).count();
    assert_eq!(guided, 300);
    assert!(s.guide.iter().zip(&s.truth).all(|(&g, &t)| g == 0.0 || t == 0.0), "disjoint");
    assert!(pixels("none") > 10_000.0, "{}", pixels("none"));
    let all_valid = frame.unguided().truth.iter().filter(|&&d| d > 0.0 && d < 192.0).count() as f64;
    assert_eq!(pixels("none"), all_valid);
    assert!(pixels("ipbasic_300") < all_valid && pixels("ipbasic_300") >= all_valid - 300.0);
    assert!(pixels("ipbasic_beams8") < all_valid * 0.9, "8 of ~45 rings guide, the rest score");
}

/// A reference method's maps are scored against each guided run's truth: the sim set's own
/// ground truth as the "reference" scores perfectly (up to the PNG's 1/256 px), only for
/// guided runs, and a missing map is an error naming it.
#[test]
fn reference_maps_are_scored_against_the_same_truth() {
    let dir = temp_dir("reference");
    write_sim(&dir);
    let mut c = config(&dir, &["none", "ipbasic_300"]);
    c.iters = vec![1];
    c.references = vec![("truth_itself".into(), dir.join("disp_occ_0"))];
    let report = eval::run(&c).unwrap();
    let refs: Vec<_> = report.reference_records().collect();
    assert_eq!(refs.len(), 1, "guided runs only: {refs:?}");
    assert_eq!((refs[0].reference.as_deref(), refs[0].label.as_str()), (Some("truth_itself"), "ipbasic_300"));
    let m = refs[0].all.unwrap();
    assert_eq!((m.bad1, m.bad2, m.bad3), (0.0, 0.0, 0.0), "{m:?}");
    assert!(m.epe < 1.0 / 256.0, "{m:?}");
    assert!(
        report.markdown().contains("| truth_itself | ipbasic_300 | 0.00 | 0.00 | 0.00 |"),
        "{}",
        report.markdown()
    );
    assert_json_round_trip(&report, &serde_json::from_str(&report.to_json()).unwrap());

    c.references = vec![("missing".into(), dir.join("no-such-folder"))];
    let err = eval::run(&c).unwrap_err();
    assert!(matches!(err, EvalError::Reference(_)) && err.to_string().contains("no-such-folder"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
