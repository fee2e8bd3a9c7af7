//! Whatever `Engine::refine` ends in, the caller's buffer holds *this*
//! frame's answer. When no step fits, it is this frame's pre-fill (deferred, computed then),
//! never the previous frame's refined disparity left in a buffer. Real ONNX Runtime sessions
//! on the golden model, two different graft-sim frames.

use graft_engine::projection::sample_visible_points;
use graft_engine::{
    Engine, EngineConfig, LidarVerdict, LocalMatchConfig, LocalMatchMethod, RestConfig, StopPolicy,
};
use graft_schemas::{CameraId, FrameLayout, PixelEncoding};
use graft_sim::{SceneConfig, Simulator};
use std::path::Path;
use std::time::{Duration, Instant};

/// The golden model on one intra-op thread, warmed up at the test frame's size.
fn golden_config(w: u32, h: u32) -> EngineConfig {
    EngineConfig {
        model_dir: Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/golden"),
        intra_threads: 1,
        warm_up_size: [w, h],
        ..Default::default()
    }
}

#[test]
fn a_frame_without_steps_publishes_its_own_prefill_not_the_previous_answer() {
    let sim = Simulator::new(SceneConfig::default().with_size(320, 96).with_seed(3)).unwrap();
    let (a, b) = (sim.render(0), sim.render(5));
    let (w, h) = (a.width(), a.height());
    let mut engine = Engine::new(golden_config(w, h)).unwrap();
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
    let (ll, rl) = (layout(CameraId::Left), layout(CameraId::Right));
    let load = |engine: &mut Engine, f: &graft_sim::Frame| {
        let points = sample_visible_points(&f.scan.points, &f.calib, w as usize, h as usize, 300, 1);
        engine.set_calibration(Some(&f.calib)).unwrap();
        engine
            .load_frame((&ll, f.left.as_raw()), (&rl, f.right.as_raw()), Some(&points), engine.guidance())
            .unwrap();
    };
    let mut out = vec![0.0; (w * h) as usize];

    load(&mut engine, &a);
    let refined = engine.refine(Instant::now() + Duration::from_secs(30), &mut out).unwrap();
    assert!(refined.iterations > 0, "{refined:?}");
    let answer_a = out.clone();

    load(&mut engine, &b);
    let skipped = engine.refine(Instant::now(), &mut out).unwrap();
    assert_eq!((skipped.iterations, skipped.stop), (0, None), "{skipped:?}");
    assert!(skipped.deferred_prefill > Duration::ZERO, "{skipped:?}");
    let prefill_b = engine.prefill_disparity().unwrap().to_vec();
    assert_eq!(out, prefill_b, "the answer is frame B's own pre-fill");
    assert_ne!(out, answer_a, "not frame A's answer");
    assert!(out.iter().all(|d| d.is_finite() && *d > 0.0), "dense and finite");
}

/// When the network gets no step but the local match fits, the published pre-fill gets the
/// full-resolution match (here: `max_iters = 0`, a generous deadline); turned off, it is the
/// pre-fill exactly.
#[test]
fn the_local_match_corrects_a_published_prefill_when_it_fits() {
    let sim = Simulator::new(SceneConfig::default().with_size(320, 96).with_seed(3)).unwrap();
    let f = sim.render(2);
    let (w, h) = (f.width(), f.height());
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
    let (ll, rl) = (layout(CameraId::Left), layout(CameraId::Right));
    let points = sample_visible_points(&f.scan.points, &f.calib, w as usize, h as usize, 300, 1);
    for method in [LocalMatchMethod::Census, LocalMatchMethod::SemiGlobal, LocalMatchMethod::Off] {
        let mut engine = Engine::new(EngineConfig {
            policy: StopPolicy { max_iters: Some(0), ..Default::default() },
            local_match: LocalMatchConfig { method, ..Default::default() },
            ..golden_config(w, h)
        })
        .unwrap();
        engine.set_calibration(Some(&f.calib)).unwrap();
        engine
            .load_frame((&ll, f.left.as_raw()), (&rl, f.right.as_raw()), Some(&points), engine.guidance())
            .unwrap();
        let mut out = vec![0.0; (w * h) as usize];
        let report = engine.refine(Instant::now() + Duration::from_secs(30), &mut out).unwrap();
        assert_eq!(report.iterations, 0, "{report:?}");
        let prefill = engine.prefill_disparity().unwrap().to_vec();
        match method {
            LocalMatchMethod::Census | LocalMatchMethod::SemiGlobal => {
                let stats = report.local_match_stats.expect("the local match ran");
                assert!(stats.matched > (w * h) as usize / 10, "{method:?}: {stats:?}");
                // The pre-fill holds the guiding points: no LiDAR check on it.
                assert_eq!(stats.lidar, None, "{method:?}");
                assert_ne!(out, prefill);
            }
            LocalMatchMethod::Off => {
                assert_eq!(report.local_match_stats, None);
                assert_eq!(out, prefill);
            }
        }
        assert!(out.iter().all(|d| d.is_finite() && *d > 0.0), "dense and finite");
    }
}

/// The default local match is judged by the frame's LiDAR points when the network ran on a
/// guided frame (the network's answer comes back when the points prefer it), and
/// published unjudged on an unguided one.
#[test]
fn a_guided_frames_match_is_judged_by_its_lidar_points() {
    use graft_engine::engine::local_match::MIN_GUIDE_POINTS;
    use graft_schemas::Guidance;
    let sim = Simulator::new(SceneConfig::default().with_size(320, 96).with_seed(5)).unwrap();
    let f = sim.render(1);
    let (w, h) = (f.width(), f.height());
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
    let (ll, rl) = (layout(CameraId::Left), layout(CameraId::Right));
    let points = sample_visible_points(&f.scan.points, &f.calib, w as usize, h as usize, 300, 1);
    let mut engine = Engine::new(golden_config(w, h)).unwrap();
    engine.set_calibration(Some(&f.calib)).unwrap();
    for guidance in [Guidance::IpBasic, Guidance::None] {
        engine.load_frame((&ll, f.left.as_raw()), (&rl, f.right.as_raw()), Some(&points), guidance).unwrap();
        let mut out = vec![0.0; (w * h) as usize];
        let report = engine.refine(Instant::now() + Duration::from_secs(30), &mut out).unwrap();
        assert!(report.iterations > 0, "{report:?}");
        let stats = report.local_match_stats.expect("the local match ran");
        match (guidance, stats.lidar) {
            (Guidance::IpBasic, Some(LidarVerdict::Match(a) | LidarVerdict::Network(a))) => {
                // (the golden model's random weights leave many pixels without a disparity)
                assert!(a.points >= MIN_GUIDE_POINTS && a.points <= 300, "{a:?}")
            }
            (Guidance::None, None) => {}
            other => panic!("{other:?}"),
        }
        assert!(out.iter().all(|d| d.is_finite()), "finite");
    }
}

/// A match the LiDAR check keeps rejecting rests (`local_match.rest`): after three rejected
/// guided frames the match is skipped and the network's answer published, one frame in ten
/// probes it again; unguided frames are never judged, so never rest; off, it never rests.
/// The census match with the highest texture gate changes no pixel, so that the network's
/// answer ties it on every point and the check rejects it on every frame, whatever the
/// golden model's random weights answer.
#[test]
fn a_match_the_lidar_check_keeps_rejecting_rests_and_is_probed_again() {
    use graft_schemas::Guidance;
    let sim = Simulator::new(SceneConfig::default().with_size(320, 96).with_seed(5)).unwrap();
    let f = sim.render(1);
    let (w, h) = (f.width(), f.height());
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
    let (ll, rl) = (layout(CameraId::Left), layout(CameraId::Right));
    let points = sample_visible_points(&f.scan.points, &f.calib, w as usize, h as usize, 300, 1);
    let engine = |rest| {
        let mut engine = Engine::new(EngineConfig {
            local_match: LocalMatchConfig {
                method: LocalMatchMethod::Census,
                min_texture: 255.0,
                rest,
                ..Default::default()
            },
            ..golden_config(w, h)
        })
        .unwrap();
        engine.set_calibration(Some(&f.calib)).unwrap();
        engine
    };
    let mut out = vec![0.0; (w * h) as usize];
    // Whether the frame rested, and its answer.
    let mut run = |engine: &mut Engine, guidance| {
        engine.load_frame((&ll, f.left.as_raw()), (&rl, f.right.as_raw()), Some(&points), guidance).unwrap();
        let report = engine.refine(Instant::now() + Duration::from_secs(30), &mut out).unwrap();
        assert!(report.iterations > 0, "{report:?}");
        match (guidance, report.local_match_rested, report.local_match_stats.map(|s| s.lidar)) {
            (Guidance::IpBasic, false, Some(Some(LidarVerdict::Network(_)))) => {}
            (Guidance::IpBasic, true, None) => {}
            (Guidance::None, false, Some(None)) => {}
            other => panic!("{guidance:?}: {other:?} ({report:?})"),
        }
        (report.local_match_rested, out.clone())
    };

    let mut rests = engine(RestConfig { after_rejections: 3, probe_every: 10 });
    let (_, rejected) = run(&mut rests, Guidance::IpBasic);
    let rested: Vec<bool> = (1..23).map(|_| run(&mut rests, Guidance::IpBasic).0).collect();
    let expected: Vec<bool> = (1..23).map(|i| i >= 3 && i != 12 && i != 22).collect();
    assert_eq!(rested, expected, "frames 1..23: three rejected, nine rest, a probe, nine rest, a probe");
    let (was_rested, answer) = run(&mut rests, Guidance::IpBasic);
    assert!(was_rested);
    assert_eq!(answer, rejected, "a rested frame publishes the network's answer, as a rejected one");
    // Unguided frames are not judged: the match runs, and the guided frames still rest.
    assert!(!run(&mut rests, Guidance::None).0);
    assert!(run(&mut rests, Guidance::IpBasic).0);
    // Another rig: the memory starts over.
    let mut other = f.calib.clone();
    other.velo_to_cam[(0, 3)] += 0.01;
    rests.set_calibration(Some(&other)).unwrap();
    assert!(!run(&mut rests, Guidance::IpBasic).0);

    let mut never = engine(RestConfig { after_rejections: 0, ..Default::default() });
    assert!((0..6).all(|_| !run(&mut never, Guidance::IpBasic).0), "off: the match runs on every frame");
}
