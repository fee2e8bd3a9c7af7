//! Micro benches of every stage on graftd's hot path, at KITTI size (1242x375), one stage at a
//! time:
//!
//! ```text
//! cargo bench --bench micro                      # all stages
//! cargo bench --bench micro -- ip_basic          # a filter, as for any divan bench
//! cargo bench --bench micro -- --sample-count 5  # quicker, noisier
//! ```
//!
//! Inputs are a `graft-sim` frame (its full 64-beam scan, 300 visible points for the pre-fill)
//! so the bench needs nothing outside the repository. The network stages use `models/default`
//! (override with `GRAFT_BENCH_MODEL=DIR`) with 2 intra-op threads, as graftd runs it; the
//! pixel stages run on the calling thread (one core), and those that graftd splits over its
//! two pixel threads also with 2 (the `1` and `2` rows). Read medians: the machine is shared.

use graft_client::schemas::{CameraId, FrameLayout, PixelEncoding};
use graft_client::testing::ShmDomain;
use graft_client::{transport, CameraPublisher, GraftNode};
use graft_engine::engine::census::CensusTerm;
use graft_engine::engine::helper::PixelHelper;
use graft_engine::engine::image::{camera_to_planar_rgb, camera_to_planar_rgb_pooled, Padding};
use graft_engine::engine::local_match::LocalMatcher;
use graft_engine::engine::lookup::{lookup, CorrLevel};
use graft_engine::engine::model::CensusSpec;
use graft_engine::engine::network::{Bound, Network};
use graft_engine::prefill::{GridPrefill, Prefiller};
use graft_engine::projection::sample_visible_points;
use graft_engine::{
    LocalMatchConfig, LocalMatchMethod, ModelSpec, PrefillConfig, PrefillMethod, ProjectionConfig, Projector,
    SessionOptions, SparseScan,
};
use graft_sim::{Frame, SceneConfig, Simulator};
use std::hint::black_box;
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

fn main() {
    divan::main();
}

/// The pixel stages that split their work over graftd's two pixel threads run with 1 and 2
/// (`engine.pixel_threads`).
const PIXEL_THREADS: [usize; 2] = [1, 2];

fn pixel_helper(threads: usize) -> Option<Arc<PixelHelper>> {
    (threads == 2).then(|| Arc::new(PixelHelper::spawn().expect("pixel helper thread")))
}

/// One simulated KITTI-size frame, rendered once for all benches.
fn frame() -> &'static Frame {
    static FRAME: OnceLock<Frame> = OnceLock::new();
    FRAME.get_or_init(|| Simulator::new(SceneConfig::default()).expect("sim config").render(0))
}

fn size() -> (usize, usize) {
    (frame().width() as usize, frame().height() as usize)
}

/// The frame's scan projected with 300 visible LiDAR points (the paper's setting).
fn scan_300() -> SparseScan {
    let f = frame();
    let (w, h) = size();
    let points = sample_visible_points(&f.scan.points, &f.calib, w, h, 300, 7);
    let projector = Projector::new(&f.calib, w, h, ProjectionConfig::default()).expect("projector");
    let mut scan = projector.scan_buffer(points.len());
    projector.project(&points, &mut scan).expect("project");
    scan
}

/// Its sparse depth map.
fn sparse_depth_300() -> Vec<f32> {
    scan_300().depth().to_vec()
}

#[divan::bench]
fn lidar_projection_full_scan(bencher: divan::Bencher) {
    let f = frame();
    let (w, h) = size();
    let projector = Projector::new(&f.calib, w, h, ProjectionConfig::default()).expect("projector");
    let mut scan = projector.scan_buffer(f.scan.points.len());
    bencher.bench_local(|| projector.project(black_box(&f.scan.points), &mut scan).expect("project"));
}

#[divan::bench(args = ["fast", "multiscale", "nearest", "fast_nearest"])]
fn ip_basic_300_points(bencher: divan::Bencher, method: &str) {
    let (w, h) = size();
    let method = PrefillMethod::ALL.iter().copied().find(|m| m.name() == method).expect("method");
    let config = PrefillConfig { method, ..Default::default() };
    let sparse = sparse_depth_300();
    let mut prefiller = Prefiller::new(w, h).expect("prefiller");
    let mut out = vec![0.0; w * h];
    bencher.bench_local(|| prefiller.prefill(&config, black_box(&sparse), &mut out).expect("prefill"));
}

/// Camera bytes to the network's input, both images (RGB8 → padded planar f32), as
/// `Engine::load_frame` does it: `pooled`, the shipped models' (`input.downscale_by =
/// "engine"`: 2 × 2 means at 624x192), `full` the padded frame of graph-pooling models.
#[divan::bench(args = ["pooled", "full"])]
fn camera_to_network_input(bencher: divan::Bencher, planes: &str) {
    let f = frame();
    let (w, h) = size();
    let padding = Padding::new(w, h, 32);
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w as u32, h as u32);
    let (left, right) = (layout(CameraId::Left), layout(CameraId::Right));
    let pooled = planes == "pooled";
    let convert = if pooled { camera_to_planar_rgb_pooled } else { camera_to_planar_rgb };
    let plane = 3 * padding.padded_width() * padding.padded_height() / if pooled { 4 } else { 1 };
    let (mut left_input, mut right_input) = (vec![0.0f32; plane], vec![0.0f32; plane]);
    bencher.bench_local(|| {
        convert(&left, black_box(f.left.as_raw()), &padding, &mut left_input);
        convert(&right, black_box(f.right.as_raw()), &padding, &mut right_input);
    });
}

/// The frame's two images as the shipped encoder's inputs (KITTI size, multiple 32, pooled
/// 2 × 2 by the engine).
fn network_inputs() -> (Vec<f32>, Vec<f32>, Padding) {
    let f = frame();
    let (w, h) = size();
    let padding = Padding::new(w, h, 32);
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w as u32, h as u32);
    let plane = 3 * padding.padded_width() * padding.padded_height() / 4;
    let (mut left, mut right) = (vec![0.0f32; plane], vec![0.0f32; plane]);
    camera_to_planar_rgb_pooled(&layout(CameraId::Left), f.left.as_raw(), &padding, &mut left);
    camera_to_planar_rgb_pooled(&layout(CameraId::Right), f.right.as_raw(), &padding, &mut right);
    (left, right, padding)
}

/// The census term of `census2` models (5x5 census at 1/2 of the frame, r = 2, 8x8 cells).
fn census_term() -> (CensusTerm, Padding) {
    let (left, right, padding) = network_inputs();
    let spec = CensusSpec { stride: 2, radius: 2, window: 5, cells: 8 };
    let mut term = CensusTerm::new(spec, padding.padded_height(), padding.padded_width(), 2);
    term.compute_codes(&left, &right, None);
    (term, padding)
}

/// Both images' census codes, once per frame (inside the encoder's stage).
#[divan::bench(args = PIXEL_THREADS)]
fn census_codes(bencher: divan::Bencher, threads: usize) {
    let helper = pixel_helper(threads);
    let (left, right, padding) = network_inputs();
    let spec = CensusSpec { stride: 2, radius: 2, window: 5, cells: 8 };
    let mut term = CensusTerm::new(spec, padding.padded_height(), padding.padded_width(), 2);
    bencher.bench_local(|| term.compute_codes(black_box(&left), black_box(&right), helper.as_deref()));
}

/// The census taps of one step (inside `update_step` for census models): 5 taps for each of
/// the 624x192 fine pixels.
#[divan::bench]
fn census_lookup(bencher: divan::Bencher) {
    let (term, padding) = census_term();
    let (hc, wc) = (padding.padded_height() / 16, padding.padded_width() / 16);
    // A plausible disparity field: near at the bottom, far at the top (GRU-grid px).
    let disparity: Vec<f32> = (0..hc * wc).map(|i| 0.5 + 4.0 * (i / wc) as f32 / hc as f32).collect();
    let mut taps = vec![0.0f32; term.channels() * hc * wc];
    bencher.bench_local(|| term.lookup(black_box(&disparity), hc, wc, &mut taps));
}

/// The full-resolution local match's per-frame part (at load): both images' grey and 5x5
/// census codes from the camera bytes, the left image's texture mask.
#[divan::bench(args = PIXEL_THREADS)]
fn local_match_codes(bencher: divan::Bencher, threads: usize) {
    let f = frame();
    let (w, h) = size();
    let mut matcher =
        LocalMatcher::new(census_match(), w, h).expect("census config").with_helper(pixel_helper(threads));
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w as u32, h as u32);
    let (left, right) = (layout(CameraId::Left), layout(CameraId::Right));
    bencher.bench_local(|| {
        matcher.load_images((&left, black_box(f.left.as_raw())), (&right, black_box(f.right.as_raw())))
    });
}

/// The census method of the local match (`local_match.method = "census"`).
fn census_match() -> LocalMatchConfig {
    LocalMatchConfig { method: LocalMatchMethod::Census, ..Default::default() }
}

/// A matcher of `config` with the frame's codes loaded, and an answer off the truth by a smooth
/// ±1.5 px: what the local-match benches refine.
fn matcher_and_answer(config: LocalMatchConfig, threads: usize) -> (LocalMatcher, Vec<f32>) {
    let f = frame();
    let (w, h) = size();
    let mut matcher =
        LocalMatcher::new(config, w, h).expect("valid config").with_helper(pixel_helper(threads));
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w as u32, h as u32);
    matcher.load_images(
        (&layout(CameraId::Left), f.left.as_raw()),
        (&layout(CameraId::Right), f.right.as_raw()),
    );
    let truth = f.truth.as_ref().expect("sim frames have truth");
    let answer = (truth.disparity.as_slice().iter().enumerate())
        .map(|(i, &d)| d + 1.5 * ((i % w) as f32 / 37.0).sin() * ((i / w) as f32 / 23.0).cos())
        .collect();
    (matcher, answer)
}

/// The census local match's search after upsampling (radius 3, 9x9 aggregation), codes already
/// computed.
#[divan::bench(args = PIXEL_THREADS)]
fn local_match_search(bencher: divan::Bencher, threads: usize) {
    let (mut matcher, answer) = matcher_and_answer(census_match(), threads);
    let mut out = answer.clone();
    bencher.bench_local(|| {
        out.copy_from_slice(&answer);
        matcher.refine(black_box(&mut out))
    });
}

/// The semi-global local match (the default `local_match.method`: radius 5, 5x5 aggregation,
/// four scan lines; its top and bottom parts on the pixel threads) on the same answer as
/// `local_match_search`.
#[divan::bench(args = PIXEL_THREADS, sample_count = 30)]
fn local_match_semi_global(bencher: divan::Bencher, threads: usize) {
    let config = LocalMatchConfig { method: LocalMatchMethod::SemiGlobal, ..Default::default() };
    let (mut matcher, answer) = matcher_and_answer(config, threads);
    let mut out = answer.clone();
    bencher.bench_local(|| {
        out.copy_from_slice(&answer);
        matcher.refine(black_box(&mut out))
    });
}

/// The confidence map (`engine::confidence`, the shipped model's confidence.json) of a KITTI-size
/// answer with every cue present: motion at a 1/8 feature grid, the local match's change, the
/// texture mask. Issue 32's budget is 2 ms per frame.
#[divan::bench(args = PIXEL_THREADS)]
fn confidence_map(bencher: divan::Bencher, threads: usize) {
    use graft_engine::engine::confidence::{ConfidenceMap, FrameCues};
    use graft_engine::engine::network::Motion;
    let model = graft_engine::ConfidenceModel::load(&graft_engine::models::find("default"))
        .expect("a readable confidence.json")
        .expect("the shipped model has a confidence.json");
    let (matcher, answer) = matcher_and_answer(census_match(), 1);
    let (w, h) = size();
    let padding = Padding::new(w, h, 32);
    let (fw, fh) = (padding.padded_width() / 8, padding.padded_height() / 8);
    let cells: Vec<f32> = (0..fw * fh).map(|i| (i % 7) as f32 * 0.1).collect();
    let start: Vec<f32> = cells.iter().map(|c| c * 0.5).collect();
    let before: Vec<f32> = answer.iter().map(|d| d + 0.25).collect();
    let motion = Motion {
        current: &cells,
        start: &start,
        last_delta: &cells,
        last_scale: 1.0,
        steps: 4,
        feature_width: fw,
        feature_height: fh,
    };
    let cues = FrameCues {
        disparity: &answer,
        width: w,
        height: h,
        motion: Some(motion),
        padding,
        before_match: Some(&before),
        textured: Some(matcher.textured()),
        codes: Some(matcher.codes()),
        iterations: 4,
    };
    let mut map = ConfidenceMap::new(model);
    let mut out = vec![0.0; w * h];
    let helper = pixel_helper(threads);
    bencher.bench_local(|| map.compute_on(black_box(&cues), black_box(&mut out), helper.as_deref()));
}

/// The network's start at the feature grid from the same 300 points, as graftd's default
/// `network_init` runs it before the encoder instead of the full-resolution pre-fill: the
/// projected points into the cell map, nearest fill, block means.
#[divan::bench]
fn network_init_feature_grid(bencher: divan::Bencher) {
    let (w, h) = size();
    let scan = scan_300();
    let padding = Padding::new(w, h, 32);
    let (pw, ph) = (padding.padded_width(), padding.padded_height());
    let mut grid = GridPrefill::new(pw, ph, 16);
    let mut init = vec![0.0f32; (pw / 16) * (ph / 16)];
    bencher.bench_local(|| {
        grid.clear();
        for p in black_box(scan.points()) {
            let pixel = p.pixel as usize;
            grid.add(pixel % w + padding.left, pixel / w + padding.top, p.depth);
        }
        grid.finish(385.0, &mut init)
    });
}

/// The model's network prepared for the padded KITTI frame, encoded once.
fn network() -> (Network, Bound) {
    let dir = std::env::var_os("GRAFT_BENCH_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/models/default")));
    let spec = ModelSpec::load(&dir).unwrap_or_else(|e| panic!("model {}: {e}", dir.display()));
    let multiple = spec.input.pad_multiple;
    let mut network = Network::load(spec, SessionOptions { intra_threads: 2 }).expect("load model");
    let (w, h) = size();
    let mut bound =
        network.prepare(h.div_ceil(multiple) * multiple, w.div_ceil(multiple) * multiple).expect("prepare");
    // Texture in the inputs, so that nothing runs on all-zero data.
    for name in ["left", "right"] {
        if let Some(input) = bound.image_input(name) {
            for (i, v) in input.iter_mut().enumerate() {
                *v = ((i * 2_654_435_761) % 255) as f32 / 127.5 - 1.0;
            }
        }
    }
    network.encode(&mut bound).expect("encode");
    bound.disparity_mut().fill(4.0);
    (network, bound)
}

#[divan::bench(sample_count = 30)]
fn encoder(bencher: divan::Bencher) {
    let (mut network, mut bound) = network();
    bencher.bench_local(|| network.encode(&mut bound).expect("encode"));
}

/// One refinement step: the Rust lookup, `update.onnx`, `D += ΔD`.
#[divan::bench(sample_count = 50)]
fn update_step(bencher: divan::Bencher) {
    let (mut network, mut bound) = network();
    bencher.bench_local(|| {
        bound.disparity_mut().fill(4.0); // stay in range however long it runs
        network.step(&mut bound).expect("step")
    });
}

/// The correlation lookup of one step alone (all levels, 2r+1 taps each).
#[divan::bench]
fn correlation_lookup(bencher: divan::Bencher) {
    let (mut network, mut bound) = network();
    network.step(&mut bound).expect("step"); // fills the taps once
    let (fh, fw) = bound.feature_size();
    let radius = network.spec().network.corr_radius;
    let levels = network.spec().network.corr_levels;
    let pyramid: Vec<Vec<f32>> = (0..levels).map(|i| bound.corr_level(i).to_vec()).collect();
    let corr: Vec<CorrLevel<'_>> =
        pyramid.iter().map(|data| CorrLevel { data, row_len: data.len() / (fh * fw) }).collect();
    let disparity = vec![4.0f32; fh * fw];
    // The pyramid's taps only (a census model's follow them: `census_lookup`).
    let mut taps = vec![0.0f32; levels * (2 * radius + 1) * fh * fw];
    bencher.bench_local(|| lookup(&corr, radius, black_box(&disparity), fh, fw, &mut taps));
}

/// Upsampling to the published frame as graftd does it: `mask.onnx` + the Rust convex
/// combination and x2 upscale, written straight into the 1242x375 frame (with 2 pixel
/// threads the Rust part's rows are shared).
#[divan::bench(sample_count = 50, args = PIXEL_THREADS)]
fn convex_upsample(bencher: divan::Bencher, threads: usize) {
    let (mut network, mut bound) = network();
    network.set_pixel_helper(pixel_helper(threads));
    network.step(&mut bound).expect("step");
    let (w, h) = size();
    let padding = Padding::new(w, h, network.spec().input.pad_multiple);
    let mut out = vec![0.0f32; w * h];
    bencher.bench_local(|| network.upsample_into(&mut bound, &padding, &mut out).expect("upsample"));
}

/// The same by the whole `upsample.onnx` graph (what graftd ran before the Rust path).
#[divan::bench(sample_count = 20)]
fn convex_upsample_onnx_graph(bencher: divan::Bencher) {
    let (mut network, mut bound) = network();
    network.step(&mut bound).expect("step");
    bencher.bench_local(|| network.upsample(&mut bound).expect("upsample").len());
}

/// A 1242x375 RGB frame (1.4 MB) loaned, written in place and sent with its event by
/// graft-client's camera publisher; a second thread wakes on the event, takes the sample,
/// reads it and answers with an event of its own, which the first thread waits for.
#[divan::bench(sample_count = 200)]
fn iceoryx2_round_trip_1_4_mb(bencher: divan::Bencher) {
    let domain = ShmDomain::new("bench-round-trip");
    let node = GraftNode::builder().prefix("bench").shm_prefix(domain.prefix()).create().expect("node");
    let names = node.names().clone();
    let camera = CameraPublisher::builder(CameraId::Left).create(&node).expect("publisher");
    let (w, h) = (1242u32, 375u32);
    let pixels: Vec<u8> = (0..(w * h * 3) as usize).map(|i| (i % 251) as u8).collect();
    let pong_name = format!("{}/bench/pong", names.prefix());

    let pong = transport::open_event(node.iceoryx2(), &pong_name).expect("pong service");
    let pong_listener = pong.listener_builder().create().expect("pong listener");

    // iceoryx2 ports stay on the thread that made them: the echo side opens its own, then
    // says it is ready, so that no event of the first round trip is missed.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let echo = {
        let (stop, shm, names) = (stop.clone(), domain.prefix().to_string(), names.clone());
        std::thread::spawn(move || {
            let node = GraftNode::builder().prefix("bench").shm_prefix(shm).create().expect("node");
            let camera = names.left_camera();
            let frames = transport::open_camera(node.iceoryx2(), &camera).expect("camera service");
            let subscriber = frames.subscriber_builder().create().expect("subscriber");
            let events = transport::open_event(node.iceoryx2(), &camera).expect("events");
            let listener = events.listener_builder().create().expect("listener");
            let pong = transport::open_event(node.iceoryx2(), &pong_name).expect("pong service");
            let pong = pong.notifier_builder().create().expect("pong notifier");
            ready_tx.send(()).expect("ready");
            let mut checksum = 0u64;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = listener.timed_wait(|_| {}, Duration::from_millis(100));
                while let Ok(Some(sample)) = subscriber.receive() {
                    let payload = sample.payload();
                    checksum = checksum.wrapping_add(u64::from(payload[payload.len() / 2]));
                    drop(sample);
                    pong.notify().expect("pong");
                }
            }
            checksum
        })
    };
    ready_rx.recv().expect("echo thread started");

    bencher.bench_local(|| {
        let mut loan = camera.loan(PixelEncoding::Rgb8, w, h).expect("loan");
        loan.pixels_mut().copy_from_slice(&pixels);
        loan.send().expect("send");
        let mut answered = false;
        while !answered {
            pong_listener.timed_wait(|_| answered = true, Duration::from_secs(5)).expect("wait");
            assert!(answered, "no answer within 5 s");
        }
    });
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    black_box(echo.join().expect("echo thread"));
}
